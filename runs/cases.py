"""The sweep case function of the driveline models: ``run_case(case, spec) -> dict``.

:func:`run_case` is the default case function of ``gearrattle sweep``
(:data:`gearrattle.runs.case_fn.DEFAULT_CASE_FN`).  For one case it

1. takes the :class:`~gearrattle.runs.assembled.AssembledModel` of the sweep's model and clutch
   formulation from the per-process cache of the case runner (:func:`gearrattle.runs.runner.cached`;
   assembled on first use in the worker, the compiled C is cached on disk), so a persistent worker
   (Dask, or the pool of ``gearrattle reproduce``) assembles once;
2. applies the sweep's ``preset`` and then the case's parameters (``"clutch.H_1"``, ``"mesh1.mu"``,
   ``"w0"`` ...: runtime parameters in SI, checked by ``System.configure`` like
   ``Simulation(parameters=...)``; structural parameters are refused because they change the equations);
3. runs ``options.ensemble`` members (default 1) through the one member runner
   (:func:`gearrattle.runs.runner.run_member`) from starts perturbed by ``options.perturbation``
   (default 1e-9 rad in the mesh relative angles; run 0 is the unperturbed start; the same starts
   as :meth:`Simulation.ensemble`) to ``options.t_end``;
4. returns finite scalars (the sweep keeps them) and, when asked, arrays (stored by
   ``gearrattle sweep --histories``).

Options (``[options]`` of the sweep file; all optional)::

    t_end = 3.0            # s, default the model's experiment.t_end
    transient = 2.0        # s, start of the analysis window [transient, t_end]; default the model's
    ensemble = 1           # perturbed runs per case
    perturbation = 1e-9    # rad
    seed = 0               # of the perturbations
    formulation = "stickslip"   # clutch law, default the model file's
    method = "auto"        # solver method
    rtol = 1e-6
    atol_scale = 1.0
    sample_rate = 1e4      # Hz, default the model's
    max_wall = 0.0         # s per run (0: the solver's default); never more than is left of the
                           # sweep's case timeout
    output_grid = "full"   # "full": samples from t = 0 at sample_rate (what Simulation.solve does);
                           # "window": only t = 0 and the analysis window (the transient's steps
                           # are then not clipped to a sample grid: ~3-5 % fewer steps)
    impact_oversample = 1  # sample the window at sample_rate * n for the impacts; the G.I.,
                           # histories and PSD use every n-th sample (the sample_rate grid)
    histories = ["mesh1.s"]  # signals of run 0 over the window, returned as arrays (float32)
    details = false        # per-run G.I., impact speeds and ensemble-mean PSD as arrays
    psd_fmax = 1000.0      # Hz, highest PSD bin returned with details
    psd_bands = [25.0, 50.0]   # Hz: share of the power of <m>.s within +-psd_band_width Hz
    psd_band_width = 2.0       #   of each (per run, then mean and s.e.); default none

Scalar outputs (``<m>`` every mesh of the model's ``[analysis] meshes``, ``<f>`` = ``drive`` | ``coast``;
"mean" = mean over the ensemble, ``_sem`` = its standard error, present only with ``ensemble >= 2``)::

    gi_<m>, gi_<m>_sem                     G.I. = rms(mesh relative acceleration)/rms(reference acc.)
    impact_rate_<m>_<f>, ..._sem           contact entries on flank f per second of window
    impact_rate_<m>, ..._sem               both flanks
    rattle_power_<m>_<f>, ..._sem          impact energy per second on flank f, W
    rattle_power_<m>, ..._sem              both flanks, W
    impact_energy_<m>_<f>                  mean energy of one impact (0 without impacts), J
    psd_share_<m>_<F>hz, ..._sem           share of the window's power of <m>.s (mean removed) within
                                           F +- psd_band_width Hz, for each F of psd_bands
    n_runs, t_end, window                  what was computed (window = its length, s)
    solver_steps, solver_rejected, solver_rhs, solver_events, solver_mode_switches   per run (mean)
    solve_time                             s in the solver, all runs
    solve_cpu                              CPU s of the solves, all runs (what a sweep's efficiency counts)
    wall_time                              s in run_case (assembly on a cache miss included)
    cpu_time                               CPU s of this process in run_case (less inflated than
                                           wall_time on a shared machine)
    build_time                             s spent assembling the Simulation (0 on a cache hit)

Impacts (:func:`gearrattle.analysis.rattle.impacts`) are counted on ``<m>.s`` and ``<m>.s_dot``
sampled at ``sample_rate * impact_oversample``, with the mesh's half backlash ``b`` taken from the case's parameter
vector, and carry the energy ``1/2 m_eq v^2`` with the equivalent mass

    m_eq = J_wheel / r_S^2,

``J_wheel`` the inertia of the body on the mesh's wheel side (``flange_b``) and ``r_S`` the wheel's
base radius.  This is the kinetic energy of the idling wheel's relative motion at the instant of
contact, i.e. the impact against a pinion held by the rest of the driveline.  The two-body reduced
mass ``1/(r_P^2/J_P + r_S^2/J_S)`` would need to know how much of the driveline takes part in an
impact (the pinion sits on a stiff shaft with the other pinion and, through a soft clutch stage,
the flywheel), which differs per flank and clutch stage; ``J_S/r_S^2`` is its upper limit and the
same for every case, so rattle powers are comparable across a sweep.  Without such a body (a model
with the wheel elsewhere) only the rates are returned.

Array outputs (only with ``histories`` / ``details``; kept by ``gearrattle sweep --histories``):
``t`` (window sample times of run 0), each signal of ``histories`` over the window (float32),
``gi_runs.<m>`` (G.I. of every run), ``impact_v.<m>.<f>`` (approach speeds of every impact of every
run, m/s), ``psd.f`` and ``psd.<m>`` (mean over the runs of the Welch PSD of ``<m>.s`` over the
window, m^2/Hz, up to ``psd_fmax`` = 1000 Hz).

Sampling and impacts (measured on paper_idle, (H_1, H_2) = (0, 0), 6 runs of 3 s each): a tooth
contact lasts some 60 µs (mesh stiffness ~2.8e8 N/m), shorter than the paper's 10 kHz sample
interval.  At 10 kHz the interpolated entry speed is mostly a speed already inside the contact, and
short contacts fall between samples: the rattle power comes out 3-6x too low and pair 2's impact
rate ~30 % low.  At 100 kHz (``impact_oversample = 10``) rates and powers agree with 200 kHz within
the ensemble spread (starved: 1.27 ± 0.11 vs 1.38 ± 0.14 W pair 1, 2.92 ± 0.30 vs 3.35 ± 0.24 W
pair 2; full: 0.735 ± 0.035 vs 0.735 ± 0.076 W, 1.69 ± 0.08 vs 1.78 ± 0.21 W); 50 kHz is still 20 %
low under full lubrication.  With ``output_grid = "window"`` that costs ~20 % more solver steps
than the plain 10 kHz run.  The default (1) keeps run_case identical to ``Simulation.ensemble``.
"""
from __future__ import annotations

