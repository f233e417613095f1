"""The paper study: trend classification, the sweep case function, `gearrattle reproduce`.

* classify / trend checks on constructed data where the answer is known;
* the report's statements follow the data (change the data, the statement changes; recomputed
  independently from results.csv);
* run_case against a direct Simulation run (same starts -> identical numbers; impact energies
  against an independent m_eq from the model file's numbers);
* `reproduce --quick` writes the figures, the report and the table;
* a sweep interrupted by SIGKILL and rerun records every case exactly once (real run_case).
"""
from __future__ import annotations

import csv
import dataclasses
import math
import os
import re
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from gearrattle.analysis import statistics as R
from gearrattle.analysis.statistics import CONTRADICTED, HOLDS, UNDETERMINED, WITHIN, classify

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "models" / "paper_idle.toml"
MESHES = ["mesh1", "mesh2"]


# ---------------------------------------------------------------------------------------------
# classification on constructed data
# ---------------------------------------------------------------------------------------------
def test_classify_thresholds():
    assert classify(1.0, 0.1) == HOLDS
    assert classify(0.19, 0.1) == WITHIN
    assert classify(-0.19, 0.1) == WITHIN
    assert classify(-0.21, 0.1) == CONTRADICTED
    assert classify(0.21, 0.1) == HOLDS
    assert classify(0.5, math.nan) == UNDETERMINED
    assert classify(math.nan, 0.1) == UNDETERMINED
    assert classify(0.0, 0.0) == WITHIN
    assert classify(0.3, 0.1, k=3.0) == WITHIN  # the threshold is the k given


def _grid(fn, sem=0.1, lubs=("starved", "full"), h1s=(0.0, 0.1, 0.2), h2s=(0.0, 1.0, 10.0)):
    """gi[(lub, h1, h2)][mesh] = (fn(lub, h1, h2, mesh), sem)."""
    return {(lub, h1, h2): {m: (fn(lub, h1, h2, m), sem) for m in MESHES}
            for lub in lubs for h1 in h1s for h2 in h2s}


def _paper_like(lub, h1, h2, m):
    # pair 2 above pair 1, falls with H_1, dip over H_2 at 1, oil lowers: every statement true
    base = {0.0: 10.0, 1.0: 6.0, 10.0: 9.0}[h2] - 10.0 * h1
    return base * (1.6 if m == "mesh2" else 1.0) * (0.7 if lub == "full" else 1.0)


def test_trend_checks_hold_beyond_the_spread_on_data_where_they_do():
    gi = _grid(_paper_like, sem=0.05)
    for ch in (R.check_pair_order(gi, MESHES), R.check_falls_with_h1(gi, MESHES), R.check_h2_dip(gi, MESHES),
               R.check_oil_lowers(gi, MESHES)):
        assert ch.n > 0
        assert ch.verdict() == HOLDS, (ch.key, ch.tally())
        assert ch.counts()[HOLDS] == ch.n
        assert ch.exceptions() == []
    assert R.check_falls_with_h1(gi, MESHES).n == 2 * 2 * 3 * (2 + 1)  # lub x mesh x H_2 x (2 steps + range)
    assert R.check_h2_dip(gi, MESHES).n == 2 * 2 * 3


def test_trend_checks_within_the_spread_when_differences_are_small():
    # the same shapes scaled down to 1/100: every difference is far below 2 s.e. = 0.2
    gi = _grid(lambda *a: 5.0 + _paper_like(*a) / 100.0, sem=0.1)
    for ch in (R.check_pair_order(gi, MESHES), R.check_falls_with_h1(gi, MESHES), R.check_h2_dip(gi, MESHES),
               R.check_oil_lowers(gi, MESHES)):
        assert ch.verdict() == WITHIN, (ch.key, ch.tally())
        assert ch.counts()[WITHIN] == ch.n


def test_trend_checks_contradicted_when_the_data_go_the_other_way():
    gi = _grid(lambda *a: 30.0 - _paper_like(*a), sem=0.05)  # every statement reversed
    assert R.check_pair_order(gi, MESHES).counts()[CONTRADICTED] == 2 * 3 * 3
    assert R.check_falls_with_h1(gi, MESHES).verdict() == CONTRADICTED
    assert R.check_oil_lowers(gi, MESHES).counts()[CONTRADICTED] == 2 * 3 * 3
    # reversed dip = a hump: the interior point is above both ends beyond the spread
    assert R.check_h2_dip(gi, MESHES).counts()[CONTRADICTED] == 2 * 2 * 3


