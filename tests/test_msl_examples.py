"""models/msl/first.toml and friction.toml (Modelica.Mechanics.Rotational.Examples.First, .Friction):
First against an independent integration of its hand-written equations; Friction by its energy
balance (kinetic + potential + dissipated = start + input work, the coupled friction torques in
every term) and exact stick phases of its clutch and brake."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import gearrattle

MSL = Path(__file__).resolve().parent.parent / "models" / "msl"


def test_first_follows_its_two_degree_of_freedom_equations():
    """inertia1 + gear (ratio 10) + inertia2 is one body: J = 2 + 0.1 * 10^2 at inertia2, driven by
    10 * 10 sin(2 pi 5 t), the bearing damper -10 w2 and the spring 1e4 (phi3 - phi2) to inertia3 (J = 2)."""
    res = gearrattle.Simulation(MSL / "first.toml").solve(t_end=1.0)

    def rhs(t, y):
        p2, w2, p3, w3 = y
        spring = 1e4 * (p3 - p2)
        return [w2, (10 * 10 * np.sin(2 * np.pi * 5 * t) - 10 * w2 + spring) / 12.0, w3, -spring / 2.0]
    ref = solve_ivp(rhs, (0.0, 1.0), [0.0] * 4, t_eval=res.t, method="DOP853", rtol=1e-11, atol=1e-12)
    scale = np.abs(ref.y[3]).max()                      # 0.51 rad/s
    np.testing.assert_allclose(res["inertia2.w"], ref.y[1], atol=1e-6 * scale)
    np.testing.assert_allclose(res["inertia3.w"], ref.y[3], atol=1e-6 * scale)
    np.testing.assert_allclose(res["inertia1.w"], 10 * ref.y[1], atol=1e-5 * scale)


@pytest.fixture(scope="module")
def friction():
    sim = gearrattle.Simulation(MSL / "friction.toml", energy=True)
    return sim, sim.solve(t_end=3.0)


def test_friction_conserves_energy_with_its_coupled_losses(friction):
    _, res = friction
    total = (res["total.kinetic_energy"] + res["total.potential_energy"] + res["energy.dissipated"]
             - res["energy.input_work"])
    assert abs(total - total[0]).max() < 1e-8 * total[0]          # observed 2.5e-12 of the 9252 J
    assert res["energy.dissipated"][-1] > 0.99 * total[0]          # nearly all of it is lost by the end


def test_friction_brake_stops_the_shaft_and_both_stick_exactly(friction):
    sim, res = friction
    assert [f.name for f in sim.system.frictions] == ["clutch", "brake"]
    assert len({f.group for f in sim.system.frictions}) == 2      # the spring-damper decouples them
    t = res.t
    before = t < 0.5
    assert np.all(res.mode[before, 1] != 0)                       # the brake is free until its step
    for k, name in enumerate(("clutch", "brake")):
        stuck = res.mode[:, k] == 0
        assert stuck[-1], name                                    # both stuck at the end
        assert np.all(res[f"{name}.w_rel"][stuck] == 0.0), name
        limit = res[f"{name}.fn"] * 0.5                           # peak 1, mu_pos 0.5
        assert np.all(np.abs(res[f"{name}.friction_torque"][stuck]) <= limit[stuck] * (1 + 1e-12)), name
    held = res.mode[:, 1] == 0
    assert np.all(res["inertia1.w"][held & (t > 0.5)] == 0.0)


def _elasto_backlash_torque(diff, w, c=20e3, d=50.0, half=np.pi / 8):
    """Modelica's ElastoBacklash, written out independently (the torque on flange_b)."""
    if diff > half:
        tau_c, tau_d = c * (diff - half), d * w
        return 0.0 if tau_c + tau_d <= 0 else tau_c + min(tau_c, tau_d)
    if diff < -half:
        tau_c, tau_d = c * (diff + half), d * w
        return 0.0 if tau_c + tau_d >= 0 else tau_c + max(tau_c, tau_d)
    return 0.0


def _elasto_backlash2_torque(diff, w, c=20e3, d=50.0, half=np.pi / 8):
    """Modelica's ElastoBacklash2, written out independently: the whole damper torque from contact on."""
    if diff > half:
        return max(c * (diff - half) + d * w, 0.0)
    if diff < -half:
        return min(c * (diff + half) + d * w, 0.0)
    return 0.0


