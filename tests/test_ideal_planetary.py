"""IdealPlanetary (Modelica's IdealPlanetary; components/ideal_planetary.py and the assembler's kinematic
constraints, PartialConstraint): (1+r) w_carrier = w_sun + r w_ring, tau_ring = r tau_sun,
tau_carrier = -(1+r) tau_sun.  Checked against hand-derived motion (ring held: the carrier at
w_sun/(1+r), the sun seeing J_sun + J_carrier/(1+r)^2), against the same driveline built with an
IdealGear (carrier held: sun and ring an ideal gear of ratio -r), and by conservation: the flange
powers sum to zero and the input work is the kinetic, elastic and dissipated energy, with all three
flanges free and compliant drivelines hanging from each, and a brake on the ring."""
from __future__ import annotations

import numpy as np
import pytest

from gearrattle.assembly import assemble
from gearrattle.assembly.model import Model, ModelError
from gearrattle.assembly.model_file import load_model
from gearrattle.components import (Constant, Fixed, FrictionClutch, IdealGear, IdealPlanetary, Inertia,
                                   ParameterError, Sine, SpringDamper, Step, Torque)
from gearrattle.solver import solve

R = 3.0
JS, JC, JR = 0.1, 2.0, 0.7


def driven(m, body, signal):
    """A torque source on ``body``'s flange_a, driven by the signal source ``signal``."""
    m.add(Torque(f"drive_{body}"), signal)
    m.connect(f"drive_{body}.flange", f"{body}.flange_a")
    m.connect(f"{signal.name}.y", f"drive_{body}.tau")


def ring_held(T=1.0, ratio=R):
    m = Model("ring_held")
    m.add(Inertia("sun", J=JS, w_start=0.0), Inertia("carrier", J=JC), Fixed("ground"),
          IdealPlanetary("pg", ratio=ratio))
    m.connect("sun.flange_b", "pg.sun")
    m.connect("pg.carrier", "carrier.flange_a")
    m.connect("pg.ring", "ground.flange")
    driven(m, "sun", Constant("T", k=T))
    return m


@pytest.mark.parametrize("ratio", [1.5, 3.0, 5.0])
def test_with_the_ring_held_the_carrier_turns_at_w_sun_over_1_plus_ratio_and_the_sun_sees_the_reflected_inertia(ratio):
    """T = 1 N*m on the sun: a_sun = T / (J_sun + J_carrier/(1+r)^2), w_carrier = w_sun/(1+r); the held ring
    takes tau_ring = r tau_sun, tau_sun = T - J_sun a_sun."""
    s = assemble(ring_held(ratio=ratio))
    assert s.n_dof == 1                          # one degree of freedom left: the carrier follows the sun
    t = np.linspace(0, 2, 41)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    a_sun = 1.0 / (JS + JC / (1 + ratio) ** 2)
    np.testing.assert_allclose(sol["sun.w"], a_sun * t, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sol["carrier.w"], sol["sun.w"] / (1 + ratio), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sol["carrier.phi"], sol["sun.phi"] / (1 + ratio), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sol["sun.a"], a_sun, rtol=1e-12)
    tau_sun = 1.0 - JS * a_sun
    np.testing.assert_allclose(sol["pg.tau_sun"], tau_sun, rtol=1e-12)
    np.testing.assert_allclose(sol["pg.tau_ring"], ratio * tau_sun, rtol=1e-12)
    np.testing.assert_allclose(sol["pg.tau_carrier"], -(1 + ratio) * tau_sun, rtol=1e-12)
    # the carrier is accelerated by -tau_carrier alone
    np.testing.assert_allclose(-sol["pg.tau_carrier"], JC * sol["carrier.a"], rtol=1e-12)


