"""Linear modes from the system's Jacobian (gearrattle.analysis.modes) against closed forms."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from gearrattle.analysis.modes import linear_modes, operating_point
from gearrattle.assembly import Model, assemble
from gearrattle.components import Fixed, Inertia, SpringDamper


def _chain(J, k, d=None, ground=False):
    """Inertias J[0] - k[0] - J[1] - k[1] - ... (optionally a Fixed ground before J[0])."""
    d = d or [0.0] * len(k)
    comps = [Inertia(f"J{i}", J=j) for i, j in enumerate(J)]
    comps += [SpringDamper(f"k{i}", k=kk, d=dd) for i, (kk, dd) in enumerate(zip(k, d))]
    conns = [(f"J{i}.flange_b", f"k{i}.flange_a") for i in range(len(k))]
    conns += [(f"k{i}.flange_b", f"J{i + 1}.flange_a") for i in range(len(k))]
    if ground:
        comps.append(Fixed("ground"))
        conns.append(("ground.flange", "J0.flange_a"))
    return assemble(Model("chain", comps, conns))


def test_two_inertias_undamped_closed_form_and_rigid_mode_left_out():
    J1, J2, k = 0.2, 0.05, 3.0e3
    lin = linear_modes(_chain([J1, J2], [k]))
    assert len(lin.modes) == 1 and lin.real_eigenvalues == [0.0, 0.0]
    assert lin.frequencies_hz[0] == pytest.approx(math.sqrt(k * (J1 + J2) / (J1 * J2)) / (2 * math.pi), rel=1e-9)
    assert lin.damping_ratios[0] == pytest.approx(0.0, abs=1e-12)


def test_two_inertias_damped_closed_form():
    """x'' + (d/Je) x' + (k/Je) x = 0 with Je = J1 J2/(J1+J2): wn = sqrt(k/Je), zeta = d/(2 sqrt(k Je))."""
    J1, J2, k, d = 0.2, 0.05, 3.0e3, 1.5
    je = J1 * J2 / (J1 + J2)
    lin = linear_modes(_chain([J1, J2], [k], [d]))
    assert lin.frequencies_hz[0] == pytest.approx(math.sqrt(k / je) / (2 * math.pi), rel=1e-9)
    assert lin.damping_ratios[0] == pytest.approx(d / (2 * math.sqrt(k * je)), rel=1e-9)
    assert lin.modes[0].damped_frequency_hz < lin.frequencies_hz[0]


def test_three_inertias_free_free_closed_form_and_shape():
    """w^4 - w^2 (k1/J1 + k1/J2 + k2/J2 + k2/J3) + k1 k2 (J1+J2+J3)/(J1 J2 J3) = 0."""
    J1, J2, J3, k1, k2 = 0.1, 0.02, 0.3, 2.0e3, 5.0e3
    b = k1 / J1 + k1 / J2 + k2 / J2 + k2 / J3
    c = k1 * k2 * (J1 + J2 + J3) / (J1 * J2 * J3)
    w2 = sorted(((b - math.sqrt(b * b - 4 * c)) / 2, (b + math.sqrt(b * b - 4 * c)) / 2))
    lin = linear_modes(_chain([J1, J2, J3], [k1, k2]))
    assert lin.frequencies_hz == pytest.approx([math.sqrt(w) / (2 * math.pi) for w in w2], rel=1e-9)
    for m in lin.modes:                         # shapes are named by the components owning the states
        rest = set(m.shape) - {"k0", "k1"}        # the two springs and the root body
        assert len(m.shape) == 3 and len(rest) == 1 and rest <= {"J0", "J1", "J2"} and max(abs(v) for v in m.shape.values()) == pytest.approx(1.0)


def test_grounded_chain_has_no_rigid_mode():
    """J0 on a spring to ground, J1 on a second spring: w^2 roots of J0 J1 w^4 - (k0 J1 + k1 (J0+J1)) w^2 + k0 k1."""
    J0, J1, k0, k1 = 0.1, 0.05, 1.0e3, 4.0e3
    a, b, c = J0 * J1, k0 * J1 + k1 * (J0 + J1), k0 * k1
    w2 = sorted(((b - math.sqrt(b * b - 4 * a * c)) / (2 * a), (b + math.sqrt(b * b - 4 * a * c)) / (2 * a)))
    sys_ = assemble(Model("g", [Fixed("ground"), SpringDamper("s0", k=k0, d=0.0), Inertia("J0", J=J0),
                                SpringDamper("s1", k=k1, d=0.0), Inertia("J1", J=J1)],
                          [("ground.flange", "s0.flange_a"), ("s0.flange_b", "J0.flange_a"),
                           ("J0.flange_b", "s1.flange_a"), ("s1.flange_b", "J1.flange_a")]))
    lin = linear_modes(sys_)
    assert lin.real_eigenvalues == [] and lin.frequencies_hz == pytest.approx(
        [math.sqrt(w) / (2 * math.pi) for w in w2], rel=1e-9)


