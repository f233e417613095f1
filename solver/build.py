"""Compiler discovery and the verified, self-healing cache of generated C and compiled models.

Cache layout (:func:`cache_dir`: ``$GEARRATTLE_CACHE``, else ``~/.cache/gearrattle``)::

    gr_<digest>.so            a generated model compiled with the integrators
    gr_<digest>.so.sha256     its record: "<sha256 of the file> <size in bytes> <digest>"
    gr_<digest>_model.c       the C that was compiled (for inspection)
    gr_<digest>.log           command and full compiler output of a failed build
    csrc/<key>.c (+ .sha256)  the generated C of a System, by structure key (system/system.py)
    numeric/<key>.json (+ .sha256)  a System's numeric form, by structure key (system/numeric.py)
    models/<key>.json (+ .sha256)   a model file's structure key and presets, by file key (system/numeric.py)
    probe/<key>.ok (+ .sha256)      the C compiler (command, version, flags) built a test library that loaded

``<digest>`` is the sha256 of everything that goes into the library (model C, integrator sources
and headers, flags, compiler identity, platform).  Every entry is checked against its record
(size, hash, key) before it is used; a damaged or mismatched entry is rebuilt and replaced.
A cache directory that cannot be written (read-only, full, not a directory, or writable by other
users) is replaced by a private temporary one (``tempfile.mkdtemp``, mode 0700) with a one-line
note on stderr, once per process.  Temporary files of an interrupted build (older than
:data:`STALE_SECONDS`, or whose process on this host has ended) are removed by the next build.
"""
from __future__ import annotations

import functools
import hashlib
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Iterable, Sequence

# the verified cache lives in system/ (the generated C is cached there too); re-exported here
from ..system.cache import (  # noqa: F401
    _CHECKED, _FALLBACK, _HOST, _MAX_ARTIFACT, _MAX_RECORD, _NOTED, _lib_suffix, _read_regular, _reason, _record,
    _temp_name, _unsafe_owner, announce, atomic_write, cache_dir, configured_cache_dir, discard, note_once, read_verified,
    record_path, store_verified, use_fallback, writable_cache_dir,
)

CSRC_DIR = Path(__file__).parent / "csrc"
INTEGRATORS_C = CSRC_DIR / "gr_integrators.c"
HEADERS = (CSRC_DIR / "gr_model.h", CSRC_DIR / "gr_integrators.h")

#: No -ffast-math: results must be bitwise reproducible.  -ffp-contract=off keeps the compiler from
#: fusing multiply-adds, so results do not depend on whether the target has FMA.
DEFAULT_CFLAGS: tuple[str, ...] = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-math-errno")

#: A temporary file in the cache older than this [s] belongs to a build that will not finish.
STALE_SECONDS = 3600.0
#: Bound on one compiler run [s] (the paper's driveline compiles in well under a minute).
COMPILE_TIMEOUT = 900.0
#: Below this free space [bytes] a failed compile is blamed on the cache directory (it is retried
#: in a private temporary cache).
MIN_FREE_BYTES = 64 * 2**20

_HOWTO = (
    "install one (`apt-get install gcc`, `xcode-select --install` or `conda install -c conda-forge "
    "c-compiler`) or point $CC at it; the numeric solver path (method=\"scipy-...\") works without one"
)


class CompilerNotFoundError(RuntimeError):
    """No usable C compiler: the compiled solver path is unavailable."""


class BuildError(RuntimeError):
    """Compiling or loading a generated model failed.  str() is one line; ``output`` holds the full
    compiler output and ``log_path`` the file it was saved to (None if it could not be saved)."""

    def __init__(self, message: str, output: str = "", log_path: Path | None = None):
        super().__init__(message)
        self.output = output
        self.log_path = log_path


# ---------------------------------------------------------------------------------------------
# Compiler
# ---------------------------------------------------------------------------------------------
def _compiler_command(cc: str | None = None) -> list[str]:
    """The compiler command line (path, then its own flags) of ``cc`` (a command such as
    "gcc -m64"), else of ``$CC``, else the first of cc, gcc, clang on PATH."""
    what = "$CC" if cc is None else "cc"
    cc = (os.environ.get("CC", "") if cc is None else cc).strip()
    if cc:
        try:
            tokens = shlex.split(cc)
        except ValueError:
            tokens = []
        path = shutil.which(tokens[0]) if tokens else None
        if path is None:
            raise CompilerNotFoundError(f"{what}={cc!r} is not an executable C compiler: {_HOWTO}")
        return [path, *tokens[1:]]
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path is not None:
            return [path]
    raise CompilerNotFoundError(f"no C compiler found ($CC unset; no cc, gcc or clang on PATH): {_HOWTO}")


def find_compiler() -> str:
    """Path of the C compiler: ``$CC`` if set (it must exist), else the first of cc, gcc, clang
    on PATH.  Raises :class:`CompilerNotFoundError` otherwise."""
    return _compiler_command()[0]