def test_backlash_oscillators_follow_their_equations():
    """inertia1 (J = 5) on the spring-damper from 90 deg at rest: the damped oscillator
    phi = A e^(-z w t) (cos w_d t + z w / w_d sin w_d t); inertia2 on the ElastoBacklash and inertia3
    on the ElastoBacklash2: independent integrations of J phi'' = -tau(phi, phi') with each law; the
    dampers never pull, and ElastoBacklash's torque is continuous at contact while ElastoBacklash2's
    jumps."""
    res = gearrattle.Simulation(MSL / "backlash.toml").solve(t_end=1.0, rtol=1e-8)
    t = res.t
    w_n, zeta = np.sqrt(20e3 / 5), 50 / (2 * np.sqrt(20e3 * 5))
    w_d = w_n * np.sqrt(1 - zeta ** 2)
    phi1 = np.pi / 2 * np.exp(-zeta * w_n * t) * (np.cos(w_d * t) + zeta * w_n / w_d * np.sin(w_d * t))
    np.testing.assert_allclose(res["inertia1.phi"], phi1, atol=1e-6)
    for name, body, law, atol in (("elastoBacklash", "inertia2", _elasto_backlash_torque, 1e-6),
                                  ("elastoBacklash2", "inertia3", _elasto_backlash2_torque, 5e-5)):
        ref = solve_ivp(lambda _, y: [y[1], -law(y[0], y[1]) / 5.0], (0.0, 1.0), [np.pi / 2, 0.0],
                        t_eval=t, method="DOP853", rtol=1e-11, atol=1e-12, max_step=2e-5)
        # ElastoBacklash2 5e-5 rad: at contact entry its torque jumps by d*w_rel, and the step that locates
        # the entry integrates the jump in its last stages (the integrator assumes kinks, not jumps): an
        # O(h * jump) error, observed 1.5e-5 rad at rtol 1e-8 and 1e-10 alike; ElastoBacklash has no jump
        np.testing.assert_allclose(res[f"{body}.phi"], ref.y[0], atol=atol, err_msg=name)
        pushing = -res[f"{name}.tau"] * np.sign(res[f"{name}.phi_diff"])   # tau on flange_b vs. the side
        assert pushing.min() >= 0.0 and pushing.max() > 1e3, name
    # at the instants of contact (sampled at 100 kHz: within 1e-5 s of it the spring torque is still
    # below 0.01 d w_rel): ElastoBacklash starts from zero torque, ElastoBacklash2 from d * w_rel
    res = gearrattle.Simulation(MSL / "backlash.toml").solve(t_end=0.4, sample_rate=1e5, rtol=1e-8)
    for name, starts_at_zero in (("elastoBacklash", True), ("elastoBacklash2", False)):
        diff, tau = np.abs(res[f"{name}.phi_diff"]), np.abs(res[f"{name}.tau"])
        entry = np.nonzero((diff[:-1] < np.pi / 8) & (diff[1:] > np.pi / 8))[0] + 1
        assert len(entry) > 3, name
        first = tau[entry] / (50 * np.abs(res[f"{name}.w_rel"][entry]))
        assert (first.max() < 0.05) if starts_at_zero else (first.min() > 0.95), (name, first)


def test_backlash_energy_balance_closes_with_both_laws():
    """No source: kinetic + elastic energy + dissipated stays the start's potential energy, to 1e-8 of it,
    per oscillator (each law's loss counts the spring energy left when the flanks part faster than the
    spring relaxes, so that the sum closes)."""
    res = gearrattle.Simulation(MSL / "backlash.toml", energy=True).solve(t_end=1.0, rtol=1e-10)
    total = res["total.kinetic_energy"] + res["total.potential_energy"] + res["energy.dissipated"]
    assert abs(total - total[0]).max() < 1e-8 * total[0]
    for name in ("elastoBacklash", "elastoBacklash2"):
        assert np.all(res[f"{name}.loss_power"] >= -1e-9) and res[f"energy.loss.{name}"][-1] > 0, name
