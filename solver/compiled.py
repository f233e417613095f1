"""Compiled integrators for generated gearrattle models (ctypes front end).

A generated model is one C file defining ``const gr_model GR_MODEL`` (see ``csrc/gr_model.h``).
:func:`build_library` compiles it together with ``csrc/gr_integrators.c`` (DOPRI5 and RODAS4 with
event location, see ``csrc/gr_integrators.h``) into a shared library in a content-addressed cache;
:class:`CompiledModel` loads it and exposes

* the model's own functions (``rhs``, ``jac``, ``outputs``, ``events``, ``init_modes``,
  ``update_modes``) as numpy helpers, to compare with the Python path;
* :meth:`CompiledModel.solve`, a batch run that steps exactly onto every output instant, or takes
  the rows from the dense output (``sampling="dense"``, what method ``dopri5`` uses);
* :meth:`CompiledModel.integrator`, the stateful integrator used for co-simulation.

All ctypes signatures are declared once, in ``_SIGNATURES``.
"""
from __future__ import annotations

import ctypes
import math
import os
import threading
from pathlib import Path

import numpy as np

from .base import check_output_size, resolve_budgets
from ..components.errors import UserError

__all__ = [
    "BuildError",
    "CompiledIntegrator",
    "CompiledModel",
    "CompilerNotFoundError",
    "DEFAULT_CFLAGS",
    "METHODS",
    "STATUS_NAMES",
    "build_library",
    "cache_dir",
    "find_compiler",
]

# compiler discovery and the verified build cache live in build.py (re-exported here)
from .build import (  # noqa: E402,F401
    CSRC_DIR,
    DEFAULT_CFLAGS,
    HEADERS,
    INTEGRATORS_C,
    BuildError,
    CompilerNotFoundError,
    build_library,
    cache_dir,
    check_compiler,
    find_compiler,
)

METHODS = {"dopri5": 0, "rodas4": 1}

#: the bits of update_modes' result (gr_model.h)
GR_MODES_CHANGED, GR_MODES_EXHAUSTED = 1, 2

STATUS_NAMES = {
    0: "ok",
    1: "step_underflow",
    2: "nonfinite",
    3: "max_steps",
    4: "wall_time",
    5: "singular",
    6: "bad_arguments",
    7: "zeno",
    8: "interrupted",
    9: "stiff",
}


# ---------------------------------------------------------------------------------------------
# ctypes mirror of the C contract (gr_model.h, gr_integrators.h) -- declared once, here
# ---------------------------------------------------------------------------------------------
_DP = ctypes.POINTER(ctypes.c_double)
_IP = ctypes.POINTER(ctypes.c_int)
_LP = ctypes.POINTER(ctypes.c_long)

_GR_FUN = ctypes.CFUNCTYPE(None, ctypes.c_double, _DP, _DP, _DP, _IP, _DP)
_GR_UPDATE = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_double, _DP, _DP, _DP, _IP)
_GR_INIT = ctypes.CFUNCTYPE(None, ctypes.c_double, _DP, _DP, _DP, _IP)


class _GrModel(ctypes.Structure):
    _fields_ = [
        ("nx", ctypes.c_int), ("np", ctypes.c_int), ("nu", ctypes.c_int),
        ("ny", ctypes.c_int), ("ng", ctypes.c_int), ("nm", ctypes.c_int),
        ("rhs", _GR_FUN), ("jac", _GR_FUN), ("outputs", _GR_FUN), ("events", _GR_FUN),
        ("update_modes", _GR_UPDATE), ("init_modes", _GR_INIT),
        ("atol", _DP), ("content_hash", ctypes.c_char_p), ("n_rebase", ctypes.c_int), ("rebase", ctypes.c_void_p),
    ]


class _GrOptions(ctypes.Structure):
    _fields_ = [
        ("method", ctypes.c_int), ("rtol", ctypes.c_double), ("atol", _DP),
        ("atol_scale", ctypes.c_double), ("h0", ctypes.c_double), ("hmax", ctypes.c_double),
        ("max_steps", ctypes.c_long), ("max_wall", ctypes.c_double), ("cancel", _IP),
    ]


