"""The assembler: small systems with analytic answers, the paper model against an independent
transcription of the paper's Eq. 3, energy conservation, stick/slip clutch modes, the compiled C
source against the Python path, and wiring errors."""
import ctypes
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from gearrattle.assembly import Model, ModelError, assemble
from gearrattle.assembly.model_file import load_model
from gearrattle.components import (
    BearingDrag,
    Clutch,
    Damper,
    Fixed,
    HarmonicTorque,
    IdealGear,
    Inertia,
    ParameterError,
    PrescribedSpeed,
    Spring,
    SpringDamper,
)
from gearrattle.solver import solve

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "models" / "paper_idle.toml"


# ------------------------------------------------------------------ two inertias on a spring
K, J1, J2 = 1000.0, 0.1, 0.02
OMEGA = math.sqrt(K * (J1 + J2) / (J1 * J2))


@pytest.fixture(scope="module")
def two_mass():
    m = Model("two", [Inertia("J1", J=J1), Spring("k", k=K), Inertia("J2", J=J2)],
              [("J1.flange_b", "k.flange_a"), ("k.flange_b", "J2.flange_a")])
    return assemble(m, w0=3.0)


def test_two_inertias_natural_frequency_from_the_jacobian(two_mass):
    s = two_mass
    # the heavier body is the root, the spring's relative angle the second coordinate
    assert s.state_names == ["J1.dphi", "k.phi_rel", "J1.dw", "k.w_rel"]
    ev = np.linalg.eigvals(s.jac(0.0, s.x0))
    assert np.max(np.abs(ev.real)) < 1e-9
    im = np.sort(np.abs(ev.imag))
    assert im[:2] == pytest.approx([0.0, 0.0], abs=1e-9)       # the free rigid-body mode
    assert im[2:] == pytest.approx([OMEGA, OMEGA], rel=1e-12)


def test_two_inertias_natural_frequency_from_a_simulated_period(two_mass):
    s = two_mass
    x0 = s.x0.copy()
    x0[s.state_names.index("k.phi_rel")] = 0.01
    res = solve(s, 0.25, sample_rate=20000, method="scipy-DOP853", x0=x0, rtol=1e-11)
    q = res["k.phi_rel"]
    i = np.nonzero((q[:-1] > 0) & (q[1:] <= 0))[0]
    t0 = res.t[i] + (res.t[i + 1] - res.t[i]) * q[i] / (q[i] - q[i + 1])   # downward zero crossings
    assert len(t0) >= 5
    period = np.mean(np.diff(t0))
    assert period == pytest.approx(2 * math.pi / OMEGA, rel=1e-6)
    # the amplitude holds (no damping) and the momentum of the pair is conserved
    assert np.max(q) == pytest.approx(0.01, rel=1e-6)
    mom = J1 * res["J1.w"] + J2 * res["J2.w"]
    np.testing.assert_allclose(mom, (J1 + J2) * 3.0 * np.ones_like(mom) + 0 * mom, rtol=1e-9)


def test_spring_and_damper_in_parallel_equal_a_springdamper():
    k, d = 800.0, 0.7
    a = assemble(Model("a", [Inertia("J1", J=J1), SpringDamper("sd", k=k, d=d), Inertia("J2", J=J2)],
                       [("J1.flange_b", "sd.flange_a"), ("sd.flange_b", "J2.flange_a")]), w0=2.0)
    b = assemble(Model("b", [Inertia("J1", J=J1), Spring("k", k=k), Damper("d", d=d), Inertia("J2", J=J2)],
                       [("J1.flange_b", "k.flange_a"), ("J1.flange_b", "d.flange_a"),
                        ("k.flange_b", "J2.flange_b"), ("d.flange_b", "J2.flange_a")]), w0=2.0)
    # one of the parallel pair carries the relative coordinate, the other closes a loop
    tree = b.info["tree_edges"]
    assert len(tree) == 1 and b.info["loop_edges"] == [n for n in ("d", "k") if n not in tree]
    mapping = [b.state_names.index(n.replace("sd.", f"{tree[0]}.")) for n in a.state_names]
    rng = np.random.default_rng(11)
    for _ in range(20):
        xa = rng.normal(size=a.nx) * [1.0, 0.1, 5.0, 2.0]
        xb = np.empty(b.nx)
        xb[mapping] = xa
        t = rng.uniform(0, 5)
        np.testing.assert_allclose(b.rhs(t, xb)[mapping], a.rhs(t, xa), rtol=1e-13, atol=1e-12)
        ya, yb = dict(zip(a.output_names, a.outputs_at(t, xa))), dict(zip(b.output_names, b.outputs_at(t, xb)))
        assert yb["k.tau"] + yb["d.tau"] == pytest.approx(ya["sd.tau"], rel=1e-12)
        assert yb["k.phi_rel"] == pytest.approx(ya["sd.phi_rel"], rel=1e-12, abs=1e-15)
        assert yb["d.w_rel"] == pytest.approx(ya["sd.w_rel"], rel=1e-12, abs=1e-15)


