"""The sweep runner: every case of a sweep file through a case function, resumably, into SQLite.

The runner knows nothing about the physics.  :func:`run_sweep` runs ``case_fn(case, spec) -> dict``
(:mod:`gearrattle.runs.case_fn`) for every case of the sweep (:mod:`gearrattle.runs.sweep_spec`)
not yet finished, on an executor (:mod:`gearrattle.runs.executors`: a local process pool or Dask),
and records each result as it arrives -- in one SQLite transaction, written by the parent process
only -- in the results file (:mod:`gearrattle.runs.store`).  Failed cases (an exception in the case
function, a worker that died twice, a case past its timeout) are recorded with a one-line error
and retried on the next run; finished ones are skipped.  ``gearrattle sweep`` is its command line
(gearrattle.cli_sweep).

The local pool keeps its worker processes for the whole sweep, so a case function that caches its
set-up per process (the default, :func:`gearrattle.runs.cases.run_case`, keeps the assembled model)
pays it once per worker; ``isolate=True`` (``--isolate``) runs every case in a fresh process.  The
workers fork from a server that has imported the case function's module (for the default case
function also the solver and analysis, :data:`CASE_FN_PRELOAD`; not the model parser and its sympy,
which a worker needs only when the cache has not indexed the sweep's model yet); it is started before
the sweep file is read, so those imports overlap the parent's own start.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import pickle
import sqlite3
import sys
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .case_fn import DEFAULT_CASE_FN, FILE_MODULE_PREFIX, case_fn_ref, execute_case
from .executors import CaseExecutor, ExecutorError, WorkerLost, make_executor
from .progress import Progress
from .store import ResultStore, SweepResult, histories_dir, remove_stale_temp_files, results_lock, row_is_done, \
    write_npz
from .sweep_spec import SweepError, SweepSpec, default_case_timeout, is_positive_seconds, one_line, read_sweep, \
    utcnow, with_inputs

__all__ = ["CASE_FN_PRELOAD", "CRASH_RESUBMITS", "run_sweep"]

log = logging.getLogger(__name__)

#: times a case whose worker process died *while running alone* is resubmitted
#: before it is recorded as failed (a failed case is retried on the next run)
CRASH_RESUBMITS = 1
#: modules the local workers import before their first case, by case function: what the default
#: case function imports on its first call from a warm cache (solver, analysis; no sympy)
CASE_FN_PRELOAD = {
    DEFAULT_CASE_FN: ("gearrattle.runs.cases", "gearrattle.solver", "gearrattle.analysis.rattle"),
}


def run_sweep(
    spec: SweepSpec | str | os.PathLike,
    case_fn: Callable | str,
    results_path: str | os.PathLike,
    *,
    executor: str | CaseExecutor | None = None,
    scheduler: Any = None,
    workers: int | None = None,
    progress: bool = True,
    store_histories: bool = False,
    isolate: bool = False,
    case_timeout: float | None = None,
) -> SweepResult:
    """Run every not-yet-finished case of ``spec`` through ``case_fn`` and record the results.

    ``case_fn(case, spec) -> dict`` must be a top-level importable function (or a
    ``"module:function"`` string).  ``executor`` is ``"local"`` (a pool of ``workers``
    processes that live for the whole sweep; with ``isolate`` one fresh process per case),
    ``"dask"`` (the scheduler at ``scheduler`` -- an address or a ``distributed.Client`` -- or
    a private ``LocalCluster`` of ``workers`` processes), a :class:`CaseExecutor`, or ``None``:
    dask when a scheduler is given, else local.

    Results go to the SQLite file ``results_path`` as each case finishes; with
    ``store_histories`` the array-valued entries of each case's result go to
    ``<results stem>.histories/<case id>.npz``.  A case already recorded 'ok' (with
    all of ``spec.outputs``) is skipped; failed ones are run again.  A failing
    case never stops the sweep.  Raises :class:`SweepError` for user errors.

    In the worker, ``case`` is ``{"id", "index", "params"}`` and ``spec`` is the
    sweep spec without its cases (``grid`` and ``extra_cases`` empty; ``model``,
    ``model_text``, ``preset``, ``options`` and ``outputs`` are all there).  The
    case function's dict must hold every name of ``spec.outputs`` as a finite
    real scalar (or, with no ``outputs`` listed, every scalar entry is kept);
    anything else makes the case 'failed'.  Local workers are started like
    ``multiprocessing`` forkserver/spawn children, so a script calling
    ``run_sweep`` needs the usual ``if __name__ == "__main__":`` guard.
    ``case_timeout`` (s; default ``spec.case_timeout``, else :func:`default_case_timeout`)
    bounds each case from its submission: a case still running then is recorded as
    failed ("timed out after N s"), its worker is stopped and the sweep moves on; the
    case function sees the budget as ``spec.case_timeout``.

    The results file is locked on its resolved path (two runs reaching it through
    different links exclude each other).  A failure to write it (a full disk) raises
    :class:`SweepError`; every case recorded before stays recorded.
    """
    t_start = time.perf_counter()
    fn_ref, fn = case_fn_ref(case_fn)
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise SweepError(f"workers must be a positive integer, got {workers!r}")
    local = executor in (None, "local") and scheduler is None
    if local and not isinstance(fn_ref, str):
        _check_picklable(fn, fn_ref)
    given = spec
    if not isinstance(spec, SweepSpec):
        spec = read_sweep(given)
    timeout = _case_timeout(spec, case_timeout)
    # a local pool now: its workers' start (and their imports) overlaps the rest of the set-up
    ex = _executor(executor, scheduler, workers, _preload(fn, fn_ref), isolate) if local else None
    try:
        if not isinstance(given, SweepSpec):
            spec = with_inputs(spec, given)
        if ex is None:
            ex = _executor(executor, scheduler, workers, (), isolate)
        with contextlib.ExitStack() as stack:
            results_path = _lock_results(Path(results_path), stack)
            store = ResultStore(results_path)
            stack.callback(_finish_store, store, spec)
            return _run(ex, store, spec, fn_ref, results_path, store_histories, timeout, progress, t_start)
    finally:
        if ex is not None:
            with contextlib.suppress(Exception):
                ex.close(cancel=True)       # nothing left to stop when the run closed it


def _check_picklable(fn, fn_ref) -> None:
    try:
        if getattr(fn, "__module__", None) == "__main__":
            raise TypeError("defined in __main__")
        pickle.dumps(fn_ref)
    except Exception:
        raise SweepError(f"case function {fn!r} cannot be sent to worker processes:"
                         " use a top-level function of an importable module") from None


def _preload(fn, fn_ref) -> list[str]:
    """What the local workers import before their first case: the runner's worker side, the case
    function's module and what that module's function needs (:data:`CASE_FN_PRELOAD`)."""
    mods = ["gearrattle.runs.case_fn"]
    mod = getattr(fn, "__module__", None)
    if mod and mod != "__main__" and mod in sys.modules and not mod.startswith(FILE_MODULE_PREFIX):
        mods.append(mod)
    if isinstance(fn_ref, str):
        mods += CASE_FN_PRELOAD.get(fn_ref, ())
    return list(dict.fromkeys(mods))


def _executor(kind, scheduler, workers, preload, isolate) -> CaseExecutor:
    try:
        return make_executor(kind, scheduler=scheduler, workers=workers, preload=preload, reuse_workers=not isolate)
    except ExecutorError as exc:
        raise SweepError(str(exc)) from None


def _case_timeout(spec: SweepSpec, given: float | None) -> float:
    timeout = given
    if timeout is None:
        timeout = spec.case_timeout if spec.case_timeout is not None else default_case_timeout(spec.options)
    if not is_positive_seconds(timeout):
        raise SweepError(f"case_timeout must be a positive number of seconds, got {timeout!r}")
    return float(timeout)


def _lock_results(given: Path, stack) -> Path:
    """The resolved results path, locked for this run (one file, one lock, one SQLite journal,
    whatever link it was reached through)."""
    try:
        given.parent.mkdir(parents=True, exist_ok=True)
        path = given.resolve()
        stack.enter_context(results_lock(path))
    except OSError as exc:
        raise SweepError(f"{given}: cannot create results file: {exc.strerror or exc}") from None
    return path


def _finish_store(store: ResultStore, spec: SweepSpec) -> None:
    """Refresh the convenience view (columns of every output found) and close the file."""
    with contextlib.suppress(Exception):
        rows = store.fetch(c["id"] for c in spec.cases()).values()
        store.make_view(spec, list(spec.outputs) or list(
            dict.fromkeys(k for r in rows for k in (r["outputs"] or {}))))
    store.close()


def _run(ex, store, spec, fn_ref, results_path, store_histories, timeout, progress, t_start) -> SweepResult:
    """The cases not yet done, run and recorded under a new entry of the runs table."""
    hist_dir = histories_dir(results_path)
    remove_stale_temp_files(hist_dir)
    store.mark_aborted_runs()
    cases = spec.cases()
    found = store.fetch(c["id"] for c in cases)
    todo = deque(c for c in cases if not row_is_done(found.get(c["id"]), spec, hist_dir, store_histories))
    result = SweepResult(spec=spec, results_path=results_path, n_total=len(cases))
    result.n_skipped = len(cases) - len(todo)
    if not todo:
        ex.close()
        result._count()
        result.wall_time = time.perf_counter() - t_start
        return result

    run_id = store.begin_run(spec, ex.name, len(cases), len(todo))
    status = "error"
    try:
        with Progress(len(cases), f"sweep {spec.name}", unit="case", initial=result.n_skipped,
                      enabled=progress) as bar:
            _Drive(ex, store, spec, fn_ref, hist_dir, store_histories, run_id, result, bar, timeout).run(todo)
        status = "finished"
    except KeyboardInterrupt:
        status = "interrupted"
        result.interrupted = True
        raise
    finally:
        with contextlib.suppress(Exception):
            ex.close(cancel=status != "finished")
        result._count()
        with contextlib.suppress(Exception):
            store.end_run(run_id, status, result.n_ok, result.n_failed)
        result.wall_time = time.perf_counter() - t_start
    return result


class _Drive:
    """Keep up to ``ex.capacity`` cases in flight; record each result as it arrives.

    When a local worker dies the whole pool goes down with every case in flight;
    those cases become *suspects* and are re-run one at a time, so that a
    further crash is pinned on the one case running.  Such a case is resubmitted
    ``CRASH_RESUBMITS`` times, then recorded as failed (retried on the next run).
    A case still running ``timeout`` seconds after it was submitted is recorded
    as failed and its worker stopped (:meth:`CaseExecutor.stop`); cases stopped
    with it are submitted again.
    """

    def __init__(self, ex, store, spec, fn_ref, hist_dir, keep_histories, run_id, result, bar, timeout):
        self.ex, self.store, self.fn_ref, self.hist_dir = ex, store, fn_ref, hist_dir
        self.keep_histories, self.run_id, self.result, self.bar, self.timeout = \
            keep_histories, run_id, result, bar, timeout
        # The workers get the spec without its list of cases (each task carries its own).
        self.worker_spec = dataclasses.replace(spec, grid={}, extra_cases=(), case_timeout=timeout)
        self.todo: deque = deque()
        self.suspects: deque = deque()
        self.crashes: dict[str, int] = {}
        self.lost: dict[str, int] = {}
        self.in_flight: dict[Any, tuple[dict, bool]] = {}
        self.deadlines: dict[Any, float] = {}
        self.n_failed = 0

    def run(self, todo: deque) -> None:
        self.todo = todo
        ex = self.ex
        while self.todo or self.suspects or self.in_flight:
            if self.suspects:
                if not self.in_flight:
                    self.submit(self.suspects.popleft(), True)
            else:
                while self.todo and len(self.in_flight) < ex.capacity:
                    self.submit(self.todo.popleft(), False)
            broken = False
            wait = max(0.0, min(self.deadlines.values()) - time.monotonic()) if self.deadlines else None
            try:
                for fut in ex.as_completed(list(self.in_flight), timeout=wait):
                    broken = self.handle(fut) or broken
                    if not broken and (self.todo or self.suspects) and len(self.in_flight) < ex.capacity:
                        break  # refill the window
            except TimeoutError:
                broken = self.expire() or broken
            if broken:
                ex.recover()

    def submit(self, case: dict, alone: bool) -> None:
        fut = self.ex.submit(execute_case, self.fn_ref, case, self.worker_spec, self.keep_histories)
        self.in_flight[fut] = (case, alone)
        self.deadlines[fut] = time.monotonic() + self.timeout

    def record(self, case: dict, res: dict) -> None:
        history = None
        if self.keep_histories:
            history = ""
            if res["status"] == "ok" and res.get("histories"):
                history = f"{case['id']}.npz"
                try:
                    write_npz(self.hist_dir, history, res["histories"])
                except OSError as exc:
                    res = dict(res, status="failed", outputs=None, error=f"cannot write history: {one_line(exc)}")
                    history = None
        try:
            self.store.record(case, res, history, self.run_id)
        except (SweepError, sqlite3.Error, OSError) as exc:  # e.g. the disk is full: what is recorded stays
            msg = str(exc) if isinstance(exc, SweepError) else \
                f"{self.store.path}: cannot record a result ({one_line(exc)})"
            raise SweepError(f"{msg}; the {self.result.n_run} case(s) recorded by this run are kept, "
                             f"rerun to resume") from None
        self.result.n_run += 1
        if res["status"] != "ok":
            self.n_failed += 1
        self.bar.update(failed=self.n_failed)

    def crashed(self, case: dict, message: str) -> None:
        self.record(case, {"status": "failed", "error": f"WorkerDied: {message}", "finished_at": utcnow()})

    def handle(self, fut) -> bool:
        """Record a finished future; True if the pool broke with it."""
        case, alone = self.in_flight.pop(fut)
        self.deadlines.pop(fut, None)
        try:
            res = self.ex.outcome(fut)
        except WorkerLost as exc:
            return self.lost_worker(case, alone, exc)
        self.record(case, res)
        return False

    def lost_worker(self, case: dict, alone: bool, exc: WorkerLost) -> bool:
        cid = case["id"]
        if exc.pool_broken:
            if alone:
                self.crashes[cid] = self.crashes.get(cid, 0) + 1
                if self.crashes[cid] > CRASH_RESUBMITS:
                    log.warning("case %s: %s; recorded as failed", cid[:12], exc)
                    self.crashed(case, f"{exc} ({self.crashes[cid]} times, running alone)")
                    return True
            log.info("case %s: %s; will be re-run alone", cid[:12], exc)
            self.suspects.append(case)
            return True
        if exc.retried:
            self.crashed(case, str(exc))
        else:
            self.lost[cid] = self.lost.get(cid, 0) + 1
            if self.lost[cid] > CRASH_RESUBMITS:
                self.crashed(case, f"{exc} ({self.lost[cid]} times)")
            else:
                self.todo.appendleft(case)
        return False

    def expire(self) -> bool:
        """Record the cases past their deadline as failed and stop their workers; True if
        the pool still needs recovering."""
        broken = any([self.handle(f) for f in list(self.in_flight) if f.done()])
        now = time.monotonic()
        overdue = [f for f in self.in_flight if self.deadlines[f] <= now]
        if not overdue:
            return broken
        for f in overdue:
            case, _ = self.in_flight.pop(f)
            del self.deadlines[f]
            log.warning("case %s: timed out after %g s; recorded as failed", case["id"][:12], self.timeout)
            self.record(case, {"status": "failed", "wall_time": self.timeout, "finished_at": utcnow(),
                               "error": f"CaseTimeout: timed out after {self.timeout:g} s (its worker was stopped; "
                                        f"see --case-timeout / [options] case_timeout)"})
        if self.ex.stop(overdue):  # the others in flight were stopped too: run them again
            for f in list(self.in_flight):
                self.todo.appendleft(self.in_flight.pop(f)[0])
                del self.deadlines[f]
            return False
        return broken
