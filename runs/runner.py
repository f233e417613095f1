"""The one case runner: a member (one start, one parameter vector) solved and summarised.

Every ensemble and grid of runs goes through :func:`run_member`: ``Simulation.ensemble``,
``gearrattle simulate --ensemble``, the sweep case function (:func:`gearrattle.runs.cases.run_case`,
hence ``gearrattle sweep`` and ``reproduce``) and the benchmarks.  Above it:

* :func:`run_case` -- one case dict (model file, preset, parameters, member, options; see
  :data:`CASE_DEFAULTS`) in this process, never raising for a problem of the case;
* :func:`run_cases` -- a list of cases, results in order, on a pool of persistent worker processes
  (:class:`~gearrattle.runs.executors.LocalProcessExecutor` with ``reuse_workers``) or in this
  process (``workers`` 0 or 1); a failing case is reported in its result, Ctrl-C cancels the rest;
* :func:`run_ensemble` -- the members of one assembled system and parameter vector, in parallel by
  default, with G.I. mean and standard error; any failing member fails the ensemble (one line);
* :func:`ensemble_cases` -- the ensembles of several case dicts in one pool.

A case (every key optional but ``model``; unknown keys are refused, a typo would run the default)::

    {"model": "paper_idle",        # model file path or shipped model name
     "preset": "full", "parameters": {"clutch.H_1": 0.2},   # checked by System.configure
     "formulation": None,          # clutch law: "stickslip" | "smooth" | None (the file's)
     "method": "auto", "rtol": 1e-6, "atol_scale": 1.0,
     "t_end": None, "sample_rate": None,        # None: the model's experiment values
     "window": None,               # (start, stop) of the analysis; None: after the model's transient
     "output_grid": "full",        # "window": samples only at t = 0 and in the window
     "oversample": 1,              # impacts on a sample_rate * n grid in the window; G.I. on every n-th
     "member": 0, "seed": 0, "perturbation": 1e-9,  # member k of runs.assembled.perturbed_starts
     "max_steps": 0, "max_wall": 0.0,           # budgets of the run (0: the solver's defaults)
     "outputs": None,              # None | "all" | [signal names]: whole histories, as "signals"
     "histories": [],              # signal names: float32 over the window's sample grid, "histories"
     "psd_bands": [], "psd_band_width": 2.0,    # Hz: share of the power of <m>.s near each band
     "details": False, "psd_fmax": 1000.0,      # impact speeds and the PSD of <m>.s up to psd_fmax
     "id": None}                   # echoed in the result

A member's summary (what :func:`run_member` returns; :func:`run_case` adds ``index``, ``id``,
``case``, ``ok``, ``status`` ("ok" | "solve_failed" | "error"), ``error`` (one line), ``build_wall``,
``pid`` and ``maxrss_mb``)::

    {"gi": {mesh: G.I. over the window},
     "impacts": {mesh: {"drive": {"count", "rate", "power", "energy"[, "velocities"]}, "coast": ...,
                        "count", "rate"}},     # power/energy (W, J) need the mesh's m_eq, else None/0
     "stick_fraction": share of window samples with the first friction element stuck (NaN: none),
     "psd_share": {mesh: {band: share}}, "psd": {"f": ..., mesh: ...} (details only),
     "stats": the solver's, "cpu": CPU s of the solve, "t_reached": last sample, "window": its length,
     "signals": {...} (with outputs), "histories": {"t": ..., name: ...} (with histories),
     "result": the Solution (keep_result only)}

Workers keep what they built: one per-process cache (:func:`cached`) of assembled models and systems,
keyed by model identity (a model file's resolved path, bytes and formulation; a sweep's model text)
or by structure key (a system sent by an ensemble), so a persistent worker assembles once.
"""
from __future__ import annotations

import hashlib
import math
import os
import resource
import sys
import time
from collections import OrderedDict
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from ..components.errors import UserError

