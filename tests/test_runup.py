"""Run-up (gearrattle.analysis.runup, gearrattle.runs.runup, gearrattle runup): order tracking on known
signals, a linear model's order cut against its FRF, the driveline following the ramp, every model."""
import csv
import math

import numpy as np
import pytest

from gearrattle import Simulation
from gearrattle.analysis.frf import frequency_response
from gearrattle.analysis.runup import analyse_runup, crank_angle, engine_speed_rpm
from gearrattle.assembly import Model, assemble
from gearrattle.cli import main
from gearrattle.components import HarmonicTorque, Inertia, SpringDamper
from gearrattle.runs.runup import runup_setup, simulate_runup

MODELS = ["paper_idle", "single_pair", "three_pairs", "loaded_in_gear", "dual_mass_flywheel"]


def test_tracked_order_is_order_times_speed_and_its_amplitude_is_kept():
    """x = 3 cos(2 theta_c) + 1.5 cos(6 theta_c + 1) over a 700 -> 3000 rev/min ramp: the order cuts
    give 3 and 1.5 (1 %), order 4 (absent) stays below 1 % of them, and each waterfall row's largest
    bin lies within one bin of 2 n / 60."""
    fs, T = 5000.0, 10.0
    t = np.arange(int(T * fs)) / fs
    w_from, ramp = 700 * math.pi / 30, 2300 * math.pi / 30 / T
    theta = crank_angle(t, w_from, ramp)
    x = 3.0 * np.cos(2 * theta) + 1.5 * np.cos(6 * theta + 1.0)
    rows = analyse_runup(t, engine_speed_rpm(t, w_from, ramp), theta, {"x": x}, window=0.5, orders=(2, 4, 6))
    np.testing.assert_allclose(rows.orders["x"][2], 3.0, rtol=0.01)
    np.testing.assert_allclose(rows.orders["x"][6], 1.5, rtol=0.01)
    assert np.max(rows.orders["x"][4]) < 0.01 * 1.5
    df = rows.frequencies_hz[1]
    peak = rows.frequencies_hz[np.argmax(rows.waterfall["x"], axis=1)]
    assert np.all(np.abs(peak - 2 * rows.speed_rpm / 60) <= df)


def test_linear_model_order_cut_follows_its_frf_through_the_resonance():
    """Two inertias (34.9 Hz, zeta 0.05) run up slowly through the crossing of order 2 (1046 rev/min):
    the order-2 cut of the spring's relative acceleration is A |H(2 n/60)| (2 pi f)^2 within 5 % at every
    window after the start transient (measured 2.0 %: the sweep's lag at the crossing), and its peak
    within 3 % of the FRF's peak (measured 0.2 %).  Deterministic: a linear model, no chaos."""
    J1, J2, k, zeta, A = 0.1, 0.02, 800.0, 0.05, 4.0
    je = J1 * J2 / (J1 + J2)
    d = 2 * zeta * math.sqrt(k * je)
    w = 600 * math.pi / 30
    model = Model("two", [HarmonicTorque("engine", mean=0.0, w_c=w, orders=[2.0], amplitudes=[A]),
                          Inertia("a", J=J1), SpringDamper("k", k=k, d=d), Inertia("b", J=J2)],
                  [("engine.flange", "a.flange_a"), ("a.flange_b", "k.flange_a"), ("k.flange_b", "b.flange_a")])
    system = assemble(model, w0=w)
    T = 60.0
    setup = runup_setup(system, model, system.p0, 600.0, 1600.0, T)
    rec = simulate_runup(system, setup, T, ["k.a_rel", "a.w"], sample_rate=2000.0, rtol=1e-8, progress=False)
    rows = analyse_runup(rec.t, rec.speed_rpm, rec.theta, {"k": rec.signals["k.a_rel"]}, window=0.25, orders=(2,),
                         reference_speed=rec.signals["a.w"])
    np.testing.assert_allclose(rows.measured_rpm, rows.speed_rpm, rtol=2e-3)   # follows the ramp (1.7e-4)
    f = 2 * rows.speed_rpm / 60
    fr = frequency_response(system, setup.p, f, source="engine", elements=["k"])
    expected = A * np.abs(fr.relative_angle["k"]) * (2 * np.pi * f) ** 2
    got = rows.orders["k"][2]
    late = rows.t_mid > 1.0
    np.testing.assert_allclose(got[late], expected[late], rtol=0.05)
    assert got.max() == pytest.approx(expected.max(), rel=0.03)
    assert rows.speed_rpm[int(got.argmax())] == pytest.approx(60 * math.sqrt(k / je) / (2 * math.pi) / 2, rel=0.02)


def test_paper_model_follows_the_ramp_and_writes_its_table(tmp_path, capsys):
    out = tmp_path / "ru"
    assert main(["runup", "paper_idle", "--from", "700", "--to", "1400", "--duration", "2", "--out", str(out)]) == 0
    with open(out / "runup.csv") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 19                                             # 0.2 s windows, half overlapping
    speed = np.array([float(r["speed_rpm"]) for r in table])
    measured = np.array([float(r["reference_speed_rpm"]) for r in table])
    np.testing.assert_allclose(speed, 700 + 700 * np.array([float(r["t_mid_s"]) for r in table]) / 2, rtol=1e-9)
    # the flywheel's window mean leads the ramp by a near-constant 12-18 rev/min (its start transient)
    assert np.max(np.abs(measured - speed)) < 40.0
    for m in ("mesh1", "mesh2"):
        gi = np.array([float(r[f"{m}.gear_index"]) for r in table])
        assert np.all(gi > 0) and np.all(np.isfinite(gi))
        assert all(float(r[f"{m}.impact_rate_per_s"]) >= 0 for r in table)
        assert (out / f"waterfall_{m}.png").stat().st_size > 20_000
    for fig in ("order_cuts.png", "rattle_vs_speed.png"):
        assert (out / fig).stat().st_size > 20_000
    assert "run-up" in capsys.readouterr().err                           # progress


@pytest.mark.parametrize("name", MODELS)
def test_runup_command_on_every_model(name, tmp_path):
    out = tmp_path / name
    assert main(["runup", name, "--from", "700", "--to", "900", "--duration", "0.6", "--window", "0.1",
                 "--out", str(out)]) == 0
    meshes = Simulation(name).system.info["analysis"]["meshes"]
    with open(out / "runup.csv") as fh:
        header = next(csv.reader(fh))
    assert [c for c in header if c.endswith(".gear_index")] == [f"{m}.gear_index" for m in meshes]
    assert all((out / f"waterfall_{m}.png").exists() for m in meshes)


def test_bad_runup_requests_are_one_line_errors(tmp_path, capsys):
    for argv in (["--from", "0"], ["--duration", "-1"], ["--window", "5", "--duration", "1"]):
        assert main(["runup", "paper_idle", *argv, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "gearrattle runup" in err[0], err