def free_planetary(*, brake=None, energy=True):
    """All three flanges free: the sun driven by a sine torque, a load behind a spring-damper on the
    carrier, the ring on a spring-damper to ground (or held by a brake, ``brake``: its fn_max)."""
    m = Model("free_planetary")
    m.add(Inertia("sun", J=JS, w_start=0.0), Inertia("carrier", J=JC), Inertia("ring", J=JR),
          Inertia("load", J=1.5), SpringDamper("shaft", k=400.0, d=2.0), Fixed("ground"),
          IdealPlanetary("pg", ratio=R))
    m.connect("sun.flange_b", "pg.sun")
    m.connect("pg.carrier", "carrier.flange_a")
    m.connect("pg.ring", "ring.flange_a")
    m.connect("carrier.flange_b", "shaft.flange_a")
    m.connect("shaft.flange_b", "load.flange_a")
    driven(m, "sun", Sine("T", amplitude=3.0, f=2.0, offset=1.0))
    if brake is None:
        m.add(SpringDamper("mount", k=50.0, d=0.5))
        m.connect("ground.flange", "mount.flange_a")
        m.connect("mount.flange_b", "ring.flange_b")
    else:
        m.add(FrictionClutch("brake", fn_max=brake, mu_pos=[0.0, 0.5]), Step("engage", startTime=0.0))
        m.connect("ground.flange", "brake.flange_a")
        m.connect("brake.flange_b", "ring.flange_b")
        m.connect("engage.y", "brake.f_normalized")
    return assemble(m, energy=energy)


@pytest.mark.parametrize("method", ["dopri5", "rodas4"])
def test_all_flanges_free_the_constraint_holds_the_flange_powers_cancel_and_energy_is_conserved(method):
    s = free_planetary()
    t = np.linspace(0, 3, 601)
    sol = solve(s, t_out=t, x0=s.x0, method=method, rtol=1e-10)
    ws, wc, wr = sol["sun.w"], sol["carrier.w"], sol["ring.w"]
    assert np.ptp(wr) > 0.1 and np.ptp(wc) > 0.1          # every flange moves
    np.testing.assert_allclose((1 + R) * wc, ws + R * wr, atol=1e-10)
    np.testing.assert_allclose((1 + R) * sol["carrier.phi"], sol["sun.phi"] + R * sol["ring.phi"], atol=1e-10)
    np.testing.assert_allclose(sol["pg.tau_ring"], R * sol["pg.tau_sun"], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(sol["pg.tau_carrier"], -(1 + R) * sol["pg.tau_sun"], rtol=1e-10, atol=1e-12)
    power = sol["pg.tau_sun"] * ws + sol["pg.tau_carrier"] * wc + sol["pg.tau_ring"] * wr
    scale = np.max(np.abs(sol["pg.tau_sun"] * ws))
    assert scale > 1.0 and np.max(np.abs(power)) < 1e-10 * scale
    # Newton on the ring with the flange torque the gear reports (the ring feels -tau_ring) and the
    # mount's transmitted torque (ground at its flange_a, the ring at its flange_b)
    np.testing.assert_allclose(JR * sol["ring.a"], -sol["pg.tau_ring"] + sol["mount.tau"], atol=1e-9)
    stored = sol["total.kinetic_energy"] + sol["total.potential_energy"]
    np.testing.assert_allclose(sol["energy.input_work"], stored + sol["energy.dissipated"], atol=1e-7)
    assert sol["energy.dissipated"][-1] > 0.1


def test_a_stuck_brake_on_the_ring_is_the_ring_held():
    """A ring braked far beyond the torque it takes stays stuck: the motion is that of the held ring
    (exactly: the stuck ring is at rest), the constraint torques solved together with the brake's."""
    s = free_planetary(brake=1e4, energy=False)
    t = np.linspace(0, 1, 201)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    assert np.all(sol["ring.w"] == 0.0) and np.all(sol.mode[:, 0] == 0)
    np.testing.assert_allclose(sol["carrier.w"], sol["sun.w"] / (1 + R), atol=1e-12)
    # the brake holds the ring against the gear's ring torque: -tau_ring - friction torque = 0
    np.testing.assert_allclose(sol["brake.friction_torque"], -sol["pg.tau_ring"], atol=1e-9)


def test_a_slipping_brake_on_the_ring_slips_at_its_torque():
    """Brake at fn_max = 1 N (0.5 N*m): the ring turns against it, the constraint still holds."""
    s = free_planetary(brake=1.0, energy=True)
    t = np.linspace(0, 2, 401)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    assert np.any(sol.mode[:, 0] != 0) and np.ptp(sol["ring.w"]) > 0.1
    np.testing.assert_allclose((1 + R) * sol["carrier.w"], sol["sun.w"] + R * sol["ring.w"], atol=1e-10)
    stored = sol["total.kinetic_energy"] + sol["total.potential_energy"]
    np.testing.assert_allclose(sol["energy.input_work"], stored + sol["energy.dissipated"], atol=1e-7)


def test_with_the_carrier_held_sun_and_ring_are_an_ideal_gear_of_ratio_minus_r():
    """The same driveline with an IdealGear (phi_sun = -r phi_ring) in place of the planetary and its
    held carrier gives the same trajectories."""
    def build(planetary):
        m = Model("carrier_held")
        m.add(Inertia("sun", J=JS, w_start=0.0), Inertia("ring", J=JR), Inertia("load", J=0.4),
              SpringDamper("shaft", k=300.0, d=1.0))
        if planetary:
            m.add(IdealPlanetary("pg", ratio=R), Fixed("ground"))
            m.connect("sun.flange_b", "pg.sun")
            m.connect("pg.ring", "ring.flange_a")
            m.connect("pg.carrier", "ground.flange")
        else:
            m.add(IdealGear("gear", ratio=-R))
            m.connect("sun.flange_b", "gear.flange_a")
            m.connect("gear.flange_b", "ring.flange_a")
        m.connect("ring.flange_b", "shaft.flange_a")
        m.connect("shaft.flange_b", "load.flange_a")
        driven(m, "sun", Sine("T", amplitude=2.0, f=3.0))
        return assemble(m)
    t = np.linspace(0, 1.5, 301)
    a, b = (solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-11) for s in (build(True), build(False)))
    for key in ("sun.w", "ring.w", "load.w", "shaft.tau"):
        np.testing.assert_allclose(a[key], b[key], atol=1e-9)
    np.testing.assert_allclose(a["ring.w"], -a["sun.w"] / R, atol=1e-12)


