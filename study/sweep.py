"""Parameter sweeps: run a *case function* over a grid of cases, resumably, into SQLite.

The runner knows nothing about the physics.  A sweep file (TOML) names a model
file, an optional preset, the scalar outputs to keep, options passed through to
the case function, and the cases: a full-factorial ``[grid]`` and/or explicit
``[[cases]]``::

    model = "models/paper_idle.toml"      # relative to the sweep file
    preset = "starved"                    # optional, passed through
    outputs = ["gi_1", "gi_2"]            # scalar results to keep
    [options]                             # passed through (t_end, ensemble, seed ...)
    t_end = 3.0
    [grid]                                # full factorial over lists ...
    "clutch.H1" = [0.0, 0.05, 0.1]
    "clutch.H2" = [0.0, 1.0]
    [[cases]]                             # ... and/or explicit extra cases
    "clutch.H1" = 0.2

:func:`load_sweep` parses and validates it into a :class:`SweepSpec`;
:meth:`SweepSpec.cases` expands it into cases ``{"id", "index", "params"}``.
A case id is the sha256 of the canonical JSON of (model file content hash, the
content hash of every file the model file refers to (``pressure_csv``), the
gearrattle version and code hash, preset, options, the case's parameters), so a
rerun recognises finished cases whatever the order of the grid, and reruns them
when anything they were computed from has changed.  Only regular files of
bounded size are read (sweep file 4 MiB, model file 1 MiB, referenced files
64 MiB; :mod:`gearrattle.components.files`).

``case_timeout`` in ``[options]`` (or ``--case-timeout``) bounds every case:
a case still running that long after its submission is recorded as failed
("CaseTimeout: timed out after N s"), its worker is stopped and the sweep goes
on.  Default: 600 s + 60 s x ``t_end`` x ``ensemble`` of ``[options]``.  It is
not passed to the case function as an option and is not part of the case id.

:func:`run_sweep` runs ``case_fn(case, spec) -> dict`` for every case not yet
finished, each in its own worker process (see :mod:`gearrattle.runs.executors`;
the case function is imported by name from ``sys.path`` -- the working directory is
not added -- or loaded from ``path/to/file.py:function``),
and records each result as it arrives -- in one SQLite transaction, written by
the parent process only -- in the ``cases`` table of the results file.  Failed
cases (an exception in the case function, a worker that died twice) are
recorded with a one-line error and retried on the next run; finished ones are
skipped.  ``gearrattle sweep`` is its command line (gearrattle.cli_sweep).

Results file schema (``SCHEMA_VERSION`` 1)::

    cases(case_id TEXT PRIMARY KEY,   -- sha256 hex, see case_id()
          params TEXT,                -- JSON object {"clutch.H1": 0.05, ...}
          status TEXT,                -- 'ok' | 'failed'
          outputs TEXT,               -- JSON object of finite scalars (NULL if failed)
          error TEXT,                 -- one line "ExcType: message" (NULL if ok)
          traceback TEXT,             -- full traceback of a failed case
          wall_time REAL,             -- seconds in the case function, on the worker
          worker TEXT,                -- "host:pid" of the worker process
          started_at TEXT, finished_at TEXT,   -- ISO 8601 UTC
          attempts INTEGER,           -- how many times a result was recorded
          history TEXT,               -- .npz file in <results>.histories/, '' if none, NULL if not asked
          run_id INTEGER)             -- runs.run_id of the run that wrote the row
    runs(run_id, sweep, executor, host, pid, started_at, finished_at,
         status 'running'|'finished'|'interrupted'|'error'|'aborted',
         n_cases, n_todo, n_ok, n_failed)
    meta(key, value)                  -- schema_version, ...
    VIEW results                      -- case_id, status, one column per parameter
                                      -- and output of the last sweep run, error, ...
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import datetime as _dt
import hashlib
import importlib
import itertools
import json
import logging
import math
import numbers
import os
import socket
import sqlite3
import sys
import time
import tomllib
import traceback as _traceback
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..runs.executors import CaseExecutor, ExecutorError, WorkerLost, make_executor

__all__ = [
    "DEFAULT_CASE_FN",
    "SCHEMA_VERSION",
    "SweepError",
    "SweepResult",
    "SweepSpec",
    "SweepSpecError",
    "case_id",
    "default_case_timeout",
    "load_sweep",
    "resolve_case_fn",
    "run_sweep",
]

log = logging.getLogger(__name__)

DEFAULT_CASE_FN = "gearrattle.runs.cases:run_case"
SCHEMA_VERSION = 1
MAX_CASES = 1_000_000
#: per-case timeout (s) without --case-timeout / [options] case_timeout: this plus
#: CASE_TIMEOUT_PER_SECOND per simulated second and run (see default_case_timeout)
DEFAULT_CASE_TIMEOUT = 600.0
CASE_TIMEOUT_PER_SECOND = 60.0
#: times a case whose worker process died *while running alone* is resubmitted
#: before it is recorded as failed (a failed case is retried on the next run)
CRASH_RESUBMITS = 1

_TOP_KEYS = ("model", "preset", "outputs", "options", "grid", "cases")


class SweepError(Exception):
    """A user error (bad sweep file, bad case function, results file in use ...).

    ``str(err)`` is a single line suitable for the command line.
    """


class SweepSpecError(SweepError, ValueError):
    """A malformed sweep file; the message names the file and the key."""


# --------------------------------------------------------------------------- canonical ids


def _canon(value: Any) -> Any:
    """JSON-ready canonical form: 1 and 1.0 are the same number, keys are sorted by json."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        v = float(value)
        if not math.isfinite(v):
            return repr(v)  # 'nan', 'inf', '-inf' -- only possible in options
        if v.is_integer():
            return int(v)
        return v
    if isinstance(value, Mapping):
        return {str(k): _canon(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canon(v) for v in value]
    if isinstance(value, (_dt.datetime, _dt.date, _dt.time)):
        return value.isoformat()
    raise TypeError(f"cannot canonicalise {type(value).__name__}")


def _canonical_json(obj: Any) -> str:
    return json.dumps(_canon(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


def case_id(model_sha256: str, preset: str | None, options: Mapping[str, Any], params: Mapping[str, Any], *,
            inputs: Sequence[Sequence[str]] = (), version: str = "") -> str:
    """The stable id of a case: sha256 hex of the canonical JSON of its inputs -- the model file's
    content, the content of every file it refers to (``inputs``: (where, sha256) pairs), the
    gearrattle version and code hash, preset, options and the case's parameters."""
    doc = {"model": model_sha256, "inputs": [list(i) for i in inputs], "version": version, "preset": preset,
           "options": options, "params": params}
    return hashlib.sha256(_canonical_json(doc).encode("utf-8")).hexdigest()


# --------------------------------------------------------------------------- sweep spec


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep file.  Picklable: it is sent to the workers with each case.

    ``model_text`` carries the model file's content so that workers on other
    hosts need not see the file system of the submitting machine.  ``inputs`` are
    the files the model file refers to, ``(where, resolved path, sha256)``;
    ``version`` is the gearrattle version and code hash; both are part of every
    case id.  ``case_timeout`` (s) is ``[options] case_timeout`` (None: the default,
    :func:`default_case_timeout`); it is not an option of the case function.
    """

    path: Path
    model: Path
    model_sha256: str
    model_text: str
    preset: str | None = None
    outputs: tuple[str, ...] = ()
    options: dict = field(default_factory=dict)
    grid: dict = field(default_factory=dict)
    extra_cases: tuple = ()
    inputs: tuple = ()
    version: str = ""
    case_timeout: float | None = None

    @property
    def name(self) -> str:
        return self.path.stem

    @property
    def parameters(self) -> list[str]:
        """Every parameter name, grid keys first, in file order."""
        names = dict.fromkeys(self.grid)
        for c in self.extra_cases:
            names.update(dict.fromkeys(c))
        return list(names)

    def case_id(self, params: Mapping[str, Any]) -> str:
        return case_id(self.model_sha256, self.preset, self.options, params,
                       inputs=[(where, sha) for where, _, sha in self.inputs], version=self.version)

    def cases(self) -> list[dict]:
        """All cases: the grid's full factorial (first key varies slowest), then the
        explicit cases; duplicates (same id) are kept once, first occurrence wins.

        Each case is ``{"id": sha256 hex, "index": position, "params": {name: value}}``.
        """
        out: list[dict] = []
        seen: set[str] = set()

        def add(params: dict) -> None:
            cid = self.case_id(params)
            if cid not in seen:
                seen.add(cid)
                out.append({"id": cid, "index": len(out), "params": params})

        if self.grid:
            keys = list(self.grid)
            for combo in itertools.product(*(self.grid[k] for k in keys)):
                add(dict(zip(keys, combo)))
        for c in self.extra_cases:
            add(dict(c))
        return out


def _flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"clutch": {"H1": x}}`` (unquoted dotted TOML keys) -> ``{"clutch.H1": x}``."""
    flat: dict[str, Any] = {}
    for k, v in table.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            flat.update(_flatten(v, name + "."))
        else:
            flat[name] = v
    return flat


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def load_sweep(path: str | os.PathLike) -> SweepSpec:
    """Parse and validate a sweep file; raise :class:`SweepSpecError` with a one-line message."""
    path = Path(path)
    fname = str(path)

    def fail(msg: str) -> SweepSpecError:
        return SweepSpecError(f"{fname}: {msg}")

    from ..components.files import MODEL_FILE_LIMIT, SWEEP_FILE_LIMIT, FileReadError, read_bounded, shown

    try:
        raw = read_bounded(path, SWEEP_FILE_LIMIT, "sweep file")
    except FileNotFoundError:
        raise fail("sweep file not found") from None
    except FileReadError as exc:
        raise SweepSpecError(str(exc)) from None
    except OSError as exc:
        raise fail(f"cannot read sweep file: {exc.strerror or exc}") from None
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise fail(f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise fail(f"invalid TOML: {str(exc).splitlines()[0]}") from None
    except RecursionError:
        raise fail("invalid TOML: nested too deeply") from None

    for key in doc:
        if key not in _TOP_KEYS:
            raise fail(f"unknown key {shown(key)} (allowed: {', '.join(_TOP_KEYS)})")

    # model
    if "model" not in doc:
        raise fail("missing required key 'model' (path of the model file, relative to the sweep file)")
    model_rel = doc["model"]
    if not isinstance(model_rel, str) or not model_rel.strip():
        raise fail(f"key 'model' must be a file path string, got {shown(model_rel)}")
    model = (path.parent / model_rel).resolve()
    try:
        model_bytes = read_bounded(model, MODEL_FILE_LIMIT, "model file")
    except (FileNotFoundError, NotADirectoryError):
        raise fail(f"key 'model': model file {shown(model_rel)} not found (looked for {model})") from None
    except FileReadError as exc:
        raise fail(f"key 'model': {exc}") from None
    except OSError as exc:
        raise fail(f"key 'model': cannot read model file {shown(model_rel)}: {exc.strerror or exc}") from None
    try:
        model_text = model_bytes.decode("utf-8")
    except UnicodeDecodeError:
        raise fail(f"key 'model': model file {shown(model_rel)} is not UTF-8 text") from None
    inputs = _model_inputs(model, model_text, fail)

    # preset
    preset = doc.get("preset")
    if preset is not None and not isinstance(preset, str):
        raise fail(f"key 'preset' must be a string, got {shown(preset)}")

    # outputs
    outputs = doc.get("outputs", [])
    if not isinstance(outputs, list):
        raise fail(f"key 'outputs' must be a list of output names, got {shown(outputs)}")
    for i, name in enumerate(outputs):
        if not isinstance(name, str) or not name:
            raise fail(f"outputs[{i}]: output names must be non-empty strings, got {shown(name)}")
    if len(set(outputs)) != len(outputs):
        dup = next(n for n in outputs if outputs.count(n) > 1)
        raise fail(f"outputs: {shown(dup)} is listed twice")

    # options
    options = doc.get("options", {})
    if not isinstance(options, dict):
        raise fail(f"key 'options' must be a table, got {shown(options)}")
    options = dict(options)
    case_timeout = options.pop("case_timeout", None)
    if case_timeout is not None and not _is_positive_seconds(case_timeout):
        raise fail(f"options.case_timeout: must be a positive number of seconds, got {shown(case_timeout)}")

    # grid
    grid_raw = doc.get("grid", {})
    if not isinstance(grid_raw, dict):
        raise fail(f"key 'grid' must be a table of parameter = [values], got {shown(grid_raw)}")
    grid: dict[str, list] = {}
    for name, values in _flatten(grid_raw).items():
        where = f"grid[{json.dumps(name)}]"
        if not isinstance(values, list):
            raise fail(f"{where}: must be a list of numbers, got {shown(values)}")
        if not values:
            raise fail(f"{where}: empty list of values")
        for j, v in enumerate(values):
            if not _is_number(v):
                raise fail(f"{where}[{j}]: non-numeric value {shown(v)}")
            if not math.isfinite(v):
                raise fail(f"{where}[{j}]: non-finite value {shown(v)}")
        grid[name] = values

    # explicit cases
    cases_raw = doc.get("cases", [])
    if not isinstance(cases_raw, list) or not all(isinstance(c, dict) for c in cases_raw):
        raise fail("key 'cases' must be an array of tables ([[cases]] sections)")
    extra: list[dict] = []
    for i, c in enumerate(cases_raw):
        flat = _flatten(c)
        if not flat:
            raise fail(f"cases[{i}]: empty case (no parameters)")
        for name, v in flat.items():
            where = f"cases[{i}][{json.dumps(name)}]"
            if not _is_number(v):
                raise fail(f"{where}: non-numeric value {shown(v)}")
            if not math.isfinite(v):
                raise fail(f"{where}: non-finite value {shown(v)}")
        extra.append(flat)

    if not grid and not extra:
        what = "[grid] is empty" if "grid" in doc else "no [grid]"
        raise fail(f"key 'grid': {what} and there are no [[cases]]: nothing to run")
    n = math.prod(len(v) for v in grid.values()) if grid else 0
    if n + len(extra) > MAX_CASES:
        raise fail(f"key 'grid': expands to {n} cases, more than the limit of {MAX_CASES}")

    try:
        _canonical_json(options)
    except TypeError as exc:  # pragma: no cover - tomllib yields only canonicalisable types
        raise fail(f"key 'options': {exc}") from None

    return SweepSpec(
        path=path.resolve(),
        model=model,
        model_sha256=hashlib.sha256(model_bytes).hexdigest(),
        model_text=model_text,
        preset=preset,
        outputs=tuple(outputs),
        options=options,
        grid=grid,
        extra_cases=tuple(extra),
        inputs=inputs,
        version=_code_version(),
        case_timeout=None if case_timeout is None else float(case_timeout),
    )


def _model_inputs(model: Path, model_text: str, fail) -> tuple:
    """(where, resolved path, sha256) of every file the model file refers to (read bounded)."""
    from ..assembly.model_file import referenced_files
    from ..components.files import CSV_LIMIT, FileReadError, read_bounded

    out = []
    for where, ref in referenced_files(model_text, str(model)):
        try:
            data = read_bounded(ref, CSV_LIMIT, "file")
        except FileReadError as exc:
            raise fail(f"key 'model': {where}: {exc}") from None
        except OSError as exc:
            raise fail(f"key 'model': {where}: cannot read {ref}: {exc.strerror or exc}") from None
        out.append((where, str(ref.resolve()), hashlib.sha256(data).hexdigest()))
    return tuple(out)


def _code_version() -> str:
    """gearrattle's version and the hash of the code that turns a model into equations."""
    from importlib.metadata import PackageNotFoundError, version   # not gearrattle.__version__: the api is above

    from ..system.numeric import code_version as equations_code_version

    try:
        release = version("gearrattle")
    except PackageNotFoundError:        # run from a source tree that is not installed
        release = "uninstalled"
    return f"{release}+{equations_code_version()[:16]}"


def _is_positive_seconds(v: Any) -> bool:
    return _is_number(v) and math.isfinite(v) and v > 0


def default_case_timeout(options: Mapping[str, Any]) -> float:
    """The per-case timeout when none is given: 600 s plus 60 s per simulated second and run
    (``options`` ``t_end`` x ``ensemble``; both taken as 0 and 1 when absent or not numbers).
    60 s per simulated second is over 100x what a paper_idle run takes (0.5 s on 2 cores)."""
    t_end, n = options.get("t_end", 0.0), options.get("ensemble", 1)
    t_end = float(t_end) if _is_positive_seconds(t_end) else 0.0
    n = float(n) if _is_positive_seconds(n) else 1.0
    return DEFAULT_CASE_TIMEOUT + CASE_TIMEOUT_PER_SECOND * t_end * n


# --------------------------------------------------------------------------- case functions


def resolve_case_fn(ref: str) -> Callable:
    """Import ``"package.module:function"`` (or ``"package.module.function"``), or load
    ``"path/to/file.py:function"``.

    Modules are imported from ``sys.path`` as it is: the working directory is not added (a
    ``fcntl.py`` lying there must not be imported); a case function in a loose file is named
    by its path."""
    if not isinstance(ref, str) or not ref.strip():
        raise SweepError(f"case function must be given as 'module:function', got {_shown(ref)}")
    if ".py:" in ref:
        mod_name, _, attr = ref.rpartition(":")
    elif ":" in ref:
        mod_name, _, attr = ref.partition(":")
    else:
        mod_name, _, attr = ref.rpartition(".")
    if not mod_name or not attr:
        raise SweepError(f"case function must be given as 'module:function', got {_shown(ref)}")
    try:
        obj: Any = _import_file(mod_name) if mod_name.endswith(".py") else importlib.import_module(mod_name)
    except Exception as exc:
        hint = ("; the working directory is not searched: name a file as path/to/file.py:function"
                if isinstance(exc, ModuleNotFoundError) else "")
        raise SweepError(f"cannot import case function {_shown(ref)}: {_one_line(exc)}{hint}") from None
    try:
        for part in attr.split("."):
            obj = getattr(obj, part)
    except AttributeError:
        raise SweepError(f"cannot import case function {_shown(ref)}: module {_shown(mod_name)} "
                         f"has no {_shown(attr)}") from None
    if not callable(obj):
        raise SweepError(f"case function {_shown(ref)} is not callable")
    return obj


_FILE_MODULE_PREFIX = "gearrattle_case_file_"


def _import_file(path: str):
    """The module of a case-function file, loaded once per process under a name of its own."""
    import importlib.util

    p = Path(path).resolve()
    if not p.is_file():
        raise FileNotFoundError(f"no such file {p}")
    name = _FILE_MODULE_PREFIX + hashlib.sha256(str(p).encode()).hexdigest()[:16]
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, p)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
    return sys.modules[name]


def _shown(value: Any) -> str:
    from ..components.files import shown

    return shown(value, 200)


def _case_fn_ref(case_fn: Callable | str) -> tuple[str | Callable, Callable]:
    """(what to send to the workers, the callable).  Importable functions travel by name."""
    if isinstance(case_fn, str):
        if ".py:" in case_fn:  # the workers need the absolute path (their directory may differ)
            file, _, attr = case_fn.rpartition(":")
            case_fn = f"{Path(file).resolve()}:{attr}"
        return case_fn, resolve_case_fn(case_fn)
    if not callable(case_fn):
        raise SweepError(f"case function must be callable or 'module:function', got {case_fn!r}")
    mod, qual = getattr(case_fn, "__module__", None), getattr(case_fn, "__qualname__", None)
    if mod and qual and mod != "__main__" and "<" not in qual:
        ref = f"{mod}:{qual}"
        try:
            if resolve_case_fn(ref) is case_fn:
                return ref, case_fn
        except SweepError:
            pass
    return case_fn, case_fn


def _one_line(exc: BaseException, limit: int = 500) -> str:
    text = " ".join(str(exc).split())
    msg = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return msg if len(msg) <= limit else msg[: limit - 3] + "..."


class CaseOutputError(ValueError):
    """The case function's return value does not fit the sweep's outputs."""


def _scalar(name: str, v: Any) -> int | float:
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, numbers.Integral):
        return int(v)
    if isinstance(v, numbers.Real):
        x = float(v)
    elif hasattr(v, "ndim") and getattr(v, "ndim", None) == 0 and hasattr(v, "item"):
        return _scalar(name, v.item())
    else:
        raise CaseOutputError(f"output {name!r} is not a real scalar (got {type(v).__name__})")
    if not math.isfinite(x):
        raise CaseOutputError(f"output {name!r} is not finite ({x!r})")
    return x


def _is_scalar_like(v: Any) -> bool:
    if isinstance(v, (numbers.Real, bool)):
        return True
    return getattr(v, "ndim", None) == 0 and hasattr(v, "item")


def _split_result(out: Any, wanted: Sequence[str], keep_histories: bool):
    if not isinstance(out, Mapping):
        raise CaseOutputError(f"case function returned {type(out).__name__}, expected a dict of outputs")
    if wanted:
        missing = [k for k in wanted if k not in out]
        if missing:
            got = ", ".join(map(repr, list(out)[:10])) or "nothing"
            raise CaseOutputError(f"case function returned no output {missing[0]!r} (it returned {got})")
        scalars = {k: _scalar(k, out[k]) for k in wanted}
    else:
        scalars = {str(k): _scalar(str(k), v) for k, v in out.items() if _is_scalar_like(v)}
    histories = None
    if keep_histories:
        import numpy as np

        histories = {}
        for k, v in out.items():
            if k in scalars or isinstance(v, (str, bytes, Mapping)) or _is_scalar_like(v):
                continue
            try:
                a = np.asarray(v)
            except Exception:
                continue
            if a.ndim >= 1 and a.dtype.kind in "biufc":
                histories[str(k)] = a
    return scalars, histories


def _utcnow() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


def _execute_case(fn_ref: str | Callable, case: dict, spec: SweepSpec, keep_histories: bool) -> dict:
    """Worker-side wrapper: run one case and never raise (errors become a 'failed' result)."""
    res: dict[str, Any] = {
        "case_id": case["id"],
        "worker": f"{socket.gethostname()}:{os.getpid()}",
        "started_at": _utcnow(),
        "outputs": None,
        "histories": None,
        "error": None,
        "traceback": None,
    }
    t0 = time.perf_counter()
    try:
        fn = resolve_case_fn(fn_ref) if isinstance(fn_ref, str) else fn_ref
        out = fn(dict(case, params=dict(case["params"])), spec)
        res["outputs"], res["histories"] = _split_result(out, spec.outputs, keep_histories)
        res["status"] = "ok"
    except BaseException as exc:  # noqa: BLE001 - SystemExit from sys.exit() in a case is a failure too
        res["status"] = "failed"
        res["error"] = _one_line(exc)
        res["traceback"] = _traceback.format_exc()
    res["wall_time"] = time.perf_counter() - t0
    res["finished_at"] = _utcnow()
    return res


# --------------------------------------------------------------------------- results store

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS runs (
    run_id      INTEGER PRIMARY KEY AUTOINCREMENT,
    sweep       TEXT NOT NULL,
    executor    TEXT NOT NULL,
    host        TEXT NOT NULL,
    pid         INTEGER NOT NULL,
    started_at  TEXT NOT NULL,
    finished_at TEXT,
    status      TEXT NOT NULL CHECK (status IN ('running', 'finished', 'interrupted', 'error', 'aborted')),
    n_cases     INTEGER NOT NULL,
    n_todo      INTEGER NOT NULL,
    n_ok        INTEGER,
    n_failed    INTEGER
);
CREATE TABLE IF NOT EXISTS cases (
    case_id     TEXT PRIMARY KEY,
    params      TEXT NOT NULL,
    status      TEXT NOT NULL CHECK (status IN ('ok', 'failed')),
    outputs     TEXT,
    error       TEXT,
    traceback   TEXT,
    wall_time   REAL,
    worker      TEXT,
    started_at  TEXT,
    finished_at TEXT NOT NULL,
    attempts    INTEGER NOT NULL DEFAULT 1,
    history     TEXT,
    run_id      INTEGER REFERENCES runs(run_id)
);
CREATE INDEX IF NOT EXISTS cases_status ON cases(status);
"""

_CASE_COLUMNS = (
    "case_id", "params", "status", "outputs", "error", "traceback", "wall_time",
    "worker", "started_at", "finished_at", "attempts", "history", "run_id",
)


def _sql_ident(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


class ResultStore:
    """The SQLite results file.  Only the sweep's parent process writes it.

    WAL journal, ``synchronous=FULL``, one ``BEGIN IMMEDIATE`` transaction per
    recorded case: a process killed at any moment leaves the file consistent
    (the last case either fully recorded or not at all).
    """

    def __init__(self, path: str | os.PathLike, *, readonly: bool = False):
        self.path = Path(path)
        try:
            if readonly:
                uri = self.path.resolve().as_uri() + "?mode=ro"
                self.conn = sqlite3.connect(uri, uri=True, timeout=30, isolation_level=None)
            else:
                self.conn = sqlite3.connect(self.path, timeout=30, isolation_level=None)
            self.conn.execute("PRAGMA busy_timeout = 30000")
            if not readonly:
                mode = self.conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
                if str(mode).lower() != "wal":  # pragma: no cover - e.g. some network file systems
                    log.warning("%s: SQLite refused WAL mode (%s)", self.path, mode)
                self.conn.execute("PRAGMA synchronous = FULL")
                self._init_schema()
            else:
                self._check_version()
        except sqlite3.DatabaseError as exc:
            raise SweepError(f"{self.path}: cannot use results file: {exc}") from None

    def close(self) -> None:
        self.conn.close()

    @contextlib.contextmanager
    def transaction(self):
        """One write transaction; a failure of SQLite (disk full, file locked too long ...) is a
        one-line :class:`SweepError`, and what was committed before stays."""
        try:
            self.conn.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as exc:
            raise self._write_error(exc) from None
        try:
            yield self.conn
            self.conn.execute("COMMIT")
        except BaseException as exc:
            with contextlib.suppress(sqlite3.Error):
                self.conn.execute("ROLLBACK")
            if isinstance(exc, sqlite3.Error):
                raise self._write_error(exc) from None
            raise

    def _write_error(self, exc: sqlite3.Error) -> SweepError:
        return SweepError(f"{self.path}: cannot write the results file ({_one_line(exc)})")

    def _check_version(self) -> None:
        try:
            row = self.conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        except sqlite3.OperationalError:
            raise SweepError(f"{self.path}: not a gearrattle results file (no meta table)") from None
        if row is None or int(row[0]) != SCHEMA_VERSION:
            found = row[0] if row else "none"
            raise SweepError(f"{self.path}: results schema version {found}, this gearrattle uses {SCHEMA_VERSION}")

    def _init_schema(self) -> None:
        with self.transaction() as c:
            for stmt in _SCHEMA.split(";"):
                if stmt.strip():
                    c.execute(stmt)
            c.execute(
                "INSERT OR IGNORE INTO meta(key, value) VALUES ('schema_version', ?), ('created_at', ?)",
                (str(SCHEMA_VERSION), _utcnow()),
            )
        self._check_version()

    # runs ------------------------------------------------------------------
    def mark_aborted_runs(self) -> None:
        """Call with the results lock held: a run still marked 'running' was killed."""
        with self.transaction() as c:
            c.execute("UPDATE runs SET status = 'aborted' WHERE status = 'running'")

    def begin_run(self, spec: SweepSpec, executor: str, n_cases: int, n_todo: int) -> int:
        with self.transaction() as c:
            cur = c.execute(
                "INSERT INTO runs(sweep, executor, host, pid, started_at, status, n_cases, n_todo)"
                " VALUES (?, ?, ?, ?, ?, 'running', ?, ?)",
                (str(spec.path), executor, socket.gethostname(), os.getpid(), _utcnow(), n_cases, n_todo),
            )
            return int(cur.lastrowid)

    def end_run(self, run_id: int, status: str, n_ok: int, n_failed: int) -> None:
        with self.transaction() as c:
            c.execute(
                "UPDATE runs SET status = ?, finished_at = ?, n_ok = ?, n_failed = ? WHERE run_id = ?",
                (status, _utcnow(), n_ok, n_failed, run_id),
            )

    # cases -----------------------------------------------------------------
    def record(self, case: dict, res: Mapping[str, Any], history: str | None, run_id: int | None) -> None:
        outputs = res.get("outputs")
        row = (
            case["id"],
            json.dumps(case["params"], sort_keys=True),
            res["status"],
            None if outputs is None else json.dumps(outputs, sort_keys=True, allow_nan=False),
            res.get("error"),
            res.get("traceback"),
            res.get("wall_time"),
            res.get("worker"),
            res.get("started_at"),
            res.get("finished_at") or _utcnow(),
            history,
            run_id,
        )
        with self.transaction() as c:
            c.execute(
                "INSERT INTO cases(case_id, params, status, outputs, error, traceback, wall_time, worker,"
                " started_at, finished_at, history, run_id) VALUES (?,?,?,?,?,?,?,?,?,?,?,?)"
                " ON CONFLICT(case_id) DO UPDATE SET params = excluded.params, status = excluded.status,"
                " outputs = excluded.outputs, error = excluded.error, traceback = excluded.traceback,"
                " wall_time = excluded.wall_time, worker = excluded.worker, started_at = excluded.started_at,"
                " finished_at = excluded.finished_at, history = excluded.history, run_id = excluded.run_id,"
                " attempts = cases.attempts + 1",
                row,
            )

    def fetch(self, ids: Iterable[str] | None = None) -> dict[str, dict]:
        cur = self.conn.execute(f"SELECT {', '.join(_CASE_COLUMNS)} FROM cases")
        wanted = None if ids is None else set(ids)
        out = {}
        for r in cur:
            d = dict(zip(_CASE_COLUMNS, r))
            if wanted is None or d["case_id"] in wanted:
                d["params"] = json.loads(d["params"])
                d["outputs"] = None if d["outputs"] is None else json.loads(d["outputs"])
                out[d["case_id"]] = d
        return out

    def make_view(self, spec: SweepSpec, output_names: Sequence[str]) -> None:
        cols = ["case_id", "status"]
        for p in spec.parameters:
            cols.append(f"json_extract(params, {_sql_str('$.' + json.dumps(p))}) AS {_sql_ident(p)}")
        for o in output_names:
            alias = o if o not in spec.parameters else f"out:{o}"
            cols.append(f"json_extract(outputs, {_sql_str('$.' + json.dumps(o))}) AS {_sql_ident(alias)}")
        cols += ["error", "wall_time", "worker", "finished_at", "attempts", "history"]
        try:
            with self.transaction() as c:
                c.execute("DROP VIEW IF EXISTS results")
                c.execute(f"CREATE VIEW results AS SELECT {', '.join(cols)} FROM cases")
        except sqlite3.DatabaseError as exc:  # pragma: no cover - SQLite without JSON functions
            log.warning("%s: could not create the 'results' view: %s", self.path, exc)


def _sql_str(s: str) -> str:
    return "'" + s.replace("'", "''") + "'"


@contextlib.contextmanager
def _results_lock(results_path: Path):
    """Refuse a second concurrent run on the same results file (released even on SIGKILL)."""
    results_path = results_path.resolve()
    lock_path = results_path.with_name(results_path.name + ".lock")
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip()
            except OSError:  # pragma: no cover
                holder = "?"
            raise SweepError(
                f"{results_path}: in use by another sweep run ({holder or 'unknown process'})"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)


def _histories_dir(results_path: Path) -> Path:
    return results_path.with_name(results_path.stem + ".histories")


def _write_npz(directory: Path, name: str, arrays: Mapping[str, Any]) -> None:
    import numpy as np

    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / f".{name}.tmp-{os.getpid()}"
    try:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, directory / name)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _remove_stale_temp_files(directory: Path) -> int:
    n = 0
    if directory.is_dir():
        for p in directory.glob(".*.tmp-*"):
            with contextlib.suppress(OSError):
                p.unlink()
                n += 1
    return n


# --------------------------------------------------------------------------- results


def _row_is_done(row: Mapping[str, Any] | None, spec: SweepSpec, hist_dir: Path, keep_histories: bool) -> bool:
    if row is None or row["status"] != "ok" or row["outputs"] is None:
        return False
    outs = row["outputs"]
    for k in spec.outputs:
        v = outs.get(k)
        if not _is_number(v) or not math.isfinite(v):
            return False
    if keep_histories:
        h = row["history"]
        if h is None or (h and not (hist_dir / h).is_file()):
            return False
    return True


@dataclass
class SweepResult:
    """What a sweep run did, and access to the results table for the sweep's cases."""

    spec: SweepSpec
    results_path: Path
    n_total: int = 0
    n_skipped: int = 0  # already finished before this run
    n_run: int = 0  # results recorded by this run (ok or failed)
    n_ok: int = 0
    n_failed: int = 0
    n_missing: int = 0  # not in the table at all (interrupted run)
    wall_time: float = 0.0
    interrupted: bool = False

    @classmethod
    def open(cls, spec: SweepSpec | str | os.PathLike, results_path: str | os.PathLike) -> SweepResult:
        """The results of ``spec`` found in an existing results file (nothing is run)."""
        spec = spec if isinstance(spec, SweepSpec) else load_sweep(spec)
        res = cls(spec=spec, results_path=Path(results_path))
        res._count()
        return res

    @property
    def ok(self) -> bool:
        return self.n_ok == self.n_total

    def _spec_cases(self) -> list[dict]:
        cached = self.__dict__.get("_cases")
        if cached is None:
            cached = self.__dict__["_cases"] = self.spec.cases()
        return cached

    def _count(self) -> None:
        rows = self.rows()
        self.n_total = len(self._spec_cases())
        self.n_ok = sum(r["status"] == "ok" for r in rows)
        self.n_failed = sum(r["status"] == "failed" for r in rows)
        self.n_missing = self.n_total - len(rows)

    def rows(self) -> list[dict]:
        """Rows of this sweep's cases present in the table, in case order.

        Each: ``case_id, index, params (dict), status, outputs (dict | None), error,
        traceback, wall_time, worker, started_at, finished_at, attempts, history, run_id``.
        """
        cases = self._spec_cases()
        store = ResultStore(self.results_path, readonly=True)
        try:
            found = store.fetch(c["id"] for c in cases)
        finally:
            store.close()
        out = []
        for c in cases:
            r = found.get(c["id"])
            if r is not None:
                out.append({"case_id": c["id"], "index": c["index"], **{k: v for k, v in r.items() if k != "case_id"}})
        return out

    def failed(self) -> list[dict]:
        return [r for r in self.rows() if r["status"] != "ok"]

    def _table(self) -> tuple[list[str], list[dict]]:
        rows = self.rows()
        params = self.spec.parameters
        outputs = list(self.spec.outputs) or list(
            dict.fromkeys(k for r in rows for k in (r["outputs"] or {}))
        )
        out_cols = [o if o not in params else f"out:{o}" for o in outputs]
        fixed = ["case_id", "index", "status"]
        tail = ["error", "wall_time", "worker", "finished_at", "attempts", "history"]
        flat = []
        for r in rows:
            d = {k: r[k] for k in fixed}
            for p in params:
                d[p] = r["params"].get(p)
            outs = r["outputs"] or {}
            for o, col in zip(outputs, out_cols):
                d[col] = outs.get(o)
            for k in tail:
                d[k] = r[k]
            flat.append(d)
        return fixed + params + out_cols + tail, flat

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write one line per case: ids, status, parameter and output columns, error ..."""
        columns, flat = self._table()
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=columns)
            w.writeheader()
            w.writerows(flat)
        os.replace(tmp, path)
        return path

    def to_dataframe(self):
        """The same table as :meth:`to_csv` as a pandas DataFrame (needs pandas)."""
        try:
            import pandas as pd
        except ImportError as exc:
            raise ImportError("SweepResult.to_dataframe() needs pandas (pip install pandas)") from exc
        columns, flat = self._table()
        return pd.DataFrame(flat, columns=columns)

    def history(self, case_id: str) -> dict:
        """The stored time histories of one case (``run_sweep(store_histories=True)``)."""
        import numpy as np

        r = next((r for r in self.rows() if r["case_id"] == case_id), None)
        if r is None or not r["history"]:
            raise KeyError(f"no stored history for case {case_id}")
        with np.load(_histories_dir(self.results_path) / r["history"]) as z:
            return {k: z[k] for k in z.files}


# --------------------------------------------------------------------------- runner


class _Progress:
    def __init__(self, enabled: bool, total: int, initial: int, desc: str):
        self.bar = None
        if enabled and total and sys.stderr.isatty():
            try:
                from tqdm import tqdm
            except ImportError:  # pragma: no cover - tqdm is a dependency
                return
            self.bar = tqdm(total=total, initial=initial, desc=desc, unit="case", dynamic_ncols=True, file=sys.stderr)

    def update(self, failed: int) -> None:
        if self.bar is not None:
            if failed:
                self.bar.set_postfix(failed=failed, refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_sweep(
    spec: SweepSpec | str | os.PathLike,
    case_fn: Callable | str,
    results_path: str | os.PathLike,
    *,
    executor: str | CaseExecutor | None = None,
    scheduler: Any = None,
    workers: int | None = None,
    progress: bool = True,
    store_histories: bool = False,
    reuse_workers: bool = False,
    case_timeout: float | None = None,
) -> SweepResult:
    """Run every not-yet-finished case of ``spec`` through ``case_fn`` and record the results.

    ``case_fn(case, spec) -> dict`` must be a top-level importable function (or a
    ``"module:function"`` string).  ``executor`` is ``"local"`` (a process pool,
    one fresh process per case, ``workers`` processes), ``"dask"`` (the
    scheduler at ``scheduler`` -- an address or a ``distributed.Client`` -- or a
    private ``LocalCluster`` of ``workers`` processes), or ``None``: dask when a
    scheduler is given, else local.

    Results go to the SQLite file ``results_path`` as each case finishes; with
    ``store_histories`` the array-valued entries of each case's result go to
    ``<results stem>.histories/<case id>.npz``.  A case already recorded 'ok' (with
    all of ``spec.outputs``) is skipped; failed ones are run again.  A failing
    case never stops the sweep.  Raises :class:`SweepError` for user errors.

    In the worker, ``case`` is ``{"id", "index", "params"}`` and ``spec`` is the
    sweep spec without its cases (``grid`` and ``extra_cases`` empty; ``model``,
    ``model_text``, ``preset``, ``options`` and ``outputs`` are all there).  The
    case function's dict must hold every name of ``spec.outputs`` as a finite
    real scalar (or, with no ``outputs`` listed, every scalar entry is kept);
    anything else makes the case 'failed'.  Local workers are started like
    ``multiprocessing`` spawn/forkserver children, so a script calling
    ``run_sweep`` needs the usual ``if __name__ == "__main__":`` guard.
    ``reuse_workers`` (local executor) keeps the worker processes for the whole
    sweep instead of one fresh process per case: faster when the case function
    caches set-up per process, less isolated (Dask workers are always reused).
    ``case_timeout`` (s; default ``spec.case_timeout``, else :func:`default_case_timeout`)
    bounds each case from its submission: a case still running then is recorded as
    failed ("timed out after N s"), its worker is stopped and the sweep moves on; the
    case function sees the budget as ``spec.case_timeout``.

    The results file is locked on its resolved path (two runs reaching it through
    different links exclude each other).  A failure to write it (a full disk) raises
    :class:`SweepError`; every case recorded before stays recorded.
    """
    t_start = time.perf_counter()
    if not isinstance(spec, SweepSpec):
        spec = load_sweep(spec)
    fn_ref, fn = _case_fn_ref(case_fn)
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise SweepError(f"workers must be a positive integer, got {workers!r}")
    if case_timeout is None:
        case_timeout = spec.case_timeout if spec.case_timeout is not None else default_case_timeout(spec.options)
    if not _is_positive_seconds(case_timeout):
        raise SweepError(f"case_timeout must be a positive number of seconds, got {case_timeout!r}")
    given_path = Path(results_path)
    cases = spec.cases()

    with contextlib.ExitStack() as stack:
        try:
            given_path.parent.mkdir(parents=True, exist_ok=True)
            # one file, one lock, one SQLite journal, whatever link it was reached through
            results_path = given_path.resolve()
            stack.enter_context(_results_lock(results_path))
        except OSError as exc:
            raise SweepError(f"{given_path}: cannot create results file: {exc.strerror or exc}") from None
        hist_dir = _histories_dir(results_path)
        store = ResultStore(results_path)
        try:
            _remove_stale_temp_files(hist_dir)
            store.mark_aborted_runs()
            found = store.fetch(c["id"] for c in cases)
            todo = deque(c for c in cases if not _row_is_done(found.get(c["id"]), spec, hist_dir, store_histories))
            result = SweepResult(spec=spec, results_path=results_path, n_total=len(cases))
            result.n_skipped = len(cases) - len(todo)
            if not todo:
                result._count()
                result.wall_time = time.perf_counter() - t_start
                return result

            if not isinstance(fn_ref, str) and (executor in (None, "local") and scheduler is None):
                import pickle

                try:
                    if getattr(fn, "__module__", None) == "__main__":
                        raise TypeError("defined in __main__")
                    pickle.dumps(fn_ref)
                except Exception:
                    raise SweepError(
                        f"case function {fn!r} cannot be sent to worker processes:"
                        " use a top-level function of an importable module"
                    ) from None
            mod = getattr(fn, "__module__", None)
            preload = [mod] if mod and mod != "__main__" and mod in sys.modules \
                and not mod.startswith(_FILE_MODULE_PREFIX) else []
            try:
                ex = make_executor(executor, scheduler=scheduler, workers=workers, preload=preload,
                                   reuse_workers=reuse_workers)
            except ExecutorError as exc:
                raise SweepError(str(exc)) from None

            run_id = store.begin_run(spec, ex.name, len(cases), len(todo))
            bar = _Progress(progress, len(cases), result.n_skipped, spec.name)
            status = "error"
            try:
                _drive(ex, store, spec, fn_ref, todo, hist_dir, store_histories, run_id, result, bar,
                       float(case_timeout))
                status = "finished"
            except KeyboardInterrupt:
                status = "interrupted"
                result.interrupted = True
                raise
            finally:
                bar.close()
                with contextlib.suppress(Exception):
                    ex.close(cancel=status != "finished")
                result._count()
                with contextlib.suppress(Exception):
                    store.end_run(run_id, status, result.n_ok, result.n_failed)
                result.wall_time = time.perf_counter() - t_start
            return result
        finally:
            with contextlib.suppress(Exception):
                rows = store.fetch(c["id"] for c in cases).values()
                store.make_view(spec, list(spec.outputs) or list(
                    dict.fromkeys(k for r in rows for k in (r["outputs"] or {}))))
            store.close()


def _drive(ex, store, spec, fn_ref, todo, hist_dir, keep_histories, run_id, result, bar, timeout) -> None:
    """Keep up to ``ex.capacity`` cases in flight; record each result as it arrives.

    When a local worker dies the whole pool goes down with every case in flight;
    those cases become *suspects* and are re-run one at a time, so that a
    further crash is pinned on the one case running.  Such a case is resubmitted
    ``CRASH_RESUBMITS`` times, then recorded as failed (retried on the next run).
    A case still running ``timeout`` seconds after it was submitted is recorded
    as failed and its worker stopped (:meth:`CaseExecutor.stop`); cases stopped
    with it are submitted again.
    """
    suspects: deque = deque()
    crashes: dict[str, int] = {}
    lost: dict[str, int] = {}
    in_flight: dict[Any, tuple[dict, bool]] = {}
    deadlines: dict[Any, float] = {}
    n_failed = 0

    # The workers get the spec without its list of cases (each task carries its own).
    worker_spec = dataclasses.replace(spec, grid={}, extra_cases=(), case_timeout=timeout)

    def submit(case: dict, alone: bool) -> None:
        fut = ex.submit(_execute_case, fn_ref, case, worker_spec, keep_histories)
        in_flight[fut] = (case, alone)
        deadlines[fut] = time.monotonic() + timeout

    def record(case: dict, res: dict) -> None:
        nonlocal n_failed
        history = None
        if keep_histories:
            history = ""
            if res["status"] == "ok" and res.get("histories"):
                history = f"{case['id']}.npz"
                try:
                    _write_npz(hist_dir, history, res["histories"])
                except OSError as exc:
                    res = dict(res, status="failed", outputs=None, error=f"cannot write history: {_one_line(exc)}")
                    history = None
        try:
            store.record(case, res, history, run_id)
        except (SweepError, sqlite3.Error, OSError) as exc:  # e.g. the disk is full: what is recorded stays
            msg = str(exc) if isinstance(exc, SweepError) else f"{store.path}: cannot record a result ({_one_line(exc)})"
            raise SweepError(f"{msg}; the {result.n_run} case(s) recorded by this run are kept, "
                             f"rerun to resume") from None
        result.n_run += 1
        if res["status"] != "ok":
            n_failed += 1
        bar.update(n_failed)

    def crashed(case: dict, message: str) -> None:
        record(case, {"status": "failed", "error": f"WorkerDied: {message}", "finished_at": _utcnow()})

    def handle(fut) -> bool:
        """Record a finished future; True if the pool broke with it."""
        case, alone = in_flight.pop(fut)
        deadlines.pop(fut, None)
        try:
            res = ex.outcome(fut)
        except WorkerLost as exc:
            cid = case["id"]
            if exc.pool_broken:
                if alone:
                    crashes[cid] = crashes.get(cid, 0) + 1
                    if crashes[cid] > CRASH_RESUBMITS:
                        log.warning("case %s: %s; recorded as failed", cid[:12], exc)
                        crashed(case, f"{exc} ({crashes[cid]} times, running alone)")
                        return True
                log.info("case %s: %s; will be re-run alone", cid[:12], exc)
                suspects.append(case)
                return True
            if exc.retried:
                crashed(case, str(exc))
            else:
                lost[cid] = lost.get(cid, 0) + 1
                if lost[cid] > CRASH_RESUBMITS:
                    crashed(case, f"{exc} ({lost[cid]} times)")
                else:
                    todo.appendleft(case)
            return False
        record(case, res)
        return False

    def expire() -> bool:
        """Record the cases past their deadline as failed and stop their workers; True if
        the pool still needs recovering."""
        broken = any([handle(f) for f in list(in_flight) if f.done()])
        now = time.monotonic()
        overdue = [f for f in in_flight if deadlines[f] <= now]
        if not overdue:
            return broken
        for f in overdue:
            case, _ = in_flight.pop(f)
            del deadlines[f]
            log.warning("case %s: timed out after %g s; recorded as failed", case["id"][:12], timeout)
            record(case, {"status": "failed", "wall_time": timeout, "finished_at": _utcnow(),
                          "error": f"CaseTimeout: timed out after {timeout:g} s (its worker was stopped; "
                                   f"see --case-timeout / [options] case_timeout)"})
        if ex.stop(overdue):  # the others in flight were stopped too: run them again
            for f in list(in_flight):
                todo.appendleft(in_flight.pop(f)[0])
                del deadlines[f]
            return False
        return broken

    while todo or suspects or in_flight:
        if suspects:
            if not in_flight:
                submit(suspects.popleft(), True)
        else:
            while todo and len(in_flight) < ex.capacity:
                submit(todo.popleft(), False)
        broken = False
        wait = max(0.0, min(deadlines.values()) - time.monotonic()) if deadlines else None
        try:
            for fut in ex.as_completed(list(in_flight), timeout=wait):
                broken = handle(fut) or broken
                if not broken and (todo or suspects) and len(in_flight) < ex.capacity:
                    break  # refill the window
        except TimeoutError:
            broken = expire() or broken
        if broken:
            ex.recover()
