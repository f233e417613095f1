"""The solver front end: a method registry over one documented contract, and the result object.

A method is a subclass of :class:`Method` that implements :meth:`Method.run`::

    run(system, t_out, x0, p, u, *, rtol, atol, max_steps, max_wall) -> RawSolution

integrating ``system`` from ``t_out[0]`` and returning the states, outputs and modes *at every
t_out* (the model's own outputs at those states), plus statistics. It does not raise on a solver
failure: it returns the rows it has and sets ``status``/``message``; :func:`solve` turns that into
a :class:`SolveError` that keeps the partial :class:`~gearrattle.solver.solution.Solution`
(wrapped by :class:`gearrattle.results.Result` for saving and loading).  Register a new method with
``@register``; nothing else needs to change.  ``max_steps``/``max_wall`` arrive resolved
(:func:`resolve_budgets`): positive numbers, ``math.inf`` for "no budget".  Status codes are those
of ``csrc/gr_integrators.h`` (0 ok, 1 step underflow, 2 non-finite, 3 step budget, 4 wall budget,
..., 9 stiff).
"""
from __future__ import annotations

import math
import sys
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from .solution import Solution
from ..components.errors import UserError


@dataclass
class RawSolution:
    t: np.ndarray
    x: np.ndarray                 # (n, nx)
    y: np.ndarray                 # (n, ny)
    mode: np.ndarray              # (n, nm)
    stats: dict = field(default_factory=dict)
    status: int = 0               # 0 ok
    message: str = ""
    t_fail: float = math.nan
    worst_state: int = -1
    worst_output: int = -1        # first non-finite output (status 2), -1 if none


# ---- every run ends by itself: default budgets and the size limit (README, Trust and limits) ----
#: Step budget: STEPS_PER_SECOND step attempts per simulated second plus STEPS_PER_SAMPLE per
#: output sample (every sample is a step end), at least MIN_STEPS.  The busiest shipped model
#: (loaded_in_gear) needs 1.6e5 attempts per simulated second at rtol 1e-6: 60x margin; the floor
#: leaves short stiff runs room (DOPRI5 on the smoothed clutch law: 3.6e7 per simulated second)
#: -- over long spans such a run belongs to rodas4, and the stiffness stop says so.
STEPS_PER_SECOND = 10_000_000
STEPS_PER_SAMPLE = 10
MIN_STEPS = 10_000_000
#: Wall budget: WALL_PER_SECOND s per simulated second, at least MIN_WALL s (the shipped models
#: take 0.02-0.5 s per simulated second on a 2-core machine).
WALL_PER_SECOND = 100.0
MIN_WALL = 60.0
#: Largest output a solve allocates: rows x (1 + nx + ny + nx + nm) float64 values.
MAX_OUTPUT_BYTES = 2 * 2**30

_STIFF, _STEP_BUDGET, _WALL_BUDGET, _NONFINITE = 9, 3, 4, 2   # gr_integrators.h status codes
_BUDGET_HINTS = {
    _STEP_BUDGET: "raise max_steps (--max-steps N; math.inf: no budget)",
    _WALL_BUDGET: "raise max_wall (--max-wall SECONDS; math.inf: no budget)",
    _STIFF: "the problem is stiff: use method='rodas4' (--method rodas4)",
}


def default_budgets(span: float, n_samples: int) -> tuple[int, float]:
    """The default (max_steps, max_wall) of a run over ``span`` simulated seconds with
    ``n_samples`` output samples (see STEPS_PER_SECOND, WALL_PER_SECOND)."""
    steps = max(MIN_STEPS, math.ceil(STEPS_PER_SECOND * span) + STEPS_PER_SAMPLE * int(n_samples))
    return steps, max(MIN_WALL, WALL_PER_SECOND * span)


def _budget(name: str, value, default) -> float:
    """None or 0 -> default; math.inf -> no budget; else the positive value (one-line ValueError)."""
    if value is None:
        return default
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if isinstance(value, bool) or not v >= 0:
        raise UserError(f"{name} = {value!r}: must be a positive number (0 or None: the default; "
                         f"math.inf: no budget)")
    return default if v == 0 else v


