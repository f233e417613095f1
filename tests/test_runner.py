"""The one configure path (System.configure) and the one case runner (gearrattle.runs.runner):
parameter vectors as built by hand, one message per kind of bad input whether the cache is warm or
cold, parallel ensembles equal to in-process ones bitwise, an in-memory Model's ensemble, and the
sweep case function's ensemble equal to the runner's members."""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from gearrattle.assembly.model_file import load_model, parse_model
from gearrattle.cli import EXIT_USER, main
from gearrattle.components.base import ParameterError
from gearrattle.runs.runner import run_ensemble
from gearrattle.simulation import Simulation
from gearrattle.system.numeric import model_entry
from gearrattle.solver.compiled import CompilerNotFoundError, find_compiler
from test_cli import TINY      # tests/: the small one-pair model file

try:
    find_compiler()
    HAVE_CC = True
except CompilerNotFoundError:
    HAVE_CC = False
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="needs a C compiler")

H = {"clutch.H_1": 0.2, "clutch.H_2": 1.0}


@pytest.fixture
def tiny(tmp_path, monkeypatch):
    """The small model file, in a private cache (the first start is cold, later ones warm)."""
    monkeypatch.setenv("GEARRATTLE_CACHE", str(tmp_path / "cache"))
    f = tmp_path / "tiny.toml"
    f.write_text(TINY)
    return f


# --- configure ----------------------------------------------------------------------------------

def test_configure_gives_the_vector_of_the_overrides_built_by_hand():
    sim = Simulation("paper_idle", preset="full", parameters={**H, "w0": 80.0})
    system = sim.system
    assert np.array_equal(sim.p, system.parameter_vector({**sim.presets["full"], **H, "w0": 80.0}))
    assert sim.overrides == {**sim.presets["full"], **H, "w0": 80.0}
    starved = sim.configure("starved", {"mesh1.b": 5e-5})
    assert np.array_equal(starved, system.parameter_vector({**sim.presets["starved"], "mesh1.b": 5e-5}))
    # an override wins over its preset; no preset, no overrides: the model's own values
    mu = sim.configure("full", {"mesh1.mu": 0.1})[system.index("param", "mesh1.mu")]
    assert mu == 0.1 != sim.presets["full"]["mesh1.mu"]
    assert np.array_equal(sim.configure(), system.parameter_vector({}))
    # the system's own method is the same check, the presets passed in
    assert np.array_equal(system.configure("full", H, presets=sim.presets), sim.configure("full", H))


BAD = [
    (dict(preset="dry"), ["no preset 'dry'", "oily"]),
    (dict(parameters={"gear.b": 1e-5}), ["gear.b", "no component 'gear'", "mesh"]),
    (dict(parameters={"mesh.backlash": 1e-4}), ["mesh.backlash", "GearMesh", "runtime: ", "[components.mesh]"]),
    (dict(parameters={"mesh.z_P": 12}), ["mesh.z_P", "structural", "changes the equations", "[components.mesh]"]),
    (dict(parameters={"mesh.b": math.nan}), ["mesh.b = nan", "must be finite"]),
    (dict(parameters={"w0": math.inf}), ["w0 = inf", "must be finite"]),
    (dict(parameters={"mesh.b": -1e-5}), ["mesh.b = -1e-05 m", "out of range", "(0.0, inf)"]),
    (dict(parameters={"mesh.b": "wide"}), ["mesh.b = 'wide'", "must be a number [m]"]),
    (dict(preset="oily", parameters={"drag.T_0": -1.0}), ["drag.T_0", "out of range"]),
]


def _message(**kwargs) -> str:
    with pytest.raises(ParameterError) as e:
        Simulation(**kwargs)
    return str(e.value)


@pytest.mark.parametrize("kwargs, fragments", BAD, ids=[f[0] for _, f in BAD])
def test_each_bad_input_has_one_message_warm_or_cold(tiny, kwargs, fragments):
    model, presets = load_model(tiny)
    cold = _message(model=model, presets=presets, **kwargs)     # a Model: assembled here
    Simulation(str(tiny))
    assert model_entry(tiny, None, False) is not None          # the file's next start is warm
    warm = _message(model=str(tiny), **kwargs)
    assert warm == cold
    assert "\n" not in warm and warm.startswith(f"{tiny}: ")
    for f in fragments:
        assert f in warm, warm


