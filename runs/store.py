"""The results file of a sweep: SQLite (:class:`ResultStore`), its lock, the ``.npz`` histories, and
:class:`SweepResult` (what a run did, and the table of a sweep's cases).

Only the sweep's parent process writes it: WAL journal, ``synchronous=FULL``, one ``BEGIN
IMMEDIATE`` transaction per recorded case, so a process killed at any moment leaves the file
consistent.  Schema (``SCHEMA_VERSION`` 1)::

    cases(case_id TEXT PRIMARY KEY,   -- sha256 hex, see sweep_spec.case_id()
          params TEXT,                -- JSON object {"clutch.H1": 0.05, ...}
          status TEXT,                -- 'ok' | 'failed'
          outputs TEXT,               -- JSON object of finite scalars (NULL if failed)
          error TEXT,                 -- one line "ExcType: message" (NULL if ok)
          traceback TEXT,             -- full traceback of a failed case
          wall_time REAL,             -- seconds in the case function, on the worker
          worker TEXT,                -- "host:pid" of the worker process
          started_at TEXT, finished_at TEXT,   -- ISO 8601 UTC
          attempts INTEGER,           -- how many times a result was recorded
          history TEXT,               -- .npz file in <results>.histories/, '' if none, NULL if not asked
          run_id INTEGER)             -- runs.run_id of the run that wrote the row
    runs(run_id, sweep, executor, host, pid, started_at, finished_at,
         status 'running'|'finished'|'interrupted'|'error'|'aborted',
         n_cases, n_todo, n_ok, n_failed)
    meta(key, value)                  -- schema_version, ...
    VIEW results                      -- case_id, status, one column per parameter
                                      -- and output of the last sweep run, error, ...

The file is locked (:func:`results_lock`, ``<results>.lock``, flock) on its resolved path, so two
runs reaching it through different links exclude each other.
"""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import math
import os
import socket
import sqlite3
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .sweep_spec import SweepError, SweepSpec, is_number, load_sweep, one_line, utcnow

