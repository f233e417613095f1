"""Compiled integrators (solver/csrc/gr_integrators.c through gearrattle.solver.compiled).

Every check is against an analytic solution or an independent scipy computation, on the
hand-written toy models in tests/data/toy_models/.
"""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from gearrattle.solver import build, compiled
from gearrattle.solver.compiled import (
    CompiledModel,
    CompilerNotFoundError,
    build_library,
    find_compiler,
)

TOY = Path(__file__).parent / "data" / "toy_models"
GR_OK, GR_ERR_NONFINITE, GR_ERR_MAX_STEPS, GR_ERR_WALL_TIME, GR_ERR_ZENO = 0, 2, 3, 4, 7
METHODS = ("dopri5", "rodas4")

try:
    find_compiler()
    HAVE_CC = True
except CompilerNotFoundError:
    HAVE_CC = False
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    d = tmp_path_factory.mktemp("gr_cache")
    mp = pytest.MonkeyPatch()
    mp.setenv("GEARRATTLE_CACHE", str(d))
    yield d
    mp.undo()


@pytest.fixture(scope="module")
def toy(cache):
    if not HAVE_CC:
        pytest.skip("no C compiler")
    models = {}

    def get(name):
        if name not in models:
            models[name] = CompiledModel(build_library((TOY / f"{name}.c").read_text()))
        return models[name]

    return get


# ---------------------------------------------------------------------------------------------
# (a) linear oscillator: analytic solution
# ---------------------------------------------------------------------------------------------
W, ZETA = 2 * np.pi, 0.05
WD = W * np.sqrt(1 - ZETA**2)


def osc_exact(t):
    e = np.exp(-ZETA * W * t)
    q = e * (np.cos(WD * t) + ZETA * W / WD * np.sin(WD * t))
    v = -e * (W**2 / WD) * np.sin(WD * t)
    return q, v


def test_model_helpers_match_python(toy):
    m = toy("oscillator")
    assert (m.nx, m.np, m.ny, m.ng, m.nm) == (2, 3, 2, 0, 0)
    p = np.array([W, ZETA, 0.0])
    x = np.array([0.3, -1.7])
    a = -W**2 * x[0] - 2 * ZETA * W * x[1]
    assert np.allclose(m.rhs(0.1, x, p), [x[1], a], rtol=1e-15, atol=0)
    assert np.allclose(m.jac(0.1, x, p), [[0, 1], [-W**2, -2 * ZETA * W]], rtol=1e-15, atol=0)
    assert np.allclose(m.outputs(0.1, x, p), [x[0], a], rtol=1e-15, atol=0)
    s = toy("stickslip")
    P = np.array([1.0, 2.0, 0.4, 0.5, 1.0, 0.7])
    # stuck at rest with zero applied force; leaves the stick state beyond the static limit
    assert s.init_modes(0.0, [0, 0], P).tolist() == [0]
    t_break = np.arcsin(0.5) / 0.7
    g = s.events(t_break + 1e-3, [0, 0], P, mode=[0])
    assert g[0] == 1.0 and g[1] < 0 < g[2]
    changed, xa, ma = s.update_modes(t_break + 1e-3, [0, 0], P, mode=[0])
    assert changed and ma.tolist() == [1] and xa.tolist() == [0, 0]
    changed, _, ma = s.update_modes(t_break - 1e-3, [0, 0], P, mode=[0])
    assert not changed and ma.tolist() == [0]


@pytest.mark.parametrize("method", METHODS)
def test_oscillator_error_scales_with_tolerance(toy, method):
    m = toy("oscillator")
    p = [W, ZETA, 0.0]
    t = np.linspace(0.0, 5.0, 51)
    q, v = osc_exact(t)
    errs, steps = [], []
    for rtol in (1e-5, 1e-7, 1e-9):
        r = m.solve(0.0, [1.0, 0.0], p, t, method=method, rtol=rtol, atol=1e-2 * rtol)
        assert r["stats"]["status"] == GR_OK and r["stats"]["method"] == method
        err = max(np.max(np.abs(r["x"][:, 0] - q)), np.max(np.abs(r["x"][:, 1] - v)) / W)
        errs.append(err)
        steps.append(r["stats"]["steps"])
        assert err < 100 * rtol
    assert errs[0] > 30 * errs[1] > 900 * errs[2]          # error follows the tolerance
    assert steps[0] < steps[1] < steps[2]