# ------------------------------------------------------------------ the paper model vs Eq. 3
@pytest.fixture(scope="module")
def paper():
    model, presets = load_model(PAPER)
    return model, assemble(model)


@pytest.fixture(scope="module")
def paper_smooth():
    model, presets = load_model(PAPER)
    model["clutch"].values["formulation"] = "smooth"
    return model, assemble(model)


def _xi(x, sigma):
    return 2 / math.pi * math.atan(sigma * x)


def _stiffness(theta_P, k_p, C_a, z, eps, ea, phase=0.0):
    """Cai (Eq. 6): sum over the pairs in contact; a pair enters every Theta = 2 pi / z."""
    Th = 2 * math.pi / z
    psi0 = (theta_P - phase) % Th
    K = 0.0
    j = 0
    while psi0 + j * Th < eps * Th:
        psi = psi0 + j * Th
        K += k_p * math.exp(C_a * abs((psi - eps * Th / 2) / (1.125 * ea * Th)) ** 3)
        j += 1
    return K


def _squeeze(x, mu, a, Z, R, magnitude=False):
    """Eq. 13; with magnitude=True the same with |terms| (the scale of its rounding error)."""
    rx = R * x
    t1 = a * (a * a - rx) * math.sqrt(rx)
    t1 = abs(t1) if magnitude else t1
    return 3 * R ** 1.5 * mu * Z * (t1 + (a * a + rx) ** 2 * math.atan(a / math.sqrt(rx))) / (x ** 1.5 * (a * a + rx) ** 2)


def _tooth_force(dth, dthd, theta_P, g):
    """SPEC Eq. 5 as intended: dead zone with K(theta_P) in contact, oil squeeze in the gap.
    Returns (F, scale of the terms it is computed from)."""
    s, sd = g["r_S"] * dth, g["r_S"] * dthd
    b = g["b"]
    if s >= b or s <= -b:
        K = _stiffness(theta_P, g["k_p"], g["C_a"], g["z_P"], g["eps"], g["eps_alpha"], g["phase"])
        return -K * (s - math.copysign(b, s)), K * (abs(s) + b)
    x = max(b - s if sd > 0 else b + s, g["h_min"])
    args = (x, g["mu"], g["a"], g["Z"], g["R"])
    return -_squeeze(*args) * sd, _squeeze(*args, magnitude=True) * abs(sd)


def _clutch_smooth(th, thd, c):
    k1, k2, ph, H1, H2, sg = c["k_c1"], c["k_c2"], c["phi"], c["H_1"], c["H_2"], c["sigma"]
    T = (k2 * th + 0.5 * (k2 - k1) * ((th - ph) * _xi(th - ph, sg) - (th + ph) * _xi(th + ph, sg))
         + _xi(thd, sg) * (0.5 * H2 - 0.25 * (H2 - H1) * (_xi(th + ph, sg) - _xi(th - ph, sg))))
    return T, k2 * abs(th) + 0.5 * (k2 - k1) * (abs(th - ph) + abs(th + ph)) + H2 + H1


def _clutch_elastic(th, c):
    k1, k2, ph = c["k_c1"], c["k_c2"], c["phi"]
    if abs(th) <= ph:
        return k1 * th
    return math.copysign(k1 * ph, th) + k2 * (th - math.copysign(ph, th))