__all__ = ["CASE_DEFAULTS", "CaseError", "cached", "default_workers", "ensemble_cases", "equivalent_mass",
           "load_library", "normalise_case", "run_case", "run_cases", "run_ensemble", "run_member"]

#: Every case key and its default (see the module docstring).
CASE_DEFAULTS: dict[str, Any] = {
    "model": None, "preset": None, "parameters": None, "formulation": None,
    "method": "auto", "rtol": 1e-6, "atol_scale": 1.0,
    "t_end": None, "sample_rate": None, "window": None, "output_grid": "full", "oversample": 1,
    "member": 0, "seed": 0, "perturbation": 1e-9,
    "max_steps": 0, "max_wall": 0.0,
    "outputs": None, "histories": [], "psd_bands": [], "psd_band_width": 2.0, "details": False, "psd_fmax": 1000.0,
    "id": None,
}
#: the keys of a member's run (what run_ensemble takes besides the system and p)
MEMBER_KEYS = tuple(k for k in CASE_DEFAULTS if k not in ("model", "preset", "parameters", "formulation", "id"))
FLANKS = ("drive", "coast")
#: models and systems kept per process (a sweep has a handful of structures)
MAX_CACHED = 8
#: seconds after which a running ensemble or list of cases starts reporting progress on stderr
PROGRESS_AFTER = 10.0


class CaseError(RuntimeError):
    """Members of an ensemble failed; ``.results`` holds every member's result."""

    def __init__(self, message, results=None):
        super().__init__(message)
        self.results = results


# ---------------------------------------------------------------------------------------------
# The case schema
# ---------------------------------------------------------------------------------------------
def normalise_case(case: dict, *, need_model: bool = True) -> dict:
    """The case with every key present (defaults filled in); ValueError naming a bad key."""
    if not isinstance(case, dict):
        raise UserError(f"a case must be a dict, got {type(case).__name__}")
    unknown = sorted(set(case) - set(CASE_DEFAULTS))
    if unknown:
        raise UserError(f"case key {unknown[0]!r} is unknown (known: {', '.join(CASE_DEFAULTS)})")
    c = {**CASE_DEFAULTS, **case}
    if need_model:
        if not c["model"]:
            raise UserError("a case needs 'model' (a model file path or a shipped model name)")
        c["model"] = str(c["model"])
    c["parameters"] = dict(c["parameters"] or {})
    for k in ("rtol", "atol_scale", "perturbation", "psd_band_width", "psd_fmax"):
        c[k] = float(c[k])
    for k in ("member", "seed", "oversample"):
        c[k] = _integer(c[k], k)
    if c["member"] < 0 or c["oversample"] < 1:
        raise UserError(f"case member = {c['member']}, oversample = {c['oversample']}: must be >= 0 and >= 1")
    if c["output_grid"] not in ("full", "window"):
        raise UserError(f"case output_grid = {c['output_grid']!r}: must be 'full' or 'window'")
    if c["window"] is not None:
        try:
            start, stop = c["window"]
            c["window"] = (None if start is None else float(start), None if stop is None else float(stop))
        except (TypeError, ValueError):
            raise UserError(f"case window = {c['window']!r}: must be (start, stop) in s (None: the default)") from None
    if c["outputs"] is not None and c["outputs"] != "all":
        c["outputs"] = [str(n) for n in c["outputs"]]
    c["psd_bands"] = [float(f) for f in c["psd_bands"]]
    c["histories"] = [str(n) for n in c["histories"]]
    return c


def _integer(v, name: str) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or v != int(v):
        raise UserError(f"case {name} = {v!r}: must be an integer")
    return int(v)


def _member_case(options: dict) -> dict:
    return normalise_case({k: v for k, v in options.items() if k != "model"}, need_model=False)


# ---------------------------------------------------------------------------------------------
# One cache of assembled models and systems, per process
# ---------------------------------------------------------------------------------------------
_CACHE: OrderedDict[tuple, Any] = OrderedDict()


