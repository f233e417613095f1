"""Run-time friction groups (assembly/friction.py, System._runtime_forces, System._active_set).

A coupled group of ``friction_runtime`` or more stick/slip elements keeps its torque symbols; each
evaluation solves ``A_SS F_S = -(c0_S + A_SN F_N)`` numerically and the mode logic is an
active-set iteration.  The same group assembled in closed form (``friction_runtime=99``: one
symbolic solve per stuck subset, modes by enumerating 3**n combinations) is the independent
computation: both must give the same rhs, Jacobian (the run-time one adds dF/dx by implicit
differentiation), modes, trajectories and lock/breakaway instants.  Hand-derived cases use the
unit-inertia Coulomb chain of tests/test_coupled_friction.py.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from gearrattle.assembly import assemble
from gearrattle.assembly.model_file import load_model
from gearrattle.components import FrictionClutch, Inertia, Step
from gearrattle.solver import solve
from test_coupled_friction import chain, check_stuck_exact, run

MSL = Path(__file__).resolve().parent.parent / "models" / "msl" / "coupled_clutches.toml"
PY = "scipy-Radau"          # the Python evaluation (rhs, analytic jac, mode logic of System)


def four_clutches():
    """models/msl/coupled_clutches.toml with a fourth clutch to a fifth inertia (J = 0.5, starting
    at 2 rad/s, engaged by a step at 0.6 s): four dynamically coupled FrictionClutches (sliding
    torque mu0*fn below the breakaway torque 1.1*mu0*fn, normal forces from signals)."""
    m, _ = load_model(MSL)
    m.name = "CoupledClutches4"
    m.add(Inertia("J5", J=0.5, w_start=2.0), FrictionClutch("clutch4", peak=1.1, fn_max=20.0),
          Step("step3", startTime=0.6))
    m.connect("J4.flange_b", "clutch4.flange_a")
    m.connect("clutch4.flange_b", "J5.flange_a")
    m.connect("step3.y", "clutch4.f_normalized")
    return m


@pytest.fixture(scope="module")
def msl4():
    """{friction_runtime: System} of the four-clutch model: run time and closed form."""
    return {rt: assemble(four_clutches(), w0=0.0, friction_runtime=rt) for rt in (4, 99)}


@pytest.fixture(scope="module")
def msl4_runs(msl4):
    return {rt: solve(s, t_end=1.5, sample_rate=2000, method=PY, rtol=1e-9) for rt, s in msl4.items()}


def lock_changes(t, locked):
    """The first sample after each change of a boolean 'locked' history."""
    return t[1:][np.diff(locked.astype(int)) != 0]


def random_states(system, rng, n):
    """States with random speeds; per state a random mode vector, stuck elements at slip speed 0."""
    for _ in range(n):
        x = rng.normal(size=system.nx)
        mode = rng.choice([-1, 0, 1], system.nm)
        for f, m in zip(system.frictions, mode):
            if m == 0:
                x[f.vel_index] = 0.0
        yield rng.uniform(0.0, 1.5), x, [int(m) for m in mode]


# ----------------------------------------------------------------------------------------------
# (a) run time == closed form

def test_the_four_clutches_are_one_run_time_group(msl4):
    rt, cf = msl4[4], msl4[99]
    assert [g.members for g in rt.friction_groups] == [[0, 1, 2, 3]] and not cf.friction_groups
    assert all(f.runtime and f.F_expr == f.F for f in rt.frictions)
    assert rt.state_names == cf.state_names and rt.output_names == cf.output_names
    assert rt.structure_key != cf.structure_key            # different generated C


def test_rhs_jacobian_and_events_equal_the_closed_form_in_every_mode(msl4):
    """81 mode vectors are possible; 40 random (state, modes) pairs.  The run-time Jacobian (partial
    plus d rhs/dF dF/dx) equals the closed form's symbolic one, and a central difference of the rhs."""
    rt, cf = msl4[4], msl4[99]
    p = rt.parameter_vector()
    for t, x, mode in random_states(rt, np.random.default_rng(3), 40):
        np.testing.assert_allclose(rt.rhs(t, x, p, mode=mode), cf.rhs(t, x, p, mode=mode), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(rt.events_at(t, x, p, mode=mode), cf.events_at(t, x, p, mode=mode),
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(rt.outputs_at(t, x, p, mode=mode), cf.outputs_at(t, x, p, mode=mode),
                                   rtol=1e-11, atol=1e-11)
        J = rt.jac(t, x, p, mode=mode)
        np.testing.assert_allclose(J, cf.jac(t, x, p, mode=mode), rtol=1e-12, atol=1e-12)
        h = 1e-6
        fd = np.column_stack([(rt.rhs(t, x + h * e, p, mode=mode) - rt.rhs(t, x - h * e, p, mode=mode)) / (2 * h)
                              for e in np.eye(rt.nx)])
        np.testing.assert_allclose(J, fd, atol=1e-6)


def test_active_set_chooses_the_enumerations_modes():
    """Coulomb elements (sliding = limit): the consistent mode set is unique, so the active-set
    iteration must find the one the 3**4 enumeration finds, at random rest states (all slip speeds
    0) and random torques; with the momentum-conserving jump identical."""
    limits = (3.0, 2.0, 1.5, 1.0)
    rng = np.random.default_rng(11)
    for T in (0.5, 4.0, -7.0, 12.0):
        rt = assemble(chain(limits, T=T), w0=0.0, friction_runtime=4)
        cf = assemble(chain(limits, T=T), w0=0.0, friction_runtime=99)
        for _ in range(6):
            x = np.zeros(rt.nx)
            x[rt.n_dof:] = rng.choice([0.0, 1e-12, -1e-12, 0.7, -0.4], rt.n_dof)
            assert rt.init_modes(0.1, x) == cf.init_modes(0.1, x)
            mode = [int(m) for m in rng.choice([-1, 0, 1], rt.nm)]
            for f, m in zip(rt.frictions, mode):
                if m == 0:
                    x[f.vel_index] = 0.0
            a, b = rt.update_modes(0.1, x, mode=mode), cf.update_modes(0.1, x, mode=mode)
            assert a[0] == b[0] and a[2] == b[2], (T, x, mode)
            np.testing.assert_allclose(a[1], b[1], rtol=0, atol=1e-14)


def test_active_set_and_enumeration_agree_on_the_four_clutches(msl4):
    """FrictionClutch slides below its breakaway torque (peak 1.1), so a consistent set need not be
    unique in general; both mode logics start from / prefer stuck elements, and at random rest
    states and instants of the four-clutch model (normal forces on and off) they choose alike."""
    rt, cf = msl4[4], msl4[99]
    rng = np.random.default_rng(2)
    for _ in range(60):
        x = np.zeros(rt.nx)
        x[rt.n_dof:] = rng.choice([0.0, 0.0, 1e-12, 0.5, -0.5], rt.n_dof) * rng.uniform(0.1, 20)
        t = rng.uniform(0.0, 1.5)
        assert rt.init_modes(t, x) == cf.init_modes(t, x), (t, x)


def test_trajectories_and_lock_instants_equal_the_closed_form(msl4, msl4_runs):
    """Same samples, speeds within 1e-8 rad/s (both at rtol 1e-9; the stuck torques differ only by
    rounding: numpy LU against sympy's closed form), the same mode at every sample, so the same
    lock-up and breakaway instants; every clutch locks or breaks away at least once."""
    a, b = msl4_runs[4], msl4_runs[99]
    assert a.t[-1] == pytest.approx(1.5) and np.array_equal(a.t, b.t)
    for i in range(1, 6):
        np.testing.assert_allclose(a[f"J{i}.w"], b[f"J{i}.w"], rtol=0, atol=1e-8)
    assert np.array_equal(a.mode, b.mode)
    for k, f in enumerate(msl4[4].frictions):
        ia = lock_changes(a.t, a.mode[:, k] == 0)
        assert len(ia[ia > 0.005]) >= 1, f.name
        np.testing.assert_array_equal(ia, lock_changes(b.t, b.mode[:, k] == 0))


def test_locking_is_exact_and_within_the_limits_at_every_sample(msl4, msl4_runs):
    """(c) stuck: w_rel exactly 0 and |torque| <= peak*mu0*cgeo*fn; slipping: mu0*fn in the slip direction."""
    sol = msl4_runs[4]
    for k, f in enumerate(msl4[4].frictions):
        stuck = sol.mode[:, k] == 0
        assert stuck.any() and (~stuck).any(), f.name
        assert np.all(sol[f"{f.name}.w_rel"][stuck] == 0.0), f.name
        limit = 1.1 * 0.5 * sol[f"{f.name}.fn"]
        assert np.all(np.abs(sol[f"{f.name}.friction_torque"][stuck]) <= limit[stuck] * (1 + 1e-12)), f.name
        slip = ~stuck
        np.testing.assert_allclose(sol[f"{f.name}.friction_torque"][slip],
                                   0.5 * sol[f"{f.name}.fn"][slip] * sol.mode[slip, k], atol=1e-12)


# ----------------------------------------------------------------------------------------------
# (b) a breakaway forced by a neighbour's lock, by hand

@pytest.mark.parametrize("runtime", [2, 99])
def test_a_neighbours_lock_forces_a_breakaway(runtime):
    """J1 = J2 = J3 = 1, T = 10 on J1, A = c1 (J1-J2, limit 6) stuck, B = c2 (J2-J3, limit 4)
    slipping with J3 faster (w = 0, 0, 5).  B's torque 4 brakes J3 (w3' = -4) and drives J1+J2:
    (10 + 4)/2 = 7, A carrying J2's share 7 - 4 = 3 <= 6.  B's slip speed 5 - 11 t closes at
    t* = 5/11 (w = 35/11).  All stuck, A would carry T (J2 + J3)/3 = 20/3 > 6: A breaks away at
    t* (J1 runs ahead, mode -1: slip torque -6); J1' = 10 - 6 = 4, J2 + J3 share 6 (3 each), B
    carries 3 <= 4 and holds.  Every other of the 9 combinations is inconsistent (B slipping
    backwards would need A to carry 7 > 6 or give J2 a slip acceleration against B's slip).
    (With B's limit 1 as first proposed the breakaway cannot happen: B slipping below J2 never
    locks, and from above the consistent set at B's lock is A stuck, B reversing, since A slipping
    would leave B to carry 3 > 1.)  ``runtime=2`` solves the pair at run time, 99 in closed form."""
    system = assemble(chain((6.0, 4.0), T=10.0), w0=0.0, friction_runtime=runtime)
    assert bool(system.friction_groups) == (runtime == 2)
    sol = run(system, (0.0, 0.0, 5.0), 1.0, PY, n=1101)
    t, ts = sol.t, 5 / 11
    w_star = 35 / 11
    np.testing.assert_allclose(sol["J1.w"], np.where(t < ts, 7 * t, w_star + 4 * (t - ts)), atol=1e-7)
    np.testing.assert_allclose(sol["J2.w"], np.where(t < ts, 7 * t, w_star + 3 * (t - ts)), atol=1e-7)
    np.testing.assert_allclose(sol["J3.w"], np.where(t < ts, 5 - 4 * t, w_star + 3 * (t - ts)), atol=1e-7)
    before, after = t < ts - 1e-3, t > ts + 1e-3
    assert np.all(sol.mode[before] == [0, 1]) and np.all(sol.mode[after] == [-1, 0])
    np.testing.assert_allclose(sol["c1.friction_torque"][before], -3.0, rtol=1e-12)   # on J2: +3 (tau_b = -F)
    np.testing.assert_allclose(sol["c2.friction_torque"][after], -3.0, rtol=1e-12)
    # the instant: the first sample with A slipping is the first sample after t*
    k = np.flatnonzero(sol.mode[:, 0] != 0)[0]
    assert t[k - 1] <= ts < t[k]
    check_stuck_exact(sol, system)


@pytest.mark.parametrize("runtime", [2, 3])
def test_small_run_time_groups_follow_the_hand_solutions(runtime):
    """Groups of two and three solved at run time (``friction_runtime`` = their size).
    Two: the series lock-up of tests/test_coupled_friction.py (L = 3, 2; speeds 10, 5, 0): c1 locks
    at 1.25 s, c2 at 2.5 s at the common speed 5.  Three: L = 3, 3, 2, T = 2 on J1, speeds
    (15, 10, 5, 0), all slipping backwards: w' = (T - L1, L1 - L2, L2 - L3, L3) = (-1, 0, 1, 2), so
    every slip speed -5 closes at rate 1, all at 5 s at w = 10; then one body of J = 4 at T/4, the
    elements holding J2..J4, J3..J4, J4: F = -1.5, -1, -0.5."""
    if runtime == 2:
        system = assemble(chain((3.0, 2.0)), w0=0.0, friction_runtime=2)
        sol = run(system, (10.0, 5.0, 0.0), 3.0, PY)
        t = sol.t
        np.testing.assert_allclose(sol["J3.w"], np.where(t < 1.25, 2 * t, np.where(t < 2.5, 2.5 + 2 * (t - 1.25), 5.0)),
                                   atol=1e-6)
        np.testing.assert_allclose(sol["J1.w"], np.where(t < 1.25, 10 - 3 * t, np.where(t < 2.5, 6.25 - (t - 1.25), 5.0)),
                                   atol=1e-6)
    else:
        system = assemble(chain((3.0, 3.0, 2.0), T=2.0), w0=0.0, friction_runtime=3)
        sol = run(system, (15.0, 10.0, 5.0, 0.0), 7.0, PY)
        t = sol.t
        after = 10 + (t - 5) / 2
        for i, (w0, a) in enumerate(((15, -1), (10, 0), (5, 1), (0, 2))):
            np.testing.assert_allclose(sol[f"J{i + 1}.w"], np.where(t < 5, w0 + a * t, after), atol=1e-6)
        late = t > 5.01
        assert np.all(sol.mode[late] == 0) and np.all(sol.mode[t < 4.99] == -1)
        for k, F in enumerate((-1.5, -1.0, -0.5)):
            np.testing.assert_allclose(sol[f"c{k + 1}.friction_torque"][late], F, rtol=1e-9)
    assert system.friction_groups and len(system.friction_groups[0].members) == runtime
    check_stuck_exact(sol, system)


def test_an_active_set_out_of_iterations_warns_and_takes_the_least_violating_set(monkeypatch):
    """At rest with T = 6 on J1 of the (3, 2.5) chain, all stuck is inconsistent (c1 would carry
    4 > 3: tests/test_coupled_friction.py); one iteration allowed, the iteration cannot reach the
    consistent set: a RuntimeWarning naming the elements, and the one set met (all stuck)."""
    from gearrattle.system import system as system_module
    s = assemble(chain((3.0, 2.5), T=6.0), w0=0.0, friction_runtime=2)
    x = np.zeros(s.nx)
    assert s.init_modes(0.0, x) == [-1, 0]
    monkeypatch.setattr(system_module, "active_set_bound", lambda n: 1)
    with pytest.warns(RuntimeWarning, match=r"no consistent stick/slip modes for the coupled friction elements "
                                            r"c1, c2 at t = .* in 1 active-set iterations; .*1 N\*m beyond"):
        assert s.init_modes(0.0, x) == [0, 0]


@pytest.mark.parametrize("bad", [0, -2, 2.5, True, "4"])
def test_a_bad_friction_runtime_is_one_clear_error(bad):
    from gearrattle.assembly.model import ModelError
    with pytest.raises(ModelError, match=r"coulomb_chain: friction_runtime = .*: must be an integer >= 1"):
        assemble(chain((1.0, 1.0)), w0=0.0, friction_runtime=bad)


# ----------------------------------------------------------------------------------------------
# (d) a group the enumeration could not handle

def test_eight_coupled_clutches_assemble_in_seconds_and_lock_to_the_mean_speed():
    """Nine unit inertias, eight Coulomb elements, no torque: the closed form would need 255
    symbolic solves and 3**8 = 6561 combinations per event.  Run time: assembled in seconds; the
    total momentum (sum of the speeds) is conserved at every sample (internal torques only), and
    the chain ends as one body at the mean start speed, every element stuck."""
    limits = (3.0, 1.0, 2.5, 0.5, 2.0, 1.5, 4.0, 1.0)
    speeds = (6.0, -2.0, 4.0, 0.0, 3.0, -1.0, 5.0, 2.0, -3.0)
    t0 = time.perf_counter()
    system = assemble(chain(limits), w0=0.0)            # the default: groups of 4 and more at run time
    assert time.perf_counter() - t0 < 30
    assert [g.members for g in system.friction_groups] == [list(range(8))]
    sol = run(system, speeds, 8.0, PY, n=801)
    w = np.array([sol[f"J{i + 1}.w"] for i in range(9)])
    np.testing.assert_allclose(w.sum(axis=0), sum(speeds), rtol=0, atol=1e-8)
    mean = sum(speeds) / 9
    assert np.all(sol.mode[-1] == 0)
    np.testing.assert_allclose(w[:, -1], mean, rtol=0, atol=1e-7)
    assert (sol.mode[0] != 0).sum() >= 6                 # most slip at the start
    check_stuck_exact(sol, system)


# ----------------------------------------------------------------------------------------------
# the generated C (system/codegen.py): the same run-time solve and active-set mode logic

@pytest.fixture(scope="module")
def compiled(msl4):
    from gearrattle.solver.compiled_methods import compiled_model
    return compiled_model(msl4[4])


@pytest.mark.parametrize("runtime", [2, 4])
def test_compiled_rhs_jacobian_outputs_events_and_modes_equal_pythons(runtime):
    """Random states in random modes of a four-element chain (one group solved at run time either
    way; ``runtime=2`` also covers the solve's small case) and of the four-clutch model: the C and
    the Python path agree to rounding (the same LU with partial pivoting, summation order aside),
    and choose the same modes (init_modes, update_modes with its jump) from every start."""
    from gearrattle.solver.compiled_methods import compiled_model
    systems = [assemble(chain((3.0, 2.0, 1.5, 1.0), T=2.0), w0=0.0, friction_runtime=runtime)]
    if runtime == 4:
        systems.append(assemble(four_clutches(), w0=0.0, friction_runtime=4))
    for s in systems:
        cm, p = compiled_model(s), s.parameter_vector()
        seen = set()
        for t, x, mode in random_states(s, np.random.default_rng(5), 40):
            seen.add(tuple(mode))
            np.testing.assert_allclose(cm.rhs(t, x, p, mode=mode), s.rhs(t, x, p, mode=mode), rtol=1e-13, atol=1e-13)
            np.testing.assert_allclose(cm.jac(t, x, p, mode=mode), s.jac(t, x, p, mode=mode), rtol=1e-13, atol=1e-13)
            np.testing.assert_allclose(cm.outputs(t, x, p, mode=mode), s.outputs_at(t, x, p, mode=mode),
                                       rtol=1e-13, atol=1e-13)
            np.testing.assert_allclose(cm.events(t, x, p, mode=mode), s.events_at(t, x, p, mode=mode),
                                       rtol=1e-13, atol=1e-13)
            assert list(cm.init_modes(t, x, p)) == s.init_modes(t, x, p)
            changed_c, x_c, mode_c = cm.update_modes(t, x, p, None, mode)
            changed_py, x_py, mode_py = s.update_modes(t, x, p, None, mode)
            assert list(mode_c) == mode_py and changed_c == changed_py
            np.testing.assert_allclose(x_c, x_py, rtol=0, atol=1e-14)
        assert len(seen) >= 30


def two_groups():
    """J1 -c1- J2 -c2- J3 -spring- J4 -c3- J5 -c4- J6 -c5- J7 -c6- J8, a torque on J1: the spring
    separates a pair (closed form under friction_runtime=4) from a group of four (run time)."""
    from gearrattle.assembly.model import Model
    from gearrattle.components import HarmonicTorque, SpringDamper
    from test_coupled_friction import Coulomb
    m = Model("two_groups")
    J = [m.add(Inertia(f"J{i + 1}", J=0.5 + 0.25 * i)) for i in range(8)]
    m.connect(m.add(HarmonicTorque("src", mean=3.0, w_c=1.0)).flange, J[0].flange_a)
    links = {0: "c1", 1: "c2", 2: "k", 3: "c3", 4: "c4", 5: "c5", 6: "c6"}
    for i, name in links.items():
        c = m.add(SpringDamper(name, k=40.0, d=0.5) if name == "k" else Coulomb(name, L=1.0 + 0.5 * i))
        m.connect(J[i].flange_b, c.flange_a)
        m.connect(c.flange_b, J[i + 1].flange_a)
    return m


def test_compiled_mixed_closed_form_and_run_time_groups_equal_python(tmp_path):
    """A closed-form pair and a run-time group of four in one model: the generated C (strict C99)
    dispatches each group to its own mode logic, and agrees with the Python path."""
    import shutil
    import subprocess
    from gearrattle.solver.compiled_methods import compiled_model
    s = assemble(two_groups(), w0=0.0, friction_runtime=4)
    assert sorted(len(g.members) for g in s.friction_groups) == [4] and len({f.group for f in s.frictions}) == 2
    if shutil.which("gcc"):
        (tmp_path / "m.c").write_text(s.c_source)
        csrc = Path(__file__).resolve().parent.parent / "solver" / "csrc"
        r = subprocess.run(["gcc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-I", str(csrc), "-c", "m.c"],
                           cwd=tmp_path, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
    cm, p = compiled_model(s), s.parameter_vector()
    for t, x, mode in random_states(s, np.random.default_rng(8), 30):
        np.testing.assert_allclose(cm.rhs(t, x, p, mode=mode), s.rhs(t, x, p, mode=mode), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(cm.jac(t, x, p, mode=mode), s.jac(t, x, p, mode=mode), rtol=1e-13, atol=1e-12)
        assert list(cm.init_modes(t, x, p)) == s.init_modes(t, x, p)
        changed_c, x_c, mode_c = cm.update_modes(t, x, p, None, mode)
        changed_py, x_py, mode_py = s.update_modes(t, x, p, None, mode)
        assert list(mode_c) == mode_py and changed_c == changed_py
        np.testing.assert_allclose(x_c, x_py, rtol=0, atol=1e-14)


def test_compiled_default_solve_equals_the_python_solve(msl4):
    """The default method (compiled DOPRI5 here) against the Python evaluation under scipy's Radau,
    both at rtol 1e-9 with the speeds' atol scaled to 1e-9 rad/s: each is within 4e-8 rad/s of a
    rtol 1e-12 reference (measured), so they must agree to 1e-7; the mode at every sample, hence
    every lock and breakaway instant, is the same.  Against the closed form under the same compiled
    integrator the run-time group differs by rounding only (1e-12)."""
    rt, cf = msl4[4], msl4[99]
    kw = dict(t_end=1.5, sample_rate=2000, rtol=1e-9, atol_scale=1e-3)
    c = solve(rt, **kw)
    assert c.stats["method"] == "dopri5"
    py = solve(rt, method=PY, **kw)
    closed = solve(cf, **kw)
    assert np.array_equal(c.t, py.t) and c.t[-1] == pytest.approx(1.5)
    for i in range(1, 6):
        np.testing.assert_allclose(c[f"J{i}.w"], py[f"J{i}.w"], rtol=0, atol=1e-7)
        np.testing.assert_allclose(c[f"J{i}.w"], closed[f"J{i}.w"], rtol=0, atol=1e-12)
    assert np.array_equal(c.mode, py.mode) and np.array_equal(c.mode, closed.mode)
    for f in rt.frictions:
        stuck = c.mode[:, rt.frictions.index(f)] == 0
        assert np.all(c[f"{f.name}.w_rel"][stuck] == 0.0)


def test_compiled_eight_clutches_run_and_lock_to_the_mean_speed():
    """The group of eight (tests above) under every compiled integrator: momentum conserved,
    everything stuck at the mean speed at the end, exact locking at every sample."""
    limits = (3.0, 1.0, 2.5, 0.5, 2.0, 1.5, 4.0, 1.0)
    speeds = (6.0, -2.0, 4.0, 0.0, 3.0, -1.0, 5.0, 2.0, -3.0)
    system = assemble(chain(limits), w0=0.0)
    for method in ("dopri5", "rodas4"):
        sol = run(system, speeds, 8.0, method, n=801)
        w = np.array([sol[f"J{i + 1}.w"] for i in range(9)])
        np.testing.assert_allclose(w.sum(axis=0), sum(speeds), rtol=0, atol=1e-9)
        assert np.all(sol.mode[-1] == 0)
        np.testing.assert_allclose(w[:, -1], sum(speeds) / 9, rtol=0, atol=1e-9)
        check_stuck_exact(sol, system)


# ----------------------------------------------------------------------------------------------
# the FMU: strict C99 sources, validated, Co-Simulation follows the in-process compiled solve

def fmu_worker(fmu, names):
    from fmpy import simulate_fmu
    from fmpy.validation import validate_fmu
    problems = validate_fmu(fmu)
    res = simulate_fmu(fmu, fmi_type="CoSimulation", stop_time=1.5, output_interval=1e-3, output=names)
    return {"problems": [str(p) for p in problems], "time": res["time"].tolist(), **{n: res[n].tolist() for n in names}}


if __name__ == "__main__":
    import json
    import sys
    print("RESULT:" + json.dumps(fmu_worker(*json.loads(sys.argv[1]))))
    sys.exit(0)


def test_an_fmu_of_the_four_clutches_builds_as_strict_c99_and_runs(msl4, tmp_path):
    import json
    import shutil
    import subprocess
    import sys
    import zipfile
    from gearrattle.fmu_export.export import export_fmu
    system = msl4[4]
    fmu = export_fmu(system, tmp_path / "CoupledClutches4.fmu")
    with zipfile.ZipFile(fmu) as z:
        z.extractall(tmp_path / "u")
    src = tmp_path / "u" / "sources"
    model_c = (src / "CoupledClutches4_model.c").read_text()
    assert "friction_forces" in model_c and "active_set_modes" in model_c
    if shutil.which("gcc"):
        for f in sorted(src.glob("*.c")):
            r = subprocess.run(["gcc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-fPIC", "-c", f.name,
                                "-o", str(tmp_path / (f.name + ".o"))], cwd=src, capture_output=True, text=True,
                               timeout=300)
            assert r.returncode == 0, f"{f.name}: {r.stderr}"
    names = [f"J{i}.w" for i in range(1, 6)]
    r = subprocess.run([sys.executable, str(Path(__file__).resolve()), json.dumps([str(fmu), names])],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(next(ln for ln in r.stdout.splitlines() if ln.startswith("RESULT:"))[len("RESULT:"):])
    assert out["problems"] == []
    t = np.array(out["time"])
    assert t[-1] == pytest.approx(1.5)
    # the same generated C and DOPRI5 (tolerance 1e-6), both stepping onto each 1 ms point (the batch
    # solve's sampling="step"; method dopri5 takes its rows from the dense output instead)
    from gearrattle.solver.compiled_methods import compiled_model
    cm = compiled_model(system)
    mode0, _ = cm.init_modes_status(t[0], system.x0, system.p0, None)
    ref = cm.solve(t[0], system.x0, system.p0, t, rtol=1e-6, atol=system.atol, mode0=mode0, sampling="step")
    for n in names:
        np.testing.assert_allclose(out[n], ref["y"][:, system.index("output", n)], rtol=0, atol=1e-12, err_msg=n)


def test_a_model_file_sets_friction_runtime_in_its_experiment(tmp_path):
    """experiment.friction_runtime = 2 puts CoupledClutches' three clutches in one run-time group (by
    default they are a closed-form group of three); the key differs, so neither cache hands the other's
    C; the run equals the closed form's; a fraction is one line naming the key."""
    from gearrattle import Simulation
    from gearrattle.assembly.model_file import ModelFileError
    text = MSL.read_text()
    assert "[experiment]" in text
    f = tmp_path / "cc_runtime.toml"
    f.write_text(text.replace("[experiment]", "[experiment]\nfriction_runtime = 2", 1))
    closed, runtime = Simulation(str(MSL)), Simulation(str(f))
    assert closed.system.friction_groups == [] and len(runtime.system.friction_groups) == 1
    assert closed.system.content_hash != runtime.system.content_hash
    a, b = closed.solve(t_end=1.5, sample_rate=1000), runtime.solve(t_end=1.5, sample_rate=1000)
    assert np.array_equal(a.mode, b.mode)
    np.testing.assert_allclose(b["J1.w"], a["J1.w"], rtol=1e-8, atol=1e-8)
    f.write_text(text.replace("[experiment]", "[experiment]\nfriction_runtime = 2.5", 1))
    with pytest.raises(ModelFileError, match=r"experiment\.friction_runtime: must be a whole number") as e:
        load_model(f)
    assert "\n" not in str(e.value)