def resolve_budgets(max_steps, max_wall, span: float, n_samples: int) -> tuple[float, float]:
    """(max_steps, max_wall) for one run: None/0 give :func:`default_budgets`, ``math.inf`` means
    no budget, a positive value is kept (max_steps rounded up to whole steps)."""
    d_steps, d_wall = default_budgets(span, n_samples)
    steps = _budget("max_steps", max_steps, d_steps)
    wall = _budget("max_wall", max_wall, d_wall)
    return (steps if steps == math.inf else math.ceil(steps)), float(wall)


def check_output_size(what: str, n_rows: float, values_per_row: int, fix: str) -> int:
    """The row count as an int, after checking that rows x (1 + values_per_row) float64 values fit
    in MAX_OUTPUT_BYTES (one-line ValueError saying the size and ``fix`` otherwise)."""
    need = float(n_rows) * (1 + values_per_row) * 8
    limit = f"the {MAX_OUTPUT_BYTES / 2**30:g} GiB output limit"
    if not math.isfinite(need):
        raise UserError(f"{what}: an unbounded number of output rows, more than {limit}; {fix}")
    if need > MAX_OUTPUT_BYTES:
        raise UserError(f"{what}: {float(n_rows):.4g} output rows x {1 + values_per_row} values = "
                         f"{need / 2**30:.3g} GiB, more than {limit}; {fix}")
    return int(n_rows)


class SolveError(RuntimeError):
    """A failed solve; ``.result`` holds every sample computed before the failure (a Solution)."""

    def __init__(self, message, result=None):
        super().__init__(message)
        self.result = result


class Method(ABC):
    name: str = ""
    needs_compiler: bool = False
    description: str = ""

    @abstractmethod
    def run(self, system, t_out, x0, p, u, *, rtol, atol, max_steps, max_wall) -> RawSolution:
        ...


METHODS: dict[str, Method] = {}


def register(cls):
    METHODS[cls.name] = cls()
    return cls


def available_methods() -> list[str]:
    return sorted(METHODS)


def default_method(system) -> str:
    """The fastest method that is right for the system (README, Solvers): the smoothed clutch law
    is stiff in stick phases and needs a Rosenbrock method; otherwise explicit DOPRI5 with events."""
    smooth = bool(system.info.get("smooth_friction"))
    try:  # a missing or broken compiler: the scipy path, with a one-line note (build.compiler_usable)
        from .build import compiler_usable
        compiled = "dopri5" in METHODS and compiler_usable()
    except ImportError:
        compiled = False
    if compiled:
        return "rodas4" if smooth else "dopri5"
    return "scipy-Radau" if smooth else "scipy-DOP853"


def _sample_times(system, t_end, sample_rate, t0) -> np.ndarray:
    """The output instants t0, t0 + 1/fs, ... up to t_end, size-checked before they are made."""
    exp = system.info.get("experiment", {})
    t_end = float(exp.get("t_end", 1.0) if t_end is None else t_end)
    fs = float(exp.get("sample_rate", 1e4) if sample_rate is None else sample_rate)
    if not (math.isfinite(t_end) and t_end > t0):
        raise UserError(f"{system.name}: t_end = {t_end!r}: must be a finite time after t0 = {t0}")
    if not (math.isfinite(fs) and fs > 0):
        raise UserError(f"{system.name}: sample_rate = {fs!r}: must be a positive, finite rate [Hz]")
    n = check_output_size(f"{system.name}: t_end = {t_end:g} s at sample_rate = {fs:g} Hz",
                          round((t_end - t0) * fs) + 1 if math.isfinite((t_end - t0) * fs) else math.inf,
                          _row_values(system), "shorten t_end (--t-end) or lower sample_rate")
    return t0 + np.arange(n) / fs


def _row_values(system) -> int:
    return 2 * system.nx + system.ny + system.nm


def _failure_message(system, raw: RawSolution, kept: int) -> str:
    where = ""
    if 0 <= raw.worst_state < system.nx:
        state = system.state_names[raw.worst_state]
        where = f"; worst state {state} (component {state.split('.')[0]})"
    elif 0 <= raw.worst_output < system.ny:
        out = system.output_names[raw.worst_output]
        where = f"; output {out} (component {out.split('.')[0]})"
    hint = _BUDGET_HINTS.get(raw.status)
    return (f"{system.name}: solve failed at t = {raw.t_fail:.9g} s ({raw.message}){where}; "
            f"{kept} samples kept" + (f"; {hint}" if hint else ""))


def _note(message: str) -> None:
    print(f"gearrattle: note: {message}", file=sys.stderr)