class _GrStats(ctypes.Structure):
    _fields_ = [
        ("steps", ctypes.c_long), ("rejected", ctypes.c_long), ("n_rhs", ctypes.c_long),
        ("n_jac", ctypes.c_long), ("n_lu", ctypes.c_long), ("events", ctypes.c_long),
        ("mode_switches", ctypes.c_long), ("wall", ctypes.c_double), ("status", ctypes.c_int),
        ("t_fail", ctypes.c_double), ("worst_state", ctypes.c_int),
        ("message", ctypes.c_char * 256), ("t_stiff", ctypes.c_double), ("worst_output", ctypes.c_int),
        ("active_set_exhausted", ctypes.c_long), ("t_active_set_exhausted", ctypes.c_double),
    ]


_MP = ctypes.POINTER(_GrModel)
_OP = ctypes.POINTER(_GrOptions)
_SP = ctypes.POINTER(_GrStats)
_VP = ctypes.c_void_p
_D = ctypes.c_double
_I = ctypes.c_int
_L = ctypes.c_long

_SOLVE_ARGS = [_MP, _D, _DP, _DP, _DP, _IP, _DP, _I, _OP, _DP, _DP, _DP, _IP, _SP]
_SIGNATURES: dict[str, tuple[object, list[object]]] = {
    "gr_solve": (_I, _SOLVE_ARGS),
    "gr_solve_ev": (_I, _SOLVE_ARGS + [_DP, _IP, _IP, _DP, _L, _LP]),
    "gr_solve_dense": (_I, _SOLVE_ARGS + [_DP, _IP, _IP, _DP, _L, _LP]),
    "gr_integrator_new": (_VP, [_MP, _OP]),
    "gr_integrator_free": (None, [_VP]),
    "gr_integrator_reset": (_I, [_VP, _D, _DP, _DP, _DP, _IP]),
    "gr_integrator_advance": (_I, [_VP, _D, _DP, _DP, _DP]),
    "gr_integrator_time": (_D, [_VP]),
    "gr_integrator_state": (_DP, [_VP]),
    "gr_integrator_modes": (_IP, [_VP]),
    "gr_integrator_stats": (_SP, [_VP]),
    "gr_integrator_set_event_log": (None, [_VP, _DP, _IP, _IP, _DP, _L]),
    "gr_integrator_event_count": (_L, [_VP]),
}


def _declare(lib: ctypes.CDLL) -> None:
    for name, (restype, argtypes) in _SIGNATURES.items():
        fn = getattr(lib, name)
        fn.restype = restype
        fn.argtypes = argtypes


def _dptr(a: np.ndarray | None):
    return None if a is None else a.ctypes.data_as(_DP)


def _iptr(a: np.ndarray | None):
    return None if a is None else a.ctypes.data_as(_IP)


def _stats_dict(st: _GrStats, method: str) -> dict:
    d = {name: getattr(st, name) for name, _ in _GrStats._fields_ if name != "message"}
    d["message"] = st.message.decode(errors="replace")
    d["status_name"] = STATUS_NAMES.get(st.status, "unknown")
    d["method"] = method
    return d


def _method_code(method: str) -> int:
    try:
        return METHODS[method]
    except KeyError:
        raise UserError(f"unknown compiled method {method!r}; choose one of {sorted(METHODS)}") from None


_C_LONG_MAX = 2 ** (8 * ctypes.sizeof(ctypes.c_long) - 1) - 1


def _c_budgets(max_steps, max_wall, span: float, n_samples: int) -> tuple[int, float]:
    """resolve_budgets() in gr_options terms: 0 there means no budget."""
    steps, wall = resolve_budgets(max_steps, max_wall, span if math.isfinite(span) else 0.0, n_samples)
    return (0 if steps > _C_LONG_MAX else int(steps)), (0.0 if wall == math.inf else wall)