@functools.lru_cache(maxsize=None)
def _compiler_version(path: str) -> str:
    try:
        res = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=60,
                             stdin=subprocess.DEVNULL)
        return (res.stdout or res.stderr).strip()
    except (OSError, subprocess.SubprocessError):
        return ""


_PROBE_C = "int gr_probe(int x) { return x + 1; }\n"


@functools.lru_cache(maxsize=None)
def _probe(cmd: tuple[str, ...]) -> str:
    """'' if ``cmd`` compiles and links a tiny shared library that loads, else why not."""
    import ctypes
    with tempfile.TemporaryDirectory(prefix="gearrattle-probe-") as d:
        src, lib = Path(d) / "probe.c", Path(d) / f"probe{_lib_suffix()}"
        src.write_text(_PROBE_C)
        try:
            res = subprocess.run([*cmd, *DEFAULT_CFLAGS, str(src), "-o", str(lib)], capture_output=True,
                                 text=True, timeout=120, stdin=subprocess.DEVNULL)
        except (OSError, subprocess.SubprocessError) as e:
            return f"{cmd[0]} cannot be run ({e})"
        if res.returncode != 0:
            return f"{cmd[0]} cannot compile a test file ({_summary(res.stdout + res.stderr, res.returncode)})"
        try:
            if ctypes.CDLL(str(lib)).gr_probe(41) != 42:
                return f"a library built by {cmd[0]} computes wrong results"
        except (OSError, AttributeError) as e:
            return f"a library built by {cmd[0]} does not load ({e})"
    return ""


def _probe_remembered(cmd: tuple[str, ...]) -> str:
    """:func:`_probe`, its success remembered in the verified cache (``probe/<key>.ok``) for this
    compiler (command, version), flags and platform: a warm start compiles no test file."""
    key = hashlib.sha256("\0".join([*cmd, _compiler_version(cmd[0]), *DEFAULT_CFLAGS, sys.platform,
                                    _PROBE_C]).encode()).hexdigest()
    relpath = f"probe/{key}.ok"
    if read_verified(writable_cache_dir() / relpath, key) == b"ok":
        return ""
    why = _probe(cmd)
    if not why:
        store_verified(relpath, b"ok", key)
    return why


def check_compiler(cc: str | None = None) -> list[str]:
    """The command of the C compiler (``cc``, else as :func:`find_compiler`), checked: raise
    :class:`CompilerNotFoundError` unless it builds a shared library that loads (tried once per
    process and compiler, remembered in the cache)."""
    cmd = _compiler_command(cc)
    why = _probe_remembered(tuple(cmd))
    if why:
        raise CompilerNotFoundError(f"the C compiler is not usable: {why}")
    return cmd


def compiler_usable() -> bool:
    """Whether the compiled solver path works here; if not, a one-line note says why (once)."""
    try:
        check_compiler()
        return True
    except CompilerNotFoundError as e:
        note_once("no-compiler", f"{e}; using the scipy path")
        return False


# temporary files: .<name>.<host>-<pid>.<uuid>[.tmp|.so]; older releases wrote .<name>.<pid>.<uuid>.{so,tmp}
# and csrc/<key>.<pid>.tmp
_TEMP = re.compile(r"^\..+?\.(?:(?P<host>[0-9a-f]{8})-)?(?P<pid>\d+)\.[0-9a-f]{32}(?:\.tmp|\.so|\.dll|\.dylib)?$"
                   r"|^[0-9a-f]{64}\.(?P<pid2>\d+)\.tmp$")


def clean_stale_temp(directory: Path) -> None:
    """Remove temporary files and build folders of builds that will not finish: older than
    STALE_SECONDS, or left by a process of this host that no longer runs."""
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return
    now = time.time()
    for entry in entries:
        m = _TEMP.match(entry.name)
        if m is None:
            continue
        pid = int(m.group("pid") or m.group("pid2"))
        local = m.group("host") in (None, _HOST)
        try:
            old = now - entry.stat(follow_symlinks=False).st_mtime > STALE_SECONDS
        except OSError:
            continue
        if old or (local and not _pid_alive(pid)):
            try:
                if entry.is_dir(follow_symlinks=False):
                    shutil.rmtree(entry.path, ignore_errors=True)
                else:
                    os.unlink(entry.path)
            except OSError:
                pass


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:          # EPERM: it runs, as another user
        return True
    return True


# ---------------------------------------------------------------------------------------------
# Building a library
# ---------------------------------------------------------------------------------------------
def _digest(cmd, model_c_source: str, extra: list[Path], cflags: Sequence[str]) -> str:
    h = hashlib.sha256()

    def feed(tag: str, data: bytes) -> None:
        h.update(tag.encode() + b"\0" + str(len(data)).encode() + b"\0" + data)

    feed("model", model_c_source.encode())
    feed("integrators", INTEGRATORS_C.read_bytes())
    for hdr in HEADERS:
        feed(hdr.name, hdr.read_bytes())
    for src in extra:
        feed(f"extra:{src.name}", src.read_bytes())
    feed("cflags", "\0".join(cflags).encode())
    feed("compiler", ("\0".join(cmd) + "\0" + _compiler_version(cmd[0])).encode())
    feed("platform", sys.platform.encode())
    return h.hexdigest()


