"""The Simulation façade: model file (or Model) -> system -> solve -> result, in one object.

    sim = Simulation("models/paper_idle.toml", preset="full", parameters={"clutch.H_1": 0.2})
    res = sim.solve(t_end=3.0)
    res.gear_indices()            # {'mesh1': ..., 'mesh2': ...}
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from .analysis.rattle import ensemble_stats
from .assembly import Model, assemble
from .assembly.model_file import ModelFileError, load_model
from .components.base import ParameterError
from .results import Result
from .solver import solve

_MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
#: what may name a shipped model (no path, no suffix)
_BARE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]*")


def find_model_file(name) -> Path:
    """A path, or the bare name of a model shipped with gearrattle (e.g. 'paper_idle').

    Anything with a path separator or a .toml suffix is a path and must exist: a mistyped path
    is an error, never silently a shipped model of the same stem."""
    text = os.fspath(name)
    p = Path(text)
    if p.exists():
        return p
    explicit = os.sep in text or (os.altsep and os.altsep in text) or p.suffix.lower() == ".toml"
    if explicit or not _BARE_NAME.fullmatch(text):
        raise ModelFileError(f"{text}: no such model file")
    try:
        from importlib.resources import files
        shipped = Path(str(files("gearrattle.models").joinpath(f"{text}.toml")))
    except (ModuleNotFoundError, TypeError):
        shipped = _MODELS_DIR / f"{text}.toml"
    if shipped.exists():
        return shipped
    raise ModelFileError(f"{text}: no such model file (nor a shipped model of that name)")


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
        for the parameter vector ``p`` (default: this simulation's)."""
        rng = np.random.default_rng(seed)
        idx = self.relative_angle_states()
        starts = []
        for k in range(n):
            x0 = self.system.start_state(self.p if p is None else p)
            if k:
                x0[idx] += perturbation * rng.uniform(-1, 1, size=len(idx))
            starts.append(x0)
        return starts

    def relative_angle_states(self) -> list[int]:
        """State indices of the relative angles, as the assembler declared them
        (``System.state_roles``), never guessed from the spelling of state names."""
        return [i for i, (_, kind) in enumerate(self.system.state_roles) if kind == "phi_rel"]

    def ensemble(self, n: int = 8, *, perturbation: float = 1e-9, seed: int = 0, t_end=None, **kwargs):
        """G.I. mean and standard error over n runs whose starts differ by ~perturbation (SPEC, Numerics)."""
        gis = {}
        results = []
        for x0 in self.perturbed_starts(n, perturbation, seed):
            res = self.solve(t_end, x0=x0, **kwargs)
            results.append(res)
            for m, g in res.gear_indices().items():
                gis.setdefault(m, []).append(g)
        return {m: ensemble_stats(v) for m, v in gis.items()}, results
