"""Stick/slip friction elements coupled through the driveline (issue 14; assembly/friction.py).

Three unit inertias J1 -c1- J2 -c2- J3 joined by pure Coulomb elements (no stiffness), a constant
torque T on J1.  While every element slips the torques are constant and the speeds linear in
time, so lock-up instants and the stuck motion follow by hand (derivations at each test).  The
friction torque F acts on flange_b's body as -F, on flange_a's as +F; w_rel = w_b - w_a.
Every run is checked at every sample: a stuck element's slip speed is exactly 0 and its
constraint torque within its limit.
"""
from __future__ import annotations

import numpy as np
import pytest

from gearrattle.assembly import assemble
from gearrattle.assembly.model import Model, ModelError
from gearrattle.components import HarmonicTorque, Inertia
from gearrattle.components.base import POSITIVE, FrictionSpec, Law, ParamSpec, PartialCompliant
from gearrattle.solver import solve

METHODS = ("dopri5", "rodas4", "scipy-Radau")     # both compiled integrators and the Python mode logic


class Coulomb(PartialCompliant):
    """Pure Coulomb friction of limit L between its flanges (a test element, no stiffness)."""
    DOC = "pure Coulomb friction"
    PARAMS = {"L": ParamSpec("N*m", doc="friction limit", **POSITIVE)}
    CAPABILITIES = frozenset({"friction"})

    def law(self, phi_rel, w_rel, phi_a, t, p):
        return Law(tau=0, friction=FrictionSpec(limit=p["L"]))


def chain(limits, T=0.0):
    """J1 -c1- J2 -c2- ... with the torque T on J1."""
    m = Model("coulomb_chain")
    bodies = [m.add(Inertia(f"J{i + 1}", J=1.0)) for i in range(len(limits) + 1)]
    src = m.add(HarmonicTorque("src", mean=T, w_c=1.0))
    m.connect(src.flange, bodies[0].flange_a)
    for i, L in enumerate(limits):
        c = m.add(Coulomb(f"c{i + 1}", L=L))
        m.connect(bodies[i].flange_b, c.flange_a)
        m.connect(c.flange_b, bodies[i + 1].flange_a)
    return m


def run(system, speeds, t_end, method, n=None):
    """Solve from the body speeds ``speeds`` (rad/s), all angles 0."""
    x0 = np.zeros(system.nx)
    roles = system.state_roles
    root = next(o for o, kind in roles if kind == "dw")
    w = {f"J{i + 1}": v for i, v in enumerate(speeds)}
    for i, (owner, kind) in enumerate(roles):
        if kind == "dw":
            x0[i] = w[root]
        elif kind == "w_rel":
            k = int(owner[1:])
            x0[i] = w[f"J{k + 1}"] - w[f"J{k}"]
    t_out = np.linspace(0.0, t_end, n or int(round(t_end * 100)) + 1)
    sol = solve(system, t_out=t_out, x0=x0, method=method, rtol=1e-8)
    assert np.array_equal(sol.t, t_out)         # every sample: a run must not end early (an event in its last step)
    return sol


def check_stuck_exact(sol, system):
    """At every sample: a stuck element slips at exactly 0 with |F| within its limit."""
    for k, f in enumerate(system.frictions):
        L = float(system.p0[system.param_names.index(f"{f.name}.L")])
        stuck = sol.mode[:, k] == 0
        assert np.all(sol[f"{f.name}.w_rel"][stuck] == 0.0), f.name
        assert np.all(np.abs(sol[f"{f.name}.friction_torque"][stuck]) <= L * (1 + 1e-12)), f.name
        slipping = ~stuck
        assert np.allclose(sol[f"{f.name}.friction_torque"][slipping], L * sol.mode[slipping, k]), f.name


