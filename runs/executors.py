"""Executors for the sweep runner: one small interface over a local process pool and Dask.

The sweep runner (:mod:`gearrattle.runs.sweep`) only needs five things from an
executor: ``submit`` a call, iterate futures ``as_completed`` (with a timeout),
turn a finished future into its ``outcome`` (or a :class:`WorkerLost` when the
worker process died), ``recover`` after a crash, and ``stop`` the workers of
cases past their timeout.  Two implementations are provided:

* :class:`LocalProcessExecutor` -- a :class:`concurrent.futures.ProcessPoolExecutor`
  whose worker processes live as long as the executor (``reuse_workers``, the
  default: set-up a task function caches per process is paid once per worker),
  or one fresh process per task (``reuse_workers=False``, ``max_tasks_per_child=1``).
  Workers fork from a server (forkserver start method where available, else
  spawn) that imports the ``preload`` modules once; it is started when the
  executor is made, so those imports overlap the caller's own work.  SIGINT is
  ignored in the workers (the parent handles Ctrl-C) and each worker exits as
  soon as the parent process is gone (even after SIGKILL), so a killed sweep
  leaves no orphans computing results nobody will record.  ``stop`` terminates
  every worker (SIGTERM, then SIGKILL after 5 s) and starts a new pool: there is
  no telling which process runs which task.  The interpreters that bootstrap the
  workers start with ``PYTHONSAFEPATH=1`` (no working directory on sys.path).
* :class:`DaskExecutor` -- a :class:`distributed.Client` connected to a
  scheduler address, an existing client, or a private ``LocalCluster``;
  ``stop`` cancels the tasks and restarts the workers running them.

Nothing here knows about cases, SQLite or physics.
"""

from __future__ import annotations

import abc
import concurrent.futures as cf
import multiprocessing
import os
import time
import uuid
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

__all__ = [
    "CaseExecutor",
    "DaskExecutor",
    "ExecutorError",
    "LocalProcessExecutor",
    "WorkerLost",
    "cpu_count",
    "make_executor",
]


class ExecutorError(RuntimeError):
    """An executor could not be set up (bad scheduler address, dask missing, ...).

    The message is one line and meant for the user.
    """


class WorkerLost(Exception):
    """The worker running a task died (or the task was lost) before returning a result.

    ``pool_broken`` is true when the whole local pool went down with it: every
    other task in flight was lost too and the executor needs :meth:`CaseExecutor.recover`.
    ``retried`` is true when the executor has already re-run the task itself
    (Dask reschedules tasks of dead workers) so the caller should not retry again.
    """

    def __init__(self, message: str, *, pool_broken: bool = False, retried: bool = False):
        super().__init__(message)
        self.pool_broken = pool_broken
        self.retried = retried


class CaseExecutor(abc.ABC):
    """The executor interface used by the sweep runner."""

    #: short name recorded in the runs table ("local", "dask")
    name: str = "?"
    #: how many tasks the runner should keep in flight
    capacity: int = 1

    @abc.abstractmethod
    def submit(self, fn, /, *args) -> Any:
        """Schedule ``fn(*args)`` in a worker process; return a future."""

    @abc.abstractmethod
    def as_completed(self, futures: Iterable[Any], timeout: float | None = None) -> Iterator[Any]:
        """Yield the given futures as they finish; raise TimeoutError once ``timeout`` seconds
        have passed with some still unfinished."""

    @abc.abstractmethod
    def outcome(self, future: Any) -> Any:
        """Return a finished future's result, or raise :class:`WorkerLost`."""

    def recover(self) -> None:
        """Make the executor usable again after a ``WorkerLost(pool_broken=True)``."""

    def stop(self, futures: Sequence[Any]) -> bool:
        """Stop the workers running ``futures`` (cases past their timeout).  True if every other
        task in flight was stopped too (it must be submitted again)."""
        self.recover()
        return True

    @abc.abstractmethod
    def close(self, *, cancel: bool = False) -> None:
        """Release the workers; with ``cancel`` abandon (and stop) running tasks."""

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close(cancel=exc_type is not None)
        return False


