"""Linear analysis about an operating point, from the system's own Jacobian (no second model).

The operating point is the run's start state (idle speed, the meshes on their drive flanks) with

- each mesh (the model's ``analysis.meshes``) held in contact just beyond the backlash on the drive
  flank (``contact="drive"``: its stiffness acts) or in the middle of the backlash (``"open"``: only
  the oil squeeze acts);
- each stick/slip friction element slipping (its torque a constant: it adds no stiffness) and, with
  ``stage=2``, a staged clutch twisted just beyond its transition angle ``phi`` on the drive side.

The mesh stiffness varies with the pinion angle, so the Jacobian is averaged over the root bodies
turned through :data:`REVOLUTIONS` revolutions (:data:`ANGLE_SAMPLES` angles): the mean mesh stiffness.
Only the mechanical states (angles and speeds) enter; the energy quadratures are left out.
Eigenvalues ``lambda`` in complex pairs are the modes: natural frequency ``|lambda| / 2 pi``,
damping ratio ``-Re(lambda) / |lambda|``.  Real eigenvalues are rigid-body (``|lambda|`` below
:data:`RIGID_TOL` times the largest) or overdamped/first-order motions; both are left out of the
modes and listed in ``real_eigenvalues``.  :func:`campbell` repeats this over engine speeds.

Under the smooth clutch law a hysteresis H > 0 linearises at zero slip speed into a damper of
(2/pi) sigma H/2 that locks the clutch (its mode becomes overdamped); the stick/slip law (a constant
friction torque while slipping) keeps the spring's mode.  The stage is chosen, not found: a loaded
driveline whose static twist lies beyond ``phi`` needs ``stage=2``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..components.errors import UserError

#: root-body angles the Jacobian is averaged over: ANGLE_SAMPLES angles spread over REVOLUTIONS turns
ANGLE_SAMPLES = 720
REVOLUTIONS = 4
#: relative depth beyond the flank (of b) or the stage angle (of phi) that selects the branch
BEYOND = 1e-6
#: |lambda| below RIGID_TOL * max|lambda| (or 1e-9 1/s) counts as a rigid-body eigenvalue
RIGID_TOL = 1e-9
#: |Im lambda| below OSC_TOL * |lambda| counts as real
OSC_TOL = 1e-9
CONTACTS = ("drive", "open")


@dataclass
class Mode:
    """One vibration mode: frequency [Hz], damping ratio [1], its eigenvalue [1/s] and its shape
    over the angle states, named by the component that owns each (largest |entry| = 1)."""
    frequency_hz: float
    damping_ratio: float
    eigenvalue: complex
    shape: dict[str, float]

    @property
    def damped_frequency_hz(self) -> float:
        return abs(self.eigenvalue.imag) / (2 * math.pi)


@dataclass
class LinearModes:
    """The modes of a linearisation (ascending frequency) and what was linearised about."""
    model: str
    contact: str
    stage: int
    modes: list[Mode]
    real_eigenvalues: list[float]
    x: np.ndarray = field(repr=False)
    A: np.ndarray = field(repr=False)

    @property
    def frequencies_hz(self) -> list[float]:
        return [m.frequency_hz for m in self.modes]

    @property
    def damping_ratios(self) -> list[float]:
        return [m.damping_ratio for m in self.modes]

    def to_json(self) -> dict:
        return {"model": self.model, "contact": self.contact, "clutch_stage": self.stage,
                "frequencies_hz": self.frequencies_hz, "damping_ratios": self.damping_ratios,
                "shapes": [m.shape for m in self.modes], "real_eigenvalues": self.real_eigenvalues}

    def table(self) -> str:
        """One line per mode: frequency, damping ratio and the components that move most."""
        lines = [f"{self.model}: linear modes, meshes {self.contact}, clutch stage {self.stage}",
                 f"{'mode':>4}  {'f [Hz]':>10}  {'zeta [1]':>10}  dominant components (shape)"]
        for k, m in enumerate(self.modes, 1):
            top = sorted(m.shape.items(), key=lambda kv: -abs(kv[1]))[:3]
            lines.append(f"{k:>4}  {m.frequency_hz:>10.4g}  {m.damping_ratio:>10.3g}  "
                         + ", ".join(f"{n} {v:+.2f}" for n, v in top))
        n_rigid = sum(1 for v in self.real_eigenvalues if v == 0.0)
        lines.append(f"left out: {n_rigid} rigid-body, {len(self.real_eigenvalues) - n_rigid} real "
                     f"(overdamped) eigenvalues")
        return "\n".join(lines)


def _state(system, owner: str, kind: str) -> int | None:
    return next((i for i, r in enumerate(system.state_roles) if tuple(r) == (owner, kind)), None)


def _param(system, p, name: str) -> float:
    return float(p[system.index("param", name)])


def meshes_of(system) -> list[str]:
    """The meshes the model declares (its ``analysis.meshes``)."""
    return list(system.info.get("analysis", {}).get("meshes", []))


def operating_point(system, p=None, *, contact: str = "drive", stage: int = 1, mean_speed: bool = False) -> np.ndarray:
    """The start state for ``p`` with the meshes held on the drive flank or open and the staged
    clutches (friction elements with a transition angle ``phi``) in ``stage`` 1 or 2; ``mean_speed``:
    every body at the reference speed ``w0`` times its ratio (the start's periodic speed offset dropped)."""
    if contact not in CONTACTS:
        raise UserError(f"contact {contact!r}: choose one of {', '.join(CONTACTS)}")
    if stage not in (1, 2):
        raise UserError(f"clutch stage {stage!r}: choose 1 or 2")
    p = system.p0 if p is None else np.asarray(p, dtype=float)
    x = np.array(system.start_state(p), dtype=float)
    if mean_speed:
        x[system.n_dof:2 * system.n_dof] = 0.0
    for mesh in meshes_of(system):
        i = _state(system, mesh, "phi_rel")
        if i is None:
            raise UserError(f"{system.name}: analysis mesh {mesh!r} has no relative angle state")
        b, r_s = _param(system, p, f"{mesh}.b"), _param(system, p, f"{mesh}.r_S")
        x[i] = -(b / r_s) * (1 + BEYOND) if contact == "drive" else 0.0   # s = -b: drive flank
        x[system.n_dof + i] = 0.0
    staged = [n for n in system.mode_names if f"{n}.phi" in system.param_names]
    if stage == 2 and not staged:
        raise UserError(f"{system.name}: no staged clutch (a friction element with a transition angle phi)")
    for name in staged:
        i = _state(system, name, "phi_rel")
        phi = _param(system, p, f"{name}.phi")
        x[i] = 0.0 if stage == 1 else -phi * (1 + BEYOND)    # theta = -phi_rel > phi: drive side
    return x


def jacobian(system, p=None, x=None, *, samples: int = ANGLE_SAMPLES, revolutions: int = REVOLUTIONS):
    """The mechanical block of the Jacobian at ``x``, averaged over the root bodies' angles (the
    frictions slipping).  A NumericSystem hands this to its symbolic form."""
    p = system.p0 if p is None else np.asarray(p, dtype=float)
    x = system.start_state(p) if x is None else np.asarray(x, dtype=float)
    n = 2 * system.n_dof
    roots = [i for i in (_state(system, r, "dphi") for r in system.info.get("roots", [])) if i is not None]
    angles = np.arange(samples) * (2 * math.pi * revolutions / samples) if roots else [0.0]
    mode = [1] * system.nm
    A = np.zeros((n, n))
    for a in angles:
        xa = x.copy()
        xa[roots] += a
        A += system.jac(0.0, xa, p, None, mode)[:n, :n]
    A /= len(angles)
    if not np.all(np.isfinite(A)):
        raise UserError(f"{system.name}: the Jacobian at the operating point is not finite")
    return A


def modes_of_matrix(A, names) -> tuple[list[Mode], list[float]]:
    """Modes of x' = A x with x = [angles, speeds] (``names`` the owners of the angle states):
    the complex pairs as Modes by ascending frequency, and the real eigenvalues (0.0 for rigid)."""
    lam, vec = np.linalg.eig(A)
    scale = max(float(np.max(np.abs(lam))), 1.0) if len(lam) else 1.0
    n_pos = len(names)
    modes, real = [], []
    for k, l in enumerate(lam):
        mag = float(abs(l))
        if mag <= max(RIGID_TOL * scale, 1e-9):
            real.append(0.0)
        elif abs(l.imag) <= OSC_TOL * mag:
            real.append(float(l.real))
        elif l.imag > 0:                                   # one of each conjugate pair
            modes.append(Mode(float(mag / (2 * math.pi)), float(-l.real / mag), complex(l),
                              _shape(vec[:n_pos, k], names)))
    modes.sort(key=lambda m: m.frequency_hz)
    return modes, sorted(real)


def _shape(v, names) -> dict[str, float]:
    """The angle part of an eigenvector as real numbers, largest |entry| = +1."""
    j = int(np.argmax(np.abs(v)))
    v = (v / v[j]).real if abs(v[j]) > 0 else v.real
    return {n: float(c) for n, c in zip(names, v)}


def linear_modes(system, p=None, *, contact: str = "drive", stage: int = 1) -> LinearModes:
    """Natural frequencies, damping ratios and mode shapes of ``system`` about its operating point
    (:func:`operating_point`)."""
    p = system.p0 if p is None else np.asarray(p, dtype=float)
    x = operating_point(system, p, contact=contact, stage=stage)
    A = jacobian(system, p, x)
    names = [r[0] for r in system.state_roles[:system.n_dof]]
    modes, real = modes_of_matrix(A, names)
    return LinearModes(system.name, contact, stage, modes, real, x, A)


# ----------------------------------------------------------------------------------------------
# Campbell diagram: the modes against engine speed, the engine orders crossing them

#: the engine orders of a four-stroke four-cylinder engine drawn by default (firing order 2 and harmonics)
ENGINE_ORDERS = (2, 4, 6)
#: the most speeds one Campbell diagram linearises at
MAX_SPEEDS = 1000


@dataclass
class Campbell:
    """Natural frequencies [Hz] per engine speed [rev/min] (rows; NaN where a speed has fewer modes)
    and where each engine order (f = order * speed / 60) crosses each mode."""
    model: str
    speeds_rpm: np.ndarray
    frequencies_hz: np.ndarray
    orders: tuple
    crossings: list[dict]

    def to_json(self) -> dict:
        rows = [[None if not math.isfinite(f) else float(f) for f in row] for row in self.frequencies_hz]
        return {"model": self.model, "speeds_rpm": [float(v) for v in self.speeds_rpm], "frequencies_hz": rows,
                "orders": list(self.orders), "crossings": self.crossings}


def order_crossings(speeds_rpm, frequencies_hz, orders) -> list[dict]:
    """Where f = order * speed / 60 meets each mode's frequency line (linear between the speeds):
    [{"order", "mode" (1-based, ascending), "speed_rpm", "frequency_hz"}] by speed."""
    n = np.asarray(speeds_rpm, dtype=float)
    F = np.asarray(frequencies_hz, dtype=float).reshape(len(n), -1)
    out = []
    for order in orders:
        for k in range(F.shape[1]):
            g = F[:, k] - order * n / 60.0
            for i in range(len(n) - 1):
                if not (np.isfinite(g[i]) and np.isfinite(g[i + 1])) or g[i] * g[i + 1] > 0 or g[i + 1] == 0:
                    continue
                w = g[i] / (g[i] - g[i + 1]) if g[i] != g[i + 1] else 0.0
                speed = float(n[i] + w * (n[i + 1] - n[i]))
                out.append({"order": order, "mode": k + 1, "speed_rpm": speed, "frequency_hz": order * speed / 60.0})
    return sorted(out, key=lambda c: c["speed_rpm"])


def campbell(system, p=None, speeds_rpm=None, *, orders=ENGINE_ORDERS, contact: str = "drive",
             stage: int = 1) -> Campbell:
    """The modes of :func:`linear_modes` at each engine speed (the reference speed ``w0``, every body
    at its mean speed) and the engine orders' crossings."""
    speeds = np.asarray(speeds_rpm, dtype=float).ravel()
    if not 2 <= speeds.size <= MAX_SPEEDS or not np.all(np.isfinite(speeds)) or np.any(speeds <= 0) \
            or np.any(np.diff(speeds) <= 0):
        raise UserError(f"campbell: give 2 to {MAX_SPEEDS} increasing positive speeds")
    if not orders or any(not (isinstance(o, (int, float)) and math.isfinite(o) and o > 0) for o in orders):
        raise UserError(f"campbell: engine orders must be positive numbers, got {orders!r}")
    if "w0" not in system.param_names:
        raise UserError(f"{system.name}: no reference speed w0 to vary")
    p = system.p0 if p is None else np.asarray(p, dtype=float)
    names = [r[0] for r in system.state_roles[:system.n_dof]]
    rows = []
    for n in speeds:
        pn = system.parameter_vector({"w0": n * math.pi / 30.0}, base=p)
        x = operating_point(system, pn, contact=contact, stage=stage, mean_speed=True)
        rows.append([m.frequency_hz for m in modes_of_matrix(jacobian(system, pn, x), names)[0]])
    width = max(map(len, rows))
    F = np.full((len(speeds), width), np.nan)
    for i, r in enumerate(rows):
        F[i, :len(r)] = r
    return Campbell(system.name, speeds, F, tuple(orders), order_crossings(speeds, F, orders))
