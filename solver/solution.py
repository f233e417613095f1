"""What a solve produces: the sampled states, outputs and modes of one run, addressed by signal name,
and the gear index measured on them.

:class:`Solution` is the solver's product; :class:`gearrattle.results.Result` (one layer up) is the
same object with saving and loading.  A Solution keeps the names, units and analysis metadata it
needs (:class:`Layout`), so a result read back from a file works without the System.

The G.I. metric lives here, below the solver's product that reports it; gearrattle.analysis.rattle
re-exports it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ..components.errors import UnknownNameError, UserError


def _as_1d(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values")
    return a


def rms(x) -> float:
    """Root mean square sqrt(mean(x^2)), the mean included (not subtracted)."""
    a = _as_1d(x, "x")
    return float(np.sqrt(np.mean(a * a)))


def gear_index(rel_acc, flywheel_acc) -> float:
    """Gear index G.I. = rms(d2/dt2 Delta theta) / rms(d2/dt2 theta_f) of the seed paper.

    Both rms values include the mean (plain sqrt(mean(x^2)), nothing removed); over a long
    steady window the mean accelerations are ~0 anyway.  The two histories should be sampled at
    the same instants (the paper: 10 kHz over 1 s after the transient), in rad/s^2.
    """
    ra = _as_1d(rel_acc, "rel_acc")
    fa = _as_1d(flywheel_acc, "flywheel_acc")
    if ra.shape != fa.shape:
        raise ValueError(f"rel_acc and flywheel_acc differ in length ({ra.size} vs {fa.size})")
    den = rms(fa)
    if den == 0.0:
        raise ValueError("flywheel_acc is identically zero; the gear index is undefined")
    return rms(ra) / den


@dataclass(frozen=True)
class Layout:
    """Names and units of a run's columns, and the model metadata its analysis needs."""
    name: str
    state_names: tuple
    state_units: tuple
    output_names: tuple
    output_units: tuple
    param_names: tuple
    mode_names: tuple
    info: dict

    @classmethod
    def of(cls, system) -> Layout:
        return cls(system.name, tuple(system.state_names), tuple(system.state_units),
                   tuple(system.output_names), tuple(system.output_units), tuple(system.param_names),
                   tuple(system.mode_names), system.info)

    def columns(self) -> dict[str, tuple[str, int]]:
        """Unique signal name -> ("x" | "y", column).  An output that repeats a state (phi_rel and
        w_rel of a compliant element are both) is listed once and read from the outputs."""
        cols = {n: ("x", i) for i, n in enumerate(self.state_names)}
        cols.update({n: ("y", j) for j, n in enumerate(self.output_names)})
        return cols


class Solution:
    """Sampled states and outputs of one run, addressable by name (``res["mesh1.s"]``)."""

    def __init__(self, layout: Layout, t, x, y, mode, *, p, stats=None, method: str = "", status: int = 0,
                 message: str = "", system=None):
        self.layout = layout
        self.system = system            # None for a result read from a file
        self.t, self.x, self.y, self.mode = t, x, y, mode
        self.p = p
        self.stats = dict(stats or {})
        self.method = method
        self.status, self.message = status, message
        self._columns = layout.columns()

    @classmethod
    def from_raw(cls, system, raw, method: str, p) -> Solution:
        """The Solution of a method's RawSolution for ``system`` and parameter vector ``p``."""
        return cls(Layout.of(system), raw.t, raw.x, raw.y, raw.mode, p=p, stats=raw.stats, method=method,
                   status=raw.status, message=raw.message, system=system)

    @property
    def ok(self) -> bool:
        return self.status == 0

    @property
    def info(self) -> dict:
        return self.layout.info

    @property
    def names(self) -> list[str]:
        """Every signal name once: the states, then the outputs that are not states."""
        return list(self._columns)

    @property
    def units(self) -> dict[str, str]:
        """Signal name -> its SI unit."""
        lay = self.layout
        out = dict(zip(lay.state_names, lay.state_units))
        out.update(zip(lay.output_names, lay.output_units))
        return {n: out[n] for n in self._columns}

    @property
    def parameters(self) -> dict[str, float]:
        """Parameter name -> the value this run used."""
        return {n: float(v) for n, v in zip(self.layout.param_names, self.p)}

    def __getitem__(self, name) -> np.ndarray:
        where = self._columns.get(name)
        if where is None:
            raise UnknownNameError(f"no signal {name!r}; see Result.names")
        kind, j = where
        return (self.y if kind == "y" else self.x)[:, j]

    def window(self, start=None, stop=None) -> np.ndarray:
        """Boolean mask of samples in [start, stop] (default: after the experiment's transient)."""
        if start is None:             # the model's transient, or the second half of a shorter run
            start = self.info.get("experiment", {}).get("transient", np.inf)
            if start >= self.t[-1]:
                start = self.t[0] + (self.t[-1] - self.t[0]) / 2
        stop = self.t[-1] if stop is None else stop
        return (self.t >= start - 1e-12) & (self.t <= stop + 1e-12)

    def gear_index(self, mesh: str, reference: str | None = None, start=None, stop=None) -> float:
        """G.I. = rms(relative acceleration of the mesh) / rms(acceleration of the reference inertia)."""
        reference = reference or self.info.get("analysis", {}).get("reference")
        if reference is None:
            raise UserError("gear_index needs the reference inertia (model analysis.reference)")
        w = self.window(start, stop)
        return float(gear_index(self[f"{mesh}.a_rel"][w], self[f"{reference}.a"][w]))

    def gear_indices(self, start=None, stop=None) -> dict[str, float]:
        meshes = self.info.get("analysis", {}).get("meshes", [])
        return {m: self.gear_index(m, start=start, stop=stop) for m in meshes}

    def __repr__(self):
        end = self.t[-1] if len(self.t) else 0
        return (f"<{type(self).__name__} {self.layout.name} by {self.method}: {len(self.t)} samples to "
                f"t={end:g} s, {'ok' if self.ok else 'FAILED: ' + self.message}>")