def eq3_rhs(t, x, P, model, clutch="smooth", mode=None):
    """The paper's Eq. 3 written out directly (states in the assembled order, see the test).
    Returns (dx/dt, the torque T_c, per-row scale: sum of the magnitudes of the terms of each row)."""
    fdphi, cq, m1q, sq, m2q, fdw, cv, m1v, sv, m2v = x
    w0 = P["w0"]
    eng = model["engine"].values
    g1 = dict(model["mesh1"].values, **{k.split(".")[1]: v for k, v in P.items() if k.startswith("mesh1.")})
    g2 = dict(model["mesh2"].values, **{k.split(".")[1]: v for k, v in P.items() if k.startswith("mesh2.")})
    c = {k.split(".")[1]: v for k, v in P.items() if k.startswith("clutch.")}
    If, I1P, I1S, I2P, I2S = (P[f"{n}.J"] for n in ("flywheel", "pinion1", "wheel1", "pinion2", "wheel2"))
    Kt, st = P["shaft.k"], P["shaft.d"]
    # absolute angles and speeds
    th_f, w_f = w0 * t + fdphi, w0 + fdw
    th_1P, w_1P = th_f + cq, w_f + cv
    th_2P, w_2P = th_1P + sq, w_1P + sv
    n1, n2 = g1["r_P"] / g1["r_S"], g2["r_P"] / g2["r_S"]
    w_1S, w_2S = n1 * w_1P + m1v, n2 * w_2P + m2v
    orders = list(zip(eng["orders"], eng["amplitudes"], eng["phases"]))
    T_e = P["engine.mean"] + sum(A * math.cos(k * P["engine.w_c"] * t + ph) for k, A, ph in orders)
    sT_e = abs(P["engine.mean"]) + sum(abs(A) for _, A, _ in orders)
    (F1, sF1), (F2, sF2) = _tooth_force(m1q, m1v, th_1P, g1), _tooth_force(m2q, m2v, th_2P, g2)
    Tb1 = P["drag1.T_0"] * _xi(w_1S, P["drag1.sigma"]) + P["drag1.c_v"] * w_1S
    Tb2 = P["drag2.T_0"] * _xi(w_2S, P["drag2.sigma"]) + P["drag2.c_v"] * w_2S
    sTb1, sTb2 = abs(Tb1) + P["drag1.c_v"] * (n1 * abs(w_1P) + abs(m1v)), abs(Tb2) + P["drag2.c_v"] * (n2 * abs(w_2P) + abs(m2v))
    # differences taken from the relative states (the absolute angles are ~1e2 rad: subtracting them
    # would lose the small differences, exactly what the relative coordinates are there to avoid)
    th_c, thd_c = -cq, -cv                                        # theta_f - theta_1P
    shaft = st * (-sv) + Kt * (-sq)                               # sigma_t (w_1P - w_2P) + K_t (th_1P - th_2P)
    s_shaft = st * abs(sv) + Kt * abs(sq)
    rest_1P = -shaft - F1 * g1["r_P"]
    if clutch == "smooth":
        Tc, sTc = _clutch_smooth(th_c, thd_c, c)
    elif mode != 0:        # slipping: +-H/2 of the stage, opposing the slip (mode = sign of w_rel)
        H = c["H_1"] if abs(th_c) <= c["phi"] else c["H_2"]
        Tc = _clutch_elastic(th_c, c) - mode * H / 2
        sTc = c["k_c2"] * (abs(th_c) + c["phi"]) + H
    else:                  # stuck: the torque that makes flywheel and pinion 1 accelerate together
        Tc = (I1P * T_e - If * rest_1P) / (If + I1P)
        sTc = (I1P * sT_e + If * (s_shaft + sF1 * g1["r_P"])) / (If + I1P)
    a_f = (T_e - Tc) / If
    a_1P = (Tc + rest_1P) / I1P
    a_2P = (shaft - F2 * g2["r_P"]) / I2P
    a_1 = (F1 * g1["r_S"] - Tb1) / I1S - a_1P * n1
    a_2 = (F2 * g2["r_S"] - Tb2) / I2S - a_2P * n2
    s_f = (sT_e + sTc) / If
    s_1P = (sTc + s_shaft + sF1 * g1["r_P"]) / I1P
    s_2P = (s_shaft + sF2 * g2["r_P"]) / I2P
    s_1 = (sF1 * g1["r_S"] + sTb1) / I1S + s_1P * n1
    s_2 = (sF2 * g2["r_S"] + sTb2) / I2S + s_2P * n2
    scale = np.array([abs(fdw), abs(cv), abs(m1v), abs(sv), abs(m2v), s_f, s_1P + s_f, s_1, s_2P + s_1P, s_2])
    return np.array([fdw, cv, m1v, sv, m2v, a_f, a_1P - a_f, a_1, a_2P - a_1P, a_2]), Tc, scale


PAPER_STATES = ["flywheel.dphi", "clutch.phi_rel", "mesh1.phi_rel", "shaft.phi_rel", "mesh2.phi_rel",
                "flywheel.dw", "clutch.w_rel", "mesh1.w_rel", "shaft.w_rel", "mesh2.w_rel"]


def _random_states(n, seed, *, stuck=False):
    """States over both clutch stages, both flanks and the gap of each mesh (s within +-1.6 b)."""
    rng = np.random.default_rng(seed)
    b, rS1, rS2 = 4e-5, 0.0472483, 0.0423641
    out = []
    for _ in range(n):
        x = np.array([rng.uniform(-1, 1), rng.uniform(-0.08, 0.08), rng.uniform(-1.6, 1.6) * b / rS1,
                      rng.uniform(-2e-4, 2e-4), rng.uniform(-1.6, 1.6) * b / rS2,
                      rng.uniform(-20, 20), rng.uniform(-3, 3), rng.uniform(-0.3, 0.3), rng.uniform(-1, 1),
                      rng.uniform(-0.3, 0.3)])
        if stuck:
            x[6] = 0.0
        out.append((rng.uniform(0, 3), x))
    return out