#: name of the worker thread that runs a C solve (see _interruptible)
C_CALL_THREAD = "gearrattle-c-call"


def _interruptible(call, cancel: ctypes.c_int) -> tuple[object, bool]:
    """(call(), interrupted): run the C call so that Ctrl-C stops it.

    ctypes releases the GIL, so in the main thread the call runs in a worker thread while the main
    thread waits in short waits, where KeyboardInterrupt arrives: ``cancel`` (the c_int that
    gr_options.cancel points at) is set, the C loop stops before its next step attempt, and once
    the call has returned the caller re-raises.  Elsewhere (no KeyboardInterrupt there) the call runs directly."""
    if threading.current_thread() is not threading.main_thread():
        return call(), False
    box: dict = {}
    done = threading.Event()   # not Thread.is_alive(): an interrupted join() can leave it wrong (3.11)

    def work():
        try:
            box["rc"] = call()
        except BaseException as e:   # re-raised in the caller's thread
            box["exc"] = e
        finally:
            done.set()

    interrupted = False
    try:                         # Ctrl-C may land while start() waits for the thread to run
        threading.Thread(target=work, name=C_CALL_THREAD, daemon=True).start()
    except KeyboardInterrupt:
        cancel.value = 1
        interrupted = True
    while not done.is_set():
        try:
            done.wait(0.25)
        except KeyboardInterrupt:    # later Ctrl-Cs only wait for the stop (buffers in use)
            cancel.value = 1
            interrupted = True
    if "exc" in box:
        raise box["exc"]
    return box["rc"], interrupted