def cached(key: tuple, build: Callable[[], Any]) -> tuple[Any, float]:
    """The object cached under ``key`` in this process, built by ``build()`` on a miss; and the
    seconds spent building it now (0 on a hit)."""
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key], 0.0
    t = time.perf_counter()
    obj = build()
    while len(_CACHE) >= MAX_CACHED:
        _CACHE.popitem(last=False)
    _CACHE[key] = obj
    return obj, time.perf_counter() - t


def assembled_file(model: str, formulation: str | None):
    """The cached AssembledModel of a model file or shipped model (keyed by its resolved path, its
    bytes and the formulation: an edited file is another model) and the seconds spent building it."""
    from ..system.numeric import read_file
    from .assembled import AssembledModel, find_model_file
    path = find_model_file(model).resolve()

    def build():
        am = AssembledModel(path, formulation=formulation)
        load_library(am.system)
        return am
    data = read_file(path)          # bounded; None: not a plain file of sane size, the loader says why
    if data is None:
        t = time.perf_counter()
        return build(), time.perf_counter() - t
    return cached(("file", str(path), hashlib.sha256(data).hexdigest(), formulation), build)


def load_library(system) -> None:
    """Load the compiled library now (no compiler: the scipy methods still run; solve says why)."""
    try:
        from ..solver.compiled_methods import compiled_model
        compiled_model(system)
    except Exception:    # noqa: BLE001 - reported by the solve that needs it
        pass


def _worker_system(system):
    """The system of an ensemble task, kept by structure key (its evaluator and library stay loaded)."""
    key = getattr(system, "structure_key", None)
    if not key:
        return system
    return cached(("system", key), lambda: system)[0]


# ---------------------------------------------------------------------------------------------
# One member
# ---------------------------------------------------------------------------------------------
def equivalent_mass(system, p: np.ndarray, mesh: str) -> float | None:
    """m_eq = J_wheel / r_S^2 of a mesh of ``system`` for the parameter vector p (kg), or None
    (see gearrattle.runs.cases for why this mass)."""
    wheel = system.info.get("mesh_wheels", {}).get(mesh)      # the inertia on the mesh's flange_b
    if wheel is None:
        return None
    try:
        J = float(p[system.index("param", f"{wheel}.J")])
        r_S = float(p[system.index("param", f"{mesh}.r_S")])
    except KeyError:
        return None
    return J / (r_S * r_S)


def member_start(system, p, c: dict) -> np.ndarray:
    """The start of member ``c["member"]``: member k of :func:`runs.assembled.perturbed_starts`."""
    from .assembled import perturbed_starts
    k = c["member"]
    if k == 0:
        return system.start_state(p)
    return perturbed_starts(system, p, k + 1, c["perturbation"], c["seed"])[k]


def _times(system, c: dict):
    """(t_end, sample rate, window (start, stop), t_out or None for the plain grid from t = 0)."""
    exp = system.info.get("experiment", {})
    t_end = float(c["t_end"] if c["t_end"] is not None else exp.get("t_end", 1.0))
    fs = float(c["sample_rate"] if c["sample_rate"] is not None else exp.get("sample_rate", 1e4))
    if not (math.isfinite(fs) and fs > 0):
        raise UserError(f"{system.name}: sample_rate = {fs!r}: must be positive")
    start, stop = c["window"] if c["window"] is not None else (None, None)
    stop = t_end if stop is None else stop
    if start is None:                       # Solution.window's rule: the transient, or the second half
        start = exp.get("transient", math.inf)
        if start >= t_end:
            start = t_end / 2
    if not start < stop:
        raise UserError(f"{system.name}: analysis window [{start:g}, {stop:g}] s is empty")
    over = c["oversample"]
    if over == 1 and c["output_grid"] == "full":
        return t_end, fs, (start, stop), None
    n_win = int(round((stop - start) * fs))
    if n_win < 1:
        raise UserError(f"{system.name}: analysis window [{start:g}, {stop:g}] s holds fewer than two samples")
    fine = start + np.arange(n_win * over + 1) / (fs * over)
    if c["output_grid"] == "window":
        pre = np.array([0.0]) if start > 0 else np.zeros(0)
    else:
        pre = np.arange(int(math.ceil(start * fs - 1e-9))) / fs
    return t_end, fs, (start, stop), np.concatenate([pre, fine])


