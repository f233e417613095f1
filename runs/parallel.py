"""Parallel ensembles and grids of runs: many small cases over a process pool.

A *case* is a small picklable dict that says what to run::

    case = {"model": "paper_idle",              # model file path or shipped model name (required)
            "preset": "full",                   # model preset (Table 4 lubrication), or None
            "parameters": {"clutch.H_1": 0.2, "clutch.H_2": 1.0},   # SI runtime overrides
            "formulation": "stickslip",         # clutch law: "stickslip" | "smooth" | None (file's)
            "method": "auto",                   # "auto" | "dopri5" | "rodas4" | "scipy-..."
            "rtol": 1e-6, "atol_scale": 1.0,    # tolerances (atol = model atol * atol_scale)
            "t_end": 3.0,                       # None: the model's experiment.t_end
            "sample_rate": None,                # None: the model's (10 kHz for paper_idle)
            "window": None,                     # (start, stop) of the G.I./impact window;
                                                #   None: [experiment.transient, t_end]
            "member": 0, "seed": 0,             # start perturbation: member k of Simulation.perturbed_starts
            "perturbation": 1e-9,               #   (member 0 is the unperturbed start)
            "max_steps": 0, "max_wall": 0.0,    # budgets (0: none); exceeding one fails the case
            "outputs": None,                    # None | "all" | list of signal names to return
            "id": None}                         # anything picklable, echoed in the result

Only ``"model"`` is required; every other key has the default shown.  Unknown keys are rejected
(a typo would otherwise silently run the default).

:func:`run_cases` runs a list of cases and returns one result dict per case, in order::

    {"index": 3, "id": ..., "case": {...normalised case...},
     "ok": True, "status": "ok",                  # "ok" | "solve_failed" | "error"
     "error": "",                                 # one line when not ok
     "gi": {"mesh1": 5.7, "mesh2": 10.9},         # gear index per mesh over the window
     "impacts": {"mesh1": {"drive": 120, "coast": 95, "count": 215, "rate": 215.0}, ...},
     "stick_fraction": 0.93,                      # share of window samples with the clutch stuck
                                                  #   (stick/slip formulation; NaN without modes)
     "stats": {"steps": ..., "rejected": ..., "n_rhs": ..., "n_jac": ..., "n_lu": ...,
               "events": ..., "mode_switches": ..., "wall": ..., "method": "dopri5"},
     "cpu": 0.21,                                 # CPU seconds of the solve (= its wall on an idle core)
     "t_reached": 3.0,                            # last sample computed (< t_end on failure)
     "build_wall": 0.0,                           # s spent building the Simulation (cache miss)
     "pid": 12345, "maxrss_mb": 160.2,            # worker process and its peak RSS so far
     "signals": {"t": ..., "mesh1.s": ...}}       # only with "outputs"

Full time histories are *not* returned unless asked (``"outputs"``): a 3 s case at 10 kHz with all
outputs is ~20 MB, the summary a few hundred bytes.

Each worker process keeps the :class:`~gearrattle.runs.assembled.AssembledModel` of every distinct
``(model, formulation)`` it has seen in the module-level dict :data:`_SIMS` (assembly costs ~1 s of
sympy; the compiled C is cached on disk anyway), so a worker reuses it for all later cases; the
preset and parameters are applied per case as a parameter vector (no re-assembly).  With the
default "fork" start method the parent builds these Simulations once before forking, so the
workers inherit them and repeated calls in one process (a test session, a notebook) pay nothing.

:func:`ensemble_gi` runs N perturbed starts of one case (docs/model_notes.md, Numerics: the G.I. of a single
window spreads by 2-8 % over 1e-9 rad start perturbations, so compare ensemble means) and returns
mean, std and standard error per mesh (:func:`gearrattle.analysis.rattle.ensemble_stats`);
:func:`ensemble_gi_many` does several ensembles in one pool.

Example (the Fig. 6 grid on 2 cores)::

    from gearrattle.runs.parallel import run_cases
    cases = [{"model": "paper_idle", "preset": lub, "parameters": {"clutch.H_1": h1, "clutch.H_2": h2}}
             for lub in ("starved", "full") for h1 in (0, .05, .1, .15, .2) for h2 in (0, .1, 1, 5, 10)]
    rows = run_cases(cases, workers=2)
    rows[0]["gi"]            # {'mesh1': ..., 'mesh2': ...}
"""
from __future__ import annotations

import concurrent.futures as cf
import math
import multiprocessing
import os
import resource
import sys
import time
from typing import Any, Iterable, Sequence

import numpy as np

__all__ = ["CASE_DEFAULTS", "CaseError", "ensemble_gi", "ensemble_gi_many", "expand_ensemble",
           "normalise_case", "run_case", "run_cases"]

