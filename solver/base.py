"""The solver front end: a method registry over one documented contract, and the result object.

A method is a subclass of :class:`Method` that implements :meth:`Method.run`::

    run(system, t_out, x0, p, u, *, rtol, atol, max_steps, max_wall) -> RawSolution

integrating ``system`` from ``t_out[0]`` and returning the states, outputs and modes *at every
t_out* (the model's own outputs at those states), plus statistics. It does not raise on a solver
failure: it returns the rows it has and sets ``status``/``message``; :func:`solve` turns that into
a :class:`SolveError` that keeps the partial :class:`Result`.  Register a new method with
``@register``; nothing else needs to change.
"""
from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np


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


class SolveError(RuntimeError):
    """A failed solve; ``.result`` holds every sample computed before the failure."""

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


class Result:
    """Sampled states and outputs of one run, addressable by name."""

    def __init__(self, system, raw: RawSolution, method: str, p: np.ndarray):
        self.system = system
        self.t, self.x, self.y, self.mode = raw.t, raw.x, raw.y, raw.mode
        self.stats = dict(raw.stats)
        self.method = method
        self.p = p
        self.status, self.message = raw.status, raw.message

    @property
    def ok(self) -> bool:
        return self.status == 0

    @property
    def names(self) -> list[str]:
        return list(self.system.state_names) + list(self.system.output_names)

    def __getitem__(self, name) -> np.ndarray:
        s = self.system
        if name in s.output_names:
            return self.y[:, s.output_names.index(name)]
        if name in s.state_names:
            return self.x[:, s.state_names.index(name)]
        raise KeyError(f"no signal {name!r}; see Result.names")

    def window(self, start=None, stop=None) -> np.ndarray:
        """Boolean mask of samples in [start, stop] (default: after the experiment's transient)."""
        if start is None:             # the model's transient, or the second half of a shorter run
            start = self.system.info.get("experiment", {}).get("transient", np.inf)
            if start >= self.t[-1]:
                start = self.t[0] + (self.t[-1] - self.t[0]) / 2
        stop = self.t[-1] if stop is None else stop
        return (self.t >= start - 1e-12) & (self.t <= stop + 1e-12)

    def gear_index(self, mesh: str, reference: str | None = None, start=None, stop=None) -> float:
        """G.I. = rms(relative acceleration of the mesh) / rms(acceleration of the reference inertia)."""
        from ..analysis.rattle import gear_index
        reference = reference or self.system.info.get("analysis", {}).get("reference")
        if reference is None:
            raise KeyError("gear_index needs the reference inertia (model analysis.reference)")
        w = self.window(start, stop)
        return float(gear_index(self[f"{mesh}.a_rel"][w], self[f"{reference}.a"][w]))

    def gear_indices(self, start=None, stop=None) -> dict[str, float]:
        meshes = self.system.info.get("analysis", {}).get("meshes", [])
        return {m: self.gear_index(m, start=start, stop=stop) for m in meshes}

    def to_npz(self, path):
        np.savez_compressed(path, t=self.t, x=self.x, y=self.y, mode=self.mode,
                            state_names=np.array(self.system.state_names),
                            output_names=np.array(self.system.output_names), p=self.p,
                            param_names=np.array(self.system.param_names))

    def __repr__(self):
        return (f"<Result {self.system.name} by {self.method}: {len(self.t)} samples to t={self.t[-1] if len(self.t) else 0:g} s, "
                f"{'ok' if self.ok else 'FAILED: ' + self.message}>")


def solve(system, t_end=None, *, sample_rate=None, t_out=None, method="auto", x0=None, p=None, u=None,
          rtol=1e-6, atol_scale=1.0, max_steps=0, max_wall=0.0, t0=0.0) -> Result:
    """Integrate ``system`` and sample states and outputs at ``sample_rate`` (default: the model's)."""
    exp = system.info.get("experiment", {})
    if t_out is None:
        t_end = float(exp.get("t_end", 1.0) if t_end is None else t_end)
        fs = float(exp.get("sample_rate", 1e4) if sample_rate is None else sample_rate)
        if not (math.isfinite(t_end) and t_end > t0):
            raise ValueError(f"t_end = {t_end!r}: must be a finite time after t0 = {t0}")
        if not (math.isfinite(fs) and fs > 0):
            raise ValueError(f"sample_rate = {fs!r}: must be positive")
        n = int(round((t_end - t0) * fs))
        t_out = t0 + np.arange(n + 1) / fs
    t_out = np.asarray(t_out, dtype=float)
    if t_out.ndim != 1 or len(t_out) < 1 or np.any(np.diff(t_out) <= 0):
        raise ValueError("t_out must be a non-empty, strictly increasing 1-D array")
    if method == "auto":
        method = default_method(system)
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; available: {', '.join(available_methods())}")
    p = system.p0 if p is None else np.asarray(p, dtype=float)
    x0 = system.x0 if x0 is None else np.asarray(x0, dtype=float)
    u = system.u0 if u is None else np.asarray(u, dtype=float)
    for name, arr in (("x0", x0), ("p", p), ("u", u)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains non-finite values")
    wall = time.perf_counter()
    raw = METHODS[method].run(system, t_out, x0, p, u, rtol=rtol, atol=system.atol * atol_scale,
                              max_steps=max_steps, max_wall=max_wall)
    raw.stats.setdefault("wall", time.perf_counter() - wall)
    raw.stats["method"] = method
    res = Result(system, raw, method, p)
    if raw.status != 0:
        state = system.state_names[raw.worst_state] if 0 <= raw.worst_state < system.nx else "?"
        comp = state.split(".")[0]
        raise SolveError(f"{system.name}: solve failed at t = {raw.t_fail:.9g} s ({raw.message}); "
                         f"worst state {state} (component {comp}); {len(res.t)} samples kept", res)
    return res
