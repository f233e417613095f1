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
modes and listed in ``real_eigenvalues``.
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


def operating_point(system, p=None, *, contact: str = "drive", stage: int = 1) -> np.ndarray:
    """The start state for ``p`` with the meshes held on the drive flank or open and the staged
    clutches (friction elements with a transition angle ``phi``) in ``stage`` 1 or 2."""
    if contact not in CONTACTS:
        raise UserError(f"contact {contact!r}: choose one of {', '.join(CONTACTS)}")
    if stage not in (1, 2):
        raise UserError(f"clutch stage {stage!r}: choose 1 or 2")
    p = system.p0 if p is None else np.asarray(p, dtype=float)
    x = np.array(system.start_state(p), dtype=float)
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
