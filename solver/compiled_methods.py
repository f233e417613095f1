"""Compiled methods for any System: its generated C + solver/csrc/gr_integrators.c, built once per
content hash (on-disk cache), loaded in-process; the whole integration loop runs in C."""
from __future__ import annotations

import warnings

import numpy as np

from ..system.numeric import NumericSystem
from .base import Method, RawSolution, register
from .build import CompilerNotFoundError, check_compiler, discard
from .compiled import _GR_FUN, GR_MODES_EXHAUSTED, BuildError, CompiledModel, build_library

_LOADED: dict[str, CompiledModel] = {}


def compiled_model(system) -> CompiledModel:
    """The system's compiled library, built (or found in the cache) on first use and checked
    against the system: the cache cannot hand one model another model's code."""
    key = system.content_hash
    if key not in _LOADED:
        cm = CompiledModel(build_library(system.c_source, content_hash=key))
        if _mismatch(cm, system):          # discard the library and the C it came from, once
            discard(cm.path)
            system.forget_c_source()
            cm = CompiledModel(build_library(system.c_source, content_hash=key))
            bad = _mismatch(cm, system)
            if bad:
                discard(cm.path)
                raise BuildError(f"{cm.path}: the library is not the one built for system {system.name!r} "
                                 f"({bad}); it was discarded")
        _LOADED[key] = cm
    return _LOADED[key]


def _mismatch(cm: CompiledModel, system) -> str:
    """'' if GR_MODEL's content hash and sizes are the system's, else the first difference."""
    want = dict(content_hash=system.content_hash, nx=system.nx, np=system.np_, nu=system.nu, ny=system.ny,
                ng=system.ng, nm=system.nm)
    got = dict(content_hash=cm.content_hash, nx=cm.nx, np=cm.np, nu=cm.nu, ny=cm.ny, ng=cm.ng, nm=cm.nm)
    bad = [k for k in want if want[k] != got[k]]
    return f"{bad[0]} {got[bad[0]]!r}, expected {want[bad[0]]!r}" if bad else ""


class CompiledEvaluator:
    """A NumericSystem's evaluations (start state, outputs, modes, balance speeds) by its compiled
    library: the warm start needs no sympy.  The same generated C as the solve itself."""

    def __init__(self, system):
        self.cm = compiled_model(system)
        self.n_start, self.n_balance, self.nx = system.n_start, len(system.balance_names), system.nx
        lib = self.cm._lib
        self._start = _GR_FUN(("gr_model_start_state", lib))
        self._balance = _GR_FUN(("gr_model_balance_speed", lib))

    @classmethod
    def for_system(cls, system):
        """The evaluator, or None where no usable compiler builds one (the symbolic System serves;
        silently: the solve's method choice is where a missing compiler is noted)."""
        try:
            check_compiler()
        except CompilerNotFoundError:
            return None
        return cls(system)

    def outputs(self, t, x, p, u, mode):
        return self.cm.outputs(t, x, p, u, mode)

    def init_modes(self, t, x, p, u):
        return self.cm.init_modes(t, x, p, u)

    def start_positions(self, p):
        return self.cm._call(self._start, self.n_start, 0.0, np.zeros(self.nx), p, None, np.zeros(self.cm.nm))

    def balance_speeds(self, x, p, u):
        return [float(w) for w in self.cm._call(self._balance, self.n_balance, 0.0, x, p, u, np.zeros(self.cm.nm))]


class _CompiledMethod(Method):
    needs_compiler = True
    code = ""
    sampling = "step"        # CompiledModel.solve: "step" onto every sample, or "dense" output

    def run(self, system, t_out, x0, p, u, *, rtol, atol, max_steps, max_wall):
        cm = compiled_model(system)
        u = u if system.nu else None
        mode0, init_bits = None, 0        # the start's modes here, where the C says whether its active set ran out
        if cm.has_init_status:           # the compiled model knows (a warm NumericSystem has no friction_groups)
            mode0, init_bits = cm.init_modes_status(t_out[0], x0, p, u)
        out = cm.solve(t_out[0], x0, p, t_out, method=self.code, rtol=rtol, atol=np.asarray(atol, dtype=float),
                       u=u, mode0=mode0, max_steps=max_steps, max_wall=max_wall, sampling=self.sampling,
                       derivatives=False)     # RawSolution has no state derivatives
        st = out["stats"]
        stats = {k: st[k] for k in ("steps", "rejected", "n_rhs", "n_jac", "n_lu", "events", "mode_switches", "wall")
                 if k in st}
        # the start and the events whose active-set iteration ran out (System._active_set warns at each)
        at_start = bool(init_bits & GR_MODES_EXHAUSTED)
        stats["active_set_exhausted"] = int(at_start) + int(st.get("active_set_exhausted", 0))
        if stats["active_set_exhausted"]:
            stats["t_active_set_exhausted"] = float(t_out[0] if at_start else st["t_active_set_exhausted"])
            _warn_exhausted(system, stats["active_set_exhausted"], stats["t_active_set_exhausted"])
        return RawSolution(out["t"], out["x"], out["y"], out["mode"], stats, int(st["status"]),
                           st.get("message", ""), float(st.get("t_fail", np.nan)), int(st.get("worst_state", -1)),
                           int(st.get("worst_output", -1)))


def _warn_exhausted(system, count: int, t_first: float) -> None:
    """The compiled run's one warning for the mode choices (at the start, at events) whose active-set
    iteration ran out (the Python path, System._active_set, warns at each of them)."""
    names = ", ".join(system.frictions[k].name for g in system.friction_groups for k in g.members)
    warnings.warn(f"{system.name}: no consistent stick/slip modes for the coupled friction elements {names} "
                  f"{count} time{'s' if count != 1 else ''} (at the start or an event; the first at t = {t_first:.17g} s) "
                  f"in their active-set iterations; the least inconsistent modes were taken there", RuntimeWarning,
                  stacklevel=4)


@register
class Dopri5(_CompiledMethod):
    name = "dopri5"
    code = "dopri5"
    # rows from the dense output: the steps need not stop at every sample (~10 % fewer on a 10 kHz
    # grid, benchmarks/bench_fig6_grid.py).  Not for RODAS4: on a stiff law (the smoothed clutch) an
    # interpolated state is off the slow manifold the steps' ends lie on, and a torque that depends
    # steeply on it (sigma = 1e6 s/rad) spikes (tests/test_solver_accuracy.py, the stuck phases).
    sampling = "dense"
    description = ("explicit Dormand-Prince 5(4) in C with located events; the default for the stick/slip "
                   "clutch (non-stiff once friction is a mode)")


@register
class Rodas4(_CompiledMethod):
    name = "rodas4"
    code = "rodas4"
    description = "Rosenbrock RODAS4 in C with the analytic Jacobian; for the paper's smoothed (stiff) clutch law"


NumericSystem.register_evaluator(CompiledEvaluator.for_system)