__all__ = ["SCHEMA_VERSION", "ResultStore", "SweepResult", "histories_dir", "remove_stale_temp_files",
           "results_lock", "row_is_done", "write_npz"]

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS runs (
    run_id      INTEGER PRIMARY KEY AUTOINCREMENT,
    sweep       TEXT NOT NULL,
    executor    TEXT NOT NULL,
    host        TEXT NOT NULL,
    pid         INTEGER NOT NULL,
    started_at  TEXT NOT NULL,
    finished_at TEXT,
    status      TEXT NOT NULL CHECK (status IN ('running', 'finished', 'interrupted', 'error', 'aborted')),
    n_cases     INTEGER NOT NULL,
    n_todo      INTEGER NOT NULL,
    n_ok        INTEGER,
    n_failed    INTEGER
);
CREATE TABLE IF NOT EXISTS cases (
    case_id     TEXT PRIMARY KEY,
    params      TEXT NOT NULL,
    status      TEXT NOT NULL CHECK (status IN ('ok', 'failed')),
    outputs     TEXT,
    error       TEXT,
    traceback   TEXT,
    wall_time   REAL,
    worker      TEXT,
    started_at  TEXT,
    finished_at TEXT NOT NULL,
    attempts    INTEGER NOT NULL DEFAULT 1,
    history     TEXT,
    run_id      INTEGER REFERENCES runs(run_id)
);
CREATE INDEX IF NOT EXISTS cases_status ON cases(status);
"""

_CASE_COLUMNS = (
    "case_id", "params", "status", "outputs", "error", "traceback", "wall_time",
    "worker", "started_at", "finished_at", "attempts", "history", "run_id",
)


def _sql_ident(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


class ResultStore:
    """The SQLite results file.  Only the sweep's parent process writes it.

    WAL journal, ``synchronous=FULL``, one ``BEGIN IMMEDIATE`` transaction per
    recorded case: a process killed at any moment leaves the file consistent
    (the last case either fully recorded or not at all).
    """

    def __init__(self, path: str | os.PathLike, *, readonly: bool = False):
        self.path = Path(path)
        try:
            if readonly:
                uri = self.path.resolve().as_uri() + "?mode=ro"
                self.conn = sqlite3.connect(uri, uri=True, timeout=30, isolation_level=None)
            else:
                self.conn = sqlite3.connect(self.path, timeout=30, isolation_level=None)
            self.conn.execute("PRAGMA busy_timeout = 30000")
            if not readonly:
                mode = self.conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
                if str(mode).lower() != "wal":  # pragma: no cover - e.g. some network file systems
                    log.warning("%s: SQLite refused WAL mode (%s)", self.path, mode)
                self.conn.execute("PRAGMA synchronous = FULL")
                self._init_schema()
            else:
                self._check_version()
        except sqlite3.DatabaseError as exc:
            raise SweepError(f"{self.path}: cannot use results file: {exc}") from None

    def close(self) -> None:
        self.conn.close()

    @contextlib.contextmanager
    def transaction(self):
        """One write transaction; a failure of SQLite (disk full, file locked too long ...) is a
        one-line :class:`SweepError`, and what was committed before stays."""
        try:
            self.conn.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as exc:
            raise self._write_error(exc) from None
        try:
            yield self.conn
            self.conn.execute("COMMIT")
        except BaseException as exc:
            with contextlib.suppress(sqlite3.Error):
                self.conn.execute("ROLLBACK")
            if isinstance(exc, sqlite3.Error):
                raise self._write_error(exc) from None
            raise

    def _write_error(self, exc: sqlite3.Error) -> SweepError:
        return SweepError(f"{self.path}: cannot write the results file ({one_line(exc)})")

    def _check_version(self) -> None:
        try:
            row = self.conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        except sqlite3.OperationalError:
            raise SweepError(f"{self.path}: not a gearrattle results file (no meta table)") from None
        if row is None or int(row[0]) != SCHEMA_VERSION:
            found = row[0] if row else "none"
            raise SweepError(f"{self.path}: results schema version {found}, this gearrattle uses {SCHEMA_VERSION}")

    def _init_schema(self) -> None:
        with self.transaction() as c:
            for stmt in _SCHEMA.split(";"):
                if stmt.strip():
                    c.execute(stmt)
            c.execute(
                "INSERT OR IGNORE INTO meta(key, value) VALUES ('schema_version', ?), ('created_at', ?)",
                (str(SCHEMA_VERSION), utcnow()),
            )
        self._check_version()

    # runs ------------------------------------------------------------------
    def mark_aborted_runs(self) -> None:
        """Call with the results lock held: a run still marked 'running' was killed."""
        with self.transaction() as c:
            c.execute("UPDATE runs SET status = 'aborted' WHERE status = 'running'")

    def begin_run(self, spec: SweepSpec, executor: str, n_cases: int, n_todo: int) -> int:
        with self.transaction() as c:
            cur = c.execute(
                "INSERT INTO runs(sweep, executor, host, pid, started_at, status, n_cases, n_todo)"
                " VALUES (?, ?, ?, ?, ?, 'running', ?, ?)",
                (str(spec.path), executor, socket.gethostname(), os.getpid(), utcnow(), n_cases, n_todo),
            )
            return int(cur.lastrowid)

    def end_run(self, run_id: int, status: str, n_ok: int, n_failed: int) -> None:
        with self.transaction() as c:
            c.execute(
                "UPDATE runs SET status = ?, finished_at = ?, n_ok = ?, n_failed = ? WHERE run_id = ?",
                (status, utcnow(), n_ok, n_failed, run_id),
            )

    # cases -----------------------------------------------------------------
    def record(self, case: dict, res: Mapping[str, Any], history: str | None, run_id: int | None) -> None:
        outputs = res.get("outputs")
        row = (
            case["id"],
            json.dumps(case["params"], sort_keys=True),
            res["status"],
            None if outputs is None else json.dumps(outputs, sort_keys=True, allow_nan=False),
            res.get("error"),
            res.get("traceback"),
            res.get("wall_time"),
            res.get("worker"),
            res.get("started_at"),
            res.get("finished_at") or utcnow(),
            history,
            run_id,
        )
        with self.transaction() as c:
            c.execute(
                "INSERT INTO cases(case_id, params, status, outputs, error, traceback, wall_time, worker,"
                " started_at, finished_at, history, run_id) VALUES (?,?,?,?,?,?,?,?,?,?,?,?)"
                " ON CONFLICT(case_id) DO UPDATE SET params = excluded.params, status = excluded.status,"
                " outputs = excluded.outputs, error = excluded.error, traceback = excluded.traceback,"
                " wall_time = excluded.wall_time, worker = excluded.worker, started_at = excluded.started_at,"
                " finished_at = excluded.finished_at, history = excluded.history, run_id = excluded.run_id,"
                " attempts = cases.attempts + 1",
                row,
            )

    def fetch(self, ids: Iterable[str] | None = None) -> dict[str, dict]:
        cur = self.conn.execute(f"SELECT {', '.join(_CASE_COLUMNS)} FROM cases")
        wanted = None if ids is None else set(ids)
        out = {}
        for r in cur:
            d = dict(zip(_CASE_COLUMNS, r))
            if wanted is None or d["case_id"] in wanted:
                d["params"] = json.loads(d["params"])
                d["outputs"] = None if d["outputs"] is None else json.loads(d["outputs"])
                out[d["case_id"]] = d
        return out

    def make_view(self, spec: SweepSpec, output_names: Sequence[str]) -> None:
        cols = ["case_id", "status"]
        for p in spec.parameters:
            cols.append(f"json_extract(params, {_sql_str('$.' + json.dumps(p))}) AS {_sql_ident(p)}")
        for o in output_names:
            alias = o if o not in spec.parameters else f"out:{o}"
            cols.append(f"json_extract(outputs, {_sql_str('$.' + json.dumps(o))}) AS {_sql_ident(alias)}")
        cols += ["error", "wall_time", "worker", "finished_at", "attempts", "history"]
        try:
            with self.transaction() as c:
                c.execute("DROP VIEW IF EXISTS results")
                c.execute(f"CREATE VIEW results AS SELECT {', '.join(cols)} FROM cases")
        except sqlite3.DatabaseError as exc:  # pragma: no cover - SQLite without JSON functions
            log.warning("%s: could not create the 'results' view: %s", self.path, exc)


def _sql_str(s: str) -> str:
    return "'" + s.replace("'", "''") + "'"


@contextlib.contextmanager
def results_lock(results_path: Path):
    """Refuse a second concurrent run on the same results file (released even on SIGKILL)."""
    results_path = results_path.resolve()
    lock_path = results_path.with_name(results_path.name + ".lock")
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip()
            except OSError:  # pragma: no cover
                holder = "?"
            raise SweepError(
                f"{results_path}: in use by another sweep run ({holder or 'unknown process'})"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)


def histories_dir(results_path: Path) -> Path:
    return results_path.with_name(results_path.stem + ".histories")


def write_npz(directory: Path, name: str, arrays: Mapping[str, Any]) -> None:
    import numpy as np

    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / f".{name}.tmp-{os.getpid()}"
    try:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, directory / name)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def remove_stale_temp_files(directory: Path) -> int:
    n = 0
    if directory.is_dir():
        for p in directory.glob(".*.tmp-*"):
            with contextlib.suppress(OSError):
                p.unlink()
                n += 1
    return n


# --------------------------------------------------------------------------- a sweep's rows


def row_is_done(row: Mapping[str, Any] | None, spec: SweepSpec, hist_dir: Path, keep_histories: bool) -> bool:
    if row is None or row["status"] != "ok" or row["outputs"] is None:
        return False
    outs = row["outputs"]
    for k in spec.outputs:
        v = outs.get(k)
        if not is_number(v) or not math.isfinite(v):
            return False
    if keep_histories:
        h = row["history"]
        if h is None or (h and not (hist_dir / h).is_file()):
            return False
    return True


@dataclass
class SweepResult:
    """What a sweep run did, and access to the results table for the sweep's cases."""

    spec: SweepSpec
    results_path: Path
    n_total: int = 0
    n_skipped: int = 0  # already finished before this run
    n_run: int = 0  # results recorded by this run (ok or failed)
    n_ok: int = 0
    n_failed: int = 0
    n_missing: int = 0  # not in the table at all (interrupted run)
    wall_time: float = 0.0
    interrupted: bool = False

    @classmethod
    def open(cls, spec: SweepSpec | str | os.PathLike, results_path: str | os.PathLike) -> SweepResult:
        """The results of ``spec`` found in an existing results file (nothing is run)."""
        spec = spec if isinstance(spec, SweepSpec) else load_sweep(spec)
        res = cls(spec=spec, results_path=Path(results_path))
        res._count()
        return res

    @property
    def ok(self) -> bool:
        return self.n_ok == self.n_total

    def _spec_cases(self) -> list[dict]:
        cached = self.__dict__.get("_cases")
        if cached is None:
            cached = self.__dict__["_cases"] = self.spec.cases()
        return cached

    def _count(self) -> None:
        rows = self.rows()
        self.n_total = len(self._spec_cases())
        self.n_ok = sum(r["status"] == "ok" for r in rows)
        self.n_failed = sum(r["status"] == "failed" for r in rows)
        self.n_missing = self.n_total - len(rows)

    def rows(self) -> list[dict]:
        """Rows of this sweep's cases present in the table, in case order.

        Each: ``case_id, index, params (dict), status, outputs (dict | None), error,
        traceback, wall_time, worker, started_at, finished_at, attempts, history, run_id``.
        """
        cases = self._spec_cases()
        store = ResultStore(self.results_path, readonly=True)
        try:
            found = store.fetch(c["id"] for c in cases)
        finally:
            store.close()
        out = []
        for c in cases:
            r = found.get(c["id"])
            if r is not None:
                out.append({"case_id": c["id"], "index": c["index"], **{k: v for k, v in r.items() if k != "case_id"}})
        return out

    def failed(self) -> list[dict]:
        return [r for r in self.rows() if r["status"] != "ok"]

    def _table(self) -> tuple[list[str], list[dict]]:
        rows = self.rows()
        params = self.spec.parameters
        outputs = list(self.spec.outputs) or list(
            dict.fromkeys(k for r in rows for k in (r["outputs"] or {}))
        )
        out_cols = [o if o not in params else f"out:{o}" for o in outputs]
        fixed = ["case_id", "index", "status"]
        tail = ["error", "wall_time", "worker", "finished_at", "attempts", "history"]
        flat = []
        for r in rows:
            d = {k: r[k] for k in fixed}
            for p in params:
                d[p] = r["params"].get(p)
            outs = r["outputs"] or {}
            for o, col in zip(outputs, out_cols):
                d[col] = outs.get(o)
            for k in tail:
                d[k] = r[k]
            flat.append(d)
        return fixed + params + out_cols + tail, flat

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write one line per case: ids, status, parameter and output columns, error ..."""
        columns, flat = self._table()
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=columns)
            w.writeheader()
            w.writerows(flat)
        os.replace(tmp, path)
        return path

    def to_dataframe(self):
        """The same table as :meth:`to_csv` as a pandas DataFrame (needs pandas)."""
        try:
            import pandas as pd
        except ImportError as exc:
            raise ImportError("SweepResult.to_dataframe() needs pandas (pip install pandas)") from exc
        columns, flat = self._table()
        return pd.DataFrame(flat, columns=columns)

    def history(self, case_id: str) -> dict:
        """The stored time histories of one case (``run_sweep(store_histories=True)``)."""
        import numpy as np

        r = next((r for r in self.rows() if r["case_id"] == case_id), None)
        if r is None or not r["history"]:
            raise KeyError(f"no stored history for case {case_id}")
        with np.load(histories_dir(self.results_path) / r["history"]) as z:
            return {k: z[k] for k in z.files}