def _assert_rhs_close(got, want, scale):
    """1e-12 relative to the magnitude of the terms each row is summed from (the smooth clutch law
    and the short-film squeeze formula cancel several digits by themselves, identically in any
    evaluation order; a physics difference would be O(1) of the row)."""
    assert np.all(scale >= np.abs(want) * (1 - 1e-12))
    err = np.abs(got - want)
    assert np.all(err <= 1e-12 * scale), (err / scale, got, want)


def _P(system, overrides):
    return dict(zip(system.param_names, system.parameter_vector(overrides)))


def test_paper_model_states_are_the_papers_relative_coordinates(paper):
    model, s = paper
    assert s.state_names == PAPER_STATES
    assert s.info["roots"] == ["flywheel"]
    # start: resting on the drive flanks of both meshes, clutch centred
    x0 = dict(zip(s.state_names, s.x0))
    assert x0["mesh1.phi_rel"] == pytest.approx(-4e-5 / 0.0472483, rel=1e-5)
    assert x0["clutch.phi_rel"] == 0.0


@pytest.mark.parametrize("H", [(0.0, 0.0), (0.2, 1.0)])
@pytest.mark.parametrize("preset_mu_a", [(0.004, 1e-5), (0.5, 3e-3)])
def test_paper_model_rhs_equals_eq3_smooth_clutch(paper_smooth, H, preset_mu_a):
    model, s = paper_smooth
    mu, a = preset_mu_a
    over = {"clutch.H_1": H[0], "clutch.H_2": H[1], "mesh1.mu": mu, "mesh2.mu": mu, "mesh1.a": a, "mesh2.a": a,
            "drag1.c_v": 1e-4}
    p = s.parameter_vector(over)
    P = dict(zip(s.param_names, p))
    for t, x in _random_states(40, seed=1):
        want, _, scale = eq3_rhs(t, x, P, model, "smooth")
        _assert_rhs_close(s.rhs(t, x, p), want, scale)


def test_paper_model_rhs_equals_eq3_stickslip_clutch(paper):
    model, s = paper
    over = {"clutch.H_1": 0.2, "clutch.H_2": 1.0}
    p = s.parameter_vector(over)
    P = dict(zip(s.param_names, p))
    i_fric = s.output_names.index("clutch.friction_torque")
    for t, x in _random_states(30, seed=2):
        mode = 1 if x[6] > 0 else -1                                    # slipping, with the slip
        want, _, scale = eq3_rhs(t, x, P, model, "stickslip", mode)
        _assert_rhs_close(s.rhs(t, x, p, None, [mode]), want, scale)
    for t, x in _random_states(30, seed=3, stuck=True):
        want, Tc, scale = eq3_rhs(t, x, P, model, "stickslip", 0)
        got = s.rhs(t, x, p, None, [0])
        assert got[6] == 0.0                                            # clutch.w_rel' exactly 0 when stuck
        want[6] = 0.0
        _assert_rhs_close(got, want, scale)
        # the friction torque is what the constraint needs beyond the elastic torque
        F = s.outputs_at(t, x, p, None, [0])[i_fric]
        assert -F == pytest.approx(Tc - _clutch_elastic(-x[1], {k.split(".")[1]: v for k, v in P.items()
                                                                  if k.startswith("clutch.")}), rel=1e-9, abs=1e-9)


def test_paper_model_jacobian_matches_finite_differences(paper):
    model, s = paper
    p = s.parameter_vector({"clutch.H_1": 0.2, "clutch.H_2": 1.0, "mesh1.mu": 0.02, "mesh1.a": 3e-3})
    for t, x in _random_states(4, seed=7):
        mode = [1 if x[6] > 0 else -1]
        J = s.jac(t, x, p, None, mode)
        scale = np.abs(x) * 1e-7 + 1e-12
        for j in range(s.nx):
            h = scale[j]
            e = np.zeros(s.nx)
            e[j] = h
            fd = (s.rhs(t, x + e, p, None, mode) - s.rhs(t, x - e, p, None, mode)) / (2 * h)
            np.testing.assert_allclose(J[:, j], fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(J)) + 1e-9)


