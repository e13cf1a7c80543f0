"""The per-session result cache: one session's analysis, kept so that adding a subject or
re-running a group report analyses only what changed.

An entry's key is a hash of three things, so that a change of any of them misses:
- the session file's *content* (SHA-256 of its bytes; a copied, moved or touched file still
  hits, an edited one misses);
- the software: the package version and a hash of the source of the modules that analyse a
  session (a changed estimator misses; a changed report or group statistic does not);
- the analysis settings: the tolerances and thresholds those modules define.

An entry is one file: a magic line, a JSON header (the key's parts, the payload's SHA-256)
and the pickled ``SessionAnalysis``. An entry whose header, checksum or payload does not
match is *corrupt*: it is counted, recomputed and overwritten, never trusted. Entries are
written to a temporary name and renamed, so a crash leaves no half-written entry.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import json
import os
import pickle
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

MAGIC = b"wbv-lab session cache 1\n"
#: The code that decides one session's analysis: modules, and packages (every file in them).
#: ``analyze_session`` imports nothing else of ours (a test checks it), so the group
#: statistics and the report are not here: changing them keeps the cache.
ANALYSIS_CODE = ("analysis.trials", "analysis.exposure", "daq.dsp", "daq.events", "daq.stream",
                 "daq.session")
#: The modules whose UPPER_CASE constants are the analysis settings.
SETTINGS_MODULES = ("analysis.trials", "analysis.exposure")


def software_version() -> str:
    """The installed package's version."""
    try:
        return version("wbv-lab")
    except PackageNotFoundError:
        return "unknown"


def _existing(names: tuple[str, ...]) -> list[str]:
    out = []
    for name in names:
        try:
            if importlib.util.find_spec(name) is not None:
                out.append(name)
        except ModuleNotFoundError:
            continue
    return out


def _sources(name: str) -> list[Path]:
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.origin or not os.path.exists(spec.origin):
        return []
    origin = Path(spec.origin)
    if spec.submodule_search_locations:  # a package: every file in it
        return sorted(origin.parent.rglob("*.py"))
    return [origin]


def code_digest() -> str:
    """SHA-256 of the source of ``ANALYSIS_CODE``."""
    h = hashlib.sha256()
    for name in _existing(ANALYSIS_CODE):
        for path in _sources(name):
            where = path.as_posix().rsplit(f"/{name.split('.')[0]}/", 1)[-1]  # in the package
            h.update(where.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def _setting(v: Any) -> Any:
    if isinstance(v, bool | int | float | str) or v is None:
        return v
    if isinstance(v, frozenset | set):
        return sorted(_setting(x) for x in v)
    if isinstance(v, tuple | list):
        return [_setting(x) for x in v]
    return None


def analysis_settings() -> dict[str, Any]:
    """The analysis settings: every UPPER_CASE constant of ``SETTINGS_MODULES``, by name."""
    out: dict[str, Any] = {}
    for name in _existing(SETTINGS_MODULES):
        mod = importlib.import_module(name)
        for k, v in sorted(vars(mod).items()):
            if k.isupper() and not k.startswith("_") and _setting(v) is not None:
                out[f"{name}.{k}"] = _setting(v)
    return out


def file_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


@dataclass
class CacheStats:
    """What one run did with the cache."""

    hits: int = 0
    misses: int = 0
    corrupt: int = 0


class SessionCache:
    """Entries in ``root`` (created when first written); ``root=None``: no cache at all."""

    def __init__(self, root: Path | None, *, version: str | None = None,
                 settings: dict[str, Any] | None = None) -> None:
        self.root = root
        self.version = version if version is not None else \
            f"{software_version()}+{code_digest()[:16]}"
        self.settings = settings if settings is not None else analysis_settings()
        self.stats = CacheStats()
        self._settings_json = json.dumps(self.settings, sort_keys=True)

    def key(self, content: str) -> str:
        """The entry key of a session file whose content hash is ``content``."""
        h = hashlib.sha256(json.dumps({"content": content, "version": self.version},
                                      sort_keys=True).encode())
        h.update(self._settings_json.encode())
        return h.hexdigest()

    def path(self, key: str) -> Path:
        """Where the entry ``key`` lives."""
        assert self.root is not None
        return self.root / key[:2] / f"{key}.pkl"

    def get(self, key: str) -> Any | None:
        """The analysis stored under ``key``; None when absent or corrupt (counted)."""
        if self.root is None:
            return None
        p = self.path(key)
        try:
            data = p.read_bytes()
        except FileNotFoundError:
            self.stats.misses += 1
            return None
        except OSError:
            data = b""
        value = self._decode(data, key)
        if value is None:
            self.stats.corrupt += 1
            return None
        self.stats.hits += 1
        return value

    def _decode(self, data: bytes, key: str) -> Any | None:
        from analysis.trials import SessionAnalysis

        if not data.startswith(MAGIC):
            return None
        head, sep, payload = data[len(MAGIC):].partition(b"\n")
        try:
            header = json.loads(head)
        except ValueError:
            return None
        if not sep or not isinstance(header, dict) or header.get("key") != key \
                or header.get("payload_sha256") != hashlib.sha256(payload).hexdigest():
            return None
        try:
            value = pickle.loads(payload)
        except Exception:
            return None
        return value if isinstance(value, SessionAnalysis) else None

    def put(self, key: str, content: str, value: Any) -> None:
        """Store ``value`` under ``key`` (atomically; a write error only loses the entry)."""
        if self.root is None:
            return
        payload = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
        header = {"key": key, "content_sha256": content, "version": self.version,
                  "settings": self.settings,
                  "payload_sha256": hashlib.sha256(payload).hexdigest()}
        p = self.path(key)
        tmp = p.with_name(f"{p.name}.{os.getpid()}.tmp")
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_bytes(MAGIC + json.dumps(header, sort_keys=True).encode() + b"\n"
                            + payload)
            os.replace(tmp, p)
        except OSError:
            tmp.unlink(missing_ok=True)

    def size_bytes(self) -> int:
        """The bytes all entries take."""
        if self.root is None or not self.root.exists():
            return 0
        return sum(f.stat().st_size for f in self.root.glob("*/*.pkl"))