def test_h2_dip_needs_both_a_fall_and_a_rise():
    mono = _grid(lambda lub, h1, h2, m: 10.0 - h2, sem=0.05)  # falls all the way: no rise
    ch = R.check_h2_dip(mono, MESHES)
    assert ch.verdict() == CONTRADICTED
    assert all(c.meta["limit"] == "rises" and c.meta["h2_min"] == 10.0 for c in ch.comparisons)
    # a dip whose rise is within the spread
    shallow = _grid(lambda lub, h1, h2, m: {0.0: 10.0, 1.0: 5.0, 10.0: 5.05}[h2], sem=0.05)
    assert R.check_h2_dip(shallow, MESHES).verdict() == WITHIN
    # fewer than three H_2 values cannot show a dip
    two = _grid(_paper_like, h2s=(0.0, 1.0))
    ch = R.check_h2_dip(two, MESHES)
    assert ch.n == 0 and ch.verdict() == UNDETERMINED and "three" in ch.note


def test_pair_order_uses_paired_runs_when_given():
    # pair 2 = pair 1 + 0.3 in every run, runs scatter by ~1: independent s.e. hides it, pairing shows it
    rng = np.random.default_rng(1)
    gi, runs = {}, {}
    for key in [("starved", 0.0, 0.0), ("full", 0.0, 0.0)]:
        r1 = 10.0 + rng.normal(0, 1.0, 8)
        r2 = r1 + 0.3 + rng.normal(0, 0.02, 8)
        runs[key] = {"mesh1": r1, "mesh2": r2}
        gi[key] = {m: (float(np.mean(v)), float(np.std(v, ddof=1) / np.sqrt(8))) for m, v in runs[key].items()}
    assert R.check_pair_order(gi, MESHES).verdict() == WITHIN
    paired = R.check_pair_order(gi, MESHES, runs)
    assert paired.verdict() == HOLDS
    d, se = R.paired_difference(runs[("full", 0.0, 0.0)]["mesh2"], runs[("full", 0.0, 0.0)]["mesh1"])
    assert d == pytest.approx(0.3, abs=0.05) and se < 0.02


def test_minimum_check_names_the_closest_competitor():
    gi = _grid(_paper_like, sem=0.05)  # minimum of _paper_like at (0.2, 1)
    ch = R.check_minimum_at(gi, MESHES, 0.2, 1.0)
    assert ch.verdict() == HOLDS and ch.n == 4
    ch = R.check_minimum_at(gi, MESHES, 0.0, 0.0)  # the maximum, not the minimum
    assert ch.verdict() == CONTRADICTED
    assert all(c.meta["other"][1:] == (0.2, 1.0) for c in ch.comparisons)


# ---------------------------------------------------------------------------------------------
# run_case against a direct Simulation run
# ---------------------------------------------------------------------------------------------
def _spec(tmp_path, options, *, preset="starved", outputs=(), grid=None, name="s.toml"):
    from gearrattle.runs.sweep_spec import load_sweep

    grid = grid or {"clutch.H_1": [0.1], "clutch.H_2": [1.0]}
    lines = [f'model = "{MODEL.as_posix()}"', f'preset = "{preset}"',
             "outputs = [" + ", ".join(f'"{o}"' for o in outputs) + "]", "[options]"]
    for k, v in options.items():
        lines.append(f"{k} = {v!r}".replace("'", '"').replace("True", "true").replace("False", "false"))
    lines.append("[grid]")
    for k, v in grid.items():
        lines.append(f'"{k}" = {v!r}')
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return load_sweep(p)


