"""The Simulation façade: model file (or Model) -> system -> solve -> result, in one object.

    sim = Simulation("models/paper_idle.toml", preset="full", parameters={"clutch.H_1": 0.2})
    res = sim.solve(t_end=3.0)
    res.gear_indices()            # {'mesh1': ..., 'mesh2': ...}
"""
from __future__ import annotations


import numpy as np

from .analysis.rattle import ensemble_stats
from .assembly import Model, assemble
from .assembly.model_file import ModelFileError, load_model
from .components.base import ParameterError
from .results import Result
from .solver import solve
from .study.assembled import find_model_file  # noqa: F401  (also gearrattle.simulation.find_model_file)

class Simulation:
    def __init__(self, model, *, preset: str | None = None, parameters: dict | None = None,
                 formulation: str | None = None, energy: bool = False, presets: dict | None = None):
        """``model``: a Model (with its ``presets``, e.g. from ``parse_model``), a model file or
        the name of a shipped model."""
        self.presets = dict(presets or {})
        if isinstance(model, Model):
            self.model = model
        else:
            self.model, self.presets = load_model(find_model_file(model))
        if formulation is not None:
            clutches = [c for c in self.model.components.values() if "formulation" in c.PARAMS]
            for c in clutches:
                c.values["formulation"] = c.PARAMS["formulation"].check(c.name, "formulation", formulation)
        self.system = assemble(self.model, energy=energy)
        overrides = {}
        if preset is not None:
            if preset not in self.presets:
                raise ModelFileError(f"{self.model.source or self.model.name}: no preset {preset!r} "
                                     f"(available: {', '.join(self.presets) or 'none'})")
            overrides.update(self.presets[preset])
        for k, v in (parameters or {}).items():
            cname, _, par = k.partition(".")
            comp = self.model.components.get(cname)
            if k != "w0" and (comp is None or par not in comp.PARAMS):
                raise ParameterError(f"{self.model.name}: no parameter {k!r}")
            if comp is not None:
                comp.PARAMS[par].check(cname, par, v)
            overrides[k] = v
        self.preset = preset
        self.overrides = overrides
        self.p = self.system.parameter_vector(overrides)

    def solve(self, t_end=None, *, x0=None, **kwargs) -> Result:
        return Result.of(solve(self.system, t_end, p=self.p,
                               x0=self.system.start_state(self.p) if x0 is None else x0, **kwargs))

    def perturbed_starts(self, n: int, perturbation: float = 1e-9, seed: int = 0, p=None) -> list[np.ndarray]:
        """n start states differing by ~perturbation rad in the relative angles (member 0 unperturbed),
        for the parameter vector ``p`` (default: this simulation's); study.assembled.perturbed_starts."""
        from .study.assembled import perturbed_starts
        return perturbed_starts(self.system, self.p if p is None else p, n, perturbation, seed)

    def relative_angle_states(self) -> list[int]:
        """State indices of the relative angles, as the assembler declared them (``System.state_roles``)."""
        from .study.assembled import relative_angle_states
        return relative_angle_states(self.system)

    def ensemble(self, n: int = 8, *, perturbation: float = 1e-9, seed: int = 0, t_end=None, **kwargs):
        """G.I. mean and standard error over n runs whose starts differ by ~perturbation (docs/model_notes.md, Numerics)."""
        gis = {}
        results = []
        for x0 in self.perturbed_starts(n, perturbation, seed):
            res = self.solve(t_end, x0=x0, **kwargs)
            results.append(res)
            for m, g in res.gear_indices().items():
                gis.setdefault(m, []).append(g)
        return {m: ensemble_stats(v) for m, v in gis.items()}, results
