"""The verified on-disk cache every layer shares: where it lives, and artifacts stored with a record.

Directory (:func:`configured_cache_dir`): ``$GEARRATTLE_CACHE``, else ``~/.cache/gearrattle``.
Each artifact ``<file>`` has a record ``<file>.sha256`` beside it, "<sha256> <size> <key>":
:func:`read_verified` returns the bytes only when size, hash and key match, so a damaged or
foreign entry reads as missing and its producer rebuilds it.  A cache directory that cannot be
written (read-only, full, not a directory, or writable by other users) is replaced by a private
temporary one (``tempfile.mkdtemp``, mode 0700) with a one-line note on stderr, once per process.
Used by system/ (generated C, numeric systems) and solver/build.py (compiled libraries).
"""
from __future__ import annotations

import atexit
import hashlib
import os
import shutil
import socket
import stat
import sys
import tempfile
import uuid
from pathlib import Path

#: Bound on a record file and on a cached artifact read for verification [bytes].
_MAX_RECORD = 4096
_MAX_ARTIFACT = 1 << 30

# ---------------------------------------------------------------------------------------------
# Notes (one line each, once per process)
# ---------------------------------------------------------------------------------------------
_NOTED: set[str] = set()


def note_once(kind: str, message: str) -> None:
    """Print ``gearrattle: note: <message>`` on stderr the first time ``kind`` is noted."""
    if kind not in _NOTED:
        _NOTED.add(kind)
        print(f"gearrattle: note: {message}", file=sys.stderr)


def announce(message: str) -> None:
    """Say what a slow first-run step is doing (``gearrattle: <message>``) on an interactive stderr."""
    stream = sys.stderr
    if stream is not None and getattr(stream, "isatty", lambda: False)():
        print(f"gearrattle: {message}", file=stream, flush=True)


# ---------------------------------------------------------------------------------------------
# Cache directory (with a private fall-back)
# ---------------------------------------------------------------------------------------------
_FALLBACK: dict[Path, Path] = {}      # configured directory -> private temporary replacement
_CHECKED: set[Path] = set()           # configured directories found writable


def configured_cache_dir() -> Path:
    """``$GEARRATTLE_CACHE`` or ``~/.cache/gearrattle`` (where the cache lives when writable)."""
    env = os.environ.get("GEARRATTLE_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "gearrattle"


def cache_dir() -> Path:
    """Where compiled models live: the configured directory, or this process's private
    replacement once that one proved unusable."""
    configured = configured_cache_dir()
    return _FALLBACK.get(configured, configured)


def _unsafe_owner(directory: Path) -> str:
    """Why a directory must not hold code this process loads ('' if it may)."""
    if os.name != "posix":
        return ""
    st = directory.stat()
    if st.st_uid != os.getuid() and st.st_uid != 0:
        return "it belongs to another user"
    if st.st_mode & stat.S_IWOTH:
        return "other users can write to it"
    return ""


def writable_cache_dir() -> Path:
    """The cache directory, created and checked once per process; the private fall-back when the
    configured one cannot be written or is not private."""
    configured = configured_cache_dir()
    if configured in _FALLBACK:
        return _FALLBACK[configured]
    if configured not in _CHECKED:
        try:
            configured.mkdir(parents=True, exist_ok=True)
            why = _unsafe_owner(configured)
            if why:
                return use_fallback(why)
            probe = configured / _temp_name("probe")
            probe.write_bytes(b"ok")
            probe.unlink()
        except OSError as e:
            return use_fallback(_reason(e))
        _CHECKED.add(configured)
    return configured


def _reason(e: OSError) -> str:
    return e.strerror or str(e) or type(e).__name__


def use_fallback(reason: str) -> Path:
    """Switch this process to a private temporary cache (removed at exit) and say so once."""
    configured = configured_cache_dir()
    if configured not in _FALLBACK:
        private = Path(tempfile.mkdtemp(prefix="gearrattle-cache-"))
        _FALLBACK[configured] = private
        owner = os.getpid()
        atexit.register(lambda: os.getpid() == owner and shutil.rmtree(private, ignore_errors=True))
        note_once("cache-fallback", f"cache directory {configured} is not usable ({reason}); "
                                    f"using the private temporary cache {private}")
    return _FALLBACK[configured]


# ---------------------------------------------------------------------------------------------
# Verified artifacts: a record "<sha256> <size> <key>" beside each file
# ---------------------------------------------------------------------------------------------
_HOST = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]
# .<name>.<host>-<pid>.<uuid>[.tmp|.so]; older releases wrote .<name>.<pid>.<uuid>.{so,tmp} and

def _lib_suffix() -> str:
    return ".dll" if sys.platform == "win32" else ".so"


def _temp_name(name: str) -> str:
    return f".{name}.{_HOST}-{os.getpid()}.{uuid.uuid4().hex}.tmp"


def record_path(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and ``os.replace`` (readers see the old
    file or the new one, never a part)."""
    tmp = path.with_name(_temp_name(path.name))
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _record(data: bytes, key: str) -> bytes:
    return f"{hashlib.sha256(data).hexdigest()} {len(data)} {key}\n".encode()


def _read_regular(path: Path, limit: int) -> bytes | None:
    """The bytes of a regular file of at most ``limit`` bytes (None for anything else)."""
    try:
        st = path.stat()
        if not stat.S_ISREG(st.st_mode) or st.st_size > limit:
            return None
        return path.read_bytes()
    except OSError:
        return None


def read_verified(path: Path, key: str) -> bytes | None:
    """The content of a cached artifact if its record matches it (size, sha256) and ``key``;
    None when it is missing, damaged or another entry's."""
    rec = _read_regular(record_path(path), _MAX_RECORD)
    if rec is None:
        return None
    try:
        digest, size, rec_key = rec.decode("ascii").split()
        size = int(size)
    except (UnicodeError, ValueError):
        return None
    if rec_key != key:
        return None
    data = _read_regular(path, min(size, _MAX_ARTIFACT))
    if data is None or len(data) != size or hashlib.sha256(data).hexdigest() != digest:
        return None
    return data


def discard(path: Path) -> None:
    """Remove a cache entry and its record (a rebuild then replaces them)."""
    for p in (record_path(path), path):
        try:
            p.unlink()
        except OSError:
            pass


def store_verified(relpath: str, data: bytes, key: str) -> Path | None:
    """Write an artifact and its record under the cache (falling back to the private cache when
    the configured one cannot be written).  Returns its path, or None if nothing could be written
    (the cache is an optimisation: the caller still has ``data``)."""
    for _ in range(2):
        path = writable_cache_dir() / relpath
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(record_path(path), _record(data, key))   # record first: see read_verified
            atomic_write(path, data)
            return path
        except OSError as e:
            if cache_dir() != configured_cache_dir():
                return None
            use_fallback(_reason(e))
    return None
