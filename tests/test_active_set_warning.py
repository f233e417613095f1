"""An active-set iteration that runs out (issue 14): the compiled solver and the FMU report it.

The mode logic of a run-time friction group (System._active_set, its C twin active_set_modes) stops
after ``active_set_bound(n_open)`` iterations; without a consistent set by then it takes the least
violating one.  The Python path warns each time; the generated C returns GR_MODES_EXHAUSTED
(gr_model.h), the integrators count it (gr_stats.active_set_exhausted), the compiled methods warn
once with the count in the solve's stats, and the FMU logs one fmi2Warning per instance.

The C reads the bound from System's ``active_set_bound`` at generation time, so a bound of 1 makes
exhaustion happen on purpose.  Such C is generated with ``generate_c`` and compiled apart
(``System.c_source`` and the loaded-library table would keep it under the model's structure key).

The case, by hand (tests/test_runtime_friction.py, the neighbour's lock): J1 = J2 = J3 = 1, T = 10 on
J1, A = c1 (limit 6) stuck, B = c2 (limit 4) slipping with J3 at 5 rad/s.  B locks at t* = 5/11;
all stuck, A would carry T (J2 + J3)/3 = 20/3 > 6, so the consistent set (A slipping, B stuck)
takes two iterations from all stuck.  With one, the first and only set met -- all stuck, A 2/3 N*m
beyond its limit -- is taken at t*: exactly one exhaustion, at t*, and from then on the three
bodies turn as one at T/3 with A carrying 20/3.  Before t* the run is the default run, bit for bit.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from gearrattle.assembly import assemble
from gearrattle.assembly.model import Model
from gearrattle.components import HarmonicTorque, Inertia
from gearrattle.solver import compiled_methods, solve
from gearrattle.solver.compiled import GR_MODES_EXHAUSTED, CompiledModel, build_library
from gearrattle.system import system as system_module
from gearrattle.system.codegen import generate_c
from test_coupled_friction import Coulomb, chain
from test_runtime_friction import four_clutches

T_STAR = 5 / 11
W_STAR = 35 / 11
WARNING = r"no consistent stick/slip modes for the coupled friction elements c1, c2 1 time .*t = 0\.4545454545"


def breakaway():
    """The hand case above, its start speeds as the bodies' w_start (the FMU starts there too)."""
    m = Model("breakaway")
    bodies = [m.add(Inertia(f"J{i + 1}", J=1.0, w_start=w)) for i, w in enumerate((0.0, 0.0, 5.0))]
    m.connect(m.add(HarmonicTorque("src", mean=10.0, w_c=1.0)).flange, bodies[0].flange_a)
    for i, L in enumerate((6.0, 4.0)):
        c = m.add(Coulomb(f"c{i + 1}", L=L))
        m.connect(bodies[i].flange_b, c.flange_a)
        m.connect(c.flange_b, bodies[i + 1].flange_a)
    return assemble(m, w0=0.0, friction_runtime=2)


def c_with_bound_one(system, monkeypatch) -> str:
    with monkeypatch.context() as mp:
        mp.setattr(system_module, "active_set_bound", lambda n: 1)
        return generate_c(system)


@pytest.fixture(scope="module")
def system():
    return breakaway()


def t_out():
    return np.linspace(0.0, 1.0, 1101)