import hashlib
import math
import time
from typing import Any

import numpy as np

from ..components.errors import UserError
from .runner import FLANKS, cached, equivalent_mass, load_library, output_samples, run_member

__all__ = ["run_case", "OPTION_DEFAULTS", "equivalent_mass", "simulation_for", "verified_model"]

#: The options ``run_case`` understands and their defaults (None: the model's own value).
OPTION_DEFAULTS: dict[str, Any] = {
    "t_end": None,
    "transient": None,
    "ensemble": 1,
    "perturbation": 1e-9,
    "seed": 0,
    "formulation": None,
    "method": "auto",
    "rtol": 1e-6,
    "atol_scale": 1.0,
    "sample_rate": None,
    "max_wall": 0.0,
    "output_grid": "full",
    "impact_oversample": 1,
    "histories": [],
    "details": False,
    "psd_fmax": 1000.0,
    "psd_bands": [],
    "psd_band_width": 2.0,
}



# ---------------------------------------------------------------------------------------------
# Simulation cache and parameters
# ---------------------------------------------------------------------------------------------
def simulation_for(spec, formulation: str | None = None):
    """The AssembledModel of the sweep's model (no preset, no overrides) from this process's cache
    (:func:`gearrattle.runs.runner.cached`, keyed by the model text's hash, its inputs and the
    formulation) and the seconds spent assembling it now (0 on a hit).  A worker starts warm (no
    model code, no sympy) when the on-disk cache has indexed this text with these inputs."""
    def build():
        from .assembled import AssembledModel
        sim = AssembledModel(sweep_model_text(spec), formulation=formulation)
        load_library(sim.system)
        return sim
    return cached(("sweep model", spec.model_sha256, tuple(getattr(spec, "inputs", ())), formulation), build)


def sweep_model_text(spec):
    """The sweep's model as the text the spec carries (what the case id was computed from; a Dask
    worker on another host need not see the file), checked against its hash.  Relative references
    resolve beside ``spec.model``, and every file the model reads must have the content recorded in
    ``spec.inputs``: nothing is read from a temporary path, and a file changed since the sweep
    started fails the case instead of being recorded under the old id."""
    from .assembled import ModelText
    data = spec.model_text.encode("utf-8")
    if hashlib.sha256(data).hexdigest() != spec.model_sha256:
        from ..assembly.model_file import ModelFileError
        raise ModelFileError(f"{spec.model}: the model text sent with the case does not match its hash")
    return ModelText(str(spec.model), data, {path: sha for _, path, sha in getattr(spec, "inputs", ())})