def test_run_case_matches_a_direct_simulation_run(tmp_path):
    import gearrattle as g
    from gearrattle.analysis.rattle import ensemble_stats, impacts
    from gearrattle.runs.cases import run_case

    spec = _spec(tmp_path, {"t_end": 0.5, "transient": 0.25, "ensemble": 2})
    case = spec.cases()[0]
    out = run_case(case, spec)
    sim = g.Simulation(MODEL, preset="starved", parameters={"clutch.H_1": 0.1, "clutch.H_2": 1.0})
    stats, results = sim.ensemble(2, t_end=0.5)
    # the ensemble's own G.I. window is the model's transient; recompute over [0.25, 0.5]
    for m in MESHES:
        gi = [r.gear_index(m, start=0.25, stop=0.5) for r in results]
        st = ensemble_stats(gi)
        assert np.isfinite(out[f"gi_{m}"]) and out[f"gi_{m}"] > 0
        assert out[f"gi_{m}"] == pytest.approx(st.mean, rel=1e-12)
        assert out[f"gi_{m}_sem"] == pytest.approx(st.sem, rel=1e-9)
    # impacts: rates and energies with an independently computed m_eq = J_wheel / r_S^2
    J = {"mesh1": 1.36e-3, "mesh2": 8.49e-4}
    r_S = {"mesh1": 51.76e-3 * math.cos(math.radians(24.1)), "mesh2": 44.42e-3 * math.cos(math.radians(17.5))}
    for m in MESHES:
        m_eq = J[m] / r_S[m] ** 2
        rates, powers = {"drive": [], "coast": []}, {"drive": [], "coast": []}
        for r in results:
            w = r.window(0.25, 0.5)
            im = impacts(r[f"{m}.s"][w], r[f"{m}.s_dot"][w], 40e-6, fs=1e4)
            for f in ("drive", "coast"):
                fl = getattr(im, f)
                rates[f].append(fl.rate)
                powers[f].append(0.5 * m_eq * float(np.sum(fl.velocities ** 2)) / im.duration)
        for f in ("drive", "coast"):
            assert out[f"impact_rate_{m}_{f}"] == pytest.approx(np.mean(rates[f]), rel=1e-12)
            assert out[f"rattle_power_{m}_{f}"] == pytest.approx(np.mean(powers[f]), rel=1e-3)
        assert out[f"impact_rate_{m}"] > 0 and np.isfinite(out[f"impact_rate_{m}"])
    assert out["n_runs"] == 2 and out["solver_steps"] > 0 and out["wall_time"] > 0


def test_run_case_oversampled_impacts_keep_the_gi_grid(tmp_path):
    """impact_oversample samples the window finer for the impacts; the G.I. and histories use
    the sample_rate grid, so they are the model's 10 kHz values of the same trajectory."""
    import gearrattle as g
    from gearrattle.analysis.rattle import gear_index
    from gearrattle.runs.cases import run_case

    opts = {"t_end": 0.4, "transient": 0.2, "ensemble": 1, "impact_oversample": 5, "output_grid": "window",
            "histories": ["mesh1.s"]}
    spec = _spec(tmp_path, opts)
    out = run_case(spec.cases()[0], spec)
    assert out["t"].size == 2001 and np.allclose(np.diff(out["t"]), 1e-4)
    sim = g.Simulation(MODEL, preset="starved", parameters={"clutch.H_1": 0.1, "clutch.H_2": 1.0})
    t_out = np.concatenate([[0.0], 0.2 + np.arange(2000 * 5 + 1) / 5e4])
    res = sim.solve(t_out=t_out)
    idx = np.flatnonzero(res.t >= 0.2 - 1e-12)[::5]
    assert out["gi_mesh1"] == pytest.approx(gear_index(res["mesh1.a_rel"][idx], res["flywheel.a"][idx]), rel=1e-12)
    np.testing.assert_allclose(out["mesh1.s"], res["mesh1.s"][idx].astype(np.float32))


def test_run_case_user_errors_name_the_problem(tmp_path):
    from gearrattle.components.base import ParameterError
    from gearrattle.runs.cases import run_case

    spec = _spec(tmp_path, {"t_end": 0.1, "transient": 0.05}, grid={"clutch.nope": [1.0]})
    with pytest.raises(ParameterError, match="clutch.nope"):
        run_case(spec.cases()[0], spec)
    spec = _spec(tmp_path, {"t_end": 0.1, "transient": 0.05}, grid={"mesh1.z_P": [12.0]}, name="z.toml")
    with pytest.raises(ParameterError, match="structural"):
        run_case(spec.cases()[0], spec)
    spec = _spec(tmp_path, {"t_end": 0.1, "bogus": 1}, name="b.toml")
    with pytest.raises(ValueError, match="bogus"):
        run_case(spec.cases()[0], spec)
    spec = _spec(tmp_path, {"t_end": 0.1, "transient": 0.05}, outputs=["gi_mesh1_sem"], name="e.toml")
    with pytest.raises(ValueError, match="ensemble >= 2"):
        run_case(spec.cases()[0], spec)
    spec = _spec(tmp_path, {"t_end": 0.1, "transient": 0.2}, name="w.toml")
    with pytest.raises(ValueError, match="transient"):
        run_case(spec.cases()[0], spec)