def test_a_bad_set_value_is_one_line_exit_2_warm(tiny, capsys):
    Simulation(str(tiny))                                        # the cache is warm
    rc = main(["simulate", str(tiny), "--method", "scipy-DOP853", "--set", "mesh.b=-0.01 mm"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == EXIT_USER and len(err) == 1
    assert str(tiny) in err[0] and "mesh.b" in err[0] and "out of range" in err[0]


# --- the runner ---------------------------------------------------------------------------------

@needs_cc
def test_a_parallel_ensemble_equals_the_in_process_one_bitwise():
    sim = Simulation("paper_idle", preset="full", parameters=H)
    here, res_here = sim.ensemble(3, t_end=0.2, workers=0)
    there, res_there = sim.ensemble(3, t_end=0.2, workers=2)
    assert here == there and here["mesh1"].n == 3 and here["mesh1"].sem > 0
    for a, b in zip(res_here, res_there):
        assert np.array_equal(a.t, b.t) and np.array_equal(a.x, b.x) and np.array_equal(a.y, b.y)
        assert b.system is sim.system
    assert not np.array_equal(res_here[0].x[0], res_here[1].x[0])          # the starts differ
    # results="first": the same statistics, only member 0's histories come back
    first_stats, (first,) = sim.ensemble(3, t_end=0.2, workers=2, results="first")
    assert first_stats == here and np.array_equal(first.y, res_here[0].y)


@needs_cc
def test_an_in_memory_model_runs_its_ensemble_in_worker_processes():
    model, presets = parse_model(TINY, "tiny.toml")
    sim = Simulation(model, presets=presets, preset="oily")
    assert sim.model is model
    here, res_here = sim.ensemble(3, workers=0)
    there, res_there = sim.ensemble(3, workers=2)
    assert here == there and there["mesh"].n == 3 and there["mesh"].sem > 0
    assert all(np.array_equal(a.y, b.y) for a, b in zip(res_here, res_there))


@needs_cc
def test_every_member_runs_under_the_budgets_and_a_failing_one_fails_the_ensemble():
    from gearrattle.solver import SolveError
    sim = Simulation("paper_idle", preset="full", parameters=H)
    for workers in (0, 2):
        with pytest.raises(SolveError, match="step budget") as e:
            sim.ensemble(2, t_end=0.2, workers=workers, max_steps=300)
        assert "\n" not in str(e.value) and e.value.result.system is sim.system


def test_unknown_ensemble_options_are_refused():
    sim = Simulation("paper_idle")
    with pytest.raises(TypeError, match="x0"):
        sim.ensemble(2, x0=sim.system.x0)
    with pytest.raises(ValueError, match="results"):
        sim.ensemble(2, results="some")


@needs_cc
def test_the_sweep_case_function_runs_the_runners_members(tmp_path):
    from gearrattle.runs.cases import run_case
    from test_study import MODEL, _spec

    spec = _spec(tmp_path, {"t_end": 0.4, "transient": 0.2, "ensemble": 3, "details": True})
    out = run_case(spec.cases()[0], spec)
    sim = Simulation(MODEL, preset="starved", parameters={"clutch.H_1": 0.1, "clutch.H_2": 1.0})
    stats, rows = run_ensemble(sim.system, sim.p, 3, workers=2, keep="none", progress=False,
                               t_end=0.4, window=(0.2, 0.4))
    for m in ("mesh1", "mesh2"):
        assert list(out[f"gi_runs.{m}"]) == [r["gi"][m] for r in rows]
        assert out[f"gi_{m}"] == stats[m].mean and out[f"gi_{m}_sem"] == stats[m].sem
        rates = [r["impacts"][m]["drive"]["rate"] + r["impacts"][m]["coast"]["rate"] for r in rows]
        assert out[f"impact_rate_{m}"] == pytest.approx(np.mean(rates), rel=1e-12)


def _descendants(pid: int) -> set[int]:
    """Every process below ``pid`` (Linux /proc)."""
    children: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = open(f"/proc/{d}/stat").read()
            except OSError:
                continue
            children.setdefault(int(stat.rsplit(")", 1)[1].split()[1]), []).append(int(d))
    out, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


@needs_cc
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="walks /proc for the worker processes")
def test_ctrl_c_stops_a_parallel_ensemble_and_its_workers():
    Simulation("paper_idle").solve(1e-3)          # assembled and compiled: the CLI below starts warm
    p = subprocess.Popen([sys.executable, "-m", "gearrattle.cli", "simulate", "paper_idle", "--t-end", "60",
                          "--ensemble", "4", "--workers", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while len(_descendants(p.pid)) < 4 and time.monotonic() < deadline:   # fork server, tracker, 2 workers
            time.sleep(0.2)
        time.sleep(1.0)
        workers = _descendants(p.pid)
        assert len(workers) >= 4 and p.poll() is None
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130 and err.strip().splitlines()[-1] == "gearrattle simulate: interrupted"
    end = time.monotonic() + 30
    while any(os.path.exists(f"/proc/{w}") for w in workers) and time.monotonic() < end:
        time.sleep(0.2)
    assert not [w for w in workers if os.path.exists(f"/proc/{w}")]