@pytest.mark.parametrize("method", METHODS)
def test_outputs_are_model_values_at_exact_output_times(toy, method):
    m = toy("oscillator")
    p = np.array([W, ZETA, 0.0])
    rng = np.random.default_rng(1)
    t_out = np.sort(rng.uniform(0.0, 2.0, 40))
    t_out = np.concatenate([[0.0], t_out, [2.0]])
    r = m.solve(0.0, [1.0, 0.0], p, t_out, method=method, rtol=1e-8, atol=1e-10)
    assert r["stats"]["rows"] == t_out.size
    assert np.array_equal(r["t"], t_out)
    assert np.array_equal(r["x"][0], [1.0, 0.0])
    for k in range(t_out.size):   # dx and y are the model's own at the integrated state, bitwise
        assert np.array_equal(r["dx"][k], m.rhs(t_out[k], r["x"][k], p))
        assert np.array_equal(r["y"][k], m.outputs(t_out[k], r["x"][k], p))
    # the state at an output is the end of a step onto it: the same steps reach it whatever
    # comes after it
    r2 = m.solve(0.0, [1.0, 0.0], p, t_out[:11], method=method, rtol=1e-8, atol=1e-10)
    assert np.array_equal(r2["x"], r["x"][:11])
    q, v = osc_exact(t_out)
    assert np.max(np.abs(r["x"][:, 0] - q)) < 1e-6


@pytest.mark.parametrize("method", METHODS)
def test_dense_rows_are_model_values_at_interpolated_states(toy, method):
    """sampling="dense": the first row is the start, every row's dx and y are the model's own at its
    state, the rows follow the exact solution to the tolerance; fewer steps than stepping onto each
    of 401 samples (measured: DOPRI5 407 against 802, RODAS4 770 against 887: the steps do not stop
    at the rows), yet no step is longer than the sample interval (2001 rows: 2000 steps at least;
    6 rows: DOPRI5 330)."""
    m = toy("oscillator")
    p = np.array([W, ZETA, 0.0])

    def run(n, **kw):
        return m.solve(0.0, [1.0, 0.0], p, np.linspace(0.0, 4.0, n), method=method, rtol=1e-8, atol=1e-10, **kw)
    dense, step = run(401, sampling="dense"), run(401)
    t_out = dense["t"]
    assert dense["stats"]["rows"] == 401 and np.array_equal(t_out, np.linspace(0.0, 4.0, 401))
    assert np.array_equal(dense["x"][0], [1.0, 0.0])
    for k in (1, 177, 399, 400):
        assert np.array_equal(dense["dx"][k], m.rhs(t_out[k], dense["x"][k], p))
        assert np.array_equal(dense["y"][k], m.outputs(t_out[k], dense["x"][k], p))
    q, v = osc_exact(t_out)
    assert np.max(np.abs(dense["x"][:, 0] - q)) < 1e-6 and np.max(np.abs(dense["x"][:, 1] - v)) < 1e-5
    assert dense["stats"]["steps"] < 0.9 * step["stats"]["steps"]
    assert run(6, sampling="dense")["stats"]["steps"] <= dense["stats"]["steps"]
    assert run(2001, sampling="dense")["stats"]["steps"] >= 2000
    no_dx = run(401, sampling="dense", derivatives=False)
    assert np.array_equal(no_dx["x"], dense["x"]) and not no_dx["dx"].any()
    assert no_dx["stats"]["n_rhs"] == dense["stats"]["n_rhs"] - 400        # one rhs per row saved


# ---------------------------------------------------------------------------------------------
# (b) backlash gap: analytic event times, independent scipy check with damping and forcing
# ---------------------------------------------------------------------------------------------
K, MASS, B, V0 = 1e4, 1.0, 1e-3, 0.1