# --------------------------------------------------------------------------- local


#: set to 1 while an executor lives (see _hold_safe_path)
_SAFE_PATH = "PYTHONSAFEPATH"
_safe_path_users = 0
_safe_path_saved: str | None = None


def _hold_safe_path() -> str | None:
    """PYTHONSAFEPATH=1 in this process's environment while an executor lives, so that the
    interpreters multiprocessing and Dask start with ``python -c`` (fork server, resource
    tracker, spawned workers) do not put the working directory first on sys.path: their
    bootstrap would import a ``socket.py`` lying there.  Returns the user's own value."""
    global _safe_path_users, _safe_path_saved
    if _safe_path_users == 0:
        _safe_path_saved = os.environ.get(_SAFE_PATH)
        os.environ[_SAFE_PATH] = "1"
    _safe_path_users += 1
    return _safe_path_saved


def _release_safe_path() -> None:
    global _safe_path_users
    _safe_path_users -= 1
    if _safe_path_users == 0:
        _restore_env(_SAFE_PATH, _safe_path_saved)


def _restore_env(name: str, value: str | None) -> None:
    if value is None:
        os.environ.pop(name, None)
    else:
        os.environ[name] = value


def _worker_init(sweep_pid: int, safe_path: str | None = None) -> None:  # runs in each fresh worker process
    import signal

    # Ctrl-C goes to the whole foreground process group; the parent handles it and
    # stops the workers, so a worker must not turn it into a failed case.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # the case sees the user's environment (PYTHONSAFEPATH was only for our bootstrap)
    _restore_env(_SAFE_PATH, safe_path)
    _exit_with(sweep_pid)


def _exit_with(pid: int) -> None:
    """Exit this worker as soon as process ``pid`` (the sweep) is gone, even after a SIGKILL.

    Without this, a killed sweep leaves its workers behind: they finish (or wait
    for) cases nobody will record, and they keep the fork server alive too.
    """
    import threading

    try:
        fd = os.pidfd_open(pid)  # Linux >= 5.3: readable once the process has exited
    except ProcessLookupError:
        os._exit(70)
    except (AttributeError, OSError):
        fd = None

    def watch() -> None:
        if fd is not None:
            import select

            poller = select.poll()
            poller.register(fd, select.POLLIN)
            while not poller.poll():
                pass
        else:  # pragma: no cover - no pidfd: poll
            import time

            while True:
                time.sleep(0.5)
                try:
                    os.kill(pid, 0)
                except ProcessLookupError:
                    break
                except PermissionError:
                    pass
        os._exit(70)

    threading.Thread(target=watch, name="gearrattle-sweep-watch", daemon=True).start()