def output_samples(system, c: dict) -> int:
    """Output rows of member ``c`` (what the default wall budget is sized by)."""
    t_end, fs, _, t_out = _times(system, c)
    return int(t_end * fs) + 1 if t_out is None else t_out.size


def solve_member(system, p, c: dict):
    """The Solution of member ``c`` (normalised) of (system, p); SolveError with the partial run."""
    from ..solver import solve
    t_end, fs, _, t_out = _times(system, c)
    return solve(system, None if t_out is not None else t_end, t_out=t_out, x0=member_start(system, p, c), p=p,
                 method=c["method"], rtol=c["rtol"], atol_scale=c["atol_scale"], sample_rate=fs,
                 max_steps=c["max_steps"], max_wall=c["max_wall"])


def summarise(system, res, p, c: dict, m_eq: dict | None = None) -> dict:
    """A member's summary (see the module docstring) from its Solution."""
    from ..analysis.rattle import gear_index, impacts, psd
    _, fs, (start, stop), _ = _times(system, c)
    analysis = system.info.get("analysis", {})
    meshes, reference = list(analysis.get("meshes", [])), analysis.get("reference")
    fine = np.flatnonzero(res.window(start, stop))
    if fine.size < 2:
        raise UserError(f"{system.name}: analysis window [{start:g}, {stop:g}] s holds fewer than two samples")
    idx = fine[::c["oversample"]]            # the sample_rate grid: G.I., stick fraction, PSD, histories
    tf = res.t[fine]
    out: dict[str, Any] = {"gi": {}, "impacts": {}, "psd_share": {}, "stick_fraction": math.nan,
                           "window": float(tf[-1] - tf[0])}
    if meshes and reference is None:
        raise UserError(f"{system.name}: no [analysis] reference inertia for the G.I.")
    fs_fine = (len(tf) - 1) / (tf[-1] - tf[0])
    spectra = {}
    for m in meshes:
        out["gi"][m] = float(gear_index(res[f"{m}.a_rel"][idx], res[f"{reference}.a"][idx]))
        st = impacts(res[f"{m}.s"][fine], res[f"{m}.s_dot"][fine], float(p[system.index("param", f"{m}.b")]),
                     fs=fs_fine, m_eq=(m_eq or {}).get(m), t0=float(tf[0]))
        out["impacts"][m] = {**{f: _flank(getattr(st, f), c["details"]) for f in FLANKS},
                             "count": st.count, "rate": st.rate}
        if c["psd_bands"] or c["details"]:
            f_, P = psd(res[f"{m}.s"][idx], fs)
            total = float(np.sum(P))
            out["psd_share"][m] = {fb: (float(np.sum(P[np.abs(f_ - fb) <= c["psd_band_width"]])) / total
                                        if total > 0 else 0.0) for fb in c["psd_bands"]}
            keep = f_ <= c["psd_fmax"] + 1e-9
            spectra["f"], spectra[m] = f_[keep], P[keep]
    if c["details"]:
        out["psd"] = spectra
    if c["histories"]:
        out["histories"] = {"t": res.t[idx].copy(),
                            **{n: np.asarray(res[n][idx], dtype=np.float32) for n in c["histories"]}}
    if res.mode.size and res.mode.shape[1]:
        out["stick_fraction"] = float(np.mean(res.mode[idx, 0] == 0))
    return out


def _flank(fl, details: bool) -> dict:
    d = {"count": fl.count, "rate": fl.rate, "power": fl.power,
         "energy": float(np.sum(fl.energies)) if fl.energies is not None else 0.0}
    if details:
        d["velocities"] = fl.velocities
    return d