def verified_model(spec):
    """(Model, presets) of the sweep's model read from :func:`sweep_model_text`."""
    model, presets, _ = sweep_model_text(spec).parse()
    return model, presets


# ---------------------------------------------------------------------------------------------
# The case function
# ---------------------------------------------------------------------------------------------
def _options(spec) -> dict:
    opts = dict(OPTION_DEFAULTS)
    raw = dict(spec.options or {})
    where = f"{spec.path.name if getattr(spec, 'path', None) else 'sweep'}: options"
    unknown = sorted(set(raw) - set(OPTION_DEFAULTS))
    if unknown:
        raise UserError(f"{where}.{unknown[0]}: unknown option of run_case (known: {', '.join(OPTION_DEFAULTS)})")
    opts.update(raw)
    n = opts["ensemble"]
    if isinstance(n, bool) or not isinstance(n, (int, float)) or n != int(n) or int(n) < 1:
        raise UserError(f"{where}.ensemble = {n!r}: must be a positive integer")
    opts["ensemble"] = int(n)
    for k in ("t_end", "transient", "sample_rate"):
        v = opts[k]
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0):
            raise UserError(f"{where}.{k} = {v!r}: must be a non-negative number")
    if not isinstance(opts["histories"], (list, tuple)) or not all(isinstance(s, str) for s in opts["histories"]):
        raise UserError(f"{where}.histories: must be a list of signal names")
    bands = opts["psd_bands"]
    if not isinstance(bands, (list, tuple)) or not all(
            isinstance(f, (int, float)) and not isinstance(f, bool) and math.isfinite(f) and f > 0 for f in bands):
        raise UserError(f"{where}.psd_bands: must be a list of positive frequencies in Hz")
    return opts


def _run_budget(spec, opts, t_start: float, span: float, n_samples: int) -> float:
    """max_wall of the next run: options.max_wall (0: the solver's default budget), and never beyond
    what is left of the sweep's case timeout (``spec.case_timeout``), so that the solver stops by
    itself before the sweep has to stop the worker."""
    from ..solver.base import default_budgets

    budget = float(opts["max_wall"]) or default_budgets(span, n_samples)[1]
    timeout = getattr(spec, "case_timeout", None)
    if timeout:
        left = float(timeout) - (time.perf_counter() - t_start)
        if left <= 0:
            raise TimeoutError(f"the case timeout of {float(timeout):g} s is used up")
        budget = min(budget, left)
    return budget


def _check_wanted(spec, opts) -> None:
    if opts["ensemble"] < 2:
        for name in spec.outputs or ():
            if name.endswith("_sem"):
                raise UserError(f"output {name!r} needs options.ensemble >= 2 (a single run has no standard error)")


def run_case(case: dict, spec) -> dict:
    """Run one sweep case (see the module docstring for the options and outputs): its members go
    through the one member runner, :func:`gearrattle.runs.runner.run_member`."""
    t_start = time.perf_counter()
    cpu_start = time.process_time()
    opts = _options(spec)
    _check_wanted(spec, opts)
    sim, build_time = simulation_for(spec, opts["formulation"])
    system = sim.system
    p = sim.configure(spec.preset, case.get("params"))
    member, meshes = _member_options(sim, opts)
    m_eq = {m: equivalent_mass(system, p, m) for m in meshes}
    n_samples = output_samples(system, member)
    n = opts["ensemble"]
    runs = []
    for k in range(n):
        budget = _run_budget(spec, opts, t_start, member["t_end"], n_samples)
        runs.append(run_member(system, p, {**member, "member": k, "max_wall": budget,
                                           "histories": opts["histories"] if k == 0 else []}, m_eq=m_eq))
    out = _outputs(runs, meshes, m_eq, opts, member["t_end"])
    out["build_time"] = build_time
    out["wall_time"] = time.perf_counter() - t_start
    out["cpu_time"] = time.process_time() - cpu_start
    return out