class LocalProcessExecutor(CaseExecutor):
    """A pool of ``workers`` local processes (default: the CPUs this process may use).

    ``reuse_workers`` (default): the worker processes live as long as the executor
    (a crash or a stopped task costs the tasks in flight and a new pool).  False:
    ``max_tasks_per_child=1``, one fresh process per task.  Nothing in between:
    ``max_tasks_per_child`` > 1 can deadlock the pool before Python 3.14 (CPython
    gh-115634).  ``preload``: modules the fork server imports before it forks the
    workers (only the first executor of a process sets them: the server is shared).
    """

    name = "local"

    def __init__(self, workers: int | None = None, *, preload: Sequence[str] = (), reuse_workers: bool = True):
        if workers is None:
            workers = cpu_count()
        if workers < 1:
            raise ExecutorError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self.capacity = workers
        self.reuse_workers = bool(reuse_workers)
        methods = multiprocessing.get_all_start_methods()
        self._method = "forkserver" if "forkserver" in methods else "spawn"
        self._ctx = multiprocessing.get_context(self._method)
        if self._method == "forkserver":
            # Only has an effect before the (per-process, shared) fork server starts.
            # Not "__main__" (the multiprocessing default): re-running the user's
            # script in the fork server is never wanted; case functions must live
            # in importable modules anyway.
            self._ctx.set_forkserver_preload(list(dict.fromkeys(preload)))
        self._user_safe_path = _hold_safe_path()
        self._released = False
        self._pool = self._new_pool()
        if self._method == "forkserver":
            _start_fork_server()

    def _new_pool(self) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=self._ctx,
            max_tasks_per_child=None if self.reuse_workers else 1,
            initializer=_worker_init,
            initargs=(os.getpid(), self._user_safe_path),
        )

    def submit(self, fn, /, *args):
        try:
            return self._pool.submit(fn, *args)
        except cf.process.BrokenProcessPool as exc:
            # The pool broke after the runner last looked: report it through the future.
            fut: cf.Future = cf.Future()
            fut.set_exception(exc)
            return fut

    def as_completed(self, futures, timeout=None):
        return cf.as_completed(list(futures), timeout=timeout)

    def outcome(self, future):
        try:
            return future.result()
        except cf.process.BrokenProcessPool as exc:
            raise WorkerLost(
                "worker process died (killed or crashed) while running this case",
                pool_broken=True,
            ) from exc
        except cf.CancelledError as exc:
            raise WorkerLost("task was cancelled") from exc

    def recover(self) -> None:
        self._shutdown(self._pool, cancel=True)
        self._pool = self._new_pool()

    def stop(self, futures) -> bool:
        # No way to learn which pool process runs a task: stop them all.
        self.recover()
        return True

    def close(self, *, cancel: bool = False) -> None:
        if self._released:
            return
        try:
            self._shutdown(self._pool, cancel=cancel)
        finally:
            self._released = True
            _release_safe_path()

    @staticmethod
    def _shutdown(pool: cf.ProcessPoolExecutor, *, cancel: bool) -> None:
        if cancel:
            # Stop running workers too: nobody will record their results.  There is
            # no public API for this before Python 3.14 (terminate_workers).
            # Workers first, then shutdown(wait=True): the pool's thread sees them die and ends;
            # shutdown(wait=False) first races with that thread replacing a finished worker
            # (TypeError traceback from concurrent.futures on stderr).
            procs = list((getattr(pool, "_processes", None) or {}).values())
            for p in procs:
                try:
                    p.terminate()
                except Exception:  # pragma: no cover - already gone
                    pass
            for p in procs:
                try:
                    p.join(timeout=5)
                    if p.is_alive():  # SIGTERM caught or blocked: the case must still end
                        p.kill()
                        p.join(timeout=5)
                except Exception:  # pragma: no cover
                    pass
            pool.shutdown(wait=True, cancel_futures=True)
        else:
            pool.shutdown(wait=True)


def _start_fork_server() -> None:
    """Start the (per-process) fork server now rather than at the first task: it imports the
    preload modules while the caller goes on.  Best effort: the first task starts it otherwise."""
    try:
        from multiprocessing import forkserver

        forkserver.ensure_running()
    except Exception:  # pragma: no cover - e.g. no fork server on this platform
        pass