@pytest.fixture(scope="module")
def paper():
    from gearrattle import Simulation
    sim = Simulation("paper_idle")
    return sim.system, sim.p


def _value(system, p, name):
    return float(p[system.param_names.index(name)])


def _gearbox_inertia(system, p, contact):
    """The pinions, plus (meshes in contact) each wheel reflected to the primary shaft by (r_P/r_S)^2."""
    v = lambda n: _value(system, p, n)
    J = v("pinion1.J") + v("pinion2.J")
    if contact == "drive":
        J += v("wheel1.J") * (v("mesh1.r_P") / v("mesh1.r_S")) ** 2 + v("wheel2.J") * (v("mesh2.r_P") / v("mesh2.r_S")) ** 2
    return J


@pytest.mark.parametrize("contact", ["drive", "open"])
def test_paper_clutch_damper_mode_against_hand_reduction(paper, contact):
    """Hand reduction: the shaft (k = 2.5e4 N*m/rad) and the meshes in contact (~1e8 N/m) are rigid
    next to the first clutch stage (k_c1 = 0.087 N*m/deg), so the lowest mode is two inertias on k_c1:
    the flywheel against the gearbox (both pinions, and with the meshes on the drive flank the wheels
    reflected by (r_P/r_S)^2; with the meshes open the wheels are free and left behind):
    f = sqrt(k_c1 (J_f + J_g) / (J_f J_g)) / 2 pi (19.4 Hz in contact, 44.2 Hz open)."""
    system, p = paper
    lin = linear_modes(system, p, contact=contact)
    Jf, Jg, k = _value(system, p, "flywheel.J"), _gearbox_inertia(system, p, contact), _value(system, p, "clutch.k_c1")
    f = math.sqrt(k * (Jf + Jg) / (Jf * Jg)) / (2 * math.pi)
    assert lin.frequencies_hz[0] == pytest.approx(f, rel=2e-3)
    assert max(lin.modes[0].shape, key=lambda n: abs(lin.modes[0].shape[n])) == "clutch"
    assert lin.frequencies_hz == sorted(lin.frequencies_hz) and lin.frequencies_hz[1] > 50 * f
    # meshes open: the wheels lose their stiffness, so fewer modes and more rigid-body eigenvalues
    assert len(lin.modes) == (4 if contact == "drive" else 2)


def test_paper_operating_point_places_meshes_and_clutch_stage(paper):
    system, p = paper
    for contact in ("drive", "open"):
        for stage in (1, 2):
            x = operating_point(system, p, contact=contact, stage=stage)
            for mesh in ("mesh1", "mesh2"):
                s = x[system.state_names.index(f"{mesh}.phi_rel")] * _value(system, p, f"{mesh}.r_S")
                b = _value(system, p, f"{mesh}.b")
                assert (s < -b) if contact == "drive" else (abs(s) < b)
            theta = -x[system.state_names.index("clutch.phi_rel")]
            assert (abs(theta) < _value(system, p, "clutch.phi")) == (stage == 1)
    stiff = linear_modes(system, p, stage=2).frequencies_hz[0]
    assert stiff > 10 * linear_modes(system, p, stage=1).frequencies_hz[0]     # k_c2 / k_c1 = 700


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "gearrattle.cli", *args], capture_output=True, text=True)


def test_cli_modes_json_matches_the_api_and_bad_input_is_one_line(paper):
    system, p = paper
    r = _cli("modes", "paper_idle", "--contact", "open", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["frequencies_hz"] == sorted(out["frequencies_hz"])
    lin = linear_modes(system, p, contact="open")
    assert out["frequencies_hz"] == pytest.approx(lin.frequencies_hz, rel=1e-9)
    assert out["damping_ratios"] == pytest.approx(lin.damping_ratios, rel=1e-6, abs=1e-12)
    for bad in (["modes", "paper_idle", "--contact", "coast"], ["modes", "no_such_model"],
                ["modes", "paper_idle", "--set", "clutch.k_c1=-1"]):
        r = _cli(*bad)
        assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_cli_modes_table_names_components():
    from gearrattle.cli import main
    import io
    import contextlib
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["modes", "paper_idle"]) == 0
    text = buf.getvalue()
    assert "f [Hz]" in text and "clutch" in text and "rigid-body" in text
    rows = [line.split() for line in text.splitlines()[2:-1]]
    assert [float(r[1]) for r in rows] == sorted(float(r[1]) for r in rows) and len(rows) == 4
