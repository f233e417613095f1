"""The energy budget of a run assembled with ``energy=True`` (gearrattle.assembly.assemble): where the
input work went, component by component, and how well the balance closes.

    stored(t) - stored(0) = input work + parametric work - dissipated energy

``stored`` is the kinetic plus the elastic energy (``total.kinetic_energy``,
``total.potential_energy``).  The parametric work of an element whose potential depends on its
angle (a mesh's stiffness K(phi_P)) is its potential's change minus the work its elastic force
stored, V(t) - V(0) - ``energy.elastic.<name>``: the smooth part 1/2 K' w_P delta^2 (the quadrature
``energy.parametric.<name>``) and the jumps of K where a tooth pair enters or leaves the mesh.  The
residual is the largest imbalance over the run relative to the input work at its end.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..components.errors import UserError

PREFIX_LOSS, PREFIX_ELASTIC, PREFIX_SMOOTH, PREFIX_POTENTIAL = ("energy.loss.", "energy.elastic.",
                                                              "energy.parametric.", "energy.potential.")


@dataclass
class EnergyBudget:
    """Energies at the end of the run [J] and the balance's residual [1] (relative to the input work)."""
    model: str
    t_end: float
    input_work: float
    losses: dict[str, float]
    parametric: dict[str, float]
    parametric_smooth: dict[str, float]
    stored_change: float
    residual: float
    residual_without_parametric: float

    def to_json(self) -> dict:
        return {"energy_residual": self.residual, "energy_residual_without_parametric": self.residual_without_parametric,
                "input_work_J": self.input_work, "losses_J": self.losses, "parametric_work_J": self.parametric,
                "stored_change_J": self.stored_change}


def _named(result, prefix: str) -> dict[str, np.ndarray]:
    return {n[len(prefix):]: np.asarray(result[n], dtype=float) for n in result.names if n.startswith(prefix)}


def energy_budget(result) -> EnergyBudget:
    """The budget of ``result`` (a Result or Solution of a system assembled with ``energy=True``)."""
    if "energy.input_work" not in result.names:
        raise UserError(f"{result.layout.name}: the run has no energy states (simulate with --energy)")
    stored = np.asarray(result["total.kinetic_energy"], dtype=float) + np.asarray(result["total.potential_energy"])
    work = np.asarray(result["energy.input_work"], dtype=float)
    lost = np.asarray(result["energy.dissipated"], dtype=float)
    elastic, potential = _named(result, PREFIX_ELASTIC), _named(result, PREFIX_POTENTIAL)
    parametric = {n: potential[n] - potential[n][0] - elastic[n] for n in elastic}
    total_param = sum(parametric.values()) if parametric else np.zeros_like(work)
    scale = abs(work[-1]) if work[-1] != 0 else 1.0
    gap = (stored - stored[0]) - (work - lost)
    return EnergyBudget(
        result.layout.name, float(result.t[-1]), float(work[-1]),
        {n: float(e[-1]) for n, e in _named(result, PREFIX_LOSS).items()},
        {n: float(e[-1]) for n, e in parametric.items()},
        {n: float(e[-1]) for n, e in _named(result, PREFIX_SMOOTH).items()},
        float(stored[-1] - stored[0]), float(np.max(np.abs(gap - total_param)) / scale),
        float(np.max(np.abs(gap)) / scale))