def backlash_event_times(t_end):
    tc = np.pi / np.sqrt(K / MASS)         # half period in contact
    out, t = [], B / V0
    while t < t_end:
        out += [t, t + tc]
        t += tc + 2 * B / V0
    return np.array([x for x in out if x < t_end])


@pytest.mark.parametrize("method", METHODS)
def test_backlash_events_located_to_1e10(toy, method):
    m = toy("backlash")
    p = [K, MASS, B, 0.0, 0.0, 0.0]
    t_out = np.linspace(0.0, 0.3, 61)
    r = m.solve(0.0, [0.0, V0], p, t_out, method=method, rtol=1e-11, atol=[1e-15, 1e-12],
                max_events=100)
    assert r["stats"]["status"] == GR_OK
    ev = r["events"]
    exact = backlash_event_times(0.3)
    assert ev["count"] == exact.size == r["stats"]["events"] == 12
    assert np.max(np.abs(ev["t"] - exact)) < 1e-10
    # entry/exit on the coast flank (s = +b, indicator 0), then on the drive flank (s = -b)
    assert ev["index"].tolist() == [0, 0, 1, 1] * 3
    assert ev["direction"].tolist() == [1, -1, -1, 1] * 3
    assert np.allclose(np.abs(ev["x"][:, 0]), B, rtol=0, atol=1e-14)
    assert np.allclose(np.abs(ev["x"][:, 1]), V0, rtol=1e-8)
    assert r["stats"]["mode_switches"] == 0
    # free flight between the flanks: v = +-V0 exactly where the gap is open
    open_gap = np.abs(r["x"][:, 0]) < B * (1 - 1e-9)
    assert open_gap.sum() > 10
    assert np.allclose(np.abs(r["x"][open_gap, 1]), V0, rtol=1e-8)


def scipy_backlash(p, x0, t_out):
    """Independent reference: DOP853 restarted at every contact entry/exit."""
    k, mass, b, c, F0, Om = p

    def f(t, x):
        s, v = x
        Fc = -k * (s - b) - c * v if s > b else (-k * (s + b) - c * v if s < -b else 0.0)
        return [v, (Fc + F0 * np.sin(Om * t)) / mass]

    evs = [lambda t, x: x[0] - b, lambda t, x: x[0] + b]
    for e in evs:
        e.terminal = True
    t, x, out = t_out[0], np.array(x0, float), [np.array(x0, float)]
    k_next = 1
    while k_next < t_out.size:
        sol = solve_ivp(f, (t, t_out[-1]), x, method="DOP853", rtol=1e-13, atol=1e-16,
                        events=evs, dense_output=True)
        t_stop = sol.t[-1]
        while k_next < t_out.size and t_out[k_next] <= t_stop:
            out.append(sol.sol(t_out[k_next]))
            k_next += 1
        if sol.status != 1:
            break
        # step just past the event so that the sign test of the next leg starts clean
        t, x = t_stop, sol.y[:, -1]
        t_eps = t + 1e-13
        x = sol.sol(t_eps) if t_eps <= sol.t[-1] else x + 1e-13 * np.asarray(f(t, x))
        t = t_eps
    return np.array(out)


@pytest.mark.parametrize("method", METHODS)
def test_backlash_forced_damped_matches_scipy(toy, method):
    m = toy("backlash")
    p = [K, MASS, B, 5.0, 50.0, 150.0]   # contact damping, harmonic force: non-autonomous
    t_out = np.linspace(0.0, 0.15, 81)
    ref = scipy_backlash(p, [0.0, V0], t_out)
    r = m.solve(0.0, [0.0, V0], p, t_out, method=method, rtol=1e-10, atol=[1e-14, 1e-11])
    assert r["stats"]["status"] == GR_OK and r["stats"]["events"] >= 8
    assert np.max(np.abs(ref[:, 1])) > 1.0
    assert np.max(np.abs(r["x"][:, 0] - ref[:, 0])) < 2e-10          # backlash b = 1e-3 m
    assert np.max(np.abs(r["x"][:, 1] - ref[:, 1])) < 2e-8


