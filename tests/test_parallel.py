"""gearrattle.runs.runner over a pool: lists of cases, worker cache, ensembles (short runs, a few seconds)."""
from __future__ import annotations

import os

import numpy as np
import pytest

import gearrattle
from gearrattle.analysis.rattle import impacts
from gearrattle.solver.compiled import CompilerNotFoundError, find_compiler
from gearrattle.runs.runner import CaseError, ensemble_cases, run_cases

import chaos_stats  # tests/: seeds, perturbations and statistics for chaotic runs

try:
    find_compiler()
    HAVE_CC = True
except CompilerNotFoundError:
    HAVE_CC = False
pytestmark = pytest.mark.skipif(not HAVE_CC, reason="needs a C compiler")

BASE = {"model": "paper_idle", "preset": "full", "t_end": 0.2}


def test_results_come_back_in_order_with_ids_and_per_case_errors():
    cases = [{**BASE, **chaos_stats.case_start(), "parameters": {"clutch.H_2": h}, "id": ("h2", h)}
             for h in (0.0, 1.0, 10.0)]
    cases.insert(1, {**BASE, "parameters": {"clutch.H_9": 1.0}, "id": "bad"})
    cases.append({**BASE, "max_steps": 500, "id": "budget"})
    rows = run_cases(cases, workers=2, progress=False)
    assert [r["id"] for r in rows] == [c["id"] for c in cases]
    assert [r["index"] for r in rows] == list(range(len(cases)))
    good = [rows[0], rows[2], rows[3]]
    assert all(r["ok"] and r["status"] == "ok" and set(r["gi"]) == {"mesh1", "mesh2"} for r in good)
    assert rows[1]["status"] == "error" and "clutch.H_9" in rows[1]["error"] and "\n" not in rows[1]["error"]
    assert rows[4]["status"] == "solve_failed" and "step budget" in rows[4]["error"]
    assert 0 < rows[4]["t_reached"] < 0.2 and rows[4]["stats"]["steps"] > 0
    # more hysteresis, more sticking (SPEC: locked ~all the time at H_2 = 10)
    sf = [r["stick_fraction"] for r in good]
    chaos_stats.record("stick fractions at H_2 = 0, 1, 10", sf[2], 0.5, all=sf)
    assert sf[0] <= sf[1] <= sf[2] and sf[2] > 0.5


def test_malformed_cases_are_rejected_before_anything_runs():
    with pytest.raises(ValueError, match="'rtoll'"):
        run_cases([BASE, {**BASE, "rtoll": 1e-7}], progress=False)
    with pytest.raises(ValueError, match="model"):
        run_cases([{"preset": "full"}], progress=False)
    with pytest.raises(ValueError, match="member"):
        ensemble_cases([{**BASE, "member": 2}], 4, progress=False)


def test_a_worker_builds_each_simulation_once_and_reuses_it():
    cases = [{**BASE, "t_end": 0.05, "parameters": {"clutch.H_1": h}} for h in (0.0, 0.05, 0.1, 0.15, 0.2)]
    rows = run_cases(cases, workers=2, progress=False)
    pids = {r["pid"] for r in rows}
    assert os.getpid() not in pids and all(r["ok"] for r in rows)
    for pid in pids:                       # one build per worker process, reused for its later cases
        assert sum(r["build_wall"] > 0.0 for r in rows if r["pid"] == pid) == 1
    # another formulation is another model
    rows = run_cases(cases[:1] + [{**cases[1], "formulation": "smooth"}], workers=0, progress=False)
    assert rows[1]["stats"]["method"] == "rodas4" and rows[0]["stats"]["method"] == "dopri5"


def test_summaries_match_the_returned_time_histories():
    case = {**BASE, "t_end": 0.3, "window": (0.1, 0.3), "parameters": {"clutch.H_1": 0.2, "clutch.H_2": 1.0},
            "outputs": "all"}
    (r,) = run_cases([case], workers=0, progress=False)
    sig = r["signals"]
    sim = gearrattle.Simulation("paper_idle", preset="full", parameters=case["parameters"])
    assert set(sig) == {"t", "mode", *sim.system.state_names, *sim.system.output_names}
    w = (sig["t"] >= 0.1 - 1e-12) & (sig["t"] <= 0.3 + 1e-12)
    for m in ("mesh1", "mesh2"):
        gi = np.sqrt(np.mean(sig[f"{m}.a_rel"][w] ** 2)) / np.sqrt(np.mean(sig["flywheel.a"][w] ** 2))
        assert r["gi"][m] == pytest.approx(gi, rel=1e-12)
        b = sim.p[sim.system.index("param", f"{m}.b")]
        im = impacts(sig[f"{m}.s"][w], sig[f"{m}.s_dot"][w], b, fs=1e4)
        assert r["impacts"][m]["count"] == im.count > 0
    assert r["stick_fraction"] == pytest.approx(np.mean(sig["mode"][w, 0] == 0))
    # the same run through the Simulation facade, bitwise
    res = sim.solve(0.3)
    assert np.array_equal(res["mesh1.a_rel"], sig["mesh1.a_rel"])


def test_ensemble_cases_reproduce_simulation_ensemble():
    spec = {**BASE, "t_end": 0.3, "parameters": {"clutch.H_1": 0.2, "clutch.H_2": 1.0}}
    (st,), (members,) = ensemble_cases([spec], n=3, workers=2, progress=False)
    sim = gearrattle.Simulation("paper_idle", preset="full", parameters=spec["parameters"])
    ref, results = sim.ensemble(n=3, t_end=0.3, workers=0)
    for m in ("mesh1", "mesh2"):
        assert [r["gi"][m] for r in members] == [res.gear_indices()[m] for res in results]
        assert st[m] == ref[m] and st[m].n == 3 and st[m].sem > 0
    assert len({r["gi"]["mesh1"] for r in members}) == 3          # the starts differ


def test_an_ensemble_with_a_failed_member_raises_case_error():
    with pytest.raises(CaseError, match="step budget") as e:
        ensemble_cases([{**BASE, "max_steps": 300}], n=2, workers=0, progress=False)
    assert len(e.value.results[0]) == 2