# ------------------------------------------------------------------ energy balance
def test_energy_balance_kinetic_plus_elastic_plus_dissipated_equals_input_work():
    m = Model("energy", [HarmonicTorque("src", mean=0.3, w_c=20.0, orders=[1, 3], amplitudes=[2.0, 0.5],
                                        phases=[0.3, -1.0]),
                         Inertia("J1", J=0.05), SpringDamper("sd", k=200.0, d=0.05), Inertia("J2", J=0.01),
                         BearingDrag("drag", T_0=0.02, c_v=0.02, sigma=50.0)],
              [("src.flange", "J1.flange_a"), ("J1.flange_b", "sd.flange_a"), ("sd.flange_b", "J2.flange_a"),
               ("J2.flange_b", "drag.flange")])
    s = assemble(m, energy=True, w0=10.0)
    assert s.state_names[-2:] == ["energy.dissipated", "energy.input_work"]
    x0 = s.x0.copy()
    x0[s.state_names.index("sd.phi_rel")] = 0.02
    res = solve(s, 2.0, sample_rate=4000, method="scipy-DOP853", rtol=1e-10, x0=x0)
    E = res["total.kinetic_energy"] + res["total.potential_energy"]
    D, W = res["energy.dissipated"], res["energy.input_work"]
    assert D[-1] > 0.1 * W[-1] > 0          # a real test: dissipation is a sizeable part of the budget
    assert np.all(np.diff(D) >= 0)
    bal = E + D - W - E[0]
    assert np.max(np.abs(bal)) <= 1e-6 * max(np.max(np.abs(W)), np.max(E))
    # the dissipation integrates the model's loss power (trapezoid over the 4 kHz samples)
    lp = res["total.loss_power"]
    assert np.all(lp >= 0)
    D_trap = np.concatenate([[0.0], np.cumsum(0.5 * (lp[1:] + lp[:-1]) * np.diff(res.t))])
    np.testing.assert_allclose(D_trap, D, rtol=1e-4, atol=1e-4 * D[-1])


# ------------------------------------------------------------------ stick / slip clutch
JF, JP, KC1, KC2, PHIC, HC1, HC2 = 0.1, 0.01, 5.0, 3500.0, 0.035, 0.2, 1.0


def _clutch_pair(T, energy=False):
    m = Model("ss", [HarmonicTorque("src", mean=T, w_c=1.0), Inertia("fly", J=JF),
                     Clutch("clutch", k_c1=KC1, k_c2=KC2, phi=PHIC, H_1=HC1, H_2=HC2, formulation="stickslip"),
                     Inertia("pin", J=JP)],
              [("src.flange", "fly.flange_a"), ("fly.flange_b", "clutch.flange_a"), ("clutch.flange_b", "pin.flange_a")])
    return assemble(m, energy=energy)


def test_stickslip_clutch_sticks_when_the_torque_is_below_the_friction_limit():
    T = 0.5        # the pinion needs T*JP/(JF+JP) = 0.045 N*m < H_1/2 = 0.1 N*m
    s = _clutch_pair(T)
    assert s.init_modes(0.0, s.x0) == [0]
    res = solve(s, 0.5, sample_rate=1000, method="scipy-DOP853", rtol=1e-10)
    assert np.all(res.mode[:, 0] == 0)
    assert np.all(res["clutch.w_rel"] == 0.0) and np.all(res["clutch.phi_rel"] == 0.0)
    np.testing.assert_allclose(res["clutch.friction_torque"], -T * JP / (JF + JP), rtol=1e-12)
    np.testing.assert_allclose(res["fly.a"], T / (JF + JP), rtol=1e-12)
    np.testing.assert_allclose(res["pin.a"], T / (JF + JP), rtol=1e-12)