def _signals(res, outputs) -> dict:
    names = res.names if outputs == "all" else outputs
    sig = {"t": res.t.copy(), **{n: np.array(res[n]) for n in names}}
    if outputs == "all" and res.mode.size:
        sig["mode"] = res.mode.copy()
    return sig


def run_member(system, p, case: dict, *, m_eq: dict | None = None, keep_result: bool = False) -> dict:
    """Solve member ``case["member"]`` of (system, p) under the case's options and budgets and return
    its summary (see the module docstring); raises SolveError (with the partial run) or ValueError."""
    c = case if case.keys() >= CASE_DEFAULTS.keys() else _member_case(case)
    cpu = time.process_time()
    res = solve_member(system, p, c)
    out = {"stats": dict(res.stats), "cpu": time.process_time() - cpu,
           "t_reached": float(res.t[-1]) if len(res.t) else math.nan,
           **summarise(system, res, p, c, m_eq)}
    if c["outputs"] is not None:
        out["signals"] = _signals(res, c["outputs"])
    if keep_result:
        out["result"] = res
    return out


# ---------------------------------------------------------------------------------------------
# Cases: a model file, a preset, parameters, a member
# ---------------------------------------------------------------------------------------------
def _failed(c: dict, status: str, error: str) -> dict:
    return {"index": None, "id": c.get("id"), "case": c, "ok": False, "status": status, "error": error,
            "gi": {}, "impacts": {}, "stick_fraction": math.nan, "stats": {}, "cpu": math.nan,
            "t_reached": math.nan, "build_wall": 0.0, "pid": os.getpid(), "maxrss_mb": _maxrss_mb()}


def run_case(case: dict) -> dict:
    """Run one case in this process (model cached per process) and return its result (never raises
    for a problem of the case: ``ok``/``status``/``error`` say what went wrong)."""
    from ..solver.base import SolveError
    c = normalise_case(case)
    build = 0.0
    try:
        am, build = assembled_file(c["model"], c["formulation"])
        p = am.configure(c["preset"], c["parameters"])
        m_eq = {m: equivalent_mass(am.system, p, m) for m in am.system.info.get("analysis", {}).get("meshes", [])}
        out = {**_failed(c, "ok", ""), "ok": True, **run_member(am.system, p, c, m_eq=m_eq)}
    except SolveError as e:
        out = _failed(c, "solve_failed", _one_line(e))
        if e.result is not None:
            out.update(stats=dict(e.result.stats), t_reached=float(e.result.t[-1]) if len(e.result.t) else math.nan)
            if c["outputs"] is not None:
                out["signals"] = _signals(e.result, c["outputs"])
    except Exception as e:        # noqa: BLE001 - a mistake in the case (model file, parameter, signal name)
        out = _failed(c, "error", f"{type(e).__name__}: {_one_line(e)}")
    out["build_wall"] = build
    out["maxrss_mb"] = _maxrss_mb()
    return out


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def _maxrss_mb() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / (1024.0 * 1024.0) if sys.platform == "darwin" else r / 1024.0


def _case_task(i: int, case: dict) -> dict:
    r = run_case(case)
    r["index"] = i
    return r


def default_workers() -> int:
    """Cores this process may use (the executors' count)."""
    from .executors import cpu_count
    return cpu_count()


def _pool_size(workers: int | None, n: int) -> int:
    """Worker processes for n tasks: None -> the usable cores; at most n; <= 1 -> in this process (0)."""
    w = default_workers() if workers is None else int(workers)
    w = min(w, n)
    return 0 if w <= 1 else w


