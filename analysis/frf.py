"""Frequency response from the engine excitation to each mesh's relative motion, from the linearisation
of :mod:`gearrattle.analysis.modes` (the same operating point and the same averaged Jacobian ``A``).

The input is the model's one source with engine orders.  A torque source (capability ``periodic``:
HarmonicTorque) adds its ``mean`` to the torque, so the input column ``B`` of ``x' = A x + B u`` is the
change of the system's own right-hand side for a unit change of that mean: the response per N*m.
An imposed motion (capability ``periodic_motion``: PrescribedSpeed) accelerates its body by its
``ramp`` at t = 0, so the same difference gives the response per unit imposed acceleration; times
``i w`` it is the response per rad/s of imposed speed.  Both parameters enter linearly
(:func:`input_column` checks that).  For ``u = u^ e^{i w t}`` the response of a state is
``(i w I - A)^{-1} B u^``; a mesh's line-of-action displacement is ``s = r_S phi_rel`` and its
relative acceleration ``-w^2 s``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..components.errors import UserError
from .modes import jacobian, meshes_of, modes_of_matrix, operating_point

#: the most frequencies one response is evaluated at
MAX_FREQUENCIES = 100_000
#: the linearity check of the input column: two unit steps must agree to this relative tolerance
LINEARITY_RTOL = 1e-6


def _sources_with_orders(model, capability: str, hook: str) -> list[str]:
    """Components declaring ``capability`` whose periodic terms (from ``hook``) have orders."""
    out = []
    for c in model.components.values():
        periodic = getattr(c, hook)() if capability in c.CAPABILITIES else None
        if periodic is not None and periodic[1]:
            out.append(c.name)
    return out


def torque_sources(model) -> list[str]:
    """The model's engine torque sources: components declaring the capability ``periodic`` whose
    periodic torque has orders (a constant-torque source of the same class has none)."""
    return _sources_with_orders(model, "periodic", "periodic_torque")


def motion_sources(model) -> list[str]:
    """The model's imposed periodic motions with orders (capability ``periodic_motion``)."""
    return _sources_with_orders(model, "periodic_motion", "periodic_speed")


#: what each kind of source's input is: (its parameter the input column is taken of, the input's unit)
INPUTS = {"torque": ("mean", "N*m"), "speed": ("ramp", "rad/s")}


def excitation_source(model) -> tuple[str, str]:
    """The one source with engine orders of ``model`` and its kind ("torque" or "speed"); a UserError
    naming the model when there is none or there are several."""
    found = [(n, "torque") for n in torque_sources(model)] + [(n, "speed") for n in motion_sources(model)]
    if len(found) != 1:
        what = "no source with engine orders" if not found else f"several ({', '.join(n for n, _ in found)})"
        raise UserError(f"{model.name}: {what}: the FRF needs exactly one torque source (capability 'periodic') "
                        f"or imposed motion ('periodic_motion') with orders")
    return found[0]


def input_column(system, p, x, source: str, parameter: str = "mean") -> np.ndarray:
    """d(x')/d(<source>.<parameter>) at the state ``x`` and t = 0: the right-hand side's change for a
    unit change of the parameter (mechanical states only)."""
    i = system.index("param", f"{source}.{parameter}")
    n = 2 * system.n_dof
    mode = [1] * system.nm

    def f(dT):
        q = np.array(p, dtype=float)
        q[i] += dT
        return np.asarray(system.rhs(0.0, x, q, None, mode), dtype=float)[:n]
    base = f(0.0)
    col, col2 = f(1.0) - base, (f(2.0) - base) / 2.0
    if not np.allclose(col, col2, rtol=LINEARITY_RTOL, atol=LINEARITY_RTOL * max(np.max(np.abs(col)), 1e-300)):
        raise UserError(f"{system.name}: the right-hand side is not linear in {source}.{parameter}")
    return col