def _cached(lib: Path, digest: str, content_hash: str | None) -> bool:
    data = read_verified(lib, digest)
    return data is not None and (content_hash is None or content_hash.encode() in data)


def build_library(
    model_c_source: str,
    *,
    extra_sources: Iterable[str | os.PathLike] = (),
    cflags: Sequence[str] = DEFAULT_CFLAGS,
    content_hash: str | None = None,
) -> Path:
    """Compile a generated model with the integrators into a shared library; return its path.

    The file name is the sha256 of the model source, the integrator sources and headers, the extra
    sources, the flags and the compiler's identity, so a second call with the same inputs is a
    cache hit (no compiler run) -- if the cached file still matches its record (size, sha256) and,
    when ``content_hash`` (the model's ``GR_MODEL.content_hash``) is given, embeds it; otherwise
    it is rebuilt.  The library is built in a private folder and moved into place with
    ``os.replace``, so concurrent builds of the same model are safe.
    """
    cmd = _compiler_command()
    extra = [Path(s) for s in extra_sources]
    digest = _digest(cmd, model_c_source, extra, cflags)
    name = f"gr_{digest}{_lib_suffix()}"
    lib = writable_cache_dir() / name          # checked first: never load from an unsafe directory
    if _cached(lib, digest, content_hash):
        return lib
    announce("compiling the model (first run, cached)")
    for _ in range(2):
        directory = writable_cache_dir()
        try:
            return _compile(cmd, directory, name, digest, model_c_source, extra, cflags)
        except _CacheUnusable as e:
            if directory != configured_cache_dir():
                raise BuildError(f"cannot write the compiled model to {directory}: {e}") from None
            use_fallback(str(e))
    raise AssertionError("unreachable")


class _CacheUnusable(Exception):
    """Writing into the cache directory failed (read-only, full, vanished)."""


def _compile(cmd, directory: Path, name: str, digest: str, source: str, extra, cflags) -> Path:
    clean_stale_temp(directory)
    lib, model_c = directory / name, directory / f"gr_{digest}_model.c"
    try:
        build = directory / f".build.{_HOST}-{os.getpid()}.{uuid.uuid4().hex}"
        build.mkdir(mode=0o700)
    except OSError as e:
        raise _CacheUnusable(_reason(e)) from None
    try:
        src, out = build / "model.c", build / name
        try:
            src.write_text(source)
        except OSError as e:
            raise _CacheUnusable(_reason(e)) from None
        args = [*cmd, *cflags, f"-I{CSRC_DIR}", str(src), str(INTEGRATORS_C), *map(str, extra), "-o", str(out), "-lm"]
        try:
            res = subprocess.run(args, capture_output=True, text=True, errors="replace", timeout=COMPILE_TIMEOUT,
                                 stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            raise BuildError(f"compiling the generated model with {cmd[0]} took more than {COMPILE_TIMEOUT:g} s "
                             f"(COMPILE_TIMEOUT); gave up") from None
        except OSError as e:
            raise BuildError(f"cannot run the C compiler {cmd[0]}: {_reason(e)}") from None
        if res.returncode != 0 or not out.is_file():
            if _low_on_space(directory):
                raise _CacheUnusable("no space left")
            _fail(cmd, args, res, directory, digest, src, model_c)
        data = out.read_bytes()
        try:
            os.replace(src, model_c)
            atomic_write(record_path(lib), _record(data, digest))   # record first: see read_verified
            os.replace(out, lib)
        except OSError as e:
            raise _CacheUnusable(_reason(e)) from None
        return lib
    finally:
        shutil.rmtree(build, ignore_errors=True)


def _low_on_space(directory: Path) -> bool:
    try:
        return shutil.disk_usage(directory).free < MIN_FREE_BYTES
    except OSError:
        return True


def _summary(output: str, returncode: int) -> str:
    lines = [ln.strip() for ln in output.splitlines() if ln.strip()]
    first = next((ln for ln in lines if "error" in ln.lower()), lines[0] if lines else "")
    first = first if len(first) <= 200 else first[:197] + "..."
    return f"exit {returncode}: {first}" if first else f"exit {returncode}, no output"


def _fail(cmd, args, res, directory: Path, digest: str, src: Path, model_c: Path):
    """Raise a one-line BuildError; the command and full output go to gr_<digest>.log."""
    output = (res.stdout or "") + (res.stderr or "")
    log = directory / f"gr_{digest}.log"
    try:
        os.replace(src, model_c)
        atomic_write(log, f"{shlex.join(args)}\n{output}".encode())
        where = f"; full output in {log}"
    except OSError:
        log, where = None, ""
    raise BuildError(f"compiling the generated model with {cmd[0]} failed ({_summary(output, res.returncode)})"
                     f"{where}", output=output, log_path=log)

