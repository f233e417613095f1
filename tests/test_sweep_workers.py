"""The local pool keeps its worker processes across cases (the default) or runs each case in a fresh
one (``isolate`` / ``gearrattle sweep --isolate``); a timeout or a crash in a kept pool is recorded
and the cases after it still run, on a new pool that is kept again."""

from __future__ import annotations

import json
import sqlite3
import sys
import textwrap
from pathlib import Path

import pytest

TESTS_DIR = Path(__file__).resolve().parent
if str(TESTS_DIR) not in sys.path:  # the helper module must be importable here and in the workers
    sys.path.insert(0, str(TESTS_DIR))

import sweep_helpers  # noqa: E402

from gearrattle.cli_sweep import sweep_main  # noqa: E402
from gearrattle.runs.assembled import find_model_file  # noqa: E402
from gearrattle.runs.sweep import run_sweep  # noqa: E402
from gearrattle.runs.sweep_spec import load_sweep  # noqa: E402

DUMMY_MODEL = 'name = "not a gearrattle model: the helper case functions ignore it"\n'


def rows_by_h1(path: Path) -> dict[float, dict]:
    with sqlite3.connect(path) as con:
        con.row_factory = sqlite3.Row
        return {json.loads(r["params"])["clutch.H1"]: dict(r) for r in con.execute("SELECT * FROM cases")}


def helper_sweep(tmp_path: Path, options: str, h1s=(0.0, 0.05, 0.1, 0.15)) -> Path:
    (tmp_path / "model.toml").write_text(DUMMY_MODEL)
    p = tmp_path / "s.toml"
    p.write_text(textwrap.dedent(f"""\
        model = "model.toml"
        outputs = ["gi_1"]
        [options]
        {options}
        [grid]
        "clutch.H1" = {list(h1s)}
        """))
    return p