@dataclass
class FrequencyResponse:
    """Response per unit input (complex, at ``frequencies_hz``; ``input_unit`` N*m of torque or rad/s of
    imposed speed): each element's relative angle [rad per unit], and for each mesh (``radius``: its r_S)
    the displacement ``s`` [m per unit] and the relative acceleration [m/s^2 per unit]; the
    linearisation's modes alongside."""
    model: str
    source: str
    input_unit: str
    contact: str
    stage: int
    frequencies_hz: np.ndarray
    relative_angle: dict[str, np.ndarray]
    radius: dict[str, float]
    modes_hz: list[float]
    damping_ratios: list[float] = field(default_factory=list)

    @property
    def displacement(self) -> dict[str, np.ndarray]:
        return {m: self.relative_angle[m] * r for m, r in self.radius.items()}

    @property
    def acceleration(self) -> dict[str, np.ndarray]:
        w2 = (2 * math.pi * self.frequencies_hz) ** 2
        return {m: -w2 * h for m, h in self.displacement.items()}

    def peaks(self, element: str) -> list[float]:
        """Frequencies [Hz] of the local maxima of the response of ``element`` on the evaluated grid."""
        a = np.abs(self.relative_angle[element])
        k = np.flatnonzero((a[1:-1] > a[:-2]) & (a[1:-1] >= a[2:])) + 1
        return [float(self.frequencies_hz[i]) for i in k]

    def to_json(self) -> dict:
        acc = self.acceleration
        return {"model": self.model, "source": self.source, "input_unit": self.input_unit, "contact": self.contact,
                "clutch_stage": self.stage, "frequencies_hz": [float(f) for f in self.frequencies_hz],
                "modes_hz": self.modes_hz, "damping_ratios": self.damping_ratios,
                "meshes": {m: {"s_magnitude": np.abs(h).tolist(), "s_phase_rad": np.angle(h).tolist(),
                               "a_magnitude": np.abs(acc[m]).tolist(),
                               "peaks_hz": self.peaks(m)} for m, h in self.displacement.items()}}


def check_frequencies(freqs_hz) -> np.ndarray:
    f = np.asarray(freqs_hz, dtype=float).ravel()
    if not 1 <= f.size <= MAX_FREQUENCIES or not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise UserError(f"frf: give 1 to {MAX_FREQUENCIES} positive frequencies")
    return f


def default_grid(modes_hz, points: int = 2000) -> np.ndarray:
    """Log-spaced frequencies from a tenth of the lowest mode (at most 1 Hz) to 1.5 times the highest."""
    lo = min(1.0, 0.1 * min(modes_hz)) if modes_hz else 1.0
    hi = 1.5 * max(modes_hz) if modes_hz else 1000.0
    return np.geomspace(lo, hi, points)


def state_response(A, B, freqs_hz) -> np.ndarray:
    """(i w I - A)^{-1} B at each frequency: rows per frequency, columns per state."""
    eye = np.eye(A.shape[0])
    return np.array([np.linalg.solve(2j * math.pi * f * eye - A, B) for f in freqs_hz])


def frequency_response(system, p=None, freqs_hz=None, *, source: str, kind: str = "torque", contact: str = "drive",
                       stage: int = 1, elements=None) -> FrequencyResponse:
    """The response of each mesh (the model's ``analysis.meshes``) and of the relative angle of each
    of ``elements`` (compliant elements with a relative-angle state; default the meshes) to the
    ``kind`` of input (:data:`INPUTS`: "torque" or "speed") of ``source`` about the operating point of
    :func:`gearrattle.analysis.modes.operating_point`, at ``freqs_hz`` (default :func:`default_grid` of
    the modes)."""
    if kind not in INPUTS:
        raise UserError(f"frf: input kind {kind!r}: choose one of {', '.join(INPUTS)}")
    parameter, unit = INPUTS[kind]
    p = system.p0 if p is None else np.asarray(p, dtype=float)
    x = operating_point(system, p, contact=contact, stage=stage)
    A = jacobian(system, p, x)
    B = input_column(system, p, x, source, parameter)
    modes = modes_of_matrix(A, [r[0] for r in system.state_roles[:system.n_dof]])[0]
    f = check_frequencies(default_grid([m.frequency_hz for m in modes]) if freqs_hz is None else freqs_hz)
    X = state_response(A, B, f)
    if kind == "speed":                                    # per unit imposed speed: a = i w times it
        X = X * (2j * math.pi * f)[:, None]
    meshes = meshes_of(system)
    angles = {e: X[:, system.index("state", f"{e}.phi_rel")] for e in dict.fromkeys([*meshes, *(elements or ())])}
    radius = {m: float(p[system.index("param", f"{m}.r_S")]) for m in meshes}
    return FrequencyResponse(system.name, source, unit, contact, stage, f, angles, radius, [m.frequency_hz for m in modes],
                             [m.damping_ratio for m in modes])