def _run(system, method, t_out, x0, p, u, rtol, atol, budgets) -> tuple[Solution, RawSolution]:
    wall = time.perf_counter()
    raw = METHODS[method].run(system, t_out, x0, p, u, rtol=rtol, atol=atol,
                              max_steps=budgets[0], max_wall=budgets[1])
    raw.stats.setdefault("wall", time.perf_counter() - wall)
    raw.stats["method"] = method
    return Solution.from_raw(system, raw, method, p), raw


def solve(system, t_end=None, *, sample_rate=None, t_out=None, method="auto", x0=None, p=None, u=None,
          rtol=1e-6, atol_scale=1.0, max_steps=0, max_wall=0.0, t0=0.0) -> Solution:
    """Integrate ``system`` and sample states and outputs at ``sample_rate`` (default: the model's).

    Every run ends by itself.  Budgets: ``max_steps`` (step attempts) and ``max_wall`` (seconds);
    0 or None mean the default, ``math.inf`` means no budget.  The defaults, for a run over T
    simulated seconds with N output samples: max_steps = max(1e7, 1e7 * T + 10 * N) and
    max_wall = max(60 s, 100 s * T) (STEPS_PER_SECOND, WALL_PER_SECOND, ...; see
    :func:`default_budgets`).  An exhausted budget raises :class:`SolveError` with the partial
    result and the option that raises it.
    Stiffness: DOPRI5 runs Hairer's stiffness test and stops early (status 9) when it is held by
    stability and its step budget cannot reach t_end at the larger of its current and mean step
    (a run that would exhaust the budget anyway); with ``method="auto"`` the run is then
    repeated with rodas4 (one-line note on stderr, ``stats["fallback"]``), else the SolveError
    says to use rodas4.  The rerun has budgets of its own.
    Sizes: the outputs (samples x (1 + 2 nx + ny + nm) float64) must fit in MAX_OUTPUT_BYTES
    (2 GiB); a larger request is a one-line ValueError before anything is allocated.
    Non-finite outputs are a solver failure (status 2), never NaN rows.
    Ctrl-C during a compiled solve stops it within one step and raises KeyboardInterrupt.
    """
    if not math.isfinite(t0):
        raise UserError(f"{system.name}: t0 = {t0!r}: must be finite")
    if t_out is None:
        t_out = _sample_times(system, t_end, sample_rate, float(t0))
    t_out = np.asarray(t_out, dtype=float)
    if t_out.ndim != 1 or len(t_out) < 1 or not np.all(np.isfinite(t_out)) or np.any(np.diff(t_out) <= 0):
        raise UserError(f"{system.name}: t_out must be a non-empty, finite, strictly increasing 1-D array")
    check_output_size(f"{system.name}: t_out", len(t_out), _row_values(system), "pass fewer output times")
    if not (math.isfinite(rtol) and rtol > 0):
        raise UserError(f"{system.name}: rtol = {rtol!r}: must be a positive, finite tolerance")
    if not (math.isfinite(atol_scale) and atol_scale > 0):
        raise UserError(f"{system.name}: atol_scale = {atol_scale!r}: must be positive and finite")
    auto = method == "auto"
    if auto:
        method = default_method(system)
    if method not in METHODS:
        raise UserError(f"unknown method {method!r}; available: {', '.join(available_methods())}")
    p = system.p0 if p is None else np.asarray(p, dtype=float)
    x0 = system.x0 if x0 is None else np.asarray(x0, dtype=float)
    u = system.u0 if u is None else np.asarray(u, dtype=float)
    for name, arr in (("x0", x0), ("p", p), ("u", u)):
        if not np.all(np.isfinite(arr)):
            raise UserError(f"{name} contains non-finite values")
    budgets = resolve_budgets(max_steps, max_wall, float(t_out[-1] - t_out[0]), len(t_out))
    atol = system.atol * atol_scale
    res, raw = _run(system, method, t_out, x0, p, u, rtol, atol, budgets)
    if raw.status == _STIFF and auto and "rodas4" in METHODS:
        note = f"{method} found the problem stiff at t = {raw.t_fail:.6g} s; rerun with rodas4 (method='auto')"
        _note(f"{system.name}: {note}")
        res, raw = _run(system, "rodas4", t_out, x0, p, u, rtol, atol, budgets)
        res.stats["fallback"] = note
    if raw.status != 0:
        raise SolveError(_failure_message(system, raw, len(res.t)), res)
    return res