# ---------------------------------------------------------------------------------------------
# (c) stick/slip Coulomb friction: independent event-driven scipy computation
# ---------------------------------------------------------------------------------------------
SS_P = [1.0, 2.0, 0.4, 0.5, 1.0, 0.7]   # m, k, Fc, Fs, F0, Omega
SS_T = 30.0


def scipy_stickslip(P, T):
    """Mode switches (t, new mode) computed independently: sticking intervals solved for the
    break-away instant with brentq, slipping legs with DOP853 and a terminal v = 0 event."""
    M, k, Fc, Fs, F0, Om = P
    F = lambda t, x: -k * x + F0 * np.sin(Om * t)
    t, x, mode, sw = 0.0, 0.0, 0, []
    while True:
        if mode == 0:
            dt = 1e-3
            ts = np.arange(t + 1e-9, T, dt)
            cands = []
            for sign in (1, -1):
                gs = Fs - sign * F(ts, x)
                idx = np.flatnonzero(gs < 0)
                if idx.size:
                    j = idx[0]
                    lo = ts[j - 1] if j else t
                    cands.append((brentq(lambda s: Fs - sign * F(s, x), lo, ts[j], xtol=1e-15,
                                         rtol=1e-15), sign))
            if not cands:
                return sw
            t, mode = min(cands)
        else:
            ev = lambda s, y: y[1]
            ev.terminal, ev.direction = True, -mode
            sol = solve_ivp(lambda s, y: [y[1], (F(s, y[0]) - Fc * mode) / M], (t, T), [x, 0.0],
                            events=ev, rtol=1e-12, atol=1e-14, method="DOP853")
            if sol.status != 1:
                return sw
            t, x = sol.t_events[0][0], sol.y_events[0][0][0]
            mode = 0 if abs(F(t, x)) <= Fs else int(np.sign(F(t, x)))
        sw.append((t, mode))


@pytest.mark.parametrize("method", METHODS)
def test_stickslip_switches_and_stick_durations(toy, method):
    m = toy("stickslip")
    ref = scipy_stickslip(SS_P, SS_T)
    t_ref = np.array([a for a, _ in ref])
    modes_ref = [b for _, b in ref]
    assert len(ref) >= 12 and modes_ref.count(0) >= 6
    t_out = np.linspace(0.0, SS_T, 601)
    r = m.solve(0.0, [0.0, 0.0], SS_P, t_out, method=method, rtol=1e-10, max_events=100)
    st, ev = r["stats"], r["events"]
    assert st["status"] == GR_OK
    assert st["events"] == st["mode_switches"] == len(ref)
    assert np.max(np.abs(ev["t"] - t_ref)) < 1e-8
    # stick durations: from the instant the block stops to its break-away
    stick_ref = [t_ref[i + 1] - t_ref[i] for i in range(len(ref) - 1) if modes_ref[i] == 0]
    stick = [ev["t"][i + 1] - ev["t"][i] for i in range(len(ref) - 1) if modes_ref[i] == 0]
    assert np.allclose(stick, stick_ref, rtol=0, atol=2e-8)
    assert max(stick) > 2 * min(stick) > 0.4
    # modes at the outputs follow the reference switching sequence
    expect = np.zeros(t_out.size, dtype=int)
    for (ta, mo) in ref:
        expect[t_out > ta] = mo
    assert np.array_equal(r["mode"][:, 0], expect)
    stuck = r["mode"][:, 0] == 0
    assert np.all(r["x"][stuck, 1] == 0.0) and np.all(r["dx"][stuck] == 0.0)
    assert np.all(np.abs(r["y"][stuck, 1]) <= SS_P[3])          # friction within the static limit
    slip = ~stuck
    assert np.allclose(r["y"][slip, 1], SS_P[2] * r["mode"][slip, 0])


