"""Where the live stream goes: a spawned viewer, a running viewer, a web viewer, an .rrd file.

Any combination may be asked for; each is set up independently and one that cannot be reached
is dropped with a warning, so the session goes on with the others (or with none).

Viewers are started from the ``rerun`` binary of the installed wheel rather than with
``rr.spawn`` / ``rr.serve_web_viewer`` because those bind every interface; this lab machine
serves on 127.0.0.1 only.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import quote, urlsplit

import rerun as rr

log = logging.getLogger(__name__)

LOCALHOST = "127.0.0.1"
_SCHEMES = ("rerun+http", "rerun+https", "rerun", "http", "https")

#: the archive's batcher flushes the other (~1 Hz) entities this often, s of wall time
ARCHIVE_FLUSH_TICK_S = 20.0


def archive_recording(application_id: str, recording_id: str | None = None) -> rr.RecordingStream:
    """A recording stream for the archive (.rrd file): rows batched into few, large chunks."""
    return rr.RecordingStream(
        application_id, recording_id=recording_id,
        batcher_config=rr.ChunkBatcherConfig(flush_tick=ARCHIVE_FLUSH_TICK_S),
    )


@dataclass(frozen=True)
class SinkSpec:
    """What the operator asked for (the ``--live*`` options)."""

    spawn: bool = False  #: start a native viewer
    connect_url: str | None = None  #: stream to a running viewer, ``rerun+http://host:port/proxy``
    web: bool = False  #: serve the web viewer on 127.0.0.1
    save_path: Path | None = None  #: also write the stream to this .rrd
    memory_limit: str = "2GiB"  #: viewer (or web server) memory limit: oldest data dropped beyond
    viewer_port: int = 9876  #: gRPC port of the spawned native viewer
    grpc_port: int = 9877  #: gRPC port of the web server
    web_port: int = 9090  #: HTTP port of the web viewer
    startup_timeout_s: float = 10.0  #: how long a started viewer may take to listen, s
    probe_timeout_s: float = 1.0  #: TCP probe of ``connect_url``, s

    @property
    def any(self) -> bool:
        """True when at least one sink was asked for."""
        return self.spawn or self.web or self.connect_url is not None or self.save_path is not None


@dataclass
class OpenedSinks:
    """The sinks that could be set up, the viewer processes started, and what went wrong."""

    sinks: list[Any] = field(default_factory=list)
    #: the sink of ``sinks`` writing the .rrd file, if any (it gets its own, archive stream)
    file_sink: Any | None = None
    processes: list[subprocess.Popen[bytes]] = field(default_factory=list)
    #: processes to stop when the session ends (the web server); a native viewer stays open
    owned: list[subprocess.Popen[bytes]] = field(default_factory=list)
    web_url: str | None = None
    warnings: list[str] = field(default_factory=list)
    #: True when every sink is a viewer (nothing is written to a file)
    viewers_only: bool = False
    #: gRPC addresses of the viewers, probed by ``watch`` to notice a viewer that went away
    endpoints: list[tuple[str, int]] = field(default_factory=list)
    lost: str | None = None  #: why a viewer is gone, once noticed
    _stop: threading.Event = field(default_factory=threading.Event)

    def watch(self, period_s: float = 2.0) -> None:
        """Probe the viewers from a daemon thread; ``lost`` says when one has gone."""
        if not self.endpoints:
            return

        def run() -> None:
            while not self._stop.wait(period_s) and self.lost is None:
                for proc in self.processes:
                    if proc.poll() is not None:
                        self.lost = f"the live viewer exited (code {proc.returncode})"
                for host, port in self.endpoints:
                    if self.lost is None and not port_open(host, port, 1.0):
                        self.lost = f"the live viewer at {host}:{port} went away"

        threading.Thread(target=run, name="live-viewer-watch", daemon=True).start()

    def warn(self, msg: str) -> None:
        """Keep ``msg`` for the caller to show (the CLI echoes it once)."""
        log.info(msg)
        self.warnings.append(msg)

    def close(self) -> None:
        """Stop the watch and the processes this session owns (the web server)."""
        self._stop.set()
        for proc in self.owned:
            if proc.poll() is None:
                _signal_group(proc, signal.SIGTERM)
                try:
                    proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    _signal_group(proc, signal.SIGKILL)
                    proc.wait(timeout=5.0)


class LinkProbe:
    """How far behind a recording stream's sinks are: a daemon thread times a flush of
    everything logged so far every ``period_s``.

    This is the one lag the Rerun SDK can measure: the time the viewers' link (a gRPC
    connection to a viewer, or to the web viewer's server) takes to accept the data. What a
    viewer has drawn, it cannot know. A flush that does not finish within ``timeout_s`` is
    retried; ``lag_s`` then grows from the moment the unfinished flush began.
    """

    def __init__(self, rec: rr.RecordingStream, period_s: float = 2.0, timeout_s: float = 5.0,
                 now: Any = time.monotonic) -> None:
        self._rec, self.period_s, self.timeout_s, self._now = rec, period_s, timeout_s, now
        self._last_s = 0.0
        self._pending_since: float | None = None
        self._stop = threading.Event()

    @property
    def lag_s(self) -> float:
        """Seconds the link is behind: the last flush's duration, or the age of one that has
        not finished."""
        pending = self._pending_since
        return max(self._last_s, 0.0 if pending is None else self._now() - pending)

    def probe(self) -> bool:
        """One flush, timed; True when it finished."""
        start = self._now()
        if self._pending_since is None:
            self._pending_since = start
        try:
            self._rec.flush(timeout_sec=self.timeout_s)
        except Exception:  # rerun raises a plain RuntimeError on a timeout
            return False
        self._last_s, self._pending_since = self._now() - start, None
        return True

    def start(self) -> LinkProbe:
        """Probe from a daemon thread until ``stop``."""
        def run() -> None:
            while not self._stop.wait(self.period_s):
                self.probe()

        threading.Thread(target=run, name="live-link-probe", daemon=True).start()
        return self

    def stop(self) -> None:
        """End the probing thread (after the flush in progress, if any)."""
        self._stop.set()


def grpc_url(host: str, port: int) -> str:
    """The gRPC proxy URL a viewer listens on."""
    return f"rerun+http://{host}:{port}/proxy"


def parse_grpc_url(url: str) -> tuple[str, int]:
    """Host and port of a ``rerun+http://host:port/proxy`` URL; ValueError if it is not one."""
    parts = urlsplit(url)
    if parts.scheme not in _SCHEMES or not parts.hostname:
        raise ValueError(f"not a Rerun viewer address: {url!r} "
                         "(expected rerun+http://HOST:PORT/proxy)")
    try:
        port = parts.port
    except ValueError as exc:
        raise ValueError(f"bad port in viewer address {url!r}") from exc
    return parts.hostname, port if port is not None else 9876