#: Every case key and its default.
CASE_DEFAULTS: dict[str, Any] = {
    "model": None,
    "preset": None,
    "parameters": None,
    "formulation": None,
    "method": "auto",
    "rtol": 1e-6,
    "atol_scale": 1.0,
    "t_end": None,
    "sample_rate": None,
    "window": None,
    "member": 0,
    "seed": 0,
    "perturbation": 1e-9,
    "max_steps": 0,
    "max_wall": 0.0,
    "outputs": None,
    "id": None,
}


class CaseError(RuntimeError):
    """One or more cases of an ensemble failed; ``.results`` holds every case result."""

    def __init__(self, message, results=None):
        super().__init__(message)
        self.results = results


# ---------------------------------------------------------------------------------------------
# Cases
# ---------------------------------------------------------------------------------------------
def normalise_case(case: dict) -> dict:
    """The case with every key present (defaults filled in); raises ValueError naming a bad key."""
    if not isinstance(case, dict):
        raise ValueError(f"a case must be a dict, got {type(case).__name__}")
    unknown = sorted(set(case) - set(CASE_DEFAULTS))
    if unknown:
        raise ValueError(f"case key {unknown[0]!r} is unknown (known: {', '.join(CASE_DEFAULTS)})")
    c = {**CASE_DEFAULTS, **case}
    if not c["model"]:
        raise ValueError("a case needs 'model' (a model file path or a shipped model name)")
    c["model"] = str(c["model"])
    c["parameters"] = dict(c["parameters"] or {})
    for k in ("rtol", "atol_scale", "perturbation", "max_wall"):
        c[k] = float(c[k])
    for k in ("member", "seed", "max_steps"):
        c[k] = int(c[k])
    if c["member"] < 0:
        raise ValueError(f"case member = {c['member']}: must be >= 0")
    if c["outputs"] is not None and c["outputs"] != "all":
        c["outputs"] = [str(n) for n in c["outputs"]]
    return c


def _sim_key(c: dict) -> tuple:
    from .assembled import find_model_file
    try:
        path = str(find_model_file(c["model"]).resolve())
    except Exception:               # reported per case by the worker
        path = c["model"]
    return path, c["formulation"]


# ---------------------------------------------------------------------------------------------
# Worker side
# ---------------------------------------------------------------------------------------------
#: (resolved model path, formulation) -> AssembledModel; per process, filled on first use.
_SIMS: dict[tuple, Any] = {}


def _simulation(key: tuple):
    """The cached AssembledModel of (model, formulation) and the seconds spent building it now."""
    sim = _SIMS.get(key)
    if sim is not None:
        return sim, 0.0
    from .assembled import AssembledModel
    t = time.perf_counter()
    sim = AssembledModel(key[0], formulation=key[1])
    try:                        # load the compiled library now (a forked worker inherits it)
        from ..solver.compiled_methods import compiled_model
        compiled_model(sim.system)
    except Exception:           # no compiler: the scipy methods still work; solve() says why not
        pass
    _SIMS[key] = sim
    return sim, time.perf_counter() - t


def _start_state(sim, c: dict, p) -> np.ndarray:
    """The start of member k for the parameters p: what Simulation.solve / perturbed_starts use."""
    if c["member"] == 0:
        return sim.system.start_state(p)
    return sim.perturbed_starts(c["member"] + 1, c["perturbation"], c["seed"], p=p)[c["member"]]


def _summary(sim, res, p, c: dict) -> dict:
    from ..analysis.rattle import impacts
    system = sim.system
    out: dict[str, Any] = {"gi": {}, "impacts": {}, "stick_fraction": math.nan}
    if len(res.t) < 2:
        return out
    start, stop = (None, None) if c["window"] is None else c["window"]
    w = res.window(start, stop)
    meshes = system.info.get("analysis", {}).get("meshes", [])
    fs = 1.0 / float(res.t[1] - res.t[0])
    for m in meshes:
        try:
            out["gi"][m] = res.gear_index(m, start=start, stop=stop) if np.count_nonzero(w) else math.nan
        except (KeyError, ValueError):
            out["gi"][m] = math.nan
        try:
            b = float(p[system.index("param", f"{m}.b")])
            s, sd = res[f"{m}.s"][w], res[f"{m}.s_dot"][w]
            if s.size >= 2:
                im = impacts(s, sd, b, fs=fs)
                out["impacts"][m] = {"drive": im.drive.count, "coast": im.coast.count, "count": im.count,
                                     "rate": im.rate}
        except (KeyError, ValueError):
            pass
    if res.mode.size and res.mode.shape[1] and np.count_nonzero(w):
        out["stick_fraction"] = float(np.mean(res.mode[w, 0] == 0))
    return out


