"""The Simulation façade: model file (or Model) -> system -> solve -> result, in one object.

    sim = Simulation("models/paper_idle.toml", preset="full", parameters={"clutch.H_1": 0.2})
    res = sim.solve(t_end=3.0)
    res.gear_indices()            # {'mesh1': ..., 'mesh2': ...}
"""
from __future__ import annotations

from .results import Result as StoredResult
from .runs.assembled import AssembledModel, find_model_file  # also gearrattle.simulation.find_model_file
from .components.errors import UserError


class Result(StoredResult):
    """A run's signals by name (:class:`gearrattle.results.Result`: saving, loading) that also draws
    itself; ``gearrattle.Result``.  The results layer draws nothing (analysis sits above it), so the
    method lives here, at the top."""

    def plot(self, signals=None, path=None):
        """One panel per signal over time, units on the axes, each mesh's flanks at ±b
        (:func:`gearrattle.analysis.plots.plot_result`); written to ``path`` when given; the figure."""
        from .analysis.plots import plot_result
        return plot_result(self, signals, path)


class Simulation(AssembledModel):
    """A model with its parameters, ready to solve: :class:`gearrattle.runs.assembled.AssembledModel`
    (a model file whose numeric form is cached starts without sympy: ``system`` is then a
    NumericSystem, ``model`` is read on first use, and the symbolic System is assembled only when
    something needs it) whose runs are :class:`~gearrattle.results.Result` objects.

    ``model``: a Model (with its ``presets``, e.g. from ``parse_model``), a model file or the name of
    a shipped model."""

    def __init__(self, model, *, preset: str | None = None, parameters: dict | None = None,
                 formulation: str | None = None, energy: bool = False, presets: dict | None = None):
        super().__init__(model, preset=preset, parameters=dict(parameters or {}), formulation=formulation,
                         energy=energy, presets=presets)

    def solve(self, t_end=None, *, x0=None, **kwargs) -> Result:
        """:func:`gearrattle.solver.solve` with this model's parameters and start, as a Result."""
        return Result.of(super().solve(t_end, x0=x0, **kwargs))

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