# ---------------------------------------------------------------------------------------------
# gearrattle reproduce --quick
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    from gearrattle.cli_reproduce import reproduce_main

    out = tmp_path_factory.mktemp("reproduce")
    t0 = time.perf_counter()
    rc = reproduce_main(["--quick", "--out", str(out), "--no-progress", "--workers", "2"])
    return out, rc, time.perf_counter() - t0


def test_reproduce_quick_writes_figures_report_and_table(quick):
    out, rc, wall = quick
    assert rc == 0
    for name in ("fig06_gi_vs_H1.png", "fig06_gi_heatmaps.png", "fig07_time_history_starved_H1_0_H2_0.png",
                 "fig08_time_history_full_H1_0_H2_0.png", "fig09_time_history_starved_H1_0.2_H2_1.png",
                 "fig10_time_history_full_H1_0.2_H2_1.png", "fig11_psd_starved_H1_0_H2_0.png",
                 "fig12_psd_full_cold_H1_0_H2_0.png", "engine_harmonics.png", "impact_speed_histograms.png",
                 "rattle_power_heatmaps.png", "impact_rate_heatmaps.png", "report.md", "results.csv",
                 "reproduce.sqlite", "reproduce_sweep.toml"):
        p = out / name
        assert p.is_file() and p.stat().st_size > 0, name
        if name.endswith(".png"):
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (out / "report.md").read_text()
    for fig in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text):
        assert (out / fig).is_file(), fig
    for heading in ("## 1.", "## 2.", "## 3.", "## 4.", "## 5.", "## 6.", "## 7."):
        assert heading in text
    for paper in ("10.1", "17.7", "8", "14.4", "6.2", "11.5", "3.9", "5.9", "5.51", "6.2"):
        assert paper in text
    assert "k_p of mesh1" in text and "σ_t" in text and "start state" in text and "C_a" in text
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert len(rows) == 2 * 2 * 3 + 1
    assert {r["lubrication"] for r in rows} == {"starved", "full", "full_cold"}
    for r in rows:
        assert r["status"] == "ok"
        for m in MESHES:
            assert float(r[f"gi_{m}"]) > 0 and float(r[f"gi_{m}_sem"]) > 0
            assert float(r[f"impact_rate_{m}_drive"]) >= 0 and float(r[f"rattle_power_{m}"]) >= 0


def _report_tally(text: str, label: str) -> tuple[int, int, int, int]:
    line = next(ln for ln in text.splitlines() if ln.startswith(f"| {label}"))
    m = re.search(r"(\d+) of (\d+) hold beyond the spread, (\d+) within the spread, (\d+) contradicted", line)
    return tuple(int(x) for x in m.groups())


def test_report_statements_are_computed_from_the_data(quick):
    out, rc, _ = quick
    text = (out / "report.md").read_text()
    rows = list(csv.DictReader(open(out / "results.csv")))
    by = {(r["lubrication"], float(r["H_1"]), float(r["H_2"])): r for r in rows}
    # (4) recomputed independently from the CSV
    n_hold = n_within = n_contra = 0
    for (lub, h1, h2), r in by.items():
        if lub != "starved" or ("full", h1, h2) not in by:
            continue
        f = by[("full", h1, h2)]
        for m in MESHES:
            d = float(r[f"gi_{m}"]) - float(f[f"gi_{m}"])
            se = math.hypot(float(r[f"gi_{m}_sem"]), float(f[f"gi_{m}_sem"]))
            n_hold += d > 2 * se
            n_contra += d < -2 * se
            n_within += abs(d) <= 2 * se
    assert _report_tally(text, "(4) oil lowers the G.I.") == (n_hold, n_hold + n_within + n_contra, n_within, n_contra)
    # reversing the data reverses the report's statements
    from gearrattle.study.study_data import CaseData, run_checks

    cases = []
    for (lub, h1, h2), r in by.items():
        outputs = {k: float(v) for k, v in r.items() if k.startswith("gi_") and v}
        cases.append(CaseData(lub, h1, h2, status="ok", outputs=outputs))
    checks = {c.key: c for c in run_checks(cases, MESHES)}
    swapped = []
    for c in cases:
        o = dict(c.outputs)
        o["gi_mesh1"], o["gi_mesh2"] = c.outputs["gi_mesh2"], c.outputs["gi_mesh1"]
        swapped.append(dataclasses.replace(c, outputs=o))
    flipped = {c.key: c for c in run_checks(swapped, MESHES)}
    a, b = checks["pair_order"].counts(), flipped["pair_order"].counts()
    assert (a[HOLDS], a[CONTRADICTED]) == (b[CONTRADICTED], b[HOLDS])
    tally = _report_tally(text, "(1) 2nd pair above 1st")
    assert tally[0] == a[HOLDS] and tally[3] == a[CONTRADICTED]