def test_the_default_run_is_consistent_and_silent(system):
    """The right modes (A breaks away at t*, B holds), no warning, a count of 0 in the stats."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sol = solve(system, t_out=t_out(), method="dopri5", rtol=1e-8)
    assert sol.stats["active_set_exhausted"] == 0 and "t_active_set_exhausted" not in sol.stats
    after = sol.t > T_STAR + 1e-3
    assert np.all(sol.mode[after] == [-1, 0])
    np.testing.assert_allclose(sol["J1.w"][after], W_STAR + 4 * (sol.t[after] - T_STAR), atol=1e-7)


@pytest.mark.parametrize("method", ["dopri5", "rodas4"])
def test_a_compiled_run_whose_active_set_runs_out_warns_once_and_counts_it(system, monkeypatch, method):
    """Bound 1: one warning naming the model, the elements, the count (1) and t*; the stats say the
    same; before t* the default run bit for bit, after it the one set met (all stuck, A beyond its
    limit: the three bodies at T/3, A carrying 20/3 > 6)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ref = solve(system, t_out=t_out(), method=method, rtol=1e-8)
    cm = CompiledModel(build_library(c_with_bound_one(system, monkeypatch), content_hash=system.content_hash))
    monkeypatch.setattr(compiled_methods, "compiled_model", lambda s: cm)
    with pytest.warns(RuntimeWarning, match=r"breakaway: " + WARNING) as record:
        sol = solve(system, t_out=t_out(), method=method, rtol=1e-8)
    assert len([w for w in record if "active-set" in str(w.message)]) == 1
    assert sol.stats["active_set_exhausted"] == 1
    assert sol.stats["t_active_set_exhausted"] == pytest.approx(T_STAR, abs=1e-9)
    before, after = sol.t < T_STAR, sol.t > T_STAR
    assert np.array_equal(sol.x[before], ref.x[before]) and np.array_equal(sol.mode[before], ref.mode[before])
    assert np.all(sol.mode[after] == [0, 0])
    for body in ("J1", "J2", "J3"):
        np.testing.assert_allclose(sol[f"{body}.w"][after], W_STAR + 10 / 3 * (sol.t[after] - T_STAR), atol=1e-7)
    np.testing.assert_allclose(np.abs(sol["c1.friction_torque"][after]), 20 / 3, rtol=1e-9)


def test_the_start_counts_too(monkeypatch):
    """At rest with T = 6 on J1 of the (3, 2.5) chain all stuck is inconsistent (c1 would carry 4 > 3):
    with bound 1 the start's active set runs out in the C as in Python (the same modes), the
    compiled run warns with t = 0 first; with the default bound the C finds Python's modes, silently."""
    s = assemble(chain((3.0, 2.5), T=6.0), w0=0.0, friction_runtime=2)
    x, p = np.zeros(s.nx), s.parameter_vector()
    mode, bits = compiled_methods.compiled_model(s).init_modes_status(0.0, x, p)
    assert list(mode) == s.init_modes(0.0, x) == [-1, 0] and bits == 0
    cm = CompiledModel(build_library(c_with_bound_one(s, monkeypatch), content_hash=s.content_hash))
    mode, bits = cm.init_modes_status(0.0, x, p)
    monkeypatch.setattr(system_module, "active_set_bound", lambda n: 1)
    with pytest.warns(RuntimeWarning, match="in 1 active-set iterations"):
        assert list(mode) == s.init_modes(0.0, x) == [0, 0]
    assert bits & GR_MODES_EXHAUSTED
    monkeypatch.setattr(compiled_methods, "compiled_model", lambda _: cm)
    with pytest.warns(RuntimeWarning, match=r"c1, c2 \d+ times? .*the first at t = 0 s"):
        sol = solve(s, t_end=0.5, sample_rate=100, method="dopri5")
    assert sol.stats["active_set_exhausted"] >= 1 and sol.stats["t_active_set_exhausted"] == 0.0