def test_stickslip_clutch_slips_when_the_torque_exceeds_the_friction_limit():
    """T = 2 N*m: slip from the start with friction H_1/2; theta = flywheel - pinion obeys
    theta'' = T/JF - (k_c1 theta + H_1/2)(1/JF + 1/JP) -> theta = A (1 - cos w t) / w^2 while theta' > 0."""
    T = 2.0
    s = _clutch_pair(T)
    assert s.init_modes(0.0, s.x0) == [-1]       # w_rel = w_pin - w_fly will go negative
    om = math.sqrt(KC1 * (1 / JF + 1 / JP))
    A = T / JF - HC1 / 2 * (1 / JF + 1 / JP)
    t_turn = math.pi / om
    assert 2 * A / om ** 2 < PHIC                 # stays in stage 1
    res = solve(s, 0.95 * t_turn, sample_rate=2000, method="scipy-DOP853", rtol=1e-11, atol_scale=1e-3)
    th = res["clutch.theta"]
    np.testing.assert_allclose(th, A * (1 - np.cos(om * res.t)) / om ** 2, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(res["clutch.friction_torque"], -HC1 / 2, rtol=1e-14)
    assert np.all(res.mode[:, 0] == -1)


def test_stickslip_clutch_sticks_when_the_slip_speed_returns_to_zero():
    """Same case as above: at t = pi/w the slip speed is zero and the torque the constraint needs,
    T JP/(JF+JP) - k_c1 theta, is below H_1/2: the clutch must stick there and stay stuck, on every
    scipy method, and friction must never do positive work."""
    T = 2.0
    om = math.sqrt(KC1 * (1 / JF + 1 / JP))
    A = T / JF - HC1 / 2 * (1 / JF + 1 / JP)
    t_turn = math.pi / om
    th_turn = 2 * A / om ** 2
    assert abs(T * JP / (JF + JP) - KC1 * th_turn) < HC1 / 2
    failures = []
    for energy in (False, True):
        s = _clutch_pair(T, energy=energy)
        for method in ("scipy-DOP853", "scipy-RK45", "scipy-Radau", "scipy-BDF", "scipy-LSODA"):
            try:
                res = solve(s, 2.5 * t_turn, sample_rate=1000, method=method, rtol=1e-9)
            except Exception as e:      # see the next test
                failures.append(f"{method} energy={energy}: {type(e).__name__}: {e}")
                continue
            after = res.t > t_turn * 1.02
            if not (np.all(res.mode[after, 0] == 0) and np.all(np.abs(res["clutch.w_rel"][after]) < 1e-9)
                    and np.all(np.abs(res["clutch.theta"][after] - th_turn) < 1e-5 * th_turn)):
                failures.append(f"{method} energy={energy}: modes {sorted(set(res.mode[after, 0]))}, "
                                f"max |w_rel| {np.max(np.abs(res['clutch.w_rel'][after])):.3g}")
            if energy and np.min(np.diff(res["energy.dissipated"])) < -1e-12:
                failures.append(f"{method}: friction did positive work (dissipated energy decreased)")
    assert not failures, failures


def test_stickslip_clutch_solves_with_lsoda():
    om = math.sqrt(KC1 * (1 / JF + 1 / JP))
    res = solve(_clutch_pair(2.0), 2.5 * math.pi / om, sample_rate=1000, method="scipy-LSODA", rtol=1e-9)
    assert res.ok and len(res.t) == len(np.arange(int(round(2.5 * math.pi / om * 1000)) + 1))


# ------------------------------------------------------------------ compiled C vs Python
class _GrModel(ctypes.Structure):
    pass


_DP = ctypes.POINTER(ctypes.c_double)
_IP = ctypes.POINTER(ctypes.c_int)
_FUN = ctypes.CFUNCTYPE(None, ctypes.c_double, _DP, _DP, _DP, _IP, _DP)
_UPD = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_double, _DP, _DP, _DP, _IP)
_INI = ctypes.CFUNCTYPE(None, ctypes.c_double, _DP, _DP, _DP, _IP)
_GrModel._fields_ = ([(n, ctypes.c_int) for n in ("nx", "np", "nu", "ny", "ng", "nm")]
                     + [("rhs", _FUN), ("jac", _FUN), ("outputs", _FUN), ("events", _FUN), ("update_modes", _UPD),
                        ("init_modes", _INI), ("atol", _DP), ("content_hash", ctypes.c_char_p)])


def _compile(system, tmp_path):
    src = tmp_path / "model.c"
    src.write_text(system.c_source)
    so = tmp_path / "model.so"
    r = subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-I", str(ROOT / "solver" / "csrc"), str(src), "-o", str(so),
                        "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    lib = ctypes.CDLL(str(so))
    return lib, _GrModel.in_dll(lib, "GR_MODEL")