def run_case(case: dict) -> dict:
    """Run one case in this process (cached Simulation) and return its result dict (never raises
    for a problem of the case itself: ``ok``/``status``/``error`` say what went wrong)."""
    from ..solver.base import SolveError, solve
    c = normalise_case(case)
    out: dict[str, Any] = {"index": None, "id": c["id"], "case": c, "ok": False, "status": "error",
                           "error": "", "gi": {}, "impacts": {}, "stick_fraction": math.nan, "stats": {},
                           "cpu": math.nan, "t_reached": math.nan, "build_wall": 0.0, "pid": os.getpid()}
    res = None
    try:
        sim, out["build_wall"] = _simulation(_sim_key(c))
        p = sim.configure(c["preset"], c["parameters"])
        x0 = _start_state(sim, c, p)
        cpu0 = time.process_time()
        try:
            res = solve(sim.system, c["t_end"], sample_rate=c["sample_rate"], method=c["method"], x0=x0, p=p,
                        rtol=c["rtol"], atol_scale=c["atol_scale"], max_steps=c["max_steps"],
                        max_wall=c["max_wall"])
            out.update(ok=True, status="ok")
        except SolveError as e:
            res = e.result
            out.update(status="solve_failed", error=str(e))
        out["cpu"] = time.process_time() - cpu0
        if res is not None:
            out["stats"] = dict(res.stats)
            out["t_reached"] = float(res.t[-1]) if len(res.t) else math.nan
            if out["ok"]:
                out.update(_summary(sim, res, p, c))
            if c["outputs"] is not None:
                names = res.names if c["outputs"] == "all" else c["outputs"]
                sig = {"t": res.t.copy()}
                for n in names:
                    sig[n] = np.array(res[n])
                if c["outputs"] == "all" and res.mode.size:
                    sig["mode"] = res.mode.copy()
                out["signals"] = sig
    except Exception as e:   # a user mistake in the case (model file, parameter, signal name)
        out.update(ok=False, status="error", error=f"{type(e).__name__}: {e}".splitlines()[0])
    out["maxrss_mb"] = _maxrss_mb()
    return out


def _maxrss_mb() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / (1024.0 * 1024.0) if sys.platform == "darwin" else r / 1024.0


def _run_chunk(chunk: list[tuple[int, dict]]) -> list[tuple[int, dict]]:
    out = []
    for i, case in chunk:
        r = run_case(case)
        r["index"] = i
        out.append((i, r))
    return out


def _worker_init():
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)    # the parent handles Ctrl-C


