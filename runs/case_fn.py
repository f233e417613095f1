"""Case functions of a sweep: finding one by name, and running one case in a worker.

A case function is ``case_fn(case, spec) -> dict``: ``case`` is ``{"id", "index", "params"}``,
``spec`` the :class:`~gearrattle.runs.sweep_spec.SweepSpec` without its cases.  It is named by
``"package.module:function"`` (imported from ``sys.path`` as it is -- the working directory is not
added) or ``"path/to/file.py:function"``.  :func:`execute_case` is what a worker runs: it calls the
case function, keeps the finite real scalars of its dict (the sweep's ``outputs``, or every scalar
when none are listed) and, when asked, its numeric arrays (histories), and never raises: an error
becomes a 'failed' result with a one-line message and the traceback.  The result carries the
worker (``host:pid``), the times and the wall time spent in the case function.
"""

from __future__ import annotations

import hashlib
import importlib
import math
import numbers
import os
import socket
import sys
import time
import traceback as _traceback
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from .sweep_spec import SweepError, SweepSpec, one_line, utcnow
from ..components.errors import UserError

__all__ = ["DEFAULT_CASE_FN", "CaseOutputError", "case_fn_ref", "execute_case", "resolve_case_fn", "split_result"]

DEFAULT_CASE_FN = "gearrattle.runs.cases:run_case"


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
        raise SweepError(f"cannot import case function {_shown(ref)}: {one_line(exc)}{hint}") from None
    try:
        for part in attr.split("."):
            obj = getattr(obj, part)
    except AttributeError:
        raise SweepError(f"cannot import case function {_shown(ref)}: module {_shown(mod_name)} "
                         f"has no {_shown(attr)}") from None
    if not callable(obj):
        raise SweepError(f"case function {_shown(ref)} is not callable")
    return obj


FILE_MODULE_PREFIX = "gearrattle_case_file_"


def _import_file(path: str):
    """The module of a case-function file, loaded once per process under a name of its own."""
    import importlib.util

    p = Path(path).resolve()
    if not p.is_file():
        raise FileNotFoundError(f"no such file {p}")
    name = FILE_MODULE_PREFIX + hashlib.sha256(str(p).encode()).hexdigest()[:16]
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


def case_fn_ref(case_fn: Callable | str) -> tuple[str | Callable, Callable]:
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


class CaseOutputError(UserError):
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


def split_result(out: Any, wanted: Sequence[str], keep_histories: bool):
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


def execute_case(fn_ref: str | Callable, case: dict, spec: SweepSpec, keep_histories: bool) -> dict:
    """Worker-side wrapper: run one case and never raise (errors become a 'failed' result)."""
    res: dict[str, Any] = {
        "case_id": case["id"],
        "worker": f"{socket.gethostname()}:{os.getpid()}",
        "started_at": utcnow(),
        "outputs": None,
        "histories": None,
        "error": None,
        "traceback": None,
    }
    t0 = time.perf_counter()
    try:
        fn = resolve_case_fn(fn_ref) if isinstance(fn_ref, str) else fn_ref
        out = fn(dict(case, params=dict(case["params"])), spec)
        res["outputs"], res["histories"] = split_result(out, spec.outputs, keep_histories)
        res["status"] = "ok"
    except BaseException as exc:  # noqa: BLE001 - SystemExit from sys.exit() in a case is a failure too
        res["status"] = "failed"
        res["error"] = one_line(exc)
        res["traceback"] = _traceback.format_exc()
    res["wall_time"] = time.perf_counter() - t0
    res["finished_at"] = utcnow()
    return res