def _call(fun, n, t, x, p, mode):
    out = np.zeros(n)
    xa = np.ascontiguousarray(x, dtype=float)
    pa = np.ascontiguousarray(p, dtype=float)
    ma = np.ascontiguousarray(mode if len(mode) else [0], dtype=np.int32)
    fun(t, xa.ctypes.data_as(_DP), pa.ctypes.data_as(_DP), None, ma.ctypes.data_as(_IP), out.ctypes.data_as(_DP))
    return out


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_compiled_c_source_agrees_with_the_python_path(paper, tmp_path):
    model, s = paper
    lib, g = _compile(s, tmp_path)
    assert (g.nx, g.np, g.nu, g.ny, g.ng, g.nm) == (s.nx, s.np_, s.nu, s.ny, s.ng, s.nm)
    assert g.content_hash.decode() == s.content_hash
    np.testing.assert_array_equal(np.ctypeslib.as_array(g.atol, shape=(s.nx,)), s.atol)
    p = s.parameter_vector({"clutch.H_1": 0.2, "clutch.H_2": 1.0, "mesh2.mu": 0.02, "mesh2.a": 3e-3})
    rng = np.random.default_rng(17)
    for k, (t, x) in enumerate(_random_states(24, seed=5)):
        mode = [int(rng.integers(-1, 2))]
        for name, n, py in (("rhs", s.nx, s.rhs(t, x, p, None, mode)),
                            ("jac", s.nx * s.nx, s.jac(t, x, p, None, mode).ravel()),
                            ("outputs", s.ny, s.outputs_at(t, x, p, None, mode)),
                            ("events", s.ng, s.events_at(t, x, p, None, mode))):
            c = _call(getattr(g, name), n, t, x, p, mode)
            rows = py.reshape(-1, s.nx) if name == "jac" else py[:, None]
            crow = c.reshape(rows.shape)
            scale = np.max(np.abs(rows), axis=1, keepdims=True) if name == "jac" else np.abs(rows)
            assert np.all(np.abs(crow - rows) <= 1e-12 * scale + 1e-300), (name, mode, np.max(np.abs(crow - rows)))
    # the mode logic: init_modes picks the same modes as the Python path
    for t, x in _random_states(10, seed=6, stuck=True) + _random_states(5, seed=8):
        m = np.zeros(1, dtype=np.int32)
        xa = np.ascontiguousarray(x)
        g.init_modes(t, xa.ctypes.data_as(_DP), np.ascontiguousarray(p).ctypes.data_as(_DP), None, m.ctypes.data_as(_IP))
        assert list(m) == s.init_modes(t, x, p)
    # update_modes: same new modes and the same momentum-conserving jump (slip -> stick when the slip
    # speed has reached zero against the mode; stick -> slip when the needed torque exceeds H/2)
    n_changed = 0
    for t, x in _random_states(20, seed=9):
        for mode in ([0], [1], [-1]):
            xa = np.ascontiguousarray(x.copy())
            m = np.array(mode, dtype=np.int32)
            changed = g.update_modes(t, xa.ctypes.data_as(_DP), np.ascontiguousarray(p).ctypes.data_as(_DP), None,
                                     m.ctypes.data_as(_IP))
            ch_py, x_py, m_py = s.update_modes(t, x, p, None, mode)
            assert (bool(changed), list(m)) == (ch_py, m_py)
            np.testing.assert_allclose(xa, x_py, rtol=1e-12, atol=1e-15)
            n_changed += ch_py
    assert n_changed > 5


# ------------------------------------------------------------------ wiring errors
def _raises(model_or_fn, *fragments):
    with pytest.raises((ModelError, ParameterError)) as e:
        model_or_fn() if callable(model_or_fn) else assemble(model_or_fn)
    msg = str(e.value)
    for f in fragments:
        assert f in msg, msg
    return msg


def test_unconnected_required_flange_is_named():
    m = Model("w", [Inertia("J1", J=1.0), Spring("spring", k=1.0)], [("J1.flange_b", "spring.flange_a")])
    _raises(m, "unconnected", "spring.flange_b")


def test_an_inertia_may_be_left_with_a_free_flange_and_ports_connect_as_objects():
    J1, spring, J2 = Inertia("J1", J=1.0), Spring("spring", k=1.0), Inertia("J2", J=2.0)
    m = Model("w", [J1, spring, J2])
    m.connect(J1.flange_b, spring.flange_a)
    m.connect(spring.flange_b, "J2.flange_a")
    assert sorted(m.connections()) == [("J1.flange_b", "spring.flange_a"), ("spring.flange_b", "J2.flange_a")]
    assert assemble(m).nx == 4


def test_connection_to_a_nonexistent_port_or_component_is_named():
    m = Model("w", [Inertia("J1", J=1.0), Spring("spring", k=1.0)])
    _raises(lambda: m.connect("J1.flange_b", "spring.flange_c"), "spring", "flange_c", "flange_a, flange_b")
    _raises(lambda: m.connect("J1.flange_b", "sprung.flange_a"), "sprung")
    _raises(lambda: m.connect("J1.flange_b", "spring"), "spring")
    _raises(lambda: m.connect("J1.flange_b", "J1.flange_b"), "J1.flange_b", "itself")
    other = Spring("spring", k=2.0)       # same name, but not the component in the model
    _raises(lambda: m.connect("J1.flange_b", other.flange_a), "spring.flange_a")