@pytest.fixture(scope="module")
def series():
    return {lims: assemble(chain(lims), w0=0.0) for lims in ((3.0, 2.0), (2.0, 3.0))}


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("order", ["c1 first", "c2 first"])
def test_two_clutches_in_series_lock_in_either_order(series, method, order):
    """Speeds (10, 5, 0), no torque.  Both slip: w1' = -L1, w2' = L1 - L2, w3' = L2, so the slip
    speeds (-5 each) close at 2 L1 - L2 and 2 L2 - L1.  With (L1, L2) = (3, 2), c1 locks at
    5/4 = 1.25 s (w1 = w2 = 6.25, w3 = 2.5); J1+J2 then decelerate at L2/2 = 1 and J3 accelerates
    at 2, so c2 locks after 3.75/3 = 1.25 s more, at 2.5 s, at the common speed 15/3 = 5.  Stuck,
    c1 carries J1 * 1 = 1 <= 3.  (2, 3) is the mirror image: c2 first, J1 the lone body."""
    lims = (3.0, 2.0) if order == "c1 first" else (2.0, 3.0)
    system = series[lims]
    sol = run(system, (10.0, 5.0, 0.0) if order == "c1 first" else (0.0, 5.0, 10.0), 3.0, method)
    t = sol.t
    lone = np.where(t < 1.25, 2 * t, np.where(t < 2.5, 2.5 + 2 * (t - 1.25), 5.0))
    pair = np.where(t < 1.25, 10 - 3 * t, np.where(t < 2.5, 6.25 - (t - 1.25), 5.0))
    lone_body, pair_body = ("J3", "J1") if order == "c1 first" else ("J1", "J3")
    tol = 1e-6 if method.startswith("scipy") else 1e-9
    np.testing.assert_allclose(sol[f"{lone_body}.w"], lone, atol=tol)
    np.testing.assert_allclose(sol[f"{pair_body}.w"], pair, atol=tol)
    first, second = ("c1", "c2") if order == "c1 first" else ("c2", "c1")
    k_first, k_second = int(first[1]) - 1, int(second[1]) - 1
    assert np.all(sol.mode[t > 1.26, k_first] == 0) and np.all(sol.mode[t < 1.24, k_first] != 0)
    assert np.all(sol.mode[t > 2.51, k_second] == 0) and np.all(sol.mode[t < 2.49, k_second] != 0)
    check_stuck_exact(sol, system)


@pytest.mark.parametrize("method", METHODS)
def test_a_chain_locks_all_at_once(method):
    """L1 = L2 = 2, T = 1 on J1, speeds (10, 5, -5).  Slipping: w1' = T - L1 = -1, w2' = 0,
    w3' = L2 = 2: both slip speeds (-5, -10) reach 0 together at t = 5 s, at w = 5.  Then the
    chain turns as one body of J = 3 at T/3; c2 holds J3 (F2 = -1/3), c1 holds J2 + J3 (F1 = -2/3)."""
    system = assemble(chain((2.0, 2.0), T=1.0), w0=0.0)
    sol = run(system, (10.0, 5.0, -5.0), 7.0, method)
    t = sol.t
    tol = 1e-6 if method.startswith("scipy") else 1e-9
    after = 5 + (t - 5) / 3
    np.testing.assert_allclose(sol["J1.w"], np.where(t < 5, 10 - t, after), atol=tol)
    np.testing.assert_allclose(sol["J2.w"], np.where(t < 5, 5.0, after), atol=tol)
    np.testing.assert_allclose(sol["J3.w"], np.where(t < 5, -5 + 2 * t, after), atol=tol)
    late = t > 5.01
    assert np.all(sol.mode[late] == 0) and np.all(sol.mode[t < 4.99] == -1)
    np.testing.assert_allclose(sol["c1.friction_torque"][late], -2 / 3, rtol=1e-9)
    np.testing.assert_allclose(sol["c2.friction_torque"][late], -1 / 3, rtol=1e-9)
    check_stuck_exact(sol, system)


@pytest.mark.parametrize("method", METHODS)
def test_coupled_breakaway_depends_on_the_neighbours_mode(method):
    """At rest, T = 6 on J1, L1 = 3, L2 = 2.5.  All stuck would need c1 to carry T (J2+J3)/Jt = 4
    > 3: c1 breaks away (alone, with J2 free, it would carry 3 <= 3 and hold).  c1 slipping at -3:
    J1' = 3, J2 + J3 share 3 (1.5 each), c2 carries 1.5 <= 2.5 and stays stuck.  The mode set of
    the coupled pair is the one consistent combination of the nine."""
    system = assemble(chain((3.0, 2.5), T=6.0), w0=0.0)
    sol = run(system, (0.0, 0.0, 0.0), 1.0, method)
    t = sol.t
    tol = 1e-6 if method.startswith("scipy") else 1e-9
    np.testing.assert_allclose(sol["J1.w"], 3 * t, atol=tol)
    np.testing.assert_allclose(sol["J2.w"], 1.5 * t, atol=tol)
    np.testing.assert_allclose(sol["J3.w"], 1.5 * t, atol=tol)
    assert np.all(sol.mode[1:, 0] == -1) and np.all(sol.mode[:, 1] == 0)
    np.testing.assert_allclose(sol["c2.friction_torque"], -1.5, rtol=1e-12)
    check_stuck_exact(sol, system)


