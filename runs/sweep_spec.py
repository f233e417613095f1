"""The sweep file: loading and validation (:class:`SweepSpec`), canonical case ids, the per-case timeout.

A sweep file (TOML) names a model file, an optional preset, the scalar outputs to keep, options
passed through to the case function, and the cases: a full-factorial ``[grid]`` and/or explicit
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

:func:`load_sweep` parses and validates it into a :class:`SweepSpec`; :meth:`SweepSpec.cases`
expands it into cases ``{"id", "index", "params"}``.  A case id is the sha256 of the canonical JSON
of (model file content hash, the content hash of every file the model file refers to
(``pressure_csv``), the gearrattle version and code hash, preset, options, the case's parameters),
so a rerun recognises finished cases whatever the order of the grid, and reruns them when anything
they were computed from has changed.  Only regular files of bounded size are read (sweep file
4 MiB, model file 1 MiB, referenced files 64 MiB; :mod:`gearrattle.components.files`).

``case_timeout`` in ``[options]`` (or ``--case-timeout``) bounds every case: a case still running
that long after its submission is recorded as failed.  Default (:func:`default_case_timeout`):
600 s + 60 s x ``t_end`` x ``ensemble`` of ``[options]``.  It is not passed to the case function
as an option and is not part of the case id.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import itertools
import json
import math
import numbers
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from ..components.errors import UserError

__all__ = [
    "CASE_TIMEOUT_PER_SECOND",
    "DEFAULT_CASE_TIMEOUT",
    "MAX_CASES",
    "SweepError",
    "SweepSpec",
    "SweepSpecError",
    "case_id",
    "default_case_timeout",
    "is_positive_seconds",
    "load_sweep",
    "one_line",
    "read_sweep",
    "utcnow",
    "with_inputs",
]

MAX_CASES = 1_000_000
#: per-case timeout (s) without --case-timeout / [options] case_timeout: this plus
#: CASE_TIMEOUT_PER_SECOND per simulated second and run (see default_case_timeout)
DEFAULT_CASE_TIMEOUT = 600.0
CASE_TIMEOUT_PER_SECOND = 60.0

_TOP_KEYS = ("model", "preset", "outputs", "options", "grid", "cases")


class SweepError(Exception):
    """A user error (bad sweep file, bad case function, results file in use ...).

    ``str(err)`` is a single line suitable for the command line.
    """


class SweepSpecError(SweepError, UserError):
    """A malformed sweep file; the message names the file and the key."""


def one_line(exc: BaseException, limit: int = 500) -> str:
    """``"ExcType: message"`` on one line, at most ``limit`` characters."""
    text = " ".join(str(exc).split())
    msg = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return msg if len(msg) <= limit else msg[: limit - 3] + "..."


def utcnow() -> str:
    """Now, ISO 8601 UTC with milliseconds (the times of the results file)."""
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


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


def is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def is_positive_seconds(v: Any) -> bool:
    return is_number(v) and math.isfinite(v) and v > 0


def load_sweep(path: str | os.PathLike) -> SweepSpec:
    """Parse and validate a sweep file; raise :class:`SweepSpecError` with a one-line message."""
    return with_inputs(read_sweep(path), path)


def _failure(path: str | os.PathLike):
    def fail(msg: str) -> SweepSpecError:
        return SweepSpecError(f"{path}: {msg}")
    return fail


def with_inputs(spec: SweepSpec, path: str | os.PathLike) -> SweepSpec:
    """``spec`` of :func:`read_sweep` with the files its model refers to (part of every case id).
    Separate because finding them loads the model file parser (``path``: as given, for messages)."""
    return dataclasses.replace(spec, inputs=_model_inputs(spec.model, spec.model_text, _failure(path)))


def read_sweep(path: str | os.PathLike) -> SweepSpec:
    """The sweep file validated, but without :attr:`SweepSpec.inputs` (see :func:`with_inputs`):
    cheap, it loads no model code."""
    path = Path(path)
    fail = _failure(path)

    from ..components.files import shown

    doc = _read_toml(path, fail)
    for key in doc:
        if key not in _TOP_KEYS:
            raise fail(f"unknown key {shown(key)} (allowed: {', '.join(_TOP_KEYS)})")
    model, model_bytes, model_text = _read_model(doc, path, fail)
    preset = doc.get("preset")
    if preset is not None and not isinstance(preset, str):
        raise fail(f"key 'preset' must be a string, got {shown(preset)}")
    outputs = _outputs(doc, fail)
    options, case_timeout = _options(doc, fail)
    grid = _grid(doc, fail)
    extra = _explicit_cases(doc, fail)

    if not grid and not extra:
        what = "[grid] is empty" if "grid" in doc else "no [grid]"
        raise fail(f"key 'grid': {what} and there are no [[cases]]: nothing to run")
    n = math.prod(len(v) for v in grid.values()) if grid else 0
    if n + len(extra) > MAX_CASES:
        raise fail(f"key 'grid': expands to {n} cases, more than the limit of {MAX_CASES}")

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
        version=_code_version(),
        case_timeout=None if case_timeout is None else float(case_timeout),
    )


def _read_toml(path: Path, fail) -> dict:
    """The sweep file's TOML document, read bounded."""
    from ..components.files import SWEEP_FILE_LIMIT, FileReadError, read_bounded

    try:
        raw = read_bounded(path, SWEEP_FILE_LIMIT, "sweep file")
    except FileNotFoundError:
        raise fail("sweep file not found") from None
    except FileReadError as exc:
        raise SweepSpecError(str(exc)) from None
    except OSError as exc:
        raise fail(f"cannot read sweep file: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise fail(f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise fail(f"invalid TOML: {str(exc).splitlines()[0]}") from None
    except RecursionError:
        raise fail("invalid TOML: nested too deeply") from None


def _read_model(doc: dict, path: Path, fail) -> tuple[Path, bytes, str]:
    """(resolved path, bytes, text) of the model file named by key 'model'."""
    from ..components.files import MODEL_FILE_LIMIT, FileReadError, read_bounded, shown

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
        return model, model_bytes, model_bytes.decode("utf-8")
    except UnicodeDecodeError:
        raise fail(f"key 'model': model file {shown(model_rel)} is not UTF-8 text") from None


def _outputs(doc: dict, fail) -> list[str]:
    from ..components.files import shown

    outputs = doc.get("outputs", [])
    if not isinstance(outputs, list):
        raise fail(f"key 'outputs' must be a list of output names, got {shown(outputs)}")
    for i, name in enumerate(outputs):
        if not isinstance(name, str) or not name:
            raise fail(f"outputs[{i}]: output names must be non-empty strings, got {shown(name)}")
    if len(set(outputs)) != len(outputs):
        dup = next(n for n in outputs if outputs.count(n) > 1)
        raise fail(f"outputs: {shown(dup)} is listed twice")
    return outputs


def _options(doc: dict, fail) -> tuple[dict, Any]:
    """([options] without case_timeout, case_timeout or None)."""
    from ..components.files import shown

    options = doc.get("options", {})
    if not isinstance(options, dict):
        raise fail(f"key 'options' must be a table, got {shown(options)}")
    options = dict(options)
    case_timeout = options.pop("case_timeout", None)
    if case_timeout is not None and not is_positive_seconds(case_timeout):
        raise fail(f"options.case_timeout: must be a positive number of seconds, got {shown(case_timeout)}")
    try:
        _canonical_json(options)
    except TypeError as exc:  # pragma: no cover - tomllib yields only canonicalisable types
        raise fail(f"key 'options': {exc}") from None
    return options, case_timeout


def _check_value(where: str, v: Any, fail) -> None:
    from ..components.files import shown

    if not is_number(v):
        raise fail(f"{where}: non-numeric value {shown(v)}")
    if not math.isfinite(v):
        raise fail(f"{where}: non-finite value {shown(v)}")


def _grid(doc: dict, fail) -> dict[str, list]:
    from ..components.files import shown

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
            _check_value(f"{where}[{j}]", v, fail)
        grid[name] = values
    return grid


def _explicit_cases(doc: dict, fail) -> list[dict]:
    cases_raw = doc.get("cases", [])
    if not isinstance(cases_raw, list) or not all(isinstance(c, dict) for c in cases_raw):
        raise fail("key 'cases' must be an array of tables ([[cases]] sections)")
    extra: list[dict] = []
    for i, c in enumerate(cases_raw):
        flat = _flatten(c)
        if not flat:
            raise fail(f"cases[{i}]: empty case (no parameters)")
        for name, v in flat.items():
            _check_value(f"cases[{i}][{json.dumps(name)}]", v, fail)
        extra.append(flat)
    return extra


def _model_inputs(model: Path, model_text: str, fail) -> tuple:
    """(where, resolved path, sha256) of every file the model file refers to (read bounded)."""
    from ..components.files import CSV_LIMIT, FileReadError, read_bounded

    out = []
    for where, ref in _referenced_files(model, model_text):
        try:
            data = read_bounded(ref, CSV_LIMIT, "file")
        except FileReadError as exc:
            raise fail(f"key 'model': {where}: {exc}") from None
        except OSError as exc:
            raise fail(f"key 'model': {where}: cannot read {ref}: {exc.strerror or exc}") from None
        out.append((where, str(ref.resolve()), hashlib.sha256(data).hexdigest()))
    return tuple(out)


def _referenced_files(model: Path, model_text: str) -> list[tuple[str, Path]]:
    """assembly.model_file.referenced_files, from the cache when this code version has seen this
    text at this path (finding them loads every component class, sympy included: ~1 s)."""
    from ..system.cache import read_verified, store_verified, writable_cache_dir
    from ..system.numeric import code_version

    key = hashlib.sha256(f"referenced files\0{code_version()}\0{model}\0{model_text}".encode("utf-8")).hexdigest()
    relpath = f"references/{key}.json"
    data = read_verified(writable_cache_dir() / relpath, key)
    try:
        refs = json.loads(data.decode("utf-8")) if data is not None else None
        if isinstance(refs, list) and all(isinstance(w, str) and isinstance(p, str) for w, p in refs):
            return [(w, Path(p)) for w, p in refs]
    except (UnicodeError, ValueError, TypeError, RecursionError):
        pass
    from ..assembly.model_file import referenced_files
    found = referenced_files(model_text, str(model))
    store_verified(relpath, json.dumps([(w, str(p)) for w, p in found]).encode("utf-8"), key)
    return found


def _code_version() -> str:
    """gearrattle's version and the hash of the code that turns a model into equations."""
    from importlib.metadata import PackageNotFoundError, version   # not gearrattle.__version__: the api is above

    from ..system.numeric import code_version as equations_code_version

    try:
        release = version("gearrattle")
    except PackageNotFoundError:        # run from a source tree that is not installed
        release = "uninstalled"
    return f"{release}+{equations_code_version()[:16]}"


def default_case_timeout(options: Mapping[str, Any]) -> float:
    """The per-case timeout when none is given: 600 s plus 60 s per simulated second and run
    (``options`` ``t_end`` x ``ensemble``; both taken as 0 and 1 when absent or not numbers).
    60 s per simulated second is over 100x what a paper_idle run takes (0.5 s on 2 cores)."""
    t_end, n = options.get("t_end", 0.0), options.get("ensemble", 1)
    t_end = float(t_end) if is_positive_seconds(t_end) else 0.0
    n = float(n) if is_positive_seconds(n) else 1.0
    return DEFAULT_CASE_TIMEOUT + CASE_TIMEOUT_PER_SECOND * t_end * n