def test_a_model_file_names_it(tmp_path):
    text = """
[model]
name = "pg_file"
connections = [["drive.flange", "sun.flange_a"], ["T.y", "drive.tau"], ["sun.flange_b", "pg.sun"],
               ["pg.carrier", "carrier.flange_a"], ["pg.ring", "ground.flange"]]
[components.sun]
type = "Inertia"
J = "0.1 kg*m^2"
w_start = "0 rad/s"
[components.carrier]
type = "Inertia"
J = "2 kg*m^2"
[components.ground]
type = "Fixed"
[components.pg]
type = "IdealPlanetary"
ratio = 3
[components.drive]
type = "Torque"
[components.T]
type = "Constant"
k = 1.0
"""
    path = tmp_path / "pg.toml"
    path.write_text(text)
    model = load_model(path)[0]
    s = assemble(model)
    sol = solve(s, t_out=np.linspace(0, 1, 11), x0=s.x0, method="dopri5", rtol=1e-10)
    np.testing.assert_allclose(sol["sun.a"], 1.0 / (JS + JC / 16), rtol=1e-12)


def test_flanges_joined_otherwise_are_refused_in_one_line():
    m = ring_held()
    m.add(SpringDamper("loop", k=10.0))
    m.connect("sun.flange_a", "loop.flange_a")
    m.connect("loop.flange_b", "carrier.flange_b")
    with pytest.raises(ModelError, match=r"pg: its flanges pg\.sun, pg\.carrier, pg\.ring are joined otherwise") as e:
        assemble(m)
    assert "\n" not in str(e.value)


def test_every_flange_imposed_is_over_constrained():
    m = Model("held")
    m.add(IdealPlanetary("pg"), Fixed("g1"), Fixed("g2"), Fixed("g3"))
    for port, g in (("sun", "g1"), ("carrier", "g2"), ("ring", "g3")):
        m.connect(f"pg.{port}", f"{g}.flange")
    with pytest.raises(ModelError, match="pg: over-constrained"):
        assemble(m)


def test_a_follower_with_a_declared_start_is_refused():
    m = Model("starts")
    m.add(Inertia("sun", J=JS, w_start=1.0), Inertia("carrier", J=JC, w_start=1.0), Inertia("ring", J=JR, w_start=2.0),
          IdealPlanetary("pg"))
    for port in ("sun", "carrier", "ring"):
        m.connect(f"pg.{port}", f"{port}.flange_a")
    with pytest.raises(ModelError, match=r"pg: the motion of pg\.ring follows from its other flanges, so ring may "
                                         r"declare no w_start"):
        assemble(m)