@pytest.mark.parametrize("method", METHODS)
def test_a_short_excursion_past_the_static_limit_is_not_lost_between_step_ends(toy, method):
    """The stuck block's required force F0*sin(Omega*t) peaks 1e-6 above the static limit at
    t = 0.25 s, for 2.3e-4 s: shorter than the steps (nothing moves while stuck: they grow to the
    sample interval, 0.05 s), so both ends of the step across the peak are within the limit.  With
    rows from the dense output the row at the peak still must not show the block stuck beyond its
    limit: the block breaks away where the force reaches the limit, as when stepping onto every
    row (at t = 0.25 - asin(1/(1 + 1e-6))/(2 pi), to 1e-8 s)."""
    m = toy("stickslip")
    delta, omega = 1e-6, 2 * np.pi
    p = np.array([1.0, 1.0, 0.5, 1.0, 1.0 + delta, omega])
    t_out = np.linspace(0.0, 0.5, 11)
    t_break = np.arcsin(1.0 / (1.0 + delta)) / omega
    for sampling in ("dense", "step"):
        r = m.solve(0.0, [0.0, 0.0], p, t_out, method=method, rtol=1e-10, max_events=10, sampling=sampling)
        assert r["stats"]["status"] == GR_OK
        assert r["events"]["count"] >= 1 and abs(r["events"]["t"][0] - t_break) < 1e-8, (sampling, r["events"])
        stuck = r["mode"][:, 0] == 0
        assert np.all(np.abs(r["y"][stuck, 0]) <= p[3]), sampling          # no stuck row beyond the limit
        assert not stuck[5] and stuck[:5].all(), sampling                   # broken away by the peak row


def test_zeno_chattering_is_reported(toy):
    m = toy("chatter")
    for method in METHODS:
        r = m.solve(0.0, [1.0], [], np.linspace(0.0, 2.0, 21), method=method)
        st = r["stats"]
        assert st["status"] == GR_ERR_ZENO, st
        assert abs(st["t_fail"] - 1.0) < 1e-9
        assert st["rows"] == 11 and np.allclose(r["x"][:, 0], 1.0 - r["t"], atol=1e-12)


# ---------------------------------------------------------------------------------------------
# (d) stiff linear system
# ---------------------------------------------------------------------------------------------
def test_stiff_rodas_few_steps_dopri_many(toy):
    m = toy("stiff")
    p = [-1.0, -1e6]
    t_out = np.array([0.0, 0.1, 0.5, 1.0])
    x0 = [2.0, 0.0]                      # = 1*[1, 1] + 1*[1, -1]
    exact = np.exp(-t_out)[:, None] * np.array([1.0, 1.0]) + \
        np.exp(-1e6 * t_out)[:, None] * np.array([1.0, -1.0])
    ro = m.solve(0.0, x0, p, t_out, method="rodas4", rtol=1e-6, atol=1e-9)
    dp = m.solve(0.0, x0, p, t_out, method="dopri5", rtol=1e-6, atol=1e-9)
    for r in (ro, dp):
        assert r["stats"]["status"] == GR_OK
        assert np.max(np.abs(r["x"] - exact)) < 1e-5
    assert ro["stats"]["steps"] < 120 and ro["stats"]["n_jac"] == ro["stats"]["steps"]
    assert dp["stats"]["steps"] > 2.5e5                    # stability limit h ~ 3.3/1e6
    assert dp["stats"]["steps"] > 1000 * ro["stats"]["steps"]


# ---------------------------------------------------------------------------------------------
# budgets and failures
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
def test_max_steps_returns_valid_partial_rows(toy, method):
    m = toy("oscillator")
    p = [W, ZETA, 0.0]
    t_out = np.linspace(0.0, 10.0, 201)
    full = m.solve(0.0, [1.0, 0.0], p, t_out, method=method, rtol=1e-9)
    assert full["stats"]["status"] == GR_OK and full["stats"]["steps"] > 300
    r = m.solve(0.0, [1.0, 0.0], p, t_out, method=method, rtol=1e-9, max_steps=150)
    st = r["stats"]
    assert st["status"] == GR_ERR_MAX_STEPS and st["status_name"] == "max_steps"
    assert st["steps"] + st["rejected"] == 150
    n = st["rows"]
    assert 0 < n < t_out.size and r["x"].shape == (n, 2)
    assert np.array_equal(r["x"], full["x"][:n])          # rows before the failure are valid
    assert t_out[n - 1] <= st["t_fail"] < t_out[n]
    assert 0 <= st["worst_state"] < 2 and "budget" in st["message"]


