"""``replay://`` transport: bytes of an earlier recording, played back.

- ``replay://capture.bin`` replays a raw capture. A raw capture has no times, so it is played
  as fast as possible, or at the byte rate of a serial line with ``?baud=921600``.
- ``replay://session.mcap?placement=seat`` replays the raw channel of one placement of a
  session file at the recorded pace; ``&speed=max`` plays it as fast as possible.

Reads are stamped with the recorded receive times shifted onto the session clock, so the
sample-time model sees the original arrival pattern whatever the playback speed.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from daq.clock import Clock
from daq.transports.base import Read, Transport, TransportError

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: bytes per read when replaying a raw capture (about 5 ms of a 921600 baud line)
CHUNK_BYTES = 512
#: reads handed out per call when playing as fast as possible, so memory stays bounded
MAX_READS_PER_CALL = 256


def _raw_chunks(data: bytes, baud: int | None) -> Iterator[tuple[int | None, bytes]]:
    # 10 bits per byte on the line (start + 8 data + stop)
    ns_per_byte = None if baud is None else 10e9 / baud
    for start in range(0, len(data), CHUNK_BYTES):
        chunk = data[start : start + CHUNK_BYTES]
        t = None if ns_per_byte is None else int((start + len(chunk)) * ns_per_byte)
        yield t, chunk


class ReplayTransport(Transport):
    """Plays back a raw capture or a session's raw channel; see the module docstring."""

    def __init__(self, url: str, clock: Clock) -> None:
        super().__init__(url, clock)
        parts = urlsplit(url)
        path = Path(parts.netloc + parts.path)
        query = {k: v[-1] for k, v in parse_qs(parts.query).items()}
        unknown = set(query) - {"placement", "speed", "baud"}
        if unknown:
            raise TransportError(f"{url}: unknown option {sorted(unknown)[0]!r}")
        speed = query.get("speed", "recorded")
        if speed not in ("recorded", "max"):
            raise TransportError(f"{url}: speed must be 'recorded' or 'max', not {speed!r}")
        if not path.is_file():
            raise TransportError(f"{url}: no such file {str(path)!r}")
        self.path = path
        self._query = query
        self._speed = speed
        self._closed = False
        self._start()

    def _start(self) -> None:
        path, query, url, speed = self.path, self._query, self.url, self._speed
        with path.open("rb") as f:
            is_session = f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
        self._chunks: Iterator[tuple[int | None, bytes]]
        if is_session:
            placement = query.get("placement")
            if not placement:
                raise TransportError(
                    f"{url}: this is a session file; name the sensor, e.g. ?placement=seat"
                )
            self._chunks = self._session_chunks(path, placement)
            self._paced = speed == "recorded"
        else:
            if "placement" in query:
                raise TransportError(f"{url}: a raw capture has one sensor; drop ?placement=")
            baud = None
            if "baud" in query:
                try:
                    baud = int(query["baud"])
                except ValueError:
                    raise TransportError(f"{url}: baud must be a number") from None
            self._chunks = _raw_chunks(path.read_bytes(), baud)
            self._paced = baud is not None and speed == "recorded"
        self._start_ns = self.clock.now_ns()
        self._next: tuple[int | None, bytes] | None = next(self._chunks, None)

    @staticmethod
    def _session_chunks(path: Path, placement: str) -> Iterator[tuple[int | None, bytes]]:
        from daq.session import open_session

        try:
            session = open_session(path)
        except Exception as exc:
            raise TransportError(f"{path}: {exc}") from None
        if placement not in session.placements:
            raise TransportError(
                f"{path}: no sensor {placement!r} in this session "
                f"(it has {', '.join(session.placements) or 'none'})"
            )
        first: int | None = None
        for chunk in session.raw(placement):
            if first is None:
                first = chunk.t_host_ns
            yield chunk.t_host_ns - first, chunk.data

    @property
    def connected(self) -> bool:
        """False once the recording is played out (or closed)."""
        return not self._closed and self._next is not None

    def read(self, timeout_s: float) -> list[Read]:
        """The chunks due by now; when paced, waits (on the clock) up to ``timeout_s``."""
        out: list[Read] = []
        if self._closed:
            return out
        now = self.clock.now_ns()
        if self._paced and self._next is not None:
            rel = self._next[0]
            due = self._start_ns + (rel or 0)
            if due > now and timeout_s > 0:
                self.clock.sleep(min(timeout_s, (due - now) / 1e9))
                now = self.clock.now_ns()
        while self._next is not None:
            rel, data = self._next
            t = now if rel is None else self._start_ns + rel
            if (self._paced and t > now) or len(out) >= MAX_READS_PER_CALL:
                break
            out.append((t, data))
            self._next = next(self._chunks, None)
        return out

    def write(self, data: bytes) -> None:
        """Commands go nowhere: a recording cannot be configured."""

    def close(self) -> None:
        self._closed = True

    def reopen(self) -> None:
        """Replay from the start."""
        self._closed = False
        self._start()