# ---------------------------------------------------------------------------------------------
# The loaded model
# ---------------------------------------------------------------------------------------------
class CompiledModel:
    """A generated model compiled with the integrators and loaded into this process."""

    def __init__(self, library: str | os.PathLike):
        self.path = Path(library)
        try:
            self._lib = ctypes.CDLL(str(self.path))
            _declare(self._lib)
            self._model = _GrModel.in_dll(self._lib, "GR_MODEL")
        except (OSError, AttributeError, ValueError) as e:   # not a library, or not one of ours
            raise BuildError(f"{self.path}: not a loadable gearrattle model library "
                             f"({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
        self._mptr = ctypes.pointer(self._model)
        m = self._model
        self.nx, self.np, self.nu, self.ny, self.ng, self.nm = m.nx, m.np, m.nu, m.ny, m.ng, m.nm
        self.atol = (np.array(m.atol[: self.nx], dtype=float) if m.atol
                     else np.full(self.nx, 1e-6))
        self.content_hash = m.content_hash.decode() if m.content_hash else ""
        try:        # init_modes with its GR_MODES_* bits: only a model with run-time friction groups has it
            self._init_status = _GR_UPDATE(("gr_model_init_modes", self._lib))   # codegen.INIT_MODES_STATUS
        except AttributeError:
            self._init_status = None

    @classmethod
    def from_source(cls, model_c_source: str, **build_kwargs) -> "CompiledModel":
        return cls(build_library(model_c_source, **build_kwargs))

    def __repr__(self) -> str:
        return (f"CompiledModel({self.content_hash!r}, nx={self.nx}, np={self.np}, nu={self.nu}, "
                f"ny={self.ny}, ng={self.ng}, nm={self.nm})")

    # ---- argument normalisation -------------------------------------------------------------
    def _vec(self, v, n: int, name: str) -> np.ndarray:
        """A contiguous float64 copy of length n (one dummy element when n == 0)."""
        if v is None:
            if n == 0:
                return np.zeros(1)
            raise ValueError(f"{name} is required (length {n})")
        a = np.ascontiguousarray(np.asarray(v, dtype=float).reshape(-1))
        if a.size != n:
            raise ValueError(f"{name} has length {a.size}, expected {n}")
        return a if n > 0 else np.zeros(1)

    def _u(self, u) -> np.ndarray | None:
        if self.nu == 0:
            return None
        return np.zeros(self.nu) if u is None else self._vec(u, self.nu, "u")

    def _mode(self, t, x, p, u, mode) -> np.ndarray:
        if self.nm == 0:
            return np.zeros(1, dtype=np.intc)
        if mode is None:
            return self.init_modes(t, x, p, u)
        a = np.ascontiguousarray(np.asarray(mode, dtype=np.intc).reshape(-1))
        if a.size != self.nm:
            raise ValueError(f"mode has length {a.size}, expected {self.nm}")
        return a

    def _call(self, fn, n_out: int, t, x, p, u, mode) -> np.ndarray:
        if not fn:
            raise NotImplementedError("the model does not define this function")
        xa = self._vec(x, self.nx, "x")
        pa = self._vec(p, self.np, "p")
        ua = self._u(u)
        ma = self._mode(t, xa, pa, ua, mode)
        out = np.zeros(max(n_out, 1))
        fn(float(t), _dptr(xa), _dptr(pa), _dptr(ua), _iptr(ma), _dptr(out))
        return out[:n_out]

    # ---- the model's own functions (modes default to init_modes at (t, x)) --------------------
    def rhs(self, t, x, p, u=None, mode=None) -> np.ndarray:
        return self._call(self._model.rhs, self.nx, t, x, p, u, mode)

    def jac(self, t, x, p, u=None, mode=None) -> np.ndarray:
        return self._call(self._model.jac, self.nx * self.nx, t, x, p, u, mode).reshape(self.nx, self.nx)

    def outputs(self, t, x, p, u=None, mode=None) -> np.ndarray:
        if self.ny == 0:
            return np.zeros(0)
        return self._call(self._model.outputs, self.ny, t, x, p, u, mode)

    def events(self, t, x, p, u=None, mode=None) -> np.ndarray:
        if self.ng == 0:
            return np.zeros(0)
        return self._call(self._model.events, self.ng, t, x, p, u, mode)

    def init_modes(self, t, x, p, u=None) -> np.ndarray:
        ma = np.zeros(max(self.nm, 1), dtype=np.intc)
        if self._model.init_modes:
            xa = self._vec(x, self.nx, "x")
            pa = self._vec(p, self.np, "p")
            self._model.init_modes(float(t), _dptr(xa), _dptr(pa), _dptr(self._u(u)), _iptr(ma))
        return ma if self.nm > 0 else np.zeros(0, dtype=np.intc)

    @property
    def has_init_status(self) -> bool:
        """Whether the model reports its start's mode choice (it has a run-time friction group)."""
        return self._init_status is not None

    def init_modes_status(self, t, x, p, u=None) -> tuple[np.ndarray, int]:
        """(init_modes, its GR_MODES_* bits): GR_MODES_EXHAUSTED if a run-time friction group's
        active-set iteration ran out there (always 0 for a model without such a group)."""
        if self._init_status is None:
            return self.init_modes(t, x, p, u), 0
        ma = np.zeros(max(self.nm, 1), dtype=np.intc)
        xa = self._vec(x, self.nx, "x")
        pa = self._vec(p, self.np, "p")
        bits = int(self._init_status(float(t), _dptr(xa), _dptr(pa), _dptr(self._u(u)), _iptr(ma)))
        return ma, bits

    def update_modes(self, t, x, p, u=None, mode=None) -> tuple[bool, np.ndarray, np.ndarray]:
        """Call update_modes on copies; returns (changed, x_after, mode_after)."""
        xa = self._vec(x, self.nx, "x").copy()
        pa = self._vec(p, self.np, "p")
        ua = self._u(u)
        ma = self._mode(t, xa, pa, ua, mode).copy()
        ret = 0
        if self._model.update_modes:
            ret = self._model.update_modes(float(t), _dptr(xa), _dptr(pa), _dptr(ua), _iptr(ma))
        return bool(ret & GR_MODES_CHANGED), xa, (ma if self.nm > 0 else np.zeros(0, dtype=np.intc))

    # ---- options ---------------------------------------------------------------------------------
    def _options(self, method, rtol, atol, atol_scale, h0, hmax, max_steps, max_wall, cancel):
        """gr_options; max_steps/max_wall in C terms (0: none), see _c_budgets."""
        code = _method_code(method)
        atol_arr = None
        if atol is not None:
            atol_arr = np.ascontiguousarray(np.broadcast_to(np.asarray(atol, dtype=float), (self.nx,)))
            if not np.all((atol_arr > 0) & np.isfinite(atol_arr)):
                raise UserError("atol must be positive and finite")
        for name, v, low in (("rtol", rtol, 0.0), ("atol_scale", atol_scale, 0.0)):
            if not (math.isfinite(v) and v > low):
                raise UserError(f"{name} = {v!r}: must be positive and finite")
        for name, v in (("h0", h0), ("hmax", hmax), ("max_wall", max_wall)):
            if not (math.isfinite(v) and v >= 0):
                raise UserError(f"{name} = {v!r}: must be finite and >= 0 (0: automatic / none)")
        if not 0 <= max_steps <= _C_LONG_MAX:
            raise UserError(f"max_steps = {max_steps!r}: must be >= 0 (0: none)")
        opt = _GrOptions(code, float(rtol), _dptr(atol_arr), float(atol_scale), float(h0),
                         float(hmax), int(max_steps), float(max_wall), ctypes.pointer(cancel))
        return opt, (atol_arr, cancel)   # keep both alive while opt is used

    # ---- batch solve ---------------------------------------------------------------------------
    def solve(self, t0, x0, p, t_out, *, method: str = "dopri5", rtol: float = 1e-6, atol=None,
              atol_scale: float = 1.0, u=None, mode0=None, max_steps: int = 0, max_wall: float = 0,
              h0: float = 0, hmax: float = 0, max_events: int = 0, sampling: str = "step",
              derivatives: bool = True) -> dict:
        """Integrate from t0 and return the model's state, outputs, derivatives and modes at every
        t_out: stepped onto exactly (``sampling="step"``, each row the state advance() reaches
        there), or (``"dense"``) from the dense output of the steps, stepping onto the first and
        the last t_out only (~10 % fewer steps on a 10 kHz grid; outputs, derivatives and modes
        still the model's own at each row's state).  ``derivatives=False``: ``dx`` is not
        computed (all zero; with "dense" it saves an rhs evaluation per row).

        Returns a dict with ``t, x, y, dx, mode`` (rows actually written), ``stats`` (all gr_stats
        fields, ``status_name``, ``method``, ``rows``) and ``events`` (a dict ``t, index,
        direction, x, count`` of the first ``max_events`` event records).  A solver failure does
        not raise: the rows before it are returned and ``stats['status']`` says why.

        Budgets as in :func:`gearrattle.solver.solve`: max_steps/max_wall 0 or None mean the
        default for the span t_out[-1] - t0 (:func:`~gearrattle.solver.base.default_budgets`),
        ``math.inf`` means none.  The outputs and the event log must fit in MAX_OUTPUT_BYTES
        (ValueError before anything is allocated).  Ctrl-C stops the C loop within one step and
        raises KeyboardInterrupt whose ``partial`` attribute is this dict for the rows so far.
        """
        t_out = np.ascontiguousarray(np.asarray(t_out, dtype=float).reshape(-1))
        n = t_out.size
        if sampling not in ("step", "dense"):
            raise UserError(f"sampling = {sampling!r}: must be 'step' or 'dense'")
        if isinstance(max_events, bool) or not isinstance(max_events, (int, np.integer)) or max_events < 0:
            raise UserError(f"max_events = {max_events!r}: must be an integer >= 0")
        cap = int(max_events)
        check_output_size("CompiledModel.solve: t_out", n, 2 * self.nx + self.ny + self.nm,
                          "pass fewer output times")
        check_output_size("CompiledModel.solve: max_events", cap, self.nx + 1, "log fewer events")
        xa = self._vec(x0, self.nx, "x0")
        pa = self._vec(p, self.np, "p")
        ua = self._u(u)
        ma = None
        if mode0 is not None:
            ma = self._mode(t0, xa, pa, ua, mode0)
        span = float(t_out[-1] - t0) if n else 0.0
        steps, wall = _c_budgets(max_steps, max_wall, span, n)
        cancel = ctypes.c_int(0)
        opt, _keep = self._options(method, rtol, atol, atol_scale, h0, hmax, steps, wall, cancel)
        x_out = np.zeros((n, self.nx))
        y_out = np.zeros((n, self.ny))
        dx_out = np.zeros((n, self.nx))
        mode_out = np.zeros((n, self.nm), dtype=np.intc)
        ev_t = np.zeros(max(cap, 1))
        ev_i = np.zeros(max(cap, 1), dtype=np.intc)
        ev_d = np.zeros(max(cap, 1), dtype=np.intc)
        ev_x = np.zeros((max(cap, 1), self.nx))
        ev_n = ctypes.c_long(0)
        st = _GrStats()
        args = (self._mptr, float(t0), _dptr(xa), _dptr(pa), _dptr(ua), _iptr(ma), _dptr(t_out), n,
                ctypes.byref(opt), _dptr(x_out), _dptr(y_out) if self.ny else None,
                _dptr(dx_out) if derivatives else None,
                _iptr(mode_out) if self.nm else None, ctypes.byref(st),
                _dptr(ev_t), _iptr(ev_i), _iptr(ev_d), _dptr(ev_x), cap, ctypes.byref(ev_n))
        entry = self._lib.gr_solve_dense if sampling == "dense" else self._lib.gr_solve_ev
        rows, interrupted = _interruptible(lambda: entry(*args), cancel)
        stats = _stats_dict(st, method)
        stats["rows"] = rows
        k = min(ev_n.value, cap)
        out = {
            "t": t_out[:rows].copy(),
            "x": x_out[:rows],
            "y": y_out[:rows],
            "dx": dx_out[:rows],
            "mode": mode_out[:rows],
            "stats": stats,
            "events": {"t": ev_t[:k].copy(), "index": ev_i[:k].copy(), "direction": ev_d[:k].copy(),
                       "x": ev_x[:k].copy(), "count": ev_n.value},
        }
        if interrupted:
            exc = KeyboardInterrupt(f"solve interrupted at t = {stats['t_fail']:.9g} s ({rows} rows kept)")
            exc.partial = out
            raise exc
        return out

    def integrator(self, *, method: str = "dopri5", rtol: float = 1e-6, atol=None,
                   atol_scale: float = 1.0, h0: float = 0, hmax: float = 0, max_steps: int = 0,
                   max_wall: float = 0) -> "CompiledIntegrator":
        """A stateful integrator (budgets apply to each advance() call)."""
        return CompiledIntegrator(self, method=method, rtol=rtol, atol=atol, atol_scale=atol_scale,
                                  h0=h0, hmax=hmax, max_steps=max_steps, max_wall=max_wall)


class CompiledIntegrator:
    """Stateful integrator (gr_integrator_*): keeps the method's state between advance() calls.

    Budgets (max_steps attempts, max_wall seconds) apply to each advance() call; 0 means none:
    the caller bounds the co-simulation (e.g. the FMU's max_steps_per_do_step).  advance() runs in
    the calling thread -- a worker thread per call (as in CompiledModel.solve) would cost ~0.2 ms,
    more than a typical communication step -- so Ctrl-C is honoured between calls; another thread
    can stop a long call with :meth:`stop` (status 8, "interrupted")."""

    def __init__(self, model: CompiledModel, *, method: str = "dopri5", rtol: float = 1e-6,
                 atol=None, atol_scale: float = 1.0, h0: float = 0, hmax: float = 0,
                 max_steps: int = 0, max_wall: float = 0):
        self.model = model
        self.method = method
        self._lib = model._lib
        self._cancel = ctypes.c_int(0)   # gr_integrator keeps the pointer: lives as long as self
        opt, _keep = model._options(method, rtol, atol, atol_scale, h0, hmax, max_steps, max_wall,
                                    self._cancel)
        self._h = self._lib.gr_integrator_new(model._mptr, ctypes.byref(opt))
        if not self._h:
            raise ValueError("gr_integrator_new failed (invalid model or options)")
        self._log = None

    def close(self) -> None:
        if getattr(self, "_h", None):
            self._lib.gr_integrator_free(self._h)
            self._h = None

    def __del__(self):
        self.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def enable_event_log(self, capacity: int) -> None:
        """Record up to `capacity` event records from now on (also cleared by reset())."""
        cap = int(capacity)
        nx = self.model.nx
        self._log = (np.zeros(max(cap, 1)), np.zeros(max(cap, 1), dtype=np.intc),
                     np.zeros(max(cap, 1), dtype=np.intc), np.zeros((max(cap, 1), nx)), cap)
        t, i, d, x, _ = self._log
        self._lib.gr_integrator_set_event_log(self._h, _dptr(t), _iptr(i), _iptr(d), _dptr(x), cap)

    def event_log(self) -> dict:
        n = int(self._lib.gr_integrator_event_count(self._h))
        if self._log is None:
            return {"t": np.zeros(0), "index": np.zeros(0, dtype=np.intc),
                    "direction": np.zeros(0, dtype=np.intc), "x": np.zeros((0, self.model.nx)),
                    "count": n}
        t, i, d, x, cap = self._log
        k = min(n, cap)
        return {"t": t[:k].copy(), "index": i[:k].copy(), "direction": d[:k].copy(),
                "x": x[:k].copy(), "count": n}

    def stop(self) -> None:
        """Make the running (or next) advance() return status 8 ("interrupted"); reset() clears it."""
        self._cancel.value = 1

    def reset(self, t, x, p, u=None, mode=None) -> int:
        self._cancel.value = 0
        m = self.model
        xa = m._vec(x, m.nx, "x")
        pa = m._vec(p, m.np, "p")
        ua = m._u(u)
        ma = None if mode is None else m._mode(t, xa, pa, ua, mode)
        return int(self._lib.gr_integrator_reset(self._h, float(t), _dptr(xa), _dptr(pa), _dptr(ua),
                                                 _iptr(ma)))

    def advance(self, t_target, p=None, u0=None, du=None) -> int:
        """Integrate exactly to t_target; inputs u(t) = u0 + du*(t - t_start) during the call
        (u0 None: keep the current value; du None: constant).  Returns the status code."""
        m = self.model
        pa = None if p is None else m._vec(p, m.np, "p")
        u0a = None if (u0 is None or m.nu == 0) else m._vec(u0, m.nu, "u0")
        dua = None if (du is None or m.nu == 0) else m._vec(du, m.nu, "du")
        return int(self._lib.gr_integrator_advance(self._h, float(t_target), _dptr(pa), _dptr(u0a),
                                                   _dptr(dua)))

    @property
    def t(self) -> float:
        return float(self._lib.gr_integrator_time(self._h))

    @property
    def x(self) -> np.ndarray:
        return np.ctypeslib.as_array(self._lib.gr_integrator_state(self._h), (self.model.nx,)).copy()

    @property
    def mode(self) -> np.ndarray:
        if self.model.nm == 0:
            return np.zeros(0, dtype=np.intc)
        return np.ctypeslib.as_array(self._lib.gr_integrator_modes(self._h), (self.model.nm,)).copy()

    @property
    def stats(self) -> dict:
        return _stats_dict(self._lib.gr_integrator_stats(self._h).contents, self.method)