@pytest.mark.parametrize("method", METHODS)
def test_nonfinite_rhs_reports_state(toy, method):
    m = toy("oscillator")
    t_out = np.linspace(0.0, 1.0, 11)
    r = m.solve(0.0, [1.0, 0.0], [W, ZETA, 0.55], t_out, method=method)
    st = r["stats"]
    assert st["status"] == GR_ERR_NONFINITE and st["status_name"] == "nonfinite"
    assert st["worst_state"] == 1
    assert st["rows"] == 6 and np.all(np.isfinite(r["x"])) and np.all(np.isfinite(r["dx"]))
    assert 0.5 <= st["t_fail"] <= 0.55


def test_wall_time_budget(toy):
    m = toy("stiff")
    r = m.solve(0.0, [2.0, 0.0], [-1.0, -1e6], [0.0, 10.0], method="dopri5", max_wall=1e-4)
    assert r["stats"]["status"] == GR_ERR_WALL_TIME
    assert r["stats"]["rows"] == 1 and r["stats"]["steps"] >= 1000


def test_bad_arguments_do_not_raise(toy):
    m = toy("oscillator")
    r = m.solve(0.0, [1.0, 0.0], [W, ZETA, 0.0], [0.0, 0.5, 0.4])
    assert r["stats"]["status_name"] == "bad_arguments" and r["stats"]["rows"] == 0
    with pytest.raises(ValueError):
        m.solve(0.0, [1.0, 0.0], [W, ZETA, 0.0], [0.0, 1.0], method="euler")


# ---------------------------------------------------------------------------------------------
# build cache and compiler discovery
# ---------------------------------------------------------------------------------------------
@needs_cc
def test_build_cache_hit_without_recompiling(cache, monkeypatch):
    src = (TOY / "oscillator.c").read_text() + "\n/* cache test */\n"
    lib = build_library(src)
    assert lib.exists() and lib.parent == cache
    mtime = lib.stat().st_mtime_ns

    def no_compiler_run(args, *a, **kw):
        if "--version" in args:
            raise AssertionError("compiler version must be cached")
        raise AssertionError("cache miss: the compiler ran again")

    monkeypatch.setattr(build.subprocess, "run", no_compiler_run)
    assert build_library(src) == lib and lib.stat().st_mtime_ns == mtime
    monkeypatch.undo()
    other = build_library(src, cflags=(*compiled.DEFAULT_CFLAGS, "-DGR_UNUSED_FLAG"))
    assert other != lib
    assert not list(cache.glob(".gr_*"))                  # no temporary files left behind
    m = CompiledModel(lib)
    assert m.content_hash == "toy-oscillator-1"


