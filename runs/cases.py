"""The sweep case function of the driveline models: ``run_case(case, spec) -> dict``.

:func:`run_case` is the default case function of ``gearrattle sweep``
(:data:`gearrattle.study.sweep.DEFAULT_CASE_FN`).  For one case it

1. takes the :class:`~gearrattle.Simulation` of the sweep's model and clutch formulation from a
   per-process cache (assembled on first use in the worker; the compiled C is cached on disk), so a
   persistent worker (Dask, or the pool of ``gearrattle reproduce``) assembles once;
2. applies the sweep's ``preset`` and then the case's parameters (``"clutch.H_1"``, ``"mesh1.mu"``,
   ``"w0"`` ...: runtime parameters in SI, validated like ``Simulation(parameters=...)``; structural
   parameters are refused because they change the equations);
3. runs ``options.ensemble`` runs (default 1) from starts perturbed by ``options.perturbation``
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

__all__ = ["run_case", "OPTION_DEFAULTS", "equivalent_mass", "wheel_of", "simulation_for", "verified_model"]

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

FLANKS = ("drive", "coast")

#: (model file sha256, its inputs, formulation) -> Simulation, per process.
_SIMS: dict[tuple, Any] = {}
_MAX_CACHED = 4


# ---------------------------------------------------------------------------------------------
# Simulation cache and parameters
# ---------------------------------------------------------------------------------------------
def simulation_for(spec, formulation: str | None = None):
    """The cached AssembledModel of the sweep's model (no preset, no overrides) and the seconds spent
    assembling it now (0 on a cache hit); the model is read by :func:`verified_model`."""
    key = (spec.model_sha256, tuple(getattr(spec, "inputs", ())), formulation)
    sim = _SIMS.get(key)
    if sim is not None:
        return sim, 0.0
    from .assembled import AssembledModel

    t0 = time.perf_counter()
    model, presets = verified_model(spec)
    sim = AssembledModel(model, presets=presets, formulation=formulation)
    while len(_SIMS) >= _MAX_CACHED:
        _SIMS.pop(next(iter(_SIMS)))
    _SIMS[key] = sim
    return sim, time.perf_counter() - t0


def verified_model(spec):
    """(Model, presets) of the sweep's model, read from the text the spec carries (what the case
    id was computed from; a Dask worker on another host need not see the file).  Relative
    references resolve beside ``spec.model``, and every file the model reads must have the
    content recorded in ``spec.inputs``: nothing is read from a temporary path, and a file
    changed since the sweep started fails the case instead of being recorded under the old id."""
    from ..assembly.model_file import ModelFileError, parse_model
    from ..components.files import recording_reads

    if hashlib.sha256(spec.model_text.encode("utf-8")).hexdigest() != spec.model_sha256:
        raise ModelFileError(f"{spec.model}: the model text sent with the case does not match its hash")
    with recording_reads() as reads:
        model, presets = parse_model(spec.model_text, str(spec.model))
    _check_inputs(spec, reads)
    return model, presets


def _check_inputs(spec, reads: dict) -> None:
    """The files the model read are the ones (and have the content) the case id was made of."""
    from ..assembly.model_file import ModelFileError

    expected = {path: sha for _, path, sha in getattr(spec, "inputs", ())}
    for path, sha in reads.items():
        if path not in expected:
            raise ModelFileError(f"{spec.model}: reads {path}, which is not part of the case identity")
        if sha != expected[path]:
            raise ModelFileError(f"{path}: changed since the sweep started (content hash differs); "
                                 f"rerun the sweep")


def wheel_of(model, mesh: str) -> str | None:
    """The inertia on the wheel side (``flange_b``) of a gear mesh, or None."""
    for a, b in model.connections():
        for mine, other in ((a, b), (b, a)):
            if mine == f"{mesh}.flange_b":
                cname = other.split(".")[0]
                comp = model.components.get(cname)
                if comp is not None and "J" in comp.PARAMS:
                    return cname
    return None


def equivalent_mass(sim, p: np.ndarray, mesh: str) -> float | None:
    """m_eq = J_wheel / r_S^2 of a mesh for the parameter vector p (kg), or None (see module doc)."""
    system = sim.system
    wheel = wheel_of(sim.model, mesh)
    if wheel is None:
        return None
    try:
        J = float(p[system.index("param", f"{wheel}.J")])
        r_S = float(p[system.index("param", f"{mesh}.r_S")])
    except KeyError:
        return None
    return J / (r_S * r_S)


# ---------------------------------------------------------------------------------------------
# The case function
# ---------------------------------------------------------------------------------------------
def _options(spec) -> dict:
    opts = dict(OPTION_DEFAULTS)
    raw = dict(spec.options or {})
    where = f"{spec.path.name if getattr(spec, 'path', None) else 'sweep'}: options"
    unknown = sorted(set(raw) - set(OPTION_DEFAULTS))
    if unknown:
        raise ValueError(f"{where}.{unknown[0]}: unknown option of run_case (known: {', '.join(OPTION_DEFAULTS)})")
    opts.update(raw)
    n = opts["ensemble"]
    if isinstance(n, bool) or not isinstance(n, (int, float)) or n != int(n) or int(n) < 1:
        raise ValueError(f"{where}.ensemble = {n!r}: must be a positive integer")
    opts["ensemble"] = int(n)
    for k in ("t_end", "transient", "sample_rate"):
        v = opts[k]
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0):
            raise ValueError(f"{where}.{k} = {v!r}: must be a non-negative number")
    if not isinstance(opts["histories"], (list, tuple)) or not all(isinstance(s, str) for s in opts["histories"]):
        raise ValueError(f"{where}.histories: must be a list of signal names")
    bands = opts["psd_bands"]
    if not isinstance(bands, (list, tuple)) or not all(
            isinstance(f, (int, float)) and not isinstance(f, bool) and math.isfinite(f) and f > 0 for f in bands):
        raise ValueError(f"{where}.psd_bands: must be a list of positive frequencies in Hz")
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
                raise ValueError(f"output {name!r} needs options.ensemble >= 2 (a single run has no standard error)")


def run_case(case: dict, spec) -> dict:
    """Run one sweep case (see the module docstring for the options and outputs)."""
    from ..analysis.rattle import ensemble_stats, gear_index, impacts, psd
    from ..solver import solve

    t_start = time.perf_counter()
    cpu_start = time.process_time()
    opts = _options(spec)
    _check_wanted(spec, opts)
    sim, build_time = simulation_for(spec, opts["formulation"])
    system = sim.system
    p = sim.configure(spec.preset, case.get("params"))
    meshes = list(system.info.get("analysis", {}).get("meshes", []))
    if not meshes:
        raise ValueError(f"{sim.model.source or sim.model.name}: no [analysis] meshes: nothing to measure")
    exp = system.info.get("experiment", {})
    t_end = float(opts["t_end"] if opts["t_end"] is not None else exp.get("t_end", 1.0))
    transient = float(opts["transient"] if opts["transient"] is not None else exp.get("transient", 0.0))
    if transient >= t_end:
        raise ValueError(f"options.transient = {transient:g} s must be before t_end = {t_end:g} s")
    over = opts["impact_oversample"]
    if isinstance(over, bool) or not isinstance(over, (int, float)) or over != int(over) or int(over) < 1:
        raise ValueError(f"options.impact_oversample = {over!r}: must be a positive integer")
    over = int(over)
    if opts["output_grid"] not in ("full", "window"):
        raise ValueError(f"options.output_grid = {opts['output_grid']!r}: must be 'full' or 'window'")
    fs = float(opts["sample_rate"] if opts["sample_rate"] is not None else exp.get("sample_rate", 1e4))
    if not (math.isfinite(fs) and fs > 0):
        raise ValueError(f"options.sample_rate = {fs!r}: must be positive")
    t_out = None
    if over > 1 or opts["output_grid"] == "window":
        n_win = int(round((t_end - transient) * fs))
        if n_win < 1:
            raise ValueError(f"analysis window [{transient:g}, {t_end:g}] s holds fewer than two samples")
        fine = transient + np.arange(n_win * over + 1) / (fs * over)
        if opts["output_grid"] == "window":
            pre = np.array([0.0]) if transient > 0 else np.zeros(0)
        else:
            pre = np.arange(int(math.ceil(transient * fs - 1e-9))) / fs
        t_out = np.concatenate([pre, fine])
    reference = system.info.get("analysis", {}).get("reference")
    if reference is None:
        raise ValueError(f"{sim.model.source or sim.model.name}: no [analysis] reference inertia for the G.I.")
    for name in opts["histories"]:
        if name not in system.state_names and name not in system.output_names:
            raise ValueError(f"options.histories: no signal {name!r} in model {system.name}")
    m_eq = {m: equivalent_mass(sim, p, m) for m in meshes}
    half_b = {m: float(p[system.index("param", f"{m}.b")]) for m in meshes}

    n_samples = len(t_out) if t_out is not None else int(t_end * fs) + 1
    n = opts["ensemble"]
    gis: dict[str, list] = {m: [] for m in meshes}
    rates = {(m, f): [] for m in meshes for f in FLANKS}
    powers = {(m, f): [] for m in meshes for f in FLANKS}
    counts = {(m, f): 0 for m in meshes for f in FLANKS}
    energies = {(m, f): 0.0 for m in meshes for f in FLANKS}
    speeds: dict[tuple, list] = {(m, f): [] for m in meshes for f in FLANKS}
    psd_sum: dict[str, np.ndarray] = {}
    shares: dict[tuple, list] = {(m, float(fb)): [] for m in meshes for fb in opts["psd_bands"]}
    psd_f = None
    stats_sum: dict[str, float] = {}
    solve_time = 0.0
    arrays: dict[str, np.ndarray] = {}
    window_len = math.nan

    for k, x0 in enumerate(sim.perturbed_starts(n, opts["perturbation"], int(opts["seed"]), p=p)):
        res = solve(system, None if t_out is not None else t_end, t_out=t_out, x0=x0, p=p,
                    method=opts["method"], rtol=float(opts["rtol"]), atol_scale=float(opts["atol_scale"]),
                    sample_rate=fs, max_wall=_run_budget(spec, opts, t_start, t_end, n_samples))
        solve_time += float(res.stats.get("wall", 0.0))
        for key in ("steps", "rejected", "n_rhs", "events", "mode_switches"):
            v = res.stats.get(key)
            if isinstance(v, (int, float)):
                stats_sum[key] = stats_sum.get(key, 0.0) + float(v)
        fine_idx = np.flatnonzero(res.window(transient, t_end))
        if fine_idx.size < 2:
            raise ValueError(f"analysis window [{transient:g}, {t_end:g}] s holds fewer than two samples")
        idx = fine_idx[::over]          # the sample_rate grid: G.I., histories, PSD
        tf = res.t[fine_idx]
        fs_fine = (len(tf) - 1) / (tf[-1] - tf[0])
        tw = res.t[idx]
        window_len = float(tf[-1] - tf[0])
        a_ref = res[f"{reference}.a"][idx]
        for m in meshes:
            gis[m].append(float(gear_index(res[f"{m}.a_rel"][idx], a_ref)))
        for m in meshes:
            st = impacts(res[f"{m}.s"][fine_idx], res[f"{m}.s_dot"][fine_idx], half_b[m], fs=fs_fine,
                         m_eq=m_eq[m], t0=float(tf[0]))
            s = res[f"{m}.s"][idx]
            for f in FLANKS:
                fl = getattr(st, f)
                rates[(m, f)].append(fl.rate)
                counts[(m, f)] += fl.count
                if fl.power is not None:
                    powers[(m, f)].append(fl.power)
                    energies[(m, f)] += float(np.sum(fl.energies))
                if opts["details"]:
                    speeds[(m, f)].append(fl.velocities)
            if opts["details"] or shares:
                f_, P = psd(s, fs)
                total = float(np.sum(P))
                for fb in opts["psd_bands"]:
                    inside = float(np.sum(P[np.abs(f_ - fb) <= float(opts["psd_band_width"])]))
                    shares[(m, float(fb))].append(inside / total if total > 0 else 0.0)
                if opts["details"]:
                    keep = f_ <= float(opts["psd_fmax"]) + 1e-9
                    psd_f = f_[keep]
                    psd_sum[m] = psd_sum.get(m, 0.0) + P[keep]
        if k == 0 and opts["histories"]:
            arrays["t"] = tw.copy()
            for name in opts["histories"]:
                arrays[name] = np.asarray(res[name][idx], dtype=np.float32)
        del res

    out: dict[str, Any] = {}

    def put(name: str, values: list) -> None:
        st = ensemble_stats(values)
        out[name] = st.mean
        if st.n >= 2:
            out[f"{name}_sem"] = st.sem

    for m in meshes:
        put(f"gi_{m}", gis[m])
        for f in FLANKS:
            put(f"impact_rate_{m}_{f}", rates[(m, f)])
        put(f"impact_rate_{m}", [a + b for a, b in zip(rates[(m, "drive")], rates[(m, "coast")])])
        if m_eq[m] is not None:
            for f in FLANKS:
                put(f"rattle_power_{m}_{f}", powers[(m, f)])
                c = counts[(m, f)]
                out[f"impact_energy_{m}_{f}"] = energies[(m, f)] / c if c else 0.0
            put(f"rattle_power_{m}", [a + b for a, b in zip(powers[(m, "drive")], powers[(m, "coast")])])
        for fb in opts["psd_bands"]:
            put(f"psd_share_{m}_{float(fb):g}hz", shares[(m, float(fb))])
    out["n_runs"] = n
    out["t_end"] = t_end
    out["window"] = window_len
    for key, name in (("steps", "solver_steps"), ("rejected", "solver_rejected"), ("n_rhs", "solver_rhs"),
                      ("events", "solver_events"), ("mode_switches", "solver_mode_switches")):
        if key in stats_sum:
            out[name] = stats_sum[key] / n
    out["solve_time"] = solve_time
    out["build_time"] = build_time
    if opts["details"]:
        for m in meshes:
            arrays[f"gi_runs.{m}"] = np.asarray(gis[m], dtype=float)
            for f in FLANKS:
                v = speeds[(m, f)]
                arrays[f"impact_v.{m}.{f}"] = np.concatenate(v) if v else np.zeros(0)
            arrays[f"psd.{m}"] = psd_sum[m] / n
        arrays["psd.f"] = psd_f
    out.update(arrays)
    out["wall_time"] = time.perf_counter() - t_start
    out["cpu_time"] = time.process_time() - cpu_start
    return out