def _map(fn, tasks: Sequence[tuple], workers: int, *, desc: str, unit: str, progress: bool,
         lost: Callable[[int, str], Any], failed: Callable[[Any], bool] = lambda r: False,
         stop_on_failure: bool = False) -> list:
    """fn(*task) for every task, results in task order, in this process or on a pool of persistent
    workers; ``lost(i, message)`` stands for the result of a task whose worker died.  With
    ``stop_on_failure`` the first failed result (``failed(r)``) cancels the tasks not yet done.
    Ctrl-C stops the workers and re-raises."""
    results: list = [None] * len(tasks)
    n_failed = 0
    with _LateProgress(len(tasks), desc, unit=unit, enabled=progress) as bar:
        if workers == 0:
            for i, t in enumerate(tasks):
                results[i] = fn(*t)
                n_failed += failed(results[i])
                bar.update(failed=n_failed)
                if stop_on_failure and n_failed:
                    break
            return results
        from .executors import LocalProcessExecutor, WorkerLost
        ex = LocalProcessExecutor(workers, reuse_workers=True, preload=["gearrattle.runs.runner"])
        cancel = True
        try:
            futures = {ex.submit(fn, *t): i for i, t in enumerate(tasks)}
            for f in ex.as_completed(futures):
                i = futures[f]
                try:
                    results[i] = ex.outcome(f)
                except WorkerLost as e:
                    results[i] = lost(i, str(e))
                n_failed += failed(results[i])
                bar.update(failed=n_failed)
                if stop_on_failure and n_failed:
                    break
            cancel = False
        finally:
            ex.close(cancel=cancel or (stop_on_failure and n_failed > 0))
    return results


class _LateProgress:
    """runs.progress.Progress, started only once the step has taken PROGRESS_AFTER seconds (a step
    that ends sooner prints nothing: a one-line error stays one line)."""

    def __init__(self, total: int, desc: str, *, unit: str, enabled: bool):
        self.total, self.desc, self.unit, self.enabled = total, desc, unit, enabled
        self.done, self.failed, self._bar, self._t0 = 0, 0, None, time.monotonic()

    def update(self, n: int = 1, *, failed: int = 0) -> None:
        self.done, self.failed = self.done + n, failed
        if self._bar is not None:
            self._bar.update(n, failed=failed)
        elif self.enabled and time.monotonic() - self._t0 >= PROGRESS_AFTER:
            from .progress import Progress
            self._bar = Progress(self.total, self.desc, unit=self.unit, initial=self.done)
            self._bar.update(0, failed=failed)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.close()


def run_cases(cases: Iterable[dict], *, workers: int | None = None, progress: bool = True,
              desc: str = "cases") -> list[dict]:
    """Run ``cases`` (see the module docstring) and return their results in order, each with its
    ``index``.  ``workers``: processes (None: every core this process may use, at most one per
    case; 0 or 1: in this process).  Never raises for a failing case (``ok``/``status``/``error``);
    ValueError for a malformed case before anything runs; a worker that dies marks its case
    ``status="error"``; Ctrl-C stops the workers and re-raises KeyboardInterrupt."""
    norm = [normalise_case(c) for c in cases]

    def lost(i, message):
        return {**_failed(norm[i], "error", f"worker lost: {message}"), "index": i, "pid": None}
    return _map(_case_task, [(i, c) for i, c in enumerate(norm)], _pool_size(workers, len(norm)), desc=desc,
                unit="case", progress=progress, lost=lost, failed=lambda r: not r["ok"])


def ensemble_cases(specs: Sequence[dict], n: int = 8, *, perturbation: float = 1e-9, seed: int = 0,
                   workers: int | None = None, progress: bool = True, desc: str = "ensemble"):
    """The ensembles of several case dicts (without ``member``) in one pool: ([{mesh: EnsembleStats}
    per spec], [[member results] per spec]).  CaseError (with ``.results``) if any member failed."""
    from ..analysis.rattle import ensemble_stats
    n = int(n)
    if n < 1:
        raise UserError(f"ensemble size n = {n}: must be >= 1")
    if any("member" in s for s in specs):
        raise UserError("an ensemble spec must not set 'member' (the ensemble sets it)")
    cases = [{**s, "member": k, "perturbation": perturbation, "seed": seed} for s in specs for k in range(n)]
    rows = run_cases(cases, workers=workers, progress=progress, desc=desc)
    per_spec = [rows[k * n:(k + 1) * n] for k in range(len(specs))]
    bad = [r for r in rows if not r["ok"]]
    if bad:
        raise CaseError(f"{len(bad)} of {len(rows)} ensemble runs failed; first: {bad[0]['error']}", per_spec)
    return ([{m: ensemble_stats([r["gi"][m] for r in members]) for m in members[0]["gi"]} for members in per_spec],
            per_spec)