# --------------------------------------------------------------------------- the real case function
@pytest.fixture(scope="module")
def paper_sweep(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("paper")
    p = folder / "paper.toml"
    p.write_text(textwrap.dedent(f"""\
        model = {json.dumps(str(find_model_file("paper_idle").resolve()))}
        outputs = ["gi_mesh1", "build_time"]
        [options]
        t_end = 0.1
        transient = 0.05
        [grid]
        "clutch.H_1" = [0.0, 0.1, 0.2]
        "clutch.H_2" = [0.0, 1.0]
        """))
    return p


def workers_and_builds(path: Path) -> list[tuple[str, float]]:
    with sqlite3.connect(path) as con:
        rows = con.execute("SELECT worker, outputs, status FROM cases").fetchall()
    assert [s for _, _, s in rows] == ["ok"] * 6, rows
    return [(w, json.loads(o)["build_time"]) for w, o, _ in rows]


def test_kept_workers_assemble_the_model_once_each(paper_sweep, tmp_path):
    res = run_sweep(paper_sweep, "gearrattle.runs.cases:run_case", tmp_path / "r.sqlite", workers=2, progress=False)
    assert res.ok
    rows = workers_and_builds(tmp_path / "r.sqlite")
    workers = {w for w, _ in rows}
    assert 1 <= len(workers) <= 2, rows          # 6 cases on at most 2 processes
    for w in workers:                             # each built the model in its first case only
        builds = [b for ww, b in rows if ww == w]
        assert sum(b > 0 for b in builds) == 1 and builds.count(0.0) == len(builds) - 1, rows


def test_isolate_runs_every_case_in_a_fresh_process(paper_sweep, tmp_path):
    res = run_sweep(paper_sweep, "gearrattle.runs.cases:run_case", tmp_path / "r.sqlite", workers=2,
                    progress=False, isolate=True)
    assert res.ok
    rows = workers_and_builds(tmp_path / "r.sqlite")
    assert len({w for w, _ in rows}) == 6, rows
    assert all(b > 0 for _, b in rows), rows      # every process assembles (from the cache) for itself


# --------------------------------------------------------------------------- the command line
def test_cli_default_keeps_workers_and_isolate_does_not(tmp_path, capsys):
    sweep = helper_sweep(tmp_path, "", h1s=(0.0, 0.05, 0.1, 0.15, 0.2, 0.25))
    common = [str(sweep), "--case-fn", "sweep_helpers:oscillator", "--no-progress", "-j", "2"]
    assert sweep_main(common + ["-o", str(tmp_path / "kept.sqlite")]) == 0
    assert sweep_main(common + ["-o", str(tmp_path / "fresh.sqlite"), "--isolate"]) == 0
    kept = {r["worker"] for r in rows_by_h1(tmp_path / "kept.sqlite").values()}
    fresh = {r["worker"] for r in rows_by_h1(tmp_path / "fresh.sqlite").values()}
    assert 1 <= len(kept) <= 2 and len(fresh) == 6, (kept, fresh)
    capsys.readouterr()
    assert sweep_main(common + ["--isolate", "--reuse-workers"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--isolate" in err and "Traceback" not in err, err


# --------------------------------------------------------------------------- failures in a kept pool
def test_a_timeout_in_a_kept_pool_is_recorded_and_the_later_cases_run(tmp_path):
    log = tmp_path / "log"
    log.mkdir()
    sweep = helper_sweep(tmp_path, f'hang_h1 = [0.05]\nlog_dir = "{log.as_posix()}"')
    res = run_sweep(load_sweep(sweep), sweep_helpers.hangs_for, tmp_path / "r.sqlite", workers=1, progress=False,
                    case_timeout=2.0)
    assert (res.n_ok, res.n_failed) == (3, 1)
    rows = rows_by_h1(tmp_path / "r.sqlite")
    assert rows[0.05]["status"] == "failed" and rows[0.05]["error"].startswith("CaseTimeout: timed out after 2 s")
    assert all(rows[h]["status"] == "ok" for h in (0.0, 0.1, 0.15))
    # the hanging worker was stopped; the cases after it share one new, kept worker
    assert rows[0.1]["worker"] == rows[0.15]["worker"] != rows[0.0]["worker"], rows


def test_a_crash_in_a_kept_pool_is_rerun_and_the_later_cases_run(tmp_path):
    log, die = tmp_path / "log", tmp_path / "die"
    log.mkdir()
    die.mkdir()
    sweep = helper_sweep(tmp_path, f'die_h1 = [0.05]\ndie_dir = "{die.as_posix()}"\nlog_dir = "{log.as_posix()}"')
    res = run_sweep(load_sweep(sweep), sweep_helpers.dies_once, tmp_path / "r.sqlite", workers=1, progress=False)
    assert res.ok and res.n_run == 4
    rows = rows_by_h1(tmp_path / "r.sqlite")
    runs = [f.name for f in log.iterdir()]
    assert sum(name.startswith(rows[0.05]["case_id"]) for name in runs) == 2  # died once, then ran alone
    assert len(list(die.iterdir())) == 1 and len(runs) == 5
    assert rows[0.1]["worker"] == rows[0.15]["worker"] != rows[0.0]["worker"], rows


def test_a_case_that_always_kills_its_worker_is_recorded_failed_and_the_later_cases_run(tmp_path):
    die = tmp_path / "die"
    die.mkdir()
    sweep = helper_sweep(tmp_path, f'die_h1 = [0.05]\ndie_dir = "{die.as_posix()}"\ndeath = "always-exit"')
    res = run_sweep(load_sweep(sweep), sweep_helpers.dies_once, tmp_path / "r.sqlite", workers=1, progress=False)
    assert (res.n_ok, res.n_failed) == (3, 1)
    rows = rows_by_h1(tmp_path / "r.sqlite")
    assert rows[0.05]["error"].startswith("WorkerDied: worker process died") and "running alone" in rows[0.05]["error"]
    assert rows[0.1]["worker"] == rows[0.15]["worker"] != rows[0.0]["worker"], rows