@pytest.mark.slow  # a second reproduce (figures and report again): ~5-10 s
def test_reproduce_rerun_resumes_without_running_cases(quick):
    from gearrattle.cli_reproduce import reproduce_main

    out, rc, _ = quick
    before = (out / "results.csv").read_text()
    assert reproduce_main(["--quick", "--out", str(out), "--no-progress"]) == 0
    assert "0 cases run now, 13 taken from an earlier run" in (out / "report.md").read_text()
    assert (out / "results.csv").read_text().split("\n")[1:] == before.split("\n")[1:]


def test_reproduce_usage_errors_exit_2(tmp_path, capsys):
    from gearrattle.cli_reproduce import reproduce_main

    assert reproduce_main(["--help"]) == 0
    assert "--ensemble" in capsys.readouterr().out
    assert reproduce_main(["--ensemble", "0"]) == 2
    err = capsys.readouterr().err
    assert "ensemble" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    bad = tmp_path / "nopresets.toml"
    bad.write_text(MODEL.read_text().split("# --- Table 4")[0])
    assert reproduce_main(["--model", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "nopresets.toml" in err and "starved" in err and "Traceback" not in err


def test_cli_dispatches_options_to_reproduce(capsys):
    from gearrattle.cli import main

    assert main(["reproduce", "--help"]) == 0
    assert "--ensemble" in capsys.readouterr().out
    assert main(["reproduce", "--workers", "0"]) == 2
    assert "workers" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# a sweep interrupted and rerun, with the real case function
# ---------------------------------------------------------------------------------------------
def test_interrupted_sweep_rerun_records_every_case_once(tmp_path):
    sweep = tmp_path / "tiny.toml"
    sweep.write_text(textwrap.dedent(f"""
        model = "{MODEL.as_posix()}"
        preset = "full"
        outputs = ["gi_mesh1", "gi_mesh2", "impact_rate_mesh1_drive"]
        [options]
        t_end = 0.5
        transient = 0.25
        [grid]
        "clutch.H_1" = [0.0, 0.1, 0.2]
        "clutch.H_2" = [0.0, 1.0, 5.0]
    """))
    n_cases = 9        # enough that the sweep is still running when its first case is recorded
    db = tmp_path / "tiny.sqlite"
    cmd = [sys.executable, "-c", "import sys; from gearrattle.cli_sweep import sweep_main; "
           "sys.exit(sweep_main(sys.argv[1:]))", str(sweep), "-o", str(db), "-j", "1", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        n_done = 0
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
            if db.exists():
                try:
                    with sqlite3.connect(db, timeout=1) as con:
                        n_done = con.execute("SELECT COUNT(*) FROM cases WHERE status='ok'").fetchone()[0]
                except sqlite3.Error:
                    continue
                if n_done >= 1:
                    break
        assert proc.poll() is None, "the sweep finished before it could be interrupted"
        assert n_done >= 1
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    with sqlite3.connect(db) as con:
        first = {r[0] for r in con.execute("SELECT case_id FROM cases WHERE status='ok'")}
    assert 1 <= len(first) < n_cases
    from gearrattle.runs.sweep import run_sweep
    from gearrattle.runs.sweep_spec import load_sweep

    res = run_sweep(load_sweep(sweep), "gearrattle.runs.cases:run_case", db, workers=2, progress=False)
    assert res.ok and res.n_total == n_cases and res.n_skipped == len(first) and res.n_run == n_cases - len(first)
    with sqlite3.connect(db) as con:
        rows = con.execute("SELECT case_id, status, attempts, outputs FROM cases").fetchall()
    ids = [r[0] for r in rows]
    assert sorted(ids) == sorted({c["id"] for c in load_sweep(sweep).cases()})  # each case exactly once
    assert all(r[1] == "ok" and r[2] == 1 for r in rows)                      # none run twice
    import json

    for r in rows:
        o = json.loads(r[3])
        assert o["gi_mesh1"] > 0 and o["gi_mesh2"] > 0 and o["impact_rate_mesh1_drive"] >= 0