def test_starts_declared_on_two_flanges_give_the_third():
    m = Model("starts2")
    m.add(Inertia("sun", J=JS, w_start=4.0), Inertia("carrier", J=JC), Inertia("ring", J=JR, w_start=-1.0),
          IdealPlanetary("pg", ratio=2.0))
    for port in ("sun", "carrier", "ring"):
        m.connect(f"pg.{port}", f"{port}.flange_a")
    s = assemble(m)
    sol = solve(s, t_out=np.linspace(0, 1, 5), x0=s.x0, method="dopri5", rtol=1e-10)
    # no torques: every speed constant, the carrier at (4 + 2*(-1))/3
    np.testing.assert_allclose(sol["sun.w"], 4.0, atol=1e-12)
    np.testing.assert_allclose(sol["ring.w"], -1.0, atol=1e-12)
    np.testing.assert_allclose(sol["carrier.w"], 2.0 / 3.0, atol=1e-12)


@pytest.mark.parametrize("ratio", [1.0, 0.5, -2.0])
def test_a_ratio_not_above_one_is_refused(ratio):
    with pytest.raises(ParameterError, match=r"pg\.ratio = .*out of range"):
        IdealPlanetary("pg", ratio=ratio)


def test_a_slipping_clutch_behind_the_following_carrier_loads_the_sun_by_its_torque_over_1_plus_r():
    """Ring held, a clutch (cgeo fn mu = 1 N*m) from the carrier to a load J = 3 at rest: carrying the load
    along would take 3 a_c = 1.82 N*m, so it slips: the carrier is braked by 1 N*m, the sun by 1/(1+r) of
    it: a_sun = (T - 1/(1+r)) / (J_sun + J_carrier/(1+r)^2), the load at 1/3 rad/s^2."""
    m = ring_held()
    m.add(FrictionClutch("cl", fn_max=2.0, mu_pos=[0.0, 0.5]), Step("on"), Inertia("load", J=3.0))
    m.connect("carrier.flange_b", "cl.flange_a")
    m.connect("cl.flange_b", "load.flange_a")
    m.connect("on.y", "cl.f_normalized")
    s = assemble(m, energy=True)
    t = np.linspace(0, 3, 31)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    assert np.all(sol.mode[1:, 0] == -1)
    a_sun = (1.0 - 1.0 / (1 + R)) / (JS + JC / (1 + R) ** 2)
    np.testing.assert_allclose(sol["sun.w"], a_sun * t, atol=1e-9)
    np.testing.assert_allclose(sol["load.w"], t / 3.0, atol=1e-9)
    np.testing.assert_allclose(sol["carrier.w"], sol["sun.w"] / (1 + R), atol=1e-12)
    np.testing.assert_allclose(sol["energy.input_work"], sol["total.kinetic_energy"] + sol["energy.dissipated"],
                               atol=1e-8)


def test_two_planetaries_in_series_and_a_flange_behind_an_ideal_gear():
    """Sun 1 driven (through an IdealGear of ratio 2: phi_sun1 = phi_input / 2), carrier 1 on sun 2, both
    rings held: the output turns at w_input / (2 (1+r1) (1+r2)) and the input sees
    J_in + (J_c1 / (1+r1)^2 + J_c2 / ((1+r1)(1+r2))^2) / 4 (the second carrier follows the first)."""
    r1, r2 = 2.0, 4.0
    m = Model("series")
    m.add(Inertia("input", J=0.05, w_start=0.0), IdealGear("pre", ratio=2.0), Inertia("c1", J=0.8),
          Inertia("c2", J=1.6), IdealPlanetary("pg1", ratio=r1), IdealPlanetary("pg2", ratio=r2), Fixed("g1"),
          Fixed("g2"))
    m.connect("input.flange_b", "pre.flange_a")
    m.connect("pre.flange_b", "pg1.sun")
    m.connect("pg1.ring", "g1.flange")
    m.connect("pg1.carrier", "c1.flange_a")
    m.connect("c1.flange_b", "pg2.sun")
    m.connect("pg2.ring", "g2.flange")
    m.connect("pg2.carrier", "c2.flange_a")
    driven(m, "input", Constant("T", k=1.0))
    s = assemble(m)
    assert s.n_dof == 1
    t = np.linspace(0, 1, 11)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    n1, n2 = 2 * (1 + r1), 2 * (1 + r1) * (1 + r2)
    a_in = 1.0 / (0.05 + 0.8 / n1 ** 2 + 1.6 / n2 ** 2)
    np.testing.assert_allclose(sol["input.w"], a_in * t, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sol["c1.w"], sol["input.w"] / n1, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sol["c2.w"], sol["input.w"] / n2, rtol=1e-12, atol=1e-12)
