"""Campbell diagram (gearrattle.analysis.modes.campbell, plot_campbell, gearrattle campbell)."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from gearrattle.analysis.modes import campbell, linear_modes, order_crossings
from gearrattle.analysis.plots import plot_campbell
from gearrattle.assembly import Model, assemble
from gearrattle.components import Inertia, SpringDamper
from gearrattle.components.errors import UserError


def test_two_inertias_constant_mode_crosses_each_order_at_60_f_over_order():
    J1, J2, k = 0.1, 0.02, 2.0e3
    system = assemble(Model("two", [Inertia("a", J=J1), SpringDamper("k", k=k, d=0.0), Inertia("b", J=J2)],
                            [("a.flange_b", "k.flange_a"), ("k.flange_b", "b.flange_a")]))
    f = math.sqrt(k * (J1 + J2) / (J1 * J2)) / (2 * math.pi)            # 35.6 Hz
    c = campbell(system, speeds_rpm=np.linspace(100, 3000, 30), orders=(2, 4, 6))
    np.testing.assert_allclose(c.frequencies_hz[:, 0], f, rtol=1e-9)
    got = {x["order"]: x["speed_rpm"] for x in c.crossings}
    assert got == pytest.approx({2: 60 * f / 2, 4: 60 * f / 4, 6: 60 * f / 6}, rel=1e-9)
    assert [x["speed_rpm"] for x in c.crossings] == sorted(x["speed_rpm"] for x in c.crossings)


def test_crossings_of_a_rising_line_are_interpolated_and_absent_ones_not_invented():
    speeds = np.array([1000.0, 2000.0, 3000.0])
    F = np.array([[50.0, 500.0], [70.0, 500.0], [90.0, 500.0]])          # mode 1: f = 30 + speed / 50
    (c,) = order_crossings(speeds, F, orders=(2,))                        # 2 n / 60 = 30 + n / 50
    assert c["mode"] == 1 and c["speed_rpm"] == pytest.approx(30 / (2 / 60 - 1 / 50))
    assert order_crossings(speeds, F, orders=(0.5,)) == []               # order 0.5 stays below both


def test_bad_speed_ranges_are_refused():
    system = assemble(Model("one", [Inertia("a", J=1.0), SpringDamper("k", k=1.0, d=0.0), Inertia("b", J=1.0)],
                            [("a.flange_b", "k.flange_a"), ("k.flange_b", "b.flange_a")]))
    for speeds in ([1000.0], [2000.0, 1000.0], [0.0, 100.0], [100.0, float("nan")]):
        with pytest.raises(UserError):
            campbell(system, speeds_rpm=speeds)
    with pytest.raises(UserError):
        campbell(system, speeds_rpm=[100.0, 200.0], orders=(-2,))


def test_paper_model_clutch_mode_and_its_order_crossings(tmp_path):
    from gearrattle import Simulation
    sim = Simulation("paper_idle")
    f1 = linear_modes(sim.system, sim.p).frequencies_hz[0]
    c = campbell(sim.system, sim.p, np.linspace(200, 3000, 15))
    # the drag is saturated at every speed, so the clutch-damper mode does not move with speed
    np.testing.assert_allclose(c.frequencies_hz[:, 0], f1, rtol=1e-6)
    assert [(x["order"], x["mode"]) for x in c.crossings] == [(4, 1), (2, 1)]
    assert [x["speed_rpm"] for x in c.crossings] == pytest.approx([60 * f1 / 4, 60 * f1 / 2], rel=1e-5)
    fig = plot_campbell(c.speeds_rpm, c.frequencies_hz, c.orders, c.crossings, tmp_path / "c.png")
    (ax,) = fig.axes
    assert ax.get_xlabel() == "engine speed [rev/min]" and ax.get_ylabel() == "frequency [Hz]"
    labels = [str(line.get_label()) for line in ax.get_lines()]
    assert [lab for lab in labels if lab.startswith("order")] == ["order 2", "order 4", "order 6"]
    (marks,) = [line for line in ax.get_lines() if line.get_label() == "crossings"]
    np.testing.assert_allclose(marks.get_xdata(), [x["speed_rpm"] for x in c.crossings])
    # the modes above the highest order's reach are counted, not drawn
    assert ax.get_ylim()[1] == pytest.approx(1.15 * 6 * 3000 / 60) and "3 modes above" in ax.get_title()
    assert (tmp_path / "c.png").stat().st_size > 0


def test_cli_campbell_json_and_one_line_errors(tmp_path):
    run = lambda *a: subprocess.run([sys.executable, "-m", "gearrattle.cli", "campbell", *a], capture_output=True,
                                    text=True, cwd=tmp_path)
    r = run("dual_mass_flywheel", "--out", "c.svg", "--from", "100", "--to", "3000", "--speeds", "30", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    f1 = out["frequencies_hz"][0][0]
    assert 10 < f1 < 25                                  # the DMF's resonance below idle firing
    assert {x["order"]: round(x["speed_rpm"], 6) for x in out["crossings"] if x["mode"] == 1} == pytest.approx(
        {2: 30 * f1, 4: 15 * f1, 6: 10 * f1}, rel=1e-6)
    assert "engine speed [rev/min]" in (tmp_path / "c.svg").read_text()
    for bad in (["paper_idle", "--out", "c.gif"], ["paper_idle", "--out", "c.png", "--from", "3000", "--to", "100"],
                ["paper_idle", "--out", "c.png", "--orders", "0,2"], ["paper_idle"]):
        r = run(*bad)
        assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