def test_duplicate_and_malformed_names_are_rejected():
    m = Model("w", [Inertia("J1", J=1.0)])
    _raises(lambda: m.add(Spring("J1", k=1.0)), "duplicate", "J1")
    _raises(lambda: Inertia("fly wheel", J=1.0), "fly wheel")
    _raises(lambda: Inertia("mesh.1", J=1.0), "mesh.1")
    _raises(lambda: m.add("J2"), "J2")


def test_degree_of_freedom_without_inertia_is_named():
    m = Model("w", [Fixed("ground"), Spring("s1", k=1.0), Spring("s2", k=1.0), Inertia("J", J=1.0)],
              [("ground.flange", "s1.flange_a"), ("s1.flange_b", "s2.flange_a"), ("s2.flange_b", "J.flange_a")])
    _raises(m, "no inertia", "s1.flange_b", "s2.flange_a")


def _gear_loop(order):
    comps = [Inertia("J1", J=1.0), Inertia("J2", J=1.0), IdealGear("g1", ratio=2.0), IdealGear("g2", ratio=3.0)]
    if order:
        comps = comps[2:] + comps[:2]
    return Model("loop", comps, [("J1.flange_b", "g1.flange_a"), ("g1.flange_b", "J2.flange_a"),
                                 ("J2.flange_b", "g2.flange_b"), ("g2.flange_a", "J1.flange_a")])


def test_over_constrained_rigid_loop_is_detected():
    for order in (0, 1):
        _raises(_gear_loop(order), "over-constrained")
    _raises(_gear_loop(0), "g2", "2", "3")


def test_consistent_rigid_loop_is_accepted():
    m = Model("loop", [Inertia("J1", J=1.0), Inertia("J2", J=1.0), IdealGear("g1", ratio=2.0),
                       IdealGear("g2", ratio=2.0)],
              [("J1.flange_b", "g1.flange_a"), ("g1.flange_b", "J2.flange_a"),
               ("J2.flange_b", "g2.flange_b"), ("g2.flange_a", "J1.flange_a")])
    s = assemble(m)
    # one rigid body of inertia J1 + J2/4 (J2 turns at half the speed of J1)
    assert s.nx == 2
    x = np.array([0.0, 1.0])
    y = dict(zip(s.output_names, s.outputs_at(0.0, x)))
    assert y["J2.w"] == pytest.approx(0.5 * y["J1.w"], rel=1e-14)


@pytest.mark.parametrize("order", [0, 1])
def test_over_constrained_rigid_loop_names_both_gears(order):
    _raises(_gear_loop(order), "g1", "g2")


def test_two_kinematic_sources_on_one_body_are_named():
    m = Model("kin", [Fixed("ground"), PrescribedSpeed("drive", w0=1.0, w_c=1.0), Inertia("J", J=1.0)],
              [("ground.flange", "J.flange_a"), ("drive.flange", "J.flange_b")])
    _raises(m, "over-constrained", "drive", "ground")


def test_two_stickslip_clutches_sharing_an_inertia_are_one_coupled_group():
    """Issue 14: any number of stick/slip elements; two whose edges share the body J2 are coupled
    (each one's slip acceleration depends on the other's torque), so their modes are chosen together."""
    c = dict(k_c1=5.0, k_c2=100.0, phi=0.03, H_1=0.1, formulation="stickslip")
    m = Model("cc", [Inertia("J1", J=1.0), Clutch("c1", **c), Inertia("J2", J=1.0), Clutch("c2", **c),
                     Inertia("J3", J=1.0)],
              [("J1.flange_b", "c1.flange_a"), ("c1.flange_b", "J2.flange_a"), ("J2.flange_b", "c2.flange_a"),
               ("c2.flange_b", "J3.flange_a")])
    s = assemble(m)
    assert [(f.name, f.group) for f in s.frictions] == [("c1", 0), ("c2", 0)]


def test_empty_model_is_rejected():
    _raises(Model("empty"), "no components")


def test_structure_key_distinguishes_component_order():
    """The compiled-code cache key must change whenever the generated layout changes: the same
    driveline declared in another order has other parameter indices, so it must not share a key."""
    from gearrattle.assembly.model_file import load_model as _load
    m1, _ = _load(__import__("pathlib").Path(__file__).resolve().parent.parent / "models" / "paper_idle.toml")
    comps = list(m1.components.values())
    m2 = Model("paper_idle")
    m2.experiment = dict(m1.experiment)
    for c in reversed(comps):
        m2.add(c)
    for a, b in m1.connections():
        m2.connect(a, b)
    s1, s2 = assemble(m1), assemble(m2)
    assert s1.param_names != s2.param_names
    assert s1.structure_key != s2.structure_key
    assert assemble(m1).structure_key == s1.structure_key        # deterministic