def test_python_and_compiled_mode_logic_agree_on_every_combination():
    """The generated C's update_modes and System.update_modes choose the same modes and jump to the
    same state, from every mode combination of a three-element chain at a state with slip speeds
    of 1e-12 (just located events) and at a state where all are stuck."""
    from gearrattle.solver.build import build_library
    from gearrattle.solver.compiled import CompiledModel
    system = assemble(chain((3.0, 2.0, 1.0), T=2.5), w0=0.0)
    cm = CompiledModel(build_library(system.c_source))
    rng = np.random.default_rng(7)
    for _ in range(20):
        x = np.zeros(system.nx)
        x[system.n_dof:] = rng.choice([0.0, 1e-12, -1e-12, 0.5], system.n_dof)
        mode = rng.choice([-1, 0, 1], system.nm)
        for f, m in zip(system.frictions, mode):       # a stuck element slips at exactly 0
            if m == 0:
                x[f.vel_index] = 0.0
        changed_py, x_py, mode_py = system.update_modes(0.3, x, mode=list(mode))
        changed_c, x_c, mode_c = cm.update_modes(0.3, x, system.p0, None, mode)
        assert list(mode_c) == list(mode_py) and bool(changed_c) == bool(changed_py)
        np.testing.assert_allclose(x_c, x_py, rtol=0, atol=1e-15)
        for f, m in zip(system.frictions, mode_py):
            if m == 0:
                assert x_py[f.vel_index] == 0.0


def test_momentum_is_conserved_by_the_stick_jump():
    """Residual slip speeds of 1e-10 and -2e-10 (below GR_STICK_SPEED) at the lock of two elements at once is removed by internal
    impulses: the total angular momentum (J = 1 each) is unchanged and both slip speeds are 0."""
    system = assemble(chain((2.0, 2.0)), w0=0.0)
    x = np.zeros(system.nx)
    n = system.n_dof
    idx = {f.name: f.vel_index for f in system.frictions}
    x[idx["c1"]], x[idx["c2"]] = 1e-10, -2e-10
    x[[i for i in range(n, 2 * n) if i not in idx.values()][0]] = 3.0       # the root's speed

    def momentum(x):
        y = system.outputs_at(0.0, x, mode=[0, 0])
        return sum(y[system.output_names.index(f"J{i}.w")] for i in (1, 2, 3))
    before = momentum(x)
    changed, x_new, mode = system.update_modes(0.0, x, mode=[1, -1])
    assert changed and mode == [0, 0]
    assert x_new[idx["c1"]] == 0.0 and x_new[idx["c2"]] == 0.0
    assert abs(momentum(x_new) - before) < 1e-14


def test_too_many_coupled_elements_is_one_clear_error(monkeypatch):
    """The bound (MAX_COUPLED, 64: the run-time solve is dense) checked with a lowered one: naming the
    count, the elements and the bound."""
    from gearrattle.assembly import friction
    assert friction.MAX_COUPLED == 64
    monkeypatch.setattr(friction, "MAX_COUPLED", 6)
    with pytest.raises(ModelError, match=r"7 stick/slip friction elements are dynamically coupled \(c1, c2, .*c7\); "
                                         r"at most 6"):
        assemble(chain([1.0] * 7), w0=0.0)


def test_a_large_closed_form_group_says_what_takes_the_time_on_a_terminal(monkeypatch):
    """Four and more coupled elements in closed form (``friction_runtime`` raised) take long to
    assemble (enumerating the stuck sets): announced on an interactive stderr; silent for three,
    and for four solved at run time (the default)."""
    import io
    import sys

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    said = {}
    for n, runtime in ((3, None), (4, None), (4, 99)):
        monkeypatch.setattr(sys, "stderr", Terminal())
        assemble(chain([1.0] * n), w0=0.0, friction_runtime=runtime)
        said[n, runtime] = sys.stderr.getvalue()
    assert "coupled friction elements" not in said[3, None]
    assert "coupled friction elements" not in said[4, None]
    assert "solving the stuck torques of 4 coupled friction elements (15 stuck sets" in said[4, 99]
