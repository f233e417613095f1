"""models/msl/coupled_clutches.toml against the published results of two Modelica tools
(tests/data/msl/README.md: Wolfram SystemModeler 5 and MapleSim 2019, from the FMI cross-check).

Tolerances come from the tools' own disagreement: on the common time grid the two differ by at
most D = 5.1e-5 rad/s (J1.w; measured here from the data, not assumed).  Our speeds must lie within
4 D of each tool (observed: 9e-6 from SystemModeler, 5.3e-5 from MapleSim, whose own error is the
larger).  Lock-up and breakaway instants (a clutch's slip speed reaching or leaving 0) must match
the reference's to 3 ms (its samples are 1 ms apart; the instants agree to ~10 us).  Every sample
is checked for exact locking: a stuck clutch's w_rel is exactly 0 and its torque within
peak * mu0 * cgeo * fn.  The FMU of the model passes fmpy's validation and follows the reference
in Model Exchange (fmpy's CVode) and Co-Simulation (the FMU's own DOPRI5); fmpy runs in a
subprocess (this file as a script), so a crash in the FMU cannot take pytest down.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
MODEL = HERE.parent / "models" / "msl" / "coupled_clutches.toml"
TOOLS = ("systemmodeler5", "maplesim2019")
SPEEDS = ("J1.w", "J2.w", "J3.w", "J4.w")
CLUTCHES = ("clutch1", "clutch2", "clutch3")


def reference(tool):
    return np.loadtxt(HERE / "data" / "msl" / f"{tool}_CoupledClutches_ref.csv", delimiter=",", skiprows=1)


def tools_disagreement():
    a, b = (reference(t) for t in TOOLS)
    grid = np.unique(b[:, 0])
    return max(np.abs(np.interp(grid, a[:, 0], a[:, k]) - np.interp(grid, b[:, 0], b[:, k])).max() for k in (1, 2, 3, 4))


def lock_changes(t, locked):
    """Times at which a boolean 'locked' history changes (the first sample in the new state)."""
    return t[1:][np.diff(locked.astype(int)) != 0]


# ----------------------------------------------------------------------------------------------
# worker (subprocess): fmpy only


def worker_fmu(fmu, fmi_type, interval):
    from fmpy import simulate_fmu
    from fmpy.validation import validate_fmu
    problems = validate_fmu(fmu)
    res = simulate_fmu(fmu, fmi_type=fmi_type, stop_time=1.5, output_interval=interval, relative_tolerance=1e-6,
                       output=list(SPEEDS))
    return {"problems": [str(p) for p in problems], "time": res["time"].tolist(),
            **{n: res[n].tolist() for n in SPEEDS}}


if __name__ == "__main__":
    print("RESULT:" + json.dumps(worker_fmu(*json.loads(sys.argv[1]))))
    sys.exit(0)


# ----------------------------------------------------------------------------------------------
import gearrattle  # noqa: E402


@pytest.fixture(scope="module")
def sim():
    return gearrattle.Simulation(MODEL)


@pytest.fixture(scope="module")
def fine(sim):
    """The default run at 10 kHz: the lock instants to 0.1 ms."""
    return sim.solve(t_end=1.5, sample_rate=1e4)


def test_the_model_reads_as_modelica_names_it(sim):
    res = sim.solve(t_end=1.5)
    assert res.t[0] == 0.0 and res.t[-1] == pytest.approx(1.5)
    assert res["J1.w"][0] == 10.0 and all(res[n][0] == 0.0 for n in SPEEDS[1:])
    for c in CLUTCHES:
        assert {f"{c}.w_rel", f"{c}.phi_rel", f"{c}.friction_torque"} <= set(res.names)
    assert [(f.name, f.group) for f in sim.system.frictions] == [(c, 0) for c in CLUTCHES]   # one coupled group


@pytest.mark.parametrize("tool", TOOLS)
def test_speeds_follow_each_tool_within_four_times_their_disagreement(sim, tool):
    ref = reference(tool)
    tol = 4 * tools_disagreement()
    assert 1e-5 < tol < 5e-4                      # the data's own scale, 0.002 % of J1.w's 10 rad/s range
    res = sim.solve(t_out=np.unique(ref[:, 0]), rtol=1e-8)
    for k, name in enumerate(SPEEDS, start=1):
        err = np.abs(np.interp(ref[:, 0], res.t, res[name]) - ref[:, k])
        assert err.max() < tol, f"{name}: {err.max():.2e} rad/s from {tool} at t = {ref[err.argmax(), 0]:.4f} s"


@pytest.mark.parametrize("tool", TOOLS)
def test_lock_up_and_breakaway_instants_match_the_reference(fine, tool):
    ref = reference(tool)
    for k, c in enumerate(CLUTCHES):
        ours = lock_changes(fine.t, fine[f"{c}.w_rel"] == 0.0)
        theirs = lock_changes(ref[:, 0], np.abs(ref[:, k + 2] - ref[:, k + 1]) < 1e-7)
        theirs = theirs[theirs > 0.005]           # the clutches free at rest at t = 0 separate at once: the first samples
        ours = ours[ours > 0.005]
        assert len(ours) == len(theirs) and len(ours) >= 1, (c, ours, theirs)
        np.testing.assert_allclose(ours, theirs, atol=3e-3, err_msg=c)


def test_locking_is_exact_at_every_sample(fine):
    """Stuck: w_rel exactly 0, |torque| <= peak * mu0 * cgeo * fn = 1.1 * 0.5 * fn; slipping: the
    sliding torque mu0 * fn in the slip direction (mu_pos is the constant 0.5)."""
    for k, c in enumerate(CLUTCHES):
        stuck = fine.mode[:, k] == 0
        assert stuck.any() and (~stuck).any(), c
        assert np.all(fine[f"{c}.w_rel"][stuck] == 0.0), c
        limit = 1.1 * 0.5 * fine[f"{c}.fn"]
        assert np.all(np.abs(fine[f"{c}.friction_torque"][stuck]) <= limit[stuck] * (1 + 1e-12)), c
        slip = ~stuck
        np.testing.assert_allclose(fine[f"{c}.friction_torque"][slip], 0.5 * fine[f"{c}.fn"][slip] * fine.mode[slip, k],
                                   atol=1e-12, err_msg=c)


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    from gearrattle.cli import main
    path = tmp_path_factory.mktemp("msl") / "CoupledClutches.fmu"
    assert main(["export-fmu", str(MODEL), "--out", str(path)]) == 0
    return path


@pytest.mark.parametrize("fmi_type", ["ModelExchange", "CoSimulation"])
def test_the_fmu_validates_and_follows_the_reference_in_fmpy(fmu, fmi_type):
    """At the FMU's 1 ms output points (the reference's grid) against SystemModeler: within 4 D in
    Co-Simulation (DOPRI5 at rtol 1e-6, exact at the points); Model Exchange under fmpy's CVode at
    rtol 1e-6 is looser, within 20 D (observed 2.6e-4 rad/s, CVode's own error)."""
    cmd = [sys.executable, str(Path(__file__).resolve()), json.dumps([str(fmu), fmi_type, 1e-3])]
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(next(ln for ln in r.stdout.splitlines() if ln.startswith("RESULT:"))[len("RESULT:"):])
    assert out["problems"] == []
    ref = reference("systemmodeler5")
    t = np.array(out["time"])
    assert t[-1] == pytest.approx(1.5)
    tol = (4 if fmi_type == "CoSimulation" else 20) * tools_disagreement()
    for k, name in enumerate(SPEEDS, start=1):
        err = np.abs(np.array(out[name]) - np.interp(t, ref[:, 0], ref[:, k]))
        assert err.max() < tol, f"{fmi_type} {name}: {err.max():.2e} rad/s at t = {t[err.argmax()]:.4f} s"