def cpu_count() -> int:
    """The CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


# --------------------------------------------------------------------------- dask


class DaskExecutor(CaseExecutor):
    """Tasks on a Dask cluster: a scheduler address, an existing Client, or a private LocalCluster.

    Dask itself reschedules the tasks of a worker process that dies (up to
    ``distributed.scheduler.allowed-failures`` times, then ``KilledWorker``).
    """

    name = "dask"

    def __init__(self, scheduler: Any = None, workers: int | None = None, *, connect_timeout: Any = None):
        try:
            import distributed
        except ImportError as exc:
            raise ExecutorError(
                "the dask executor needs the 'distributed' package (pip install 'dask[distributed]')"
            ) from exc
        self._distributed = distributed
        try:
            from distributed.scheduler import KilledWorker
        except ImportError:  # pragma: no cover
            KilledWorker = distributed.KilledWorker
        self._killed_worker = KilledWorker
        self._cluster = None
        self._own_client = True
        if scheduler is not None and isinstance(scheduler, distributed.Client):
            self.client = scheduler
            self._own_client = False
        elif scheduler is not None:
            address = str(scheduler)
            kwargs = {} if connect_timeout is None else {"timeout": connect_timeout}
            try:  # default timeout: dask config distributed.comm.timeouts.connect
                self.client = distributed.Client(address, **kwargs)
            except (OSError, TimeoutError, ValueError) as exc:
                msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                raise ExecutorError(f"cannot connect to Dask scheduler {address!r}: {msg}") from exc
        else:
            _hold_safe_path()  # the spawned worker processes (see _hold_safe_path)
            try:
                self._cluster = distributed.LocalCluster(
                    n_workers=workers or cpu_count(),
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                )
                self.client = distributed.Client(self._cluster)
            except BaseException:
                _release_safe_path()
                raise
        try:
            nthreads = sum(self.client.nthreads().values())
        except Exception:  # pragma: no cover - scheduler without workers yet
            nthreads = 0
        self.capacity = max(2, 2 * nthreads)

    def submit(self, fn, /, *args):
        key = f"gearrattle-case-{uuid.uuid4().hex}"
        return self.client.submit(fn, *args, key=key, pure=False, retries=0)

    def as_completed(self, futures, timeout=None):
        futures = list(futures)
        if not futures:
            return iter(())
        if timeout is None:
            return iter(self._distributed.as_completed(futures))
        return self._completed_within(futures, timeout)

    def _completed_within(self, futures, timeout):
        end = time.monotonic() + timeout
        pending = futures
        while pending:
            try:
                done, pending = self._distributed.wait(pending, timeout=max(0.0, end - time.monotonic()),
                                                       return_when="FIRST_COMPLETED")
            except Exception as exc:  # dask's TimeoutError class differs between versions
                if "Timeout" in type(exc).__name__:
                    raise TimeoutError(str(exc)) from None
                raise
            pending = list(pending)
            yield from done

    def stop(self, futures) -> bool:
        """Cancel the tasks and restart the worker processes running them (a thread cannot be
        stopped; the nanny restarts the process).  Best effort: the cases are recorded as failed
        whatever happens here."""
        keys = {f.key for f in futures}
        try:
            busy = [w for w, ks in self.client.processing().items() if keys & set(ks)]
            self.client.cancel(list(futures), force=True)
            if busy:
                self.client.restart_workers(busy)
        except Exception:  # noqa: BLE001 - e.g. workers without a nanny cannot be restarted
            pass
        return False

    def outcome(self, future):
        try:
            return future.result()
        except self._killed_worker as exc:
            raise WorkerLost(
                "worker process died while running this case, on every retry (Dask KilledWorker)",
                retried=True,
            ) from exc
        except Exception as exc:  # cancelled, lost, deserialisation problems ...
            first = str(exc).splitlines()[0] if str(exc) else ""
            raise WorkerLost(f"dask task lost: {type(exc).__name__}: {first}".rstrip(": ")) from exc

    def close(self, *, cancel: bool = False) -> None:
        if self._own_client:
            try:
                self.client.close()
            finally:
                if self._cluster is not None:
                    try:
                        self._cluster.close()
                    finally:
                        self._cluster = None
                        _release_safe_path()


def make_executor(
    kind: str | CaseExecutor | None, *, scheduler=None, workers=None, preload=(), reuse_workers=True
) -> CaseExecutor:
    """Build the executor for ``run_sweep``: ``"local"``, ``"dask"`` or ``None`` (dask iff a scheduler is given)."""
    if isinstance(kind, CaseExecutor):
        return kind
    if kind is None:
        kind = "dask" if scheduler is not None else "local"
    if kind == "local":
        if scheduler is not None:
            raise ExecutorError("a Dask scheduler was given but executor='local'")
        return LocalProcessExecutor(workers, preload=preload, reuse_workers=reuse_workers)
    if kind == "dask":
        return DaskExecutor(scheduler, workers)
    raise ExecutorError(f"unknown executor {kind!r} (use 'local' or 'dask')")