def _member_options(sim, opts) -> tuple[dict, list]:
    """The case keys of every member (gearrattle.runs.runner.CASE_DEFAULTS) and the meshes, with
    the options checked (one line naming the option)."""
    system = sim.system
    where = sim.source
    meshes = list(system.info.get("analysis", {}).get("meshes", []))
    if not meshes:
        raise UserError(f"{where}: no [analysis] meshes: nothing to measure")
    if system.info.get("analysis", {}).get("reference") is None:
        raise UserError(f"{where}: no [analysis] reference inertia for the G.I.")
    exp = system.info.get("experiment", {})
    t_end = float(opts["t_end"] if opts["t_end"] is not None else exp.get("t_end", 1.0))
    transient = float(opts["transient"] if opts["transient"] is not None else exp.get("transient", 0.0))
    if transient >= t_end:
        raise UserError(f"options.transient = {transient:g} s must be before t_end = {t_end:g} s")
    over = opts["impact_oversample"]
    if isinstance(over, bool) or not isinstance(over, (int, float)) or over != int(over) or int(over) < 1:
        raise UserError(f"options.impact_oversample = {over!r}: must be a positive integer")
    if opts["output_grid"] not in ("full", "window"):
        raise UserError(f"options.output_grid = {opts['output_grid']!r}: must be 'full' or 'window'")
    fs = float(opts["sample_rate"] if opts["sample_rate"] is not None else exp.get("sample_rate", 1e4))
    if not (math.isfinite(fs) and fs > 0):
        raise UserError(f"options.sample_rate = {fs!r}: must be positive")
    for name in opts["histories"]:
        if name not in system.state_names and name not in system.output_names:
            raise UserError(f"options.histories: no signal {name!r} in model {system.name}")
    member = {"method": opts["method"], "rtol": float(opts["rtol"]), "atol_scale": float(opts["atol_scale"]),
              "t_end": t_end, "sample_rate": fs, "window": (transient, t_end), "output_grid": opts["output_grid"],
              "oversample": int(over), "perturbation": float(opts["perturbation"]), "seed": int(opts["seed"]),
              "psd_bands": [float(f) for f in opts["psd_bands"]], "psd_band_width": float(opts["psd_band_width"]),
              "psd_fmax": float(opts["psd_fmax"]), "details": bool(opts["details"])}
    return member, meshes


def _outputs(runs: list[dict], meshes: list, m_eq: dict, opts, t_end: float) -> dict[str, Any]:
    """The sweep's outputs (module docstring) from the member summaries."""
    from ..analysis.rattle import ensemble_stats
    out: dict[str, Any] = {}

    def put(name: str, values: list) -> None:
        st = ensemble_stats(values)
        out[name] = st.mean
        if st.n >= 2:
            out[f"{name}_sem"] = st.sem

    def flank(m, f, key):
        return [r["impacts"][m][f][key] for r in runs]

    for m in meshes:
        put(f"gi_{m}", [r["gi"][m] for r in runs])
        for f in FLANKS:
            put(f"impact_rate_{m}_{f}", flank(m, f, "rate"))
        put(f"impact_rate_{m}", [a + b for a, b in zip(flank(m, "drive", "rate"), flank(m, "coast", "rate"))])
        if m_eq[m] is not None:
            for f in FLANKS:
                put(f"rattle_power_{m}_{f}", flank(m, f, "power"))
                c = sum(flank(m, f, "count"))
                out[f"impact_energy_{m}_{f}"] = sum(flank(m, f, "energy")) / c if c else 0.0
            put(f"rattle_power_{m}", [a + b for a, b in zip(flank(m, "drive", "power"), flank(m, "coast", "power"))])
        for fb in opts["psd_bands"]:
            put(f"psd_share_{m}_{float(fb):g}hz", [r["psd_share"][m][float(fb)] for r in runs])
    n = len(runs)
    out["n_runs"] = n
    out["t_end"] = t_end
    out["window"] = runs[-1]["window"]
    for key, name in (("steps", "solver_steps"), ("rejected", "solver_rejected"), ("n_rhs", "solver_rhs"),
                      ("events", "solver_events"), ("mode_switches", "solver_mode_switches")):
        values = [float(r["stats"][key]) for r in runs if isinstance(r["stats"].get(key), (int, float))]
        if values:
            out[name] = sum(values) / n
    out["solve_time"] = sum(float(r["stats"].get("wall", 0.0)) for r in runs)
    out["solve_cpu"] = sum(float(r["cpu"]) for r in runs)
    if opts["histories"]:
        out.update(runs[0]["histories"])
    if opts["details"]:
        for m in meshes:
            out[f"gi_runs.{m}"] = np.asarray([r["gi"][m] for r in runs], dtype=float)
            for f in FLANKS:
                v = flank(m, f, "velocities")
                out[f"impact_v.{m}.{f}"] = np.concatenate(v) if v else np.zeros(0)
            out[f"psd.{m}"] = sum(r["psd"][m] for r in runs) / n
        out["psd.f"] = runs[-1]["psd"]["f"]
    return out