# ---------------------------------------------------------------------------------------------
# Parent side
# ---------------------------------------------------------------------------------------------
def default_workers() -> int:
    """Cores this process may use (sched_getaffinity where available)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def _context(name: str | None):
    methods = multiprocessing.get_all_start_methods()
    if name is None:
        name = "fork" if "fork" in methods and sys.platform.startswith("linux") else (
            "forkserver" if "forkserver" in methods else "spawn")
    if name not in methods:
        raise ValueError(f"start method {name!r} is not available here (available: {', '.join(methods)})")
    return multiprocessing.get_context(name)


def run_cases(cases: Iterable[dict], *, workers: int | None = None, progress: bool = True,
              chunksize: int | None = None, context: str | None = None, desc: str = "cases") -> list[dict]:
    """Run ``cases`` (see the module docstring for the keys) and return their results in order.

    ``workers``: processes (None: every core this process may use; 0: run in this process, no
    pool).  ``chunksize``: cases handed to a worker at a time (None: about four chunks per worker,
    at most 8 cases; cases of one (model, formulation) are chunked together).  ``context``: the
    multiprocessing start method ("fork" on Linux by default: the workers inherit the Simulations
    the parent builds first; "forkserver"/"spawn" start clean, each worker builds its own).
    ``progress``: a tqdm bar over cases.

    Never raises for a failing case (see ``ok``/``status``/``error`` in each result); raises
    ValueError for a malformed case before anything runs.  A worker that dies (killed, out of
    memory) marks the cases it had as ``status="error"``.  Ctrl-C cancels the pending cases and
    re-raises KeyboardInterrupt.
    """
    norm = [normalise_case(c) for c in cases]
    n = len(norm)
    if n == 0:
        return []
    workers = default_workers() if workers is None else int(workers)
    from tqdm.auto import tqdm
    results: list[dict | None] = [None] * n
    if workers <= 0 or (workers == 1 and n == 1 and context is None):
        with tqdm(total=n, desc=desc, disable=not progress, unit="case") as bar:
            for i, c in enumerate(norm):
                results[i] = _run_chunk([(i, c)])[0][1]
                bar.update(1)
        return results  # type: ignore[return-value]

    ctx = _context(context)
    keys = [_sim_key(c) for c in norm]
    if ctx.get_start_method() == "fork":        # build once here; the workers inherit the cache
        for key in dict.fromkeys(keys):
            try:
                _simulation(key)
            except Exception:
                pass                            # reported per case by the worker
    order = sorted(range(n), key=lambda i: (str(keys[i]), i))
    workers = min(workers, n)
    if chunksize is None:
        chunksize = max(1, min(8, n // (4 * workers)))
    chunks, cur, cur_key = [], [], None
    for i in order:
        if cur and (len(cur) >= chunksize or keys[i] != cur_key):
            chunks.append(cur)
            cur = []
        cur.append((i, norm[i]))
        cur_key = keys[i]
    if cur:
        chunks.append(cur)

    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init)
    try:
        futs = {pool.submit(_run_chunk, ch): ch for ch in chunks}
        with tqdm(total=n, desc=desc, disable=not progress, unit="case") as bar:
            for f in cf.as_completed(futs):
                try:
                    for i, r in f.result():
                        results[i] = r
                except Exception as e:   # BrokenProcessPool: the worker died
                    for i, c in futs[f]:
                        results[i] = {"index": i, "id": c["id"], "case": c, "ok": False, "status": "error",
                                      "error": f"worker lost: {type(e).__name__}: {e}".splitlines()[0],
                                      "gi": {}, "impacts": {}, "stick_fraction": math.nan, "stats": {},
                                      "cpu": math.nan, "t_reached": math.nan, "build_wall": 0.0, "pid": None,
                                      "maxrss_mb": math.nan}
                bar.update(len(futs[f]))
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return results  # type: ignore[return-value]


# ---------------------------------------------------------------------------------------------
# Ensembles
# ---------------------------------------------------------------------------------------------
def expand_ensemble(sim_spec: dict, n: int = 8, *, perturbation: float = 1e-9, seed: int = 0) -> list[dict]:
    """The n member cases of one spec (members 0..n-1 of Simulation.perturbed_starts(n, ...))."""
    if int(n) < 1:
        raise ValueError(f"ensemble size n = {n}: must be >= 1")
    if "member" in sim_spec:
        raise ValueError("an ensemble spec must not set 'member' (the ensemble sets it)")
    return [{**sim_spec, "member": k, "perturbation": perturbation, "seed": seed} for k in range(int(n))]


def ensemble_gi_many(specs: Sequence[dict], n: int = 8, *, perturbation: float = 1e-9, seed: int = 0,
                     workers: int | None = None, progress: bool = True, return_results: bool = False,
                     **run_kwargs):
    """:func:`ensemble_gi` for several specs in one pool; returns a list of {mesh: EnsembleStats}
    (and the list of per-spec member results with ``return_results=True``)."""
    from ..analysis.rattle import ensemble_stats
    cases = [c for s in specs for c in expand_ensemble(s, n, perturbation=perturbation, seed=seed)]
    rows = run_cases(cases, workers=workers, progress=progress, desc=run_kwargs.pop("desc", "ensemble"),
                     **run_kwargs)
    per_spec = [rows[k * int(n):(k + 1) * int(n)] for k in range(len(specs))]
    bad = [r for r in rows if not r["ok"]]
    if bad:
        raise CaseError(f"{len(bad)} of {len(rows)} ensemble runs failed; first: {bad[0]['error']}", per_spec)
    stats = []
    for members in per_spec:
        meshes = list(members[0]["gi"])
        stats.append({m: ensemble_stats([r["gi"][m] for r in members]) for m in meshes})
    return (stats, per_spec) if return_results else stats


def ensemble_gi(sim_spec: dict, n: int = 8, *, perturbation: float = 1e-9, seed: int = 0,
                workers: int | None = None, progress: bool = True, return_results: bool = False,
                **run_kwargs):
    """G.I. mean, std and standard error per mesh over ``n`` runs of ``sim_spec`` whose starts differ
    by ~``perturbation`` rad in the mesh relative angles (member 0 unperturbed; the same starts as
    ``Simulation.ensemble``).

    ``sim_spec`` is a case dict without ``member``.  Returns ``{mesh: EnsembleStats(mean, std, sem,
    n)}``; with ``return_results=True`` also the n member results of :func:`run_cases`.  Raises
    :class:`CaseError` if any member fails (an ensemble with a hole is not a statistic).

    >>> st = ensemble_gi({"model": "paper_idle", "preset": "full", "t_end": 3.0}, n=8, workers=2)
    >>> st["mesh1"].mean, st["mesh1"].sem
    """
    out = ensemble_gi_many([sim_spec], n, perturbation=perturbation, seed=seed, workers=workers,
                           progress=progress, return_results=return_results, **run_kwargs)
    if return_results:
        return out[0][0], out[1][0]
    return out[0]