# ---------------------------------------------------------------------------------------------
# Ensembles of one system and parameter vector (Simulation.ensemble, simulate --ensemble)
# ---------------------------------------------------------------------------------------------
def _member_task(system, p, case: dict, keep_result: bool, in_worker: bool) -> dict:
    """A worker's part of run_ensemble: never raises for the member (the parent decides).  Solutions
    travel without their system (the parent puts its own back)."""
    from ..solver.base import SolveError
    if in_worker:
        system = _worker_system(system)
    try:
        out = {"ok": True, **run_member(system, p, case, keep_result=keep_result)}
    except (SolveError, ValueError, KeyError) as e:
        if getattr(e, "result", None) is not None:
            e.result.system = None
        return {"ok": False, "error": e}
    if keep_result:
        out["result"].system = None
    return out


def _picklable(system) -> bool:
    from ..system.numeric import NumericSystem
    return isinstance(system, NumericSystem)


def run_ensemble(system, p, n: int, *, workers: int | None = None, keep: str = "all", progress: bool = True,
                 **options) -> tuple[dict, list[dict]]:
    """Members 0..n-1 of (system, p) (starts differing by ``perturbation`` rad in the relative angles,
    member 0 unperturbed) under ``options`` (case keys of :data:`MEMBER_KEYS`: method, rtol,
    atol_scale, t_end, sample_rate, window, perturbation, seed, max_steps, max_wall, ...; every
    member has the same budgets).  ``workers``: None -> the usable cores, at most n; 0 or 1 -> in
    this process.  ``keep``: "all" -> each summary carries its Solution (``"result"``), "first" ->
    only member 0's, "none".  Returns ({mesh: EnsembleStats of the G.I.}, [summary per member]).
    The first failing member (in member order) raises its SolveError / ValueError: an ensemble with
    a hole is not a statistic."""
    from ..analysis.rattle import ensemble_stats
    n = int(n)
    if n < 1:
        raise UserError(f"ensemble size n = {n}: must be >= 1")
    if keep not in ("all", "first", "none"):
        raise UserError(f"keep = {keep!r}: must be 'all', 'first' or 'none'")
    unknown = sorted(set(options) - set(MEMBER_KEYS) - {"member"})
    if unknown:
        raise TypeError(f"unknown ensemble option {unknown[0]!r} (known: {', '.join(MEMBER_KEYS)})")
    base = _member_case(options)
    workers = _pool_size(workers, n) if _picklable(system) else 0
    tasks = [(system, p, {**base, "member": k}, keep == "all" or (keep == "first" and k == 0), workers > 0)
             for k in range(n)]

    def lost(i, message):
        return {"ok": False, "error": RuntimeError(f"ensemble member {i}: {message}")}
    rows = _map(_member_task, tasks, workers, desc="ensemble", unit="run", progress=progress, lost=lost,
                failed=lambda r: not r["ok"], stop_on_failure=True)
    for r in rows:
        if r is not None and not r["ok"]:
            if getattr(r["error"], "result", None) is not None:
                r["error"].result.system = system
            raise r["error"]
    for r in rows:
        if "result" in r:
            r["result"].system = system
    stats = {m: ensemble_stats([r["gi"][m] for r in rows]) for m in rows[0]["gi"]}
    return stats, rows
