"""Tests of the sweep runner (gearrattle.runs.sweep, sweep_spec, store): spec, ids, resume, failures, crashes,
kills, Dask."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import random
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

TESTS_DIR = Path(__file__).resolve().parent
if str(TESTS_DIR) not in sys.path:  # the helper module must be importable here and in the workers
    sys.path.insert(0, str(TESTS_DIR))

import sweep_helpers  # noqa: E402

from gearrattle.runs.store import results_lock  # noqa: E402
from gearrattle.runs.sweep import run_sweep  # noqa: E402
from gearrattle.runs.sweep_spec import SweepError, SweepSpecError, load_sweep  # noqa: E402
from gearrattle.cli_sweep import sweep_main  # noqa: E402

MODEL = 'name = "test idle model"\n[clutch]\nH1 = 0.0\nH2 = 0.0\n'


def write_sweep(tmp_path: Path, body: str, name: str = "sweep.toml", model: str | None = MODEL) -> Path:
    if model is not None:
        (tmp_path / "model.toml").write_text(model)
    p = tmp_path / name
    p.write_text(textwrap.dedent(body))
    return p


def basic_sweep(tmp_path: Path, options: str = "", grid: str | None = None, name: str = "sweep.toml") -> Path:
    grid = grid or '"clutch.H1" = [0.0, 0.05, 0.1]\n"clutch.H2" = [0.0, 1.0]\n'
    body = f'model = "model.toml"\noutputs = ["gi_1", "gi_2"]\n[options]\nt_end = 2.0\n{options}\n[grid]\n{grid}'
    return write_sweep(tmp_path, body, name)


def db_rows(path: Path) -> list[dict]:
    con = sqlite3.connect(path)
    con.row_factory = sqlite3.Row
    try:
        return [dict(r) for r in con.execute("SELECT * FROM cases ORDER BY case_id")]
    finally:
        con.close()


def executions(log_dir: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    for f in log_dir.iterdir():
        cid = f.name.split(".")[0]
        counts[cid] = counts.get(cid, 0) + 1
    return counts


def assert_each_case_once_ok(spec, results: Path, outputs=("gi_1", "gi_2")) -> list[dict]:
    rows = db_rows(results)
    ids = [r["case_id"] for r in rows]
    assert len(ids) == len(set(ids))
    assert sorted(ids) == sorted(c["id"] for c in spec.cases())
    for r in rows:
        assert r["status"] == "ok", r
        outs = json.loads(r["outputs"])
        assert all(math.isfinite(outs[k]) for k in outputs), r
    return rows


# --------------------------------------------------------------------------- spec & ids


def test_grid_expansion_and_explicit_cases(tmp_path):
    p = basic_sweep(tmp_path, grid='"clutch.H1" = [0.0, 0.05, 0.1]\n"clutch.H2" = [0.0, 1.0]\n'
                    '[[cases]]\n"clutch.H1" = 0.2\n[[cases]]\n"clutch.H1" = 0.05\n"clutch.H2" = 1.0\n')
    spec = load_sweep(p)
    cases = spec.cases()
    # 3 x 2 grid + 1 new explicit case; the second explicit case duplicates a grid case
    assert [c["params"] for c in cases] == [
        {"clutch.H1": 0.0, "clutch.H2": 0.0}, {"clutch.H1": 0.0, "clutch.H2": 1.0},
        {"clutch.H1": 0.05, "clutch.H2": 0.0}, {"clutch.H1": 0.05, "clutch.H2": 1.0},
        {"clutch.H1": 0.1, "clutch.H2": 0.0}, {"clutch.H1": 0.1, "clutch.H2": 1.0},
        {"clutch.H1": 0.2},
    ]
    assert [c["index"] for c in cases] == list(range(7))
    assert len({c["id"] for c in cases}) == 7
    assert all(len(c["id"]) == 64 and int(c["id"], 16) >= 0 for c in cases)
    assert spec.model == (tmp_path / "model.toml").resolve()
    assert spec.model_text == MODEL and spec.outputs == ("gi_1", "gi_2") and spec.options == {"t_end": 2.0}
    assert spec.parameters == ["clutch.H1", "clutch.H2"]


def test_unquoted_dotted_keys_are_parameter_names(tmp_path):
    p = write_sweep(tmp_path, 'model = "model.toml"\n[grid]\nclutch.H1 = [0.0, 0.1]\n[[cases]]\nclutch.H2 = 3\n')
    assert [c["params"] for c in load_sweep(p).cases()] == [
        {"clutch.H1": 0.0}, {"clutch.H1": 0.1}, {"clutch.H2": 3}]


def test_case_ids_stable_under_reordering(tmp_path):
    a = write_sweep(tmp_path, """
        model = "model.toml"
        preset = "starved"
        [options]
        t_end = 3.0
        seed = 7
        [grid]
        "clutch.H1" = [0.0, 0.05, 0.1]
        "clutch.H2" = [0, 1]
        [[cases]]
        "clutch.H1" = 0.2
        """, "a.toml")
    # other key order, reversed values, 1 written as 1.0, a grid case moved to [[cases]]
    # and the explicit case moved into the grid
    b = write_sweep(tmp_path, """
        model = "model.toml"
        preset = "starved"
        [options]
        seed = 7.0
        t_end = 3
        [grid]
        "clutch.H2" = [1.0, 0.0]
        "clutch.H1" = [0.1, 0.0]
        [[cases]]
        "clutch.H2" = 0
        "clutch.H1" = 0.05
        [[cases]]
        "clutch.H1" = 0.05
        "clutch.H2" = 1
        [[cases]]
        "clutch.H1" = 0.2
        """, "b.toml")
    ids_a = {c["id"]: c["params"] for c in load_sweep(a).cases()}
    ids_b = {c["id"]: c["params"] for c in load_sweep(b).cases()}
    assert len(ids_a) == 7 and set(ids_a) == set(ids_b)

    base = load_sweep(a)
    params = {"clutch.H1": 0.05, "clutch.H2": 1}
    assert base.case_id(params) == base.case_id({"clutch.H2": 1.0, "clutch.H1": 0.05})
    # ... and they change with every input that defines a case
    others = []
    for body in (
        a.read_text().replace('preset = "starved"', 'preset = "full"'),
        a.read_text().replace("seed = 7", "seed = 8"),
        a.read_text().replace('preset = "starved"\n', ""),
    ):
        q = tmp_path / "c.toml"
        q.write_text(body)
        others.append(load_sweep(q).case_id(params))
    (tmp_path / "model.toml").write_text(MODEL + "# edited\n")
    others.append(load_sweep(a).case_id(params))
    assert len({base.case_id(params), *others}) == 5


def test_case_ids_stable_under_reordering_property():
    hyp = pytest.importorskip("hypothesis")
    st = pytest.importorskip("hypothesis.strategies")
    from gearrattle.runs.sweep_spec import SweepSpec

    values = st.lists(st.floats(-1e6, 1e6, allow_nan=False) | st.integers(-1000, 1000),
                      min_size=1, max_size=4, unique_by=float)
    grids = st.dictionaries(st.sampled_from(["clutch.H1", "clutch.H2", "mesh.c", "oil.nu"]), values,
                            min_size=1, max_size=3)

    @hyp.settings(max_examples=60, deadline=None)
    @hyp.given(grid=grids, rnd=st.randoms(use_true_random=False))
    def check(grid, rnd):
        def spec(g, extra=()):
            return SweepSpec(path=Path("s.toml"), model=Path("m.toml"), model_sha256="0" * 64, model_text="",
                             options={"t_end": 1.0}, grid=g, extra_cases=tuple(extra))

        keys = list(grid)
        rnd.shuffle(keys)
        shuffled = {k: rnd.sample(grid[k], len(grid[k])) for k in keys}
        a, b = spec(grid).cases(), spec(shuffled).cases()
        assert {c["id"] for c in a} == {c["id"] for c in b}
        assert len(a) == math.prod(len(v) for v in grid.values())
        # the same cases given explicitly, in random order, have the same ids too
        explicit = [dict(c["params"]) for c in a]
        rnd.shuffle(explicit)
        assert {c["id"] for c in spec({}, explicit).cases()} == {c["id"] for c in a}

    check()


MALFORMED = [
    ('model = "model.toml"\nbogus = 1\n[grid]\nx = [1]\n', ["unknown key 'bogus'"]),
    ('model = "model.toml"\n[grid]\n', ["'grid'", "empty"]),
    ('model = "model.toml"\n', ["'grid'", "nothing to run"]),
    ('model = "model.toml"\n[grid]\n"clutch.H1" = []\n', ['grid["clutch.H1"]', "empty"]),
    ('model = "model.toml"\n[grid]\n"clutch.H1" = [0.0, "abc"]\n', ['grid["clutch.H1"][1]', "non-numeric", "'abc'"]),
    ('model = "model.toml"\n[grid]\n"clutch.H1" = [true]\n', ['grid["clutch.H1"][0]', "non-numeric"]),
    ('model = "model.toml"\n[grid]\n"clutch.H1" = 0.1\n', ['grid["clutch.H1"]', "list"]),
    ('model = "model.toml"\n[grid]\n"clutch.H1" = [nan]\n', ['grid["clutch.H1"][0]', "non-finite"]),
    ('model = "model.toml"\n[[cases]]\n"clutch.H2" = "stiff"\n', ['cases[0]["clutch.H2"]', "non-numeric"]),
    ('[grid]\n"clutch.H1" = [0.0]\n', ["missing required key 'model'"]),
    ('model = "nowhere.toml"\n[grid]\n"clutch.H1" = [0.0]\n', ["key 'model'", "'nowhere.toml' not found"]),
    ('model = 3\n[grid]\nx = [0.0]\n', ["key 'model'"]),
    ('model = "model.toml"\noutputs = "gi_1"\n[grid]\nx = [0.0]\n', ["key 'outputs'"]),
    ('model = "model.toml"\npreset = 1\n[grid]\nx = [0.0]\n', ["key 'preset'"]),
    ('model = "model.toml"\n[grid]\nx == [0.0]\n', ["invalid TOML", "line 3"]),
]


@pytest.mark.parametrize("body,expected", MALFORMED, ids=[m[1][0] for m in MALFORMED])
def test_malformed_sweep_files_give_one_line_errors(tmp_path, body, expected):
    p = write_sweep(tmp_path, body, "bad.toml")
    with pytest.raises(SweepSpecError) as err:
        load_sweep(p)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"{p}: ")
    for e in expected:
        assert e in msg, msg


def test_missing_sweep_file(tmp_path):
    with pytest.raises(SweepSpecError, match="nope.toml: sweep file not found"):
        load_sweep(tmp_path / "nope.toml")


# --------------------------------------------------------------------------- runs


def test_rerun_executes_nothing_and_rows_are_unique(tmp_path):
    log = tmp_path / "log"
    log.mkdir()
    p = basic_sweep(tmp_path, options=f'log_dir = "{log}"')
    spec = load_sweep(p)
    out = tmp_path / "res" / "r.sqlite"

    r1 = run_sweep(spec, sweep_helpers.oscillator, out, workers=2, progress=False, isolate=True)
    assert (r1.n_total, r1.n_run, r1.n_ok, r1.n_failed, r1.n_skipped) == (6, 6, 6, 0, 0) and r1.ok
    assert sum(executions(log).values()) == 6
    rows = assert_each_case_once_ok(spec, out)
    assert {r["attempts"] for r in rows} == {1}
    assert all(r["worker"] and r["wall_time"] >= 0 and r["finished_at"] for r in rows)
    assert len({r["worker"] for r in rows}) == 6  # a fresh process per case

    # rerun with the cases listed in another order: nothing runs
    p.write_text(p.read_text().replace("[0.0, 0.05, 0.1]", "[0.1, 0.0, 0.05]"))
    r2 = run_sweep(load_sweep(p), "sweep_helpers:oscillator", out, workers=2, progress=False)
    assert (r2.n_run, r2.n_skipped, r2.n_ok) == (0, 6, 6)
    assert sum(executions(log).values()) == 6
    assert db_rows(out) == rows

    con = sqlite3.connect(out)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    # the convenience view has one column per parameter and output
    view = con.execute('SELECT "clutch.H1", "clutch.H2", gi_1, gi_2 FROM results WHERE status = \'ok\'').fetchall()
    assert len(view) == 6 and {v[0] for v in view} == {0.0, 0.05, 0.1}
    assert [r[0] for r in con.execute("SELECT status FROM runs ORDER BY run_id")] == ["finished"]
    con.close()

    # exports
    table = r2.rows()
    assert [r["index"] for r in table] == list(range(6))
    assert all(set(r["outputs"]) == {"gi_1", "gi_2"} for r in table)
    csv_text = r2.to_csv(tmp_path / "r.csv").read_text().splitlines()
    assert csv_text[0].split(",")[:7] == ["case_id", "index", "status", "clutch.H1", "clutch.H2", "gi_1", "gi_2"]
    assert len(csv_text) == 7


def test_to_dataframe(tmp_path):
    pd = pytest.importorskip("pandas", reason="pandas is optional")
    spec = load_sweep(basic_sweep(tmp_path, grid='"clutch.H1" = [0.0, 0.1]\n[[cases]]\n"clutch.H2" = 1.0\n'))
    res = run_sweep(spec, sweep_helpers.oscillator, tmp_path / "r.sqlite", workers=2, progress=False)
    df = res.to_dataframe()
    assert isinstance(df, pd.DataFrame) and len(df) == 3
    assert list(df.columns[:7]) == ["case_id", "index", "status", "clutch.H1", "clutch.H2", "gi_1", "gi_2"]
    np.testing.assert_allclose(df["gi_1"].to_numpy(), [r["outputs"]["gi_1"] for r in res.rows()])
    assert df["clutch.H2"].isna().tolist() == [True, True, False]


def test_failed_cases_are_recorded_and_only_they_rerun(tmp_path):
    log = tmp_path / "log"
    log.mkdir()
    fixed = tmp_path / "fixed"
    p = basic_sweep(tmp_path, options=f'log_dir = "{log}"\nfixed = "{fixed}"\nfail_h1 = [0.05]\nnan_h1 = [0.1]')
    spec = load_sweep(p)
    out = tmp_path / "r.sqlite"

    r1 = run_sweep(spec, sweep_helpers.raises_for, out, workers=2, progress=False)
    assert (r1.n_ok, r1.n_failed, r1.ok) == (2, 4, False)
    rows = {json.dumps(json.loads(r["params"]), sort_keys=True): r for r in db_rows(out)}
    assert len(rows) == 6
    for h2 in (0.0, 1.0):
        bad = rows[json.dumps({"clutch.H1": 0.05, "clutch.H2": h2}, sort_keys=True)]
        assert bad["status"] == "failed" and bad["outputs"] is None
        assert bad["error"] == "ValueError: clutch.H1 = 0.05 is unphysical (second line of the message)"
        assert "Traceback" in bad["traceback"] and "raises_for" in bad["traceback"]
        nan = rows[json.dumps({"clutch.H1": 0.1, "clutch.H2": h2}, sort_keys=True)]
        assert nan["status"] == "failed" and nan["error"] == "CaseOutputError: output 'gi_1' is not finite (nan)"
        good = rows[json.dumps({"clutch.H1": 0.0, "clutch.H2": h2}, sort_keys=True)]
        assert good["status"] == "ok" and good["error"] is None
    assert [r["status"] for r in r1.failed()] == ["failed"] * 4
    runs_before = executions(log)
    failed_ids = {r["case_id"] for r in r1.failed()}

    # "fix" the exception; the NaN cases keep failing.  Only the 4 failed cases run.
    fixed.touch()
    r2 = run_sweep(spec, sweep_helpers.raises_for, out, workers=2, progress=False)
    assert (r2.n_run, r2.n_skipped, r2.n_ok, r2.n_failed) == (4, 2, 4, 2)
    runs_after = executions(log)
    rerun = {cid for cid in runs_after if runs_after[cid] != runs_before.get(cid, 0)}
    assert rerun == failed_ids
    rows2 = db_rows(out)
    assert len(rows2) == 6
    assert {r["attempts"] for r in rows2 if r["case_id"] in failed_ids} == {2}


def test_case_function_returning_garbage_is_a_failed_case(tmp_path):
    spec = load_sweep(basic_sweep(tmp_path))
    res = run_sweep(spec, "sweep_helpers:not_a_dict", tmp_path / "r.sqlite", workers=2, progress=False)
    assert res.n_failed == 6
    assert {r["error"] for r in res.rows()} == {"CaseOutputError: case function returned list, expected a dict of outputs"}


@pytest.mark.parametrize("death", ["exit", "sigkill"])
def test_worker_death_reruns_its_case(tmp_path, death):
    log, die = tmp_path / "log", tmp_path / "die"
    log.mkdir()
    die.mkdir()
    p = basic_sweep(tmp_path, options=f'log_dir = "{log}"\ndie_dir = "{die}"\ndie_h1 = [0.05]\ndie_h2 = [1.0]\ndeath = "{death}"')
    spec = load_sweep(p)
    out = tmp_path / "r.sqlite"
    res = run_sweep(spec, sweep_helpers.dies_once, out, workers=2, progress=False)
    assert (res.n_ok, res.n_failed, res.n_missing) == (6, 0, 0)
    assert_each_case_once_ok(spec, out)
    dying = {c["id"] for c in spec.cases() if c["params"] == {"clutch.H1": 0.05, "clutch.H2": 1.0}}
    assert {f.name.split(".")[0] for f in die.iterdir()} == dying
    counts = executions(log)
    (victim,) = dying
    assert counts[victim] == 2, counts  # died once, then ran to completion
    # (a case in flight when the pool went down may have been started twice)
    assert all(counts.get(c["id"], 0) >= 1 for c in spec.cases()), counts


def test_reused_workers_and_a_death_among_them(tmp_path):
    log, die = tmp_path / "log", tmp_path / "die"
    log.mkdir()
    die.mkdir()
    p = basic_sweep(tmp_path, options=f'log_dir = "{log}"\ndie_dir = "{die}"\ndie_h1 = [0.1]\ndie_h2 = [0.0]')
    spec = load_sweep(p)
    out = tmp_path / "r.sqlite"
    res = run_sweep(spec, sweep_helpers.dies_once, out, workers=2, progress=False)  # workers reused: the default
    assert res.ok
    rows = assert_each_case_once_ok(spec, out)
    # at most 2 workers before the death, 2 fresh ones after it (and one for the culprit, alone)
    assert len({r["worker"] for r in rows}) <= 5


def test_worker_that_always_dies_is_recorded_failed(tmp_path):
    die = tmp_path / "die"
    die.mkdir()
    p = basic_sweep(tmp_path, options=f'die_dir = "{die}"\ndie_h1 = [0.1]\ndeath = "always-exit"')
    spec = load_sweep(p)
    out = tmp_path / "r.sqlite"
    res = run_sweep(spec, sweep_helpers.dies_once, out, workers=2, progress=False)
    assert (res.n_ok, res.n_failed) == (4, 2)
    rows = db_rows(out)
    assert len(rows) == 6 and len({r["case_id"] for r in rows}) == 6
    failed = [r for r in rows if r["status"] == "failed"]
    assert {json.loads(r["params"])["clutch.H1"] for r in failed} == {0.1}
    assert all(r["error"].startswith("WorkerDied: worker process died") for r in failed)


def test_histories_are_stored_atomically(tmp_path):
    p = basic_sweep(tmp_path)
    spec = load_sweep(p)
    out = tmp_path / "r.sqlite"
    hist = tmp_path / "r.histories"
    hist.mkdir()
    (hist / ".stale.npz.tmp-12345").write_bytes(b"half a file")  # left by a killed run
    res = run_sweep(spec, sweep_helpers.oscillator, out, workers=2, progress=False, store_histories=True)
    assert res.ok
    assert sorted(f.name for f in hist.iterdir()) == sorted(f"{c['id']}.npz" for c in spec.cases())
    cid = spec.cases()[3]["id"]
    h = res.history(cid)
    assert set(h) == {"t", "x"} and h["t"].shape == h["x"].shape == (401,)
    zeta, w = 0.05, 2 * math.pi * 2.0
    np.testing.assert_allclose(h["x"], sweep_helpers.damped_response(zeta, w, h["t"]))

    # a rerun without histories accepts the rows; one asking for them reruns a case whose file is gone
    assert run_sweep(spec, sweep_helpers.oscillator, out, progress=False).n_run == 0
    (hist / f"{cid}.npz").unlink()
    again = run_sweep(spec, sweep_helpers.oscillator, out, progress=False, store_histories=True)
    assert again.n_run == 1 and (hist / f"{cid}.npz").is_file()


def test_results_file_in_use_is_refused(tmp_path):
    spec = load_sweep(basic_sweep(tmp_path))
    out = tmp_path / "r.sqlite"
    with results_lock(out):
        with pytest.raises(SweepError, match="in use by another sweep run"):
            run_sweep(spec, sweep_helpers.oscillator, out, progress=False)


def test_unpicklable_case_function_is_a_user_error(tmp_path):
    spec = load_sweep(basic_sweep(tmp_path))
    with pytest.raises(SweepError, match="top-level function"):
        run_sweep(spec, lambda case, spec: {}, tmp_path / "r.sqlite", progress=False)


def test_progress_bar_only_on_a_tty(tmp_path, monkeypatch):
    pytest.importorskip("tqdm")

    class FakeTTY(io.StringIO):
        def isatty(self):
            return True

    spec = load_sweep(basic_sweep(tmp_path))
    for name, stream, progress, shown in [("a", FakeTTY(), True, "bar"), ("b", FakeTTY(), False, None),
                                          ("c", io.StringIO(), True, "lines"), ("d", io.StringIO(), False, None)]:
        monkeypatch.setattr(sys, "stderr", stream)
        assert run_sweep(spec, sweep_helpers.oscillator, tmp_path / f"{name}.sqlite", workers=2,
                         progress=progress).ok
        text = stream.getvalue()
        if shown == "bar":  # cases done/total, rate and time left (tqdm's "elapsed<remaining")
            assert "6/6" in text and "case/s" in text and "<00:" in text, text
        elif shown == "lines":  # not a terminal: plain lines, the first and the last at least
            lines = text.splitlines()
            assert lines[0] == "gearrattle: sweep sweep: 0/6 cases", text
            assert lines[-1].startswith("gearrattle: sweep sweep: 6/6 cases, ") and "\r" not in text, text
        else:
            assert text == ""


def test_ctrl_c_stops_the_workers_and_a_rerun_resumes(tmp_path):
    """Ctrl-C in a sweep process (its own interpreter: the interrupt must not depend on the state
    the other tests leave in this one) stops it with KeyboardInterrupt; a rerun resumes."""
    log = tmp_path / "log"
    log.mkdir()
    # the first case to start sends Ctrl-C to the sweep while it and its neighbour sleep 1.5 s
    sweep_file = basic_sweep(tmp_path, options=f'log_dir = "{log}"\nsleep = 1.5\ninterrupt_sweep = true')
    spec = load_sweep(sweep_file)
    out = tmp_path / "r.sqlite"
    # (SIGINT unblocked and its default handler set: a child inherits the signal mask and the
    # ignored signals of the test process)
    code = ("import os, signal, sys; signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT}); "
            "signal.signal(signal.SIGINT, signal.default_int_handler); "
            "sys.path.insert(0, sys.argv[1]); os.environ['GR_TEST_SWEEP_PID'] = str(os.getpid()); "
            "import sweep_helpers; from gearrattle.runs.sweep import run_sweep; "
            "from gearrattle.runs.sweep_spec import load_sweep; "
            "run_sweep(load_sweep(sys.argv[2]), sweep_helpers.oscillator, sys.argv[3], workers=2, progress=False)")
    proc = subprocess.run([sys.executable, "-c", code, str(Path(__file__).parent), str(sweep_file), str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "KeyboardInterrupt" in proc.stderr, proc.stderr[-2000:]
    started = sum(executions(log).values())
    time.sleep(0.8)  # the running workers were stopped: no case finishes or starts any more
    assert sum(executions(log).values()) == started
    con = sqlite3.connect(out)
    assert con.execute("SELECT status FROM runs").fetchall() == [("interrupted",)]
    assert con.execute("SELECT count(*) FROM cases").fetchone()[0] < 6
    con.close()
    res = run_sweep(spec, sweep_helpers.oscillator, out, workers=2, progress=False)
    assert res.ok and res.n_skipped + res.n_run == 6
    assert_each_case_once_ok(spec, out)


# --------------------------------------------------------------------------- CLI


def test_cli_exit_codes_and_messages(tmp_path, capsys, monkeypatch):
    assert sweep_main(["--help"]) == 0
    assert "gearrattle sweep" in capsys.readouterr().out

    bad = write_sweep(tmp_path, 'model = "model.toml"\n[grid]\n"clutch.H1" = ["x"]\n', "bad.toml")
    assert sweep_main([str(bad), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad.toml" in err and 'grid["clutch.H1"][0]' in err

    good = basic_sweep(tmp_path)
    assert sweep_main([str(good), "--case-fn", "no_such_module:fn", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no_such_module" in err

    assert sweep_main([str(good), "--workers", "0"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert sweep_main([]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    pytest.importorskip("distributed")  # (before dask.config.set: importing it adds its defaults)
    import dask

    with dask.config.set({"distributed.comm.timeouts.connect": "0.5s"}):
        assert sweep_main([str(good), "--scheduler", "tcp://127.0.0.1:9", "--case-fn", "sweep_helpers:oscillator",
                           "--out", str(tmp_path / "x.sqlite"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot connect to Dask scheduler 'tcp://127.0.0.1:9'" in err

    monkeypatch.chdir(tmp_path)
    assert sweep_main([str(good), "--case-fn", "sweep_helpers:oscillator", "--no-progress",
                       "--csv", "out.csv"]) == 0
    assert (tmp_path / "gearrattle-results" / "sweep.sqlite").is_file() and (tmp_path / "out.csv").is_file()
    assert "6 cases: 6 ok, 0 failed" in capsys.readouterr().err

    failing = basic_sweep(tmp_path, options=f'fixed = "{tmp_path / "nope"}"\nfail_h1 = [0.0]', name="f.toml")
    assert sweep_main([str(failing), "--case-fn", "sweep_helpers:raises_for", "--no-progress", "-j", "2"]) == 1
    err = capsys.readouterr().err
    assert "6 cases: 4 ok, 2 failed" in err and "ValueError: clutch.H1 = 0.0 is unphysical" in err


# --------------------------------------------------------------------------- kill test


def _live_members(pgid: int) -> list[int]:
    """Processes of process group ``pgid`` that are still running (zombies do not count)."""
    alive = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        fields = text[text.rindex(")") + 2:].split()  # state, ppid, pgrp, ...
        if int(fields[2]) == pgid and fields[0] not in "ZX":
            alive.append(int(stat.parent.name))
    return alive


def test_sigkill_the_sweep_process_repeatedly_then_resume(tmp_path):
    seed = int.from_bytes(os.urandom(4), "little")
    rng = random.Random(seed)
    log = tmp_path / "log"
    log.mkdir()
    grid = '"clutch.H1" = [0.0, 0.02, 0.04, 0.06, 0.08, 0.1]\n"clutch.H2" = [0.0, 0.5, 1.0, 1.5, 2.0]\n'
    p = basic_sweep(tmp_path, options=f'log_dir = "{log}"\nsleep = 0.1\nn = 20001', grid=grid)
    spec = load_sweep(p)
    assert len(spec.cases()) == 30
    out = tmp_path / "r.sqlite"
    cmd = [sys.executable, "-c", "import sys; from gearrattle.cli_sweep import sweep_main; sys.exit(sweep_main())",
           str(p), "--out", str(out), "--case-fn", "sweep_helpers:oscillator", "--no-progress", "--histories",
           "--workers", "2"]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS_DIR), *[q for q in sys.path if q]]))
    progress = []
    groups = []
    kills = 0
    try:
        for _ in range(3):
            started = len(list(log.iterdir()))
            proc = subprocess.Popen(cmd, env=env, start_new_session=True,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            groups.append(proc.pid)
            # The random moment is counted from when this run starts executing cases
            # (python start-up and imports take a while and are not what is tested).
            deadline = time.monotonic() + 30
            while len(list(log.iterdir())) == started and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(rng.uniform(0.2, 1.5))
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGKILL)
                kills += 1
            proc.wait(timeout=10)
            if out.exists():
                con = sqlite3.connect(out)
                progress.append(con.execute("SELECT count(*) FROM cases").fetchone()[0])
                con.close()
            # the workers and the fork server go down with the killed sweep process
            if Path("/proc/self/stat").exists():
                deadline = time.monotonic() + 5
                while _live_members(proc.pid) and time.monotonic() < deadline:
                    time.sleep(0.05)
                assert not _live_members(proc.pid), f"orphaned workers survived the kill (seed {seed})"
        final = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
    finally:
        for g in groups:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(g, signal.SIGKILL)
    assert final.returncode == 0, f"seed {seed}, progress {progress}: {final.stderr}"

    con = sqlite3.connect(out)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()
    rows = assert_each_case_once_ok(spec, out)
    hist = tmp_path / "r.histories"
    assert sorted(f.name for f in hist.iterdir()) == sorted(f"{r['case_id']}.npz" for r in rows), \
        "temp or stray files in the histories folder"
    by_id = {c["id"]: c for c in spec.cases()}
    for r in rows:
        with np.load(hist / r["history"]) as z:
            t, x = z["t"], z["x"]
        c = by_id[r["case_id"]]["params"]
        assert t.shape == x.shape == (20001,)
        assert math.isclose(float(np.sqrt(np.mean(x * x))), json.loads(r["outputs"])["gi_1"], rel_tol=1e-12)
        np.testing.assert_allclose(x[:5], sweep_helpers.damped_response(
            c["clutch.H1"], 2 * math.pi * (1 + c["clutch.H2"]), t[:5]))
    assert not list(tmp_path.glob("**/*.tmp-*"))
    # killed runs are marked aborted by the next one (a run killed after it finished is not)
    runs = [s for (s,) in sqlite3.connect(out).execute("SELECT status FROM runs ORDER BY run_id")]
    assert kills >= 1 and 1 <= runs.count("aborted") <= kills, (seed, progress, runs)
    assert set(runs) <= {"aborted", "finished"}, (seed, progress, runs)


# --------------------------------------------------------------------------- Dask


def test_dask_cluster_gives_the_same_table_as_local(tmp_path):
    distributed = pytest.importorskip("distributed", reason="dask[distributed] is not installed")
    die = tmp_path / "die"
    die.mkdir()
    p = basic_sweep(tmp_path, options=f'die_dir = "{die}"\ndie_h1 = [0.05]\ndie_h2 = [1.0]\ndeath = "exit"')
    spec = load_sweep(p)
    out_dask, out_local = tmp_path / "dask.sqlite", tmp_path / "local.sqlite"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        res = run_sweep(spec, sweep_helpers.dies_once, out_dask, scheduler=cluster.scheduler_address,
                        progress=False)
    assert (res.n_ok, res.n_failed) == (6, 0)
    assert len(list(die.iterdir())) == 1  # the (0.05, 1.0) case killed its worker once
    # the markers exist now, so the local run does not die: same cases, same outputs
    assert run_sweep(spec, sweep_helpers.dies_once, out_local, workers=2, progress=False).ok

    def table(path):
        return [(r["case_id"], r["status"], r["params"], r["outputs"]) for r in db_rows(path)]

    assert table(out_dask) == table(out_local)
    assert len(table(out_dask)) == 6
    assert assert_each_case_once_ok(spec, out_dask)
    assert [s for (s,) in sqlite3.connect(out_dask).execute("SELECT executor FROM runs")] == ["dask"]
