"""A model assembled once, below the api: what the runs, the study and the FMU export need of a model.

:class:`AssembledModel` reads a model file (or takes a Model), sets the clutch formulation, assembles
the System, applies a preset and runtime parameters (``System.configure``, the one check of
presets and overrides) and makes the perturbed ensemble starts.  The api's
:class:`gearrattle.Simulation` is the user's façade over the same steps.
:func:`find_model_file` resolves a path or the name of a shipped model.
"""
from __future__ import annotations

import dataclasses
import hashlib
import os
import re
from pathlib import Path

import numpy as np

_MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
#: what may name a shipped model (no path, no suffix)
_BARE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]*")

__all__ = ["AssembledModel", "ModelText", "find_model_file", "perturbed_starts", "relative_angle_states", "set_formulation"]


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


@dataclasses.dataclass(frozen=True)
class ModelText:
    """A model file as the model index (system/numeric.py ``model_entry``) keys it: its ``path``, its
    bytes ``data`` (None: not a plain file, never indexed) and, for a text sent with a sweep case,
    ``inputs`` {path: sha256}, the content every file it reads must have (None: the files are read
    and hashed again).  Plain data, so that a system holding it travels to worker processes."""
    path: str
    data: bytes | None
    inputs: dict | None = None

    @classmethod
    def file(cls, path) -> "ModelText":
        from ..system.numeric import read_file
        return cls(str(path), read_file(path))

    def parse(self):
        """(Model, presets, {path: sha256} of every file read); the text's own file is read again
        only for a file (a sent text is parsed as sent and may read only its ``inputs``)."""
        from ..assembly.model_file import ModelFileError, load_model, parse_model
        from ..components.files import recording_reads
        with recording_reads() as reads:
            model, presets = (load_model(Path(self.path)) if self.inputs is None else
                              parse_model(self.data.decode("utf-8"), self.path))
        for path, sha in reads.items():
            if self.inputs is not None and path not in self.inputs:
                raise ModelFileError(f"{self.path}: reads {path}, which is not part of the case identity")
            if self.inputs is not None and sha != self.inputs[path]:
                raise ModelFileError(f"{path}: changed since the sweep started (content hash differs); rerun the sweep")
        return model, presets, dict(reads)

    def indexable(self, reads: dict) -> bool:
        """The parse that gave ``reads`` saw this text (a file may change between two reads)."""
        if self.data is None:
            return False
        return self.inputs is not None or reads.get(os.path.realpath(self.path)) == hashlib.sha256(self.data).hexdigest()


class AssembledModel:
    """A model with its parameters, assembled.  ``model``: a Model (with its ``presets``), a model
    file or a shipped model's name, or a :class:`ModelText`.  A given Model is changed by
    ``formulation``.  ``numeric``: the system in its numeric form (assembly.assemble_numeric), and for
    a model file whose numeric form the cache holds, a warm start: ``system`` is then read from the
    cache without sympy or any model code, ``model`` is read on first use and the symbolic System is
    assembled only when something needs it.  False: the symbolic System (what code generation and
    model surgery work on).  The api's :class:`gearrattle.Simulation` is this with a Result."""

    def __init__(self, model, *, preset: str | None = None, parameters: dict | None = None,
                 formulation: str | None = None, energy: bool = False, presets: dict | None = None,
                 numeric: bool = True):
        self.presets = dict(presets or {})
        self.preset = preset
        self._formulation, self._energy = formulation, energy
        self._text, self._model = None, None
        if isinstance(model, (str, os.PathLike)):
            model = ModelText.file(find_model_file(model))
        if isinstance(model, ModelText):
            self._text = model
            if numeric and self._warm_start(preset, parameters):
                return
            model, self.presets, reads = model.parse()
        if formulation is not None:
            set_formulation(model, formulation)
        self._model = model
        self._assemble(numeric)
        if self._text is not None and numeric:
            self._remember(reads)           # first: a later start with a mistyped value is warm too
        self._set_parameters(preset, parameters)

    @property
    def model(self):
        """The declared Model (read on first use after a warm start)."""
        if self._model is None:
            model, _, _ = self._text.parse()
            if self._formulation is not None:
                set_formulation(model, self._formulation)
            self._model = model
        return self._model

    @model.setter
    def model(self, value):
        self._model = value

    @property
    def source(self) -> str:
        """What messages name: the model file, else the Model's source or name."""
        if self._text is not None:
            return self._text.path
        return self._model.source or self._model.name

    # --- warm: the cached numeric form, no model code --------------------------------------------
    def _warm_start(self, preset, parameters) -> bool:
        """Start from the cache when it holds this model text (the checks are the cold start's: the
        same parameter table, the same messages)."""
        from ..system.numeric import NumericSystem, model_entry
        if self._text.data is None:
            return False
        entry = model_entry(self._text.path, self._formulation, self._energy, data=self._text.data,
                            inputs=self._text.inputs)
        system = None if entry is None else NumericSystem.load(entry["structure_key"], self._assemble_symbolic)
        if system is None:
            return False
        self.presets, self.system = entry["presets"], system
        self._set_parameters(preset, parameters)
        return True

    def _assemble_symbolic(self):
        from ..assembly import assemble
        return assemble(self.model, energy=self._energy)

    # --- cold: read, assemble (or take the numeric form by structure key) ------------------------
    def _assemble(self, numeric: bool) -> None:
        from ..assembly.assembler import assemble, assemble_numeric
        self.system = (assemble_numeric if numeric else assemble)(self._model, energy=self._energy)

    def _remember(self, reads: dict) -> None:
        """Index this model text's numeric form for the next start (if the parse saw this text)."""
        from ..system.numeric import NumericSystem, store_model_entry
        if isinstance(self.system, NumericSystem) and self._text.indexable(reads):
            store_model_entry(self._text.path, self._formulation, self._energy, data=self._text.data,
                              structure_key=self.system.structure_key, model_name=self._model.name,
                              presets=self.presets, reads=reads)

    def _set_parameters(self, preset, parameters) -> None:
        self.overrides = self.system.checked_overrides(preset, parameters, presets=self.presets, source=self.source)
        self.p = self.system.parameter_vector(self.overrides)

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