def port_open(host: str, port: int, timeout_s: float = 1.0) -> bool:
    """True when something accepts TCP connections on ``host:port``."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def rerun_executable() -> str | None:
    """The ``rerun`` binary shipped with the installed wheel, if any.

    The binary itself rather than the ``bin/rerun`` Python wrapper, so that stopping the
    process stops the server.
    """
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        binary = Path(spec.origin).parent / "rerun"
        if binary.is_file():
            return str(binary)
    local = Path(sys.executable).parent / "rerun"
    if local.is_file():
        return str(local)
    return shutil.which("rerun")


def _signal_group(proc: subprocess.Popen[bytes], sig: int) -> None:
    """Signal the process group ``proc`` leads (started with ``start_new_session``)."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, sig)


def _start(
    args: list[str], host: str, port: int, timeout_s: float
) -> subprocess.Popen[bytes] | str:
    """Start a rerun process and wait until it listens; the process, or why it failed."""
    exe = rerun_executable()
    if exe is None:
        return "the rerun viewer binary is not installed"
    try:
        proc = subprocess.Popen(
            [exe, *args], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL, start_new_session=True,
        )
    except OSError as exc:
        return f"could not start the rerun viewer: {exc}"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if port_open(host, port, 0.2):
            return proc
        if proc.poll() is not None:
            return f"the rerun viewer exited at start (code {proc.returncode})"
        time.sleep(0.05)
    _signal_group(proc, signal.SIGTERM)
    return f"the rerun viewer did not listen on {host}:{port} within {timeout_s:g} s"


def open_sinks(spec: SinkSpec) -> OpenedSinks:
    """Set up every sink ``spec`` asks for that can be set up; never raises."""
    out = OpenedSinks()
    if spec.spawn:
        if port_open(LOCALHOST, spec.viewer_port, spec.probe_timeout_s):
            out.sinks.append(rr.GrpcSink(grpc_url(LOCALHOST, spec.viewer_port)))
            out.endpoints.append((LOCALHOST, spec.viewer_port))
        else:
            got = _start(["--bind", LOCALHOST, "--port", str(spec.viewer_port),
                          "--memory-limit", spec.memory_limit, "--expect-data-soon"],
                         LOCALHOST, spec.viewer_port, spec.startup_timeout_s)
            if isinstance(got, str):
                out.warn(f"live viewer not available, session goes on without it: {got}")
            else:
                out.processes.append(got)
                out.sinks.append(rr.GrpcSink(grpc_url(LOCALHOST, spec.viewer_port)))
                out.endpoints.append((LOCALHOST, spec.viewer_port))
    if spec.connect_url is not None:
        try:
            host, port = parse_grpc_url(spec.connect_url)
        except ValueError as exc:
            out.warn(f"live viewer not used: {exc}")
        else:
            # The gRPC client blocks ~5 s on an unreachable address, at start and at close.
            if port_open(host, port, spec.probe_timeout_s):
                out.sinks.append(rr.GrpcSink(spec.connect_url))
                out.endpoints.append((host, port))
            else:
                out.warn(f"live viewer at {spec.connect_url} cannot be reached; "
                         "session goes on without it")
    if spec.web:
        # --newest-first: a browser opened late gets the present first, then the history,
        # instead of replaying the session from its start (which took minutes to catch up).
        got = _start(["--serve-web", "--bind", LOCALHOST, "--port", str(spec.grpc_port),
                      "--web-viewer-port", str(spec.web_port),
                      "--server-memory-limit", spec.memory_limit, "--newest-first"],
                     LOCALHOST, spec.web_port, spec.startup_timeout_s)
        if isinstance(got, str):
            out.warn(f"web viewer not available, session goes on without it: {got}")
        else:
            out.processes.append(got)
            out.owned.append(got)
            out.sinks.append(rr.GrpcSink(grpc_url(LOCALHOST, spec.grpc_port)))
            out.endpoints.append((LOCALHOST, spec.grpc_port))
            out.web_url = (f"http://{LOCALHOST}:{spec.web_port}/?url="
                           f"{quote(grpc_url(LOCALHOST, spec.grpc_port), safe='')}")
    if spec.save_path is not None:
        try:
            spec.save_path.parent.mkdir(parents=True, exist_ok=True)
            out.file_sink = rr.FileSink(str(spec.save_path))
            out.sinks.append(out.file_sink)
        except Exception as exc:  # rerun raises its own error types on a bad path
            out.warn(f"cannot write the live recording {spec.save_path}: {exc}")
    out.viewers_only = spec.save_path is None or len(out.sinks) == len(out.endpoints)
    return out