def test_four_coupled_clutches_run_without_a_warning():
    """The four-clutch model (a run-time group of four, locks and breakaways) at the default bound:
    count 0, no warning, and every stuck clutch within its limit."""
    s = assemble(four_clutches(), w0=0.0, friction_runtime=4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sol = solve(s, t_end=1.5, sample_rate=2000, method="dopri5")
    assert sol.stats["active_set_exhausted"] == 0 and sol.stats["events"] > 0
    for k, f in enumerate(s.frictions):
        stuck = sol.mode[:, k] == 0
        assert stuck.any()
        limit = 1.1 * 0.5 * sol[f"{f.name}.fn"][stuck]
        assert np.all(np.abs(sol[f"{f.name}.friction_torque"][stuck]) <= limit * (1 + 1e-12)), f.name


# ----------------------------------------------------------------------------------------------
# the FMU: one fmi2Warning through the FMI logger, per instance

def fmu_worker(fmu, fmi_type):
    from fmpy import simulate_fmu
    messages = []

    def logger(env, instance, status, category, message):
        messages.append([int(status), message.decode(errors="replace")])

    res = simulate_fmu(fmu, fmi_type=fmi_type, stop_time=1.0, output_interval=1e-3, output=["J1.w"], logger=logger)
    return {"messages": messages, "time": res["time"].tolist(), "J1.w": res["J1.w"].tolist()}


if __name__ == "__main__":
    print("RESULT:" + json.dumps(fmu_worker(*json.loads(sys.argv[1]))))
    sys.exit(0)


@pytest.mark.parametrize("bound_one", [True, False])
def test_an_fmu_logs_one_warning_when_its_active_set_runs_out(system, monkeypatch, tmp_path, bound_one):
    """Bound 1: Co-Simulation (the compiled DOPRI5 inside) and Model Exchange (update_modes at fmpy's
    events) each log exactly one fmi2Warning naming the model and t*, then run on with the one set
    met (the bodies at T/3); the default bound logs no warning and A breaks away."""
    import shutil
    from gearrattle.fmu_export.export import export_fmu
    s = breakaway()                                  # its own System: its c_source is set here
    if bound_one:
        s.__dict__["c_source"] = c_with_bound_one(s, monkeypatch)
    fmu = export_fmu(s, tmp_path / "breakaway.fmu")
    if shutil.which("gcc"):                          # the wrapper and the model as strict C99
        import zipfile
        with zipfile.ZipFile(fmu) as z:
            z.extractall(tmp_path / "u")
        src = tmp_path / "u" / "sources"
        for f in sorted(src.glob("*.c")):
            r = subprocess.run(["gcc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-fPIC", "-c", f.name,
                                "-o", str(tmp_path / (f.name + ".o"))], cwd=src, capture_output=True, text=True,
                               timeout=300)
            assert r.returncode == 0, f"{f.name}: {r.stderr}"
    for fmi_type in ("CoSimulation", "ModelExchange"):
        r = subprocess.run([sys.executable, str(Path(__file__).resolve()), json.dumps([str(fmu), fmi_type])],
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-3000:]
        out = json.loads(next(ln for ln in r.stdout.splitlines() if ln.startswith("RESULT:"))[len("RESULT:"):])
        warned = [m for st, m in out["messages"] if st == 1 and "active-set" in m]     # 1: fmi2Warning
        t, w1 = np.array(out["time"]), np.array(out["J1.w"])
        late = t > 0.6
        if not bound_one:
            assert warned == [], fmi_type
            np.testing.assert_allclose(w1[late], W_STAR + 4 * (t[late] - T_STAR), atol=1e-4, err_msg=fmi_type)
            continue
        assert len(warned) == 1, (fmi_type, out["messages"])
        assert warned[0].startswith("breakaway: no consistent stick/slip modes"), warned[0]
        t_logged = float(warned[0].split("t=")[1].split()[0])
        assert math.isclose(t_logged, T_STAR, abs_tol=1e-6), (fmi_type, t_logged)
        np.testing.assert_allclose(w1[late], W_STAR + 10 / 3 * (t[late] - T_STAR), atol=1e-4, err_msg=fmi_type)


def test_an_fmu_whose_start_runs_out_logs_it_at_the_start(monkeypatch, tmp_path):
    """The (3, 2.5) chain at rest with T = 6 (test_the_start_counts_too), bound 1: the FMU's start
    (fmi2ExitInitializationMode) logs the one warning, at t = 0, in both interfaces."""
    from gearrattle.fmu_export.export import export_fmu
    s = assemble(chain((3.0, 2.5), T=6.0), w0=0.0, friction_runtime=2)
    s.__dict__["c_source"] = c_with_bound_one(s, monkeypatch)
    fmu = export_fmu(s, tmp_path / "chain.fmu")
    for fmi_type in ("CoSimulation", "ModelExchange"):
        r = subprocess.run([sys.executable, str(Path(__file__).resolve()), json.dumps([str(fmu), fmi_type])],
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-3000:]
        out = json.loads(next(ln for ln in r.stdout.splitlines() if ln.startswith("RESULT:"))[len("RESULT:"):])
        warned = [m for st, m in out["messages"] if st == 1 and "active-set" in m]
        assert len(warned) == 1 and " at t=0 in their" in warned[0], (fmi_type, out["messages"])
