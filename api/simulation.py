"""The Simulation façade: model file (or Model) -> system -> solve -> result, in one object.

    sim = Simulation("models/paper_idle.toml", preset="full", parameters={"clutch.H_1": 0.2})
    res = sim.solve(t_end=3.0)
    res.gear_indices()            # {'mesh1': ..., 'mesh2': ...}
"""
from __future__ import annotations

import hashlib
import os

import numpy as np

from .results import Result
from .solver import solve
from .runs.assembled import find_model_file, set_formulation  # also gearrattle.simulation.find_model_file
from .system.numeric import NumericSystem, model_entry, read_file, store_model_entry
from .components.errors import UserError


class Simulation:
    """A model with its parameters, ready to solve.  A model file whose numeric form is cached
    (system/numeric.py) starts without sympy: ``system`` is then a NumericSystem, ``model`` is
    read on first use, and the symbolic System is assembled only when something needs it."""

    def __init__(self, model, *, preset: str | None = None, parameters: dict | None = None,
                 formulation: str | None = None, energy: bool = False, presets: dict | None = None):
        """``model``: a Model (with its ``presets``, e.g. from ``parse_model``), a model file or
        the name of a shipped model."""
        self.presets = dict(presets or {})
        self.preset = preset
        self._formulation, self._energy = formulation, energy
        self._path, self._model, self._reads = None, None, {}
        parameters = dict(parameters or {})
        if isinstance(model, (str, os.PathLike)):
            self._path = find_model_file(model)
            if self._warm_start(preset, parameters):
                return
            self._model, self.presets = self._load()
        else:
            self._model = model
            self._apply_formulation(model)
        self._cold_start(preset, parameters)

    @property
    def model(self):
        """The declared Model (read from the model file on first use after a warm start)."""
        if self._model is None:
            self._model, _ = self._load()
        return self._model

    @model.setter
    def model(self, value):
        self._model = value

    @property
    def source(self) -> str:
        """What messages name: the model file, else the Model's source or name."""
        if self._path is not None:
            return str(self._path)
        return self._model.source or self._model.name

    def configure(self, preset: str | None = None, parameters: dict | None = None) -> np.ndarray:
        """The parameter vector of a preset of this model with ``parameters`` (SI) on top, checked
        (:meth:`gearrattle.system.SystemBase.configure`: one line naming file, component, parameter)."""
        return self.system.configure(preset, parameters, presets=self.presets, source=self.source)

    def _set_parameters(self, preset, parameters) -> None:
        self.overrides = self.system.checked_overrides(preset, parameters, presets=self.presets, source=self.source)
        self.p = self.system.parameter_vector(self.overrides)

    # --- warm: the cached numeric form, no sympy --------------------------------------------------
    def _warm_start(self, preset, parameters) -> bool:
        """Start from the cache when it holds this model file (the checks are the cold start's: the
        same parameter table, the same messages)."""
        entry = model_entry(self._path, self._formulation, self._energy)
        if entry is None:
            return False
        system = NumericSystem.load(entry["structure_key"], self._assemble_symbolic)
        if system is None:
            return False
        self.presets, self.system = entry["presets"], system
        self._set_parameters(preset, parameters)
        return True

    def _assemble_symbolic(self):
        from .assembly import assemble
        return assemble(self.model, energy=self._energy)

    # --- cold: read, assemble (or take the numeric form by structure key) ------------------------
    def _load(self):
        from .assembly.model_file import load_model
        from .components.files import recording_reads
        with recording_reads() as reads:
            model, presets = load_model(self._path)
        self._reads = reads
        self._apply_formulation(model)
        return model, presets

    def _apply_formulation(self, model) -> None:
        if self._formulation is not None:
            set_formulation(model, self._formulation)

    def _cold_start(self, preset, parameters) -> None:
        from .assembly.assembler import assemble_numeric
        self.system = assemble_numeric(self._model, energy=self._energy)
        if self._path is not None and isinstance(self.system, NumericSystem):
            self._remember()            # first: a later start with a mistyped value is warm too
        self._set_parameters(preset, parameters)

    def _remember(self) -> None:
        """Index this model file's numeric form for the next start (if the file is unchanged since
        it was read)."""
        data = read_file(self._path)
        if data is None or self._reads.get(os.path.realpath(self._path)) != hashlib.sha256(data).hexdigest():
            return
        store_model_entry(self._path, self._formulation, self._energy, data=data,
                          structure_key=self.system.structure_key, model_name=self._model.name,
                          presets=self.presets, reads=self._reads)

    def solve(self, t_end=None, *, x0=None, **kwargs) -> Result:
        return Result.of(solve(self.system, t_end, p=self.p,
                               x0=self.system.start_state(self.p) if x0 is None else x0, **kwargs))

    def perturbed_starts(self, n: int, perturbation: float = 1e-9, seed: int = 0, p=None) -> list[np.ndarray]:
        """n start states differing by ~perturbation rad in the relative angles (member 0 unperturbed),
        for the parameter vector ``p`` (default: this simulation's); runs.assembled.perturbed_starts."""
        from .runs.assembled import perturbed_starts
        return perturbed_starts(self.system, self.p if p is None else p, n, perturbation, seed)

    def relative_angle_states(self) -> list[int]:
        """State indices of the relative angles, as the assembler declared them (``System.state_roles``)."""
        from .runs.assembled import relative_angle_states
        return relative_angle_states(self.system)

    def ensemble(self, n: int = 8, *, perturbation: float = 1e-9, seed: int = 0, t_end=None, transient=None,
                 workers: int | None = None, results: str = "all", progress: bool = True, **solve_options):
        """G.I. mean and standard error over n runs whose starts differ by ~perturbation rad
        (member 0 unperturbed; docs/model_notes.md, Numerics), in parallel by default.

        ``workers``: processes (None: the cores this process may use, at most n; 0 or 1: in this
        process).  ``transient``: start of the G.I. window (default the model's).  ``solve_options``
        (method, rtol, atol_scale, sample_rate, max_steps, max_wall) apply to every member; the first
        failing member raises its SolveError.  ``results``: "all" (every member's Result) or "first"
        (member 0's only: the others' histories are not shipped back).  Returns ({mesh:
        EnsembleStats}, [Result]).  Runs through gearrattle.runs.runner.run_ensemble."""
        from .runs.runner import run_ensemble
        if results not in ("all", "first"):
            raise UserError(f"results = {results!r}: must be 'all' or 'first'")
        stats, rows = run_ensemble(self.system, self.p, n, workers=workers, keep=results, progress=progress,
                                   perturbation=perturbation, seed=seed, t_end=t_end,
                                   window=None if transient is None else (transient, None), **solve_options)
        return stats, [Result.of(r["result"]) for r in rows if "result" in r]
