"""A model assembled once, below the api: what the runs, the study and the FMU export need of a model.

:class:`AssembledModel` reads a model file (or takes a Model), sets the clutch formulation, assembles
the System, applies a preset and runtime parameters (``System.configure``, the one check of
presets and overrides) and makes the perturbed ensemble starts.  The api's
:class:`gearrattle.Simulation` is the user's façade over the same steps.
:func:`find_model_file` resolves a path or the name of a shipped model.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

_MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
#: what may name a shipped model (no path, no suffix)
_BARE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]*")

__all__ = ["AssembledModel", "find_model_file", "perturbed_starts", "relative_angle_states", "set_formulation"]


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
        raise _no_model_file(f"{text}: no such model file")
    try:
        from importlib.resources import files
        shipped = Path(str(files("gearrattle.models").joinpath(f"{text}.toml")))
    except (ModuleNotFoundError, TypeError):
        shipped = _MODELS_DIR / f"{text}.toml"
    if shipped.exists():
        return shipped
    raise _no_model_file(f"{text}: no such model file (nor a shipped model of that name)")


def _no_model_file(message: str) -> Exception:
    from ..assembly.model_file import ModelFileError    # on the error path only: it loads the components
    return ModelFileError(message)


def set_formulation(model, formulation: str) -> None:
    """Give every component with a ``formulation`` parameter (the clutch) this friction law."""
    for c in model.components.values():
        if "formulation" in c.PARAMS:
            c.values["formulation"] = c.PARAMS["formulation"].check(c.name, "formulation", formulation)


def relative_angle_states(system) -> list[int]:
    """State indices of the relative angles, as the assembler declared them
    (``System.state_roles``), never guessed from the spelling of state names."""
    return [i for i, (_, kind) in enumerate(system.state_roles) if kind == "phi_rel"]


def perturbed_starts(system, p, n: int, perturbation: float = 1e-9, seed: int = 0) -> list[np.ndarray]:
    """n start states of ``system`` for the parameter vector ``p``, differing by ~perturbation rad in
    the relative angles (member 0 unperturbed): the starts of every ensemble."""
    rng = np.random.default_rng(seed)
    idx = relative_angle_states(system)
    starts = []
    for k in range(n):
        x0 = system.start_state(p)
        if k:
            x0[idx] += perturbation * rng.uniform(-1, 1, size=len(idx))
        starts.append(x0)
    return starts


class AssembledModel:
    """``model``: a Model (with its ``presets``), a model file or a shipped model's name.  A given
    Model is changed by ``formulation``.  ``numeric``: the system in its numeric form, taken from
    the cache by structure when it is there (assembly.assemble_numeric: no sympy); False: the
    symbolic System (what code generation and model surgery work on)."""

    def __init__(self, model, *, preset: str | None = None, parameters: dict | None = None,
                 formulation: str | None = None, energy: bool = False, presets: dict | None = None,
                 numeric: bool = True):
        from ..assembly import Model
        from ..assembly.assembler import assemble, assemble_numeric
        from ..assembly.model_file import load_model
        self.presets = dict(presets or {})
        if isinstance(model, Model):
            self.model = model
        else:
            self.model, self.presets = load_model(find_model_file(model))
        if formulation is not None:
            set_formulation(self.model, formulation)
        self.system = (assemble_numeric if numeric else assemble)(self.model, energy=energy)
        self.preset = preset
        self.overrides = self.system.checked_overrides(preset, parameters, presets=self.presets, source=self.source)
        self.p = self.system.parameter_vector(self.overrides)

    @classmethod
    def from_numeric(cls, system, presets: dict, source: str) -> "AssembledModel":
        """A model file's system in its numeric form and its presets, as the cache holds them (no
        model code is loaded; ``model`` is None): what a sweep worker needs on a warm start."""
        self = cls.__new__(cls)
        self.model, self.system, self.presets, self._source = None, system, dict(presets), source
        self.preset, self.overrides = None, {}
        self.p = system.parameter_vector({})
        return self

    @property
    def source(self) -> str:
        """What messages name: the model file, else the model's name."""
        return getattr(self, "_source", None) or self.model.source or self.model.name

    def configure(self, preset: str | None = None, parameters: dict | None = None) -> np.ndarray:
        """The parameter vector of a preset with ``parameters`` (SI) on top, checked by ``System.configure``."""
        return self.system.configure(preset, parameters, presets=self.presets, source=self.source)

    def relative_angle_states(self) -> list[int]:
        return relative_angle_states(self.system)

    def perturbed_starts(self, n: int, perturbation: float = 1e-9, seed: int = 0, p=None) -> list[np.ndarray]:
        """:func:`perturbed_starts` for ``p`` (default: this model's parameters)."""
        return perturbed_starts(self.system, self.p if p is None else p, n, perturbation, seed)

    def solve(self, t_end=None, *, x0=None, **kwargs):
        """:func:`gearrattle.solver.solve` with this model's parameters and start (a Solution)."""
        from ..solver import solve
        return solve(self.system, t_end, p=self.p, x0=self.system.start_state(self.p) if x0 is None else x0,
                     **kwargs)