def test_compiler_not_found(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(CompilerNotFoundError) as e:
        find_compiler()
    assert isinstance(e.value, RuntimeError)
    msg = str(e.value)
    assert "apt-get install gcc" in msg and "scipy-" in msg
    monkeypatch.delenv("CC")
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(CompilerNotFoundError):
        find_compiler()
    with pytest.raises(CompilerNotFoundError):
        build_library("/* never compiled */")


# ---------------------------------------------------------------------------------------------
# stateful integrator
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
def test_two_integrators_interleaved_match_separate_runs(toy, method):
    m = toy("backlash")
    p1 = [K, MASS, B, 0.5, 20.0, 250.0]
    p2 = [2 * K, MASS, B, 0.0, 0.0, 0.0]
    grid = np.linspace(0.0, 0.1, 51)

    def run(p, v0):
        it = m.integrator(method=method, rtol=1e-9)
        assert it.reset(0.0, [0.0, v0], p) == GR_OK
        rows = []
        for tk in grid[1:]:
            assert it.advance(tk) == GR_OK
            assert it.t == tk
            rows.append(it.x)
        return np.array(rows), it.stats

    sep1, st1 = run(p1, V0)
    sep2, st2 = run(p2, -2 * V0)
    a, b = m.integrator(method=method, rtol=1e-9), m.integrator(method=method, rtol=1e-9)
    a.reset(0.0, [0.0, V0], p1)
    b.reset(0.0, [0.0, -2 * V0], p2)
    ra, rb = [], []
    for tk in grid[1:]:
        assert a.advance(tk) == GR_OK and b.advance(tk) == GR_OK
        ra.append(a.x)
        rb.append(b.x)
    assert np.array_equal(np.array(ra), sep1) and np.array_equal(np.array(rb), sep2)
    for key in ("steps", "rejected", "n_rhs", "events"):
        assert a.stats[key] == st1[key] and b.stats[key] == st2[key]
    assert st1["events"] > 2 and st2["events"] > 2
    # advancing to each grid point is the same computation as a batch solve onto that grid
    batch = m.solve(0.0, [0.0, V0], p1, grid, method=method, rtol=1e-9)
    assert np.array_equal(batch["x"][1:], sep1)


@pytest.mark.parametrize("method", METHODS)
def test_advance_integrates_input_ramps(toy, method):
    m = toy("ramp")
    it = m.integrator(method=method, rtol=1e-8)
    assert it.reset(0.0, [1.0], [], u=[0.5]) == GR_OK
    # piecewise linear input given as (t_start, t_end, u0, du) per advance() call
    pieces = [(0.0, 0.7, 0.5, 2.0), (0.7, 1.3, 1.9, -3.0), (1.3, 2.0, -4.0, 0.0),
              (2.0, 3.1, 1.0, 10.0)]
    x = 1.0
    for t0, t1, u0, du in pieces:
        assert it.advance(t1, u0=[u0], du=[du]) == GR_OK
        x += u0 * (t1 - t0) + 0.5 * du * (t1 - t0) ** 2
        assert it.t == t1
        tol = 1e-13 if method == "dopri5" else 1e-9      # RODAS: df/dt by a forward difference
        assert abs(it.x[0] - x) < tol * (1 + abs(x))
    # u0 omitted: the input continues from its current value with the new slope
    u_now = 1.0 + 10.0 * 1.1
    assert it.advance(3.5, du=[-1.0]) == GR_OK
    x += u_now * 0.4 - 0.5 * 0.4**2
    assert abs(it.x[0] - x) < 1e-9 * abs(x)
    assert it.stats["status"] == GR_OK and it.stats["steps"] >= 5
    assert it.advance(3.0) != GR_OK                        # cannot go back in time


def test_default_atol_is_model_atol_times_scale(toy):
    m = toy("oscillator")
    args = (0.0, [1.0, 0.0], [W, ZETA, 0.0], np.linspace(0.0, 3.0, 7))
    assert np.array_equal(m.atol, [1e-8, 1e-8])
    for scale in (1.0, 1e-3):
        a = m.solve(*args, rtol=1e-3, atol_scale=scale)
        b = m.solve(*args, rtol=1e-3, atol=m.atol * scale)
        assert np.array_equal(a["x"], b["x"]) and a["stats"]["steps"] == b["stats"]["steps"]
    assert m.solve(*args, rtol=1e-3, atol_scale=1e-3)["stats"]["steps"] > \
        m.solve(*args, rtol=1e-3)["stats"]["steps"]


def test_concurrent_solves_share_no_state(toy):
    from concurrent.futures import ThreadPoolExecutor
    m = toy("stickslip")
    t_out = np.linspace(0.0, SS_T, 301)
    jobs = [(method, x0) for method in METHODS for x0 in ([0.0, 0.0], [0.3, -0.2], [-0.1, 0.5])]
    serial = [m.solve(0.0, x0, SS_P, t_out, method=meth)["x"] for meth, x0 in jobs]
    with ThreadPoolExecutor(4) as ex:                       # ctypes drops the GIL during the solve
        par = list(ex.map(lambda j: m.solve(0.0, j[1], SS_P, t_out, method=j[0])["x"], jobs * 2))
    for a, b in zip(serial * 2, par):
        assert np.array_equal(a, b)


def test_nonfinite_initial_state(toy):
    m = toy("oscillator")
    r = m.solve(0.0, [np.nan, 0.0], [W, ZETA, 0.0], [0.0, 1.0])
    assert r["stats"]["status"] == GR_ERR_NONFINITE and r["stats"]["rows"] == 0
    assert r["stats"]["worst_state"] == 0
