"""Accuracy of the solvers on the paper model, proven as statistics (SPEC, Numerics; issues 3, 11).

The motion is chaotic: correct solvers agree to ~1e-6 over ~15 ms and then drift apart, and the
G.I. of one 1 s window spreads by 1-3 % (H_2 = 10) to ~10 % (H = 0) over runs whose start differs
by 1e-9 rad.  Bitwise reproducibility holds per machine only: another libm or CPU gives other
samples (and another trajectory to the short-horizon window).  So every statistical assertion
here is sized to fail by chance less than once in 1e3 runs on any machine (each test says how),
and tests/chaos_stats.py reruns them with other seeds and perturbation sizes:

* long-run accuracy is checked on ensemble means: N = 8 members (1e-9 rad start perturbations,
  members 0..7 of ``Simulation.perturbed_starts``; they decorrelate within ~50 ms), each with a
  0.5 s transient and a 1 s G.I. window (8 s of motion per ensemble).  Two ensembles agree when
  their means differ by at most 2 % of the mean (the issue's "2 % on long windows") up to their
  sampling error: a Welch-t bound of P = 1e-3 per test.  With the clutch locked (H_2 = 10) the
  spread is small and what remains is the solver's own bias, so there the members run 3 s
  windows (24 s of motion per ensemble) and the 2 % is what matters: the smoothed law under
  RODAS4 moves by 1-2 % between rtol 1e-6 and 1e-7, the stick/slip law by < 0.5 %.  The issue's
  "2 SE or 2 %" is counted over all 36 comparisons (a few misses are chance);
* trajectories are compared only over short horizons (5 ms), against a reference at rtol 1e-12,
  atol_scale 1e-6;
* stick phases, the compiled-vs-Python right-hand side, budgets, reproducibility and the
  no-compiler fallback are checked directly.

Cost: ~130 runs of 1.5 s and ~60 of 3.5 s, ~2.5 min on 2 quiet cores (the ensembles run on 2 workers through
``gearrattle.runs.runner``); several times that on a loaded machine.
"""
from __future__ import annotations

import os

import numpy as np
import pytest

import gearrattle
from gearrattle.analysis.rattle import ensemble_stats
from gearrattle.solver import SolveError, solve
from gearrattle.solver.compiled import CompilerNotFoundError, find_compiler
from gearrattle.runs.runner import ensemble_cases, run_cases

import chaos_stats  # tests/: seeds, perturbations and statistics for chaotic runs

try:
    find_compiler()
    HAVE_CC = True
except CompilerNotFoundError:
    HAVE_CC = False
pytestmark = pytest.mark.skipif(not HAVE_CC, reason="the compiled solver needs a C compiler")

MODEL = "paper_idle"
H_CASES = [(0.0, 0.0), (0.2, 1.0), (0.2, 10.0)]
LUBS = ("starved", "full")
MESHES = ("mesh1", "mesh2")
FORMULATIONS = {"stickslip": "dopri5", "smooth": "rodas4"}     # each with the method that is right for it
N, TRANSIENT, T_END = 8, 0.5, 1.5
T_END_LOCKED = 3.5      # H_2 >= 5: clutch locked, G.I. spread ~1 %: the 2 % long-window criterion governs
RTOL = 1e-6
TIGHT = 0.1                                                    # 10x tighter: rtol and atol_scale


def _params(h):
    return {"clutch.H_1": h[0], "clutch.H_2": h[1]}


@pytest.fixture(scope="module")
def sims():
    cache = {}

    def get(formulation, preset="starved", h=(0.2, 1.0)):
        key = (formulation, preset, h)
        if key not in cache:
            cache[key] = gearrattle.Simulation(MODEL, preset=preset, parameters=_params(h), formulation=formulation)
        return cache[key]
    return get


# ---------------------------------------------------------------------------------------------
# Ensemble statistics: formulations against each other, and each against 10x tighter tolerance
# ---------------------------------------------------------------------------------------------
def _spec(lub, h, formulation, scale):
    t_end = T_END_LOCKED if h[1] >= 5 else T_END
    return {"model": MODEL, "preset": lub, "parameters": _params(h), "formulation": formulation,
            "method": FORMULATIONS[formulation], "rtol": RTOL * scale, "atol_scale": scale,
            "t_end": t_end, "window": (TRANSIENT, t_end)}


@pytest.fixture(scope="module")
def ensembles():
    """{(lub, H, formulation, tol_scale): {mesh: G.I. of the N members}} for every combination, one pool."""
    keys = [(lub, h, f, s) for lub in LUBS for h in H_CASES for f in FORMULATIONS for s in (1.0, TIGHT)]
    _, members = ensemble_cases([_spec(*k) for k in keys], n=N, workers=2, progress=False,
                                seed=chaos_stats.seed(), perturbation=chaos_stats.PERTURBATION)
    return {k: {m: np.array([r["gi"][m] for r in rows]) for m in MESHES} for k, rows in zip(keys, members)}


def _z(a, b):
    """(difference in combined standard errors, relative difference) of two samples."""
    d, se, _ = chaos_stats.welch(a, b)
    return d / se, abs(d) / (0.5 * (np.mean(a) + np.mean(b)))


def _txt(a, b):
    z, rel = _z(a, b)
    sa, sb = ensemble_stats(a), ensemble_stats(b)
    return f"{sa.mean:.4f}+-{sa.sem:.4f} vs {sb.mean:.4f}+-{sb.sem:.4f}: {z:+.2f} SE, {100 * rel:.1f} %"


#: every comparison the issue asks for: (what, ensemble key a, ensemble key b)
COMPARISONS = (
    [(f"{lub} H={h}: stickslip/dopri5 vs smooth/rodas4", (lub, h, "stickslip", 1.0), (lub, h, "smooth", 1.0))
     for lub in LUBS for h in H_CASES]
    + [(f"{lub} H={h} {f}: rtol {RTOL:g} vs {RTOL * TIGHT:g}", (lub, h, f, 1.0), (lub, h, f, TIGHT))
       for lub in LUBS for h in H_CASES for f in FORMULATIONS])
MAX_MISSES = 10     # of 36: P(more by chance) < 1e-3, see the test


def _check_hard(ensembles, ka, kb, what):
    """Two ensembles of one case must agree to 2 % of the mean, up to their sampling error: a test
    fails when |difference| - 2 % exceeds the Student-t bound of P = 1e-3 / 4 (two meshes, both
    tails; Welch degrees of freedom, 7..14 for 8 + 8 runs: bound ~4.6-6.1 s.e.), so by chance less
    than once in 1e3 runs for any true difference within 2 % (the solvers' own bias is up to ~1.5 %,
    see the module docstring)."""
    bad = []
    for mesh in MESHES:
        a, b = ensembles[ka][mesh], ensembles[kb][mesh]
        assert a.size == b.size == N
        stat, bound, text = chaos_stats.agreement(a, b, p_fail=1e-3, comparisons=len(MESHES))
        chaos_stats.record(f"{what} {mesh}: (|d| - 2 %) / se", stat, bound)
        if stat > bound:
            bad.append(f"{mesh}: {text}")
    assert not bad, f"{what}: " + "; ".join(bad)


@pytest.mark.parametrize("lub", LUBS)
@pytest.mark.parametrize("h", H_CASES, ids=lambda h: f"H1={h[0]},H2={h[1]}")
def test_stickslip_and_smooth_formulations_agree_statistically(ensembles, lub, h):
    _check_hard(ensembles, (lub, h, "stickslip", 1.0), (lub, h, "smooth", 1.0),
                f"{lub} H={h}: stickslip/dopri5 vs smooth/rodas4")


@pytest.mark.parametrize("formulation", list(FORMULATIONS))
@pytest.mark.parametrize("lub", LUBS)
@pytest.mark.parametrize("h", H_CASES, ids=lambda h: f"H1={h[0]},H2={h[1]}")
def test_each_formulation_agrees_with_itself_at_10x_tighter_tolerance(ensembles, lub, h, formulation):
    _check_hard(ensembles, (lub, h, formulation, 1.0), (lub, h, formulation, TIGHT),
                f"{lub} H={h} {formulation}: rtol {RTOL:g} vs {RTOL * TIGHT:g}")


def test_ensembles_agree_within_2_standard_errors_or_2_percent(ensembles):
    """The issue's criterion, |difference| <= 2 combined SE or <= 2 %, over all 36 comparisons
    (6 cases x 2 meshes x {formulations, stick/slip tolerance, smooth tolerance}).  A single
    comparison misses it by chance with probability ~5-9 % (Welch t, 8 + 8 runs; more where a
    solver's bias of 1-1.5 % meets a small spread), so 36 of them all inside is not to be expected
    even for good solvers; a systematic error shifts many of them at once.
    Allowed: at most 10 misses.  The chance of more, by Monte Carlo (normal draws, 8 + 8 runs,
    the 36 comparisons with their shared ensembles): 5e-6 for unbiased solvers, 4e-4 with the
    ensemble means pooled over 5 seeds (36 runs each) taken as the true ones (which overstates the
    biases: those means still scatter by ~2.5 % at H = 0).  Observed: 0-5 misses per seed.  A 5 % bias of every
    tighter-tolerance ensemble gives ~12 misses (caught in 3 runs of 4; at H_2 = 10 the single
    comparisons above see it too)."""
    rows, misses = [], 0
    for what, ka, kb in COMPARISONS:
        for mesh in MESHES:
            z, rel = _z(ensembles[ka][mesh], ensembles[kb][mesh])
            miss = abs(z) > 2 and rel > 0.02
            misses += miss
            rows.append(f"{'MISS ' if miss else '     '}{what} {mesh}: {_txt(ensembles[ka][mesh], ensembles[kb][mesh])}")
    assert len(rows) == 36
    chaos_stats.record("misses of 2 SE and 2 % (of 36)", misses, MAX_MISSES)
    assert misses <= MAX_MISSES, f"{misses} of 36 comparisons outside 2 SE and 2 %:\n" + "\n".join(rows)


def _pooled(ensembles, lub, h, mesh):
    """The G.I. of one case over all four of its ensembles (both formulations, both tolerances:
    4 x N runs; they agree to ~2 %, far less than the differences asserted below)."""
    return np.concatenate([ensembles[(lub, h, f, s)][mesh] for f in FORMULATIONS for s in (1.0, TIGHT)])


#: one-sided Welch t a physical difference must exceed (P(t_30 > 4) ~ 2e-4 if there were none)
T_EFFECT = 4.0


def test_the_ensembles_resolve_the_physics(ensembles):
    """The statistics can tell cases apart: hysteresis lowers the rattle (Fig. 6), a locked clutch
    (H_2 = 10) far more, and full lubrication rattles less than starved -- each a Welch t > 4 on
    the pooled ensembles of the cases (4 x 8 runs each).
    Pooling the four ensembles of a case (they agree to ~2 %, see above) quadruples the runs: on
    one ensemble pair (8 + 8 runs) starved vs full at H = 0 is only t ~ 5 (differences of 20-25 %
    against a 10 % spread of single windows), which failed a bound of 4 by chance in ~1 run of 3.
    Observed over 4 seeds, pooled: t = 9.4-12.8 for starved vs full at H = 0, 16-85 for the rest;
    with the non-centrality estimated from the pooled runs, P(t < 4) < 1e-7 for each of the 12
    comparisons (noncentral t, df 31-59)."""
    def check(what, a, b):
        d, se, df = chaos_stats.welch(a, b)
        chaos_stats.record(what, d / se, T_EFFECT, df=df)
        assert d / se > T_EFFECT, f"{what}: {np.mean(a):.3f} vs {np.mean(b):.3f}, t = {d / se:.2f} (df {df:.0f})"
    for lub in LUBS:
        for mesh in MESHES:
            g0, g1, g10 = (_pooled(ensembles, lub, h, mesh) for h in H_CASES)
            check(f"{lub} {mesh}: H={H_CASES[0]} above H={H_CASES[1]}", g0, g1)
            check(f"{lub} {mesh}: H={H_CASES[1]} above H={H_CASES[2]}", g1, g10)
            # a single 1 s window spreads by ~10 % at H = 0 (6-14 % in 8 runs, 9-11 % pooled; the
            # sample std is chi_7: P(outside 1-25 %) < 1e-5 per check)
            one = ensemble_stats(ensembles[(lub, H_CASES[0], "stickslip", 1.0)][mesh])
            chaos_stats.record(f"{lub} {mesh}: cv of a 1 s window", one.std / one.mean, 0.25)
            assert 0.01 < one.std / one.mean < 0.25, one
    for h in H_CASES[:2]:
        for mesh in MESHES:
            check(f"H={h} {mesh}: starved above full", _pooled(ensembles, "starved", h, mesh),
                  _pooled(ensembles, "full", h, mesh))


# ---------------------------------------------------------------------------------------------
# Short horizons: trajectories against a tight-tolerance reference
# ---------------------------------------------------------------------------------------------
HORIZON = 0.005
SHORT_METHODS = {
    # every registered method that can do the formulation in reasonable time (explicit scipy
    # methods on the smoothed law would take millions of Python steps)
    "stickslip": ["dopri5", "rodas4", "scipy-RK45", "scipy-DOP853", "scipy-LSODA", "scipy-Radau", "scipy-BDF"],
    "smooth": ["rodas4", "dopri5", "scipy-Radau", "scipy-BDF", "scipy-LSODA"],
}
ACC = ("mesh1.a_rel", "mesh2.a_rel", "flywheel.a")


def _eventful_window(sim, form, run):
    """Index of the first sample after the transient that starts an eventful window: half a horizon
    before a zero of the clutch slip speed (a stick/slip switch, or the smooth law's passage through
    zero) and with >= 4 changes of flank contact in the two meshes' 10 kHz samples (each change is
    at least one event).  The trajectory to 0.5 s differs from machine to machine (chaos): the
    first zero of the slip speed alone gave windows with 2 events."""
    half = int(round(HORIZON / 2 * 1e4))
    w = run["clutch.w_rel"]
    contact = [np.abs(run[f"{m}.s"]) > sim.p[sim.system.index("param", f"{m}.b")] for m in MESHES]
    zeros = np.nonzero((run.t >= TRANSIENT) & (np.sign(w) != np.sign(np.roll(w, 1))))[0]
    for k in zeros[zeros + half < len(run.t)] - half:
        seg = slice(k, k + 2 * half + 1)
        changes = sum(np.count_nonzero(np.diff(c[seg])) for c in contact)
        stick_and_slip = form == "smooth" or (np.any(run.mode[seg, 0] == 0) and np.any(run.mode[seg, 0] != 0))
        if changes >= 4 and stick_and_slip:
            return int(k)
    raise AssertionError(f"{form}: no eventful {HORIZON} s window in [{TRANSIENT}, {run.t[-1]}] s")


@pytest.fixture(scope="module")
def short_reference(sims):
    """Per formulation: start state (t ~ 0.5 s of a run, in developed rattle, see _eventful_window),
    sample instants and the reference by DOPRI5 at rtol 1e-12, atol_scale 1e-6, cross-checked by
    RODAS4 at rtol 1e-12, atol_scale 1e-4 (at atol_scale 1e-6 RODAS4 stops with a step-size
    underflow in some windows)."""
    out = {}
    for form, method in FORMULATIONS.items():
        sim = sims(form)
        run = sim.solve(TRANSIENT + 0.3, method=method, x0=chaos_stats.start(sim))
        k = _eventful_window(sim, form, run)
        x0, t0 = run.x[k].copy(), run.t[k]
        t_out = t0 + np.arange(101) * (HORIZON / 100)
        ref = solve(sim.system, t_out=t_out, p=sim.p, x0=x0, method="dopri5", rtol=1e-12, atol_scale=1e-6)
        check = solve(sim.system, t_out=t_out, p=sim.p, x0=x0, method="rodas4", rtol=1e-12, atol_scale=1e-4)
        out[form] = (sim, x0, t_out, ref, check)
    return out


def _errors(res, ref):
    """(state error / each state's range over the horizon, acceleration error / its peak)."""
    ex = np.max(np.abs(res.x - ref.x) / np.ptp(ref.x, axis=0))
    ea = max(np.max(np.abs(res[n] - ref[n])) / np.max(np.abs(ref[n])) for n in ACC)
    return ex, ea


#: how far the reference and its cross-check may differ: (states / range, accelerations / peak).
#: What they should differ by: the check (RODAS4) holds each step's local error to
#: tau = atol_scale * atol + rtol * |x|, ~1.3e-9 of the smallest state range (shaft.phi_rel,
#: shaft.w_rel); over its N ~ 3e3-1e4 steps that adds up to ~sqrt(N) tau ~ 1.4e-7, at worst
#: ~200 sqrt(N) tau ~ 3e-5 (an early error grows ~200x over 5 ms); the reference (DOPRI5, 100x
#: tighter atol) is far closer (DOPRI5 at rtol 1e-13 agrees with it to 2e-9).  Observed in 15
#: windows: states 3e-10 - 1.3e-7 (1.34e-7 in the window that two machines with glibc 2.36 pick
#: by default), accelerations 7e-10 - 2.1e-7.  The bounds are 15x / 100x the largest and 5x below
#: the floors (1e-5, 1e-4) of the convergence test below, so that the reference's own error moves
#: no asserted error there by more than 20 %.
REFERENCE_AGREEMENT = (2e-6, 2e-5)


@pytest.mark.parametrize("form", list(FORMULATIONS))
def test_short_horizon_reference_is_consistent_and_eventful(short_reference, form):
    sim, x0, t_out, ref, check = short_reference[form]
    ex, ea = _errors(check, ref)
    chaos_stats.record(f"{form}: reference vs check, states", ex, REFERENCE_AGREEMENT[0])
    chaos_stats.record(f"{form}: reference vs check, accelerations", ea, REFERENCE_AGREEMENT[1])
    assert ex < REFERENCE_AGREEMENT[0] and ea < REFERENCE_AGREEMENT[1], (ex, ea)   # two methods at 1e-12 agree
    assert ref.stats["events"] >= 3                    # contacts (and clutch switches) inside
    w = ref["clutch.w_rel"]
    if form == "smooth":
        assert w.min() < 0 < w.max()                   # the slip speed passes through zero
    else:
        assert np.any(ref.mode[:, 0] == 0) and np.any(ref.mode[:, 0] != 0)   # stick and slip


#: at rtol 1e-9 (atol_scale 1e-3): (states / range, accelerations / peak) against the reference
CONVERGED = (3e-4, 1e-3)


@pytest.mark.parametrize("form,method", [(f, m) for f, ms in SHORT_METHODS.items() for m in ms])
def test_short_horizon_trajectories_converge_to_the_reference(short_reference, form, method):
    """At rtol 1e-9 (atol_scale 1e-3) every method reproduces the reference states to 3e-4 of their
    range and the G.I. accelerations to 1e-3 of their peak over 5 ms, and its errors are at least
    3x smaller than at rtol 1e-6 (1000x the tolerance).

    Over 5 ms an error grows ~200x (the start's sensitivity), so what a method leaves at a
    tolerance scatters by ~10x from window to window, and the window differs by machine (the
    trajectory to 0.5 s does).  Observed over 6 windows x 12 methods: at 1e-9 states <= 1.3e-5,
    accelerations <= 4.3e-5 (bounds 23x that; ~sqrt(N) tau x 200 ~ 3e-4 is what the per-step
    tolerance allows), errors 49-24000x smaller than at 1e-6.  (Compared at 1e-8, 100x the
    tolerance, the ratio fell to 2.9 and the states reached 9.4e-5 of their range.)"""
    sim, x0, t_out, ref, _ = short_reference[form]
    errs = {}
    for rtol in (1e-6, 1e-9):
        res = solve(sim.system, t_out=t_out, p=sim.p, x0=x0, method=method, rtol=rtol, atol_scale=rtol / 1e-6,
                    max_wall=120)
        assert np.array_equal(res.t, t_out)
        errs[rtol] = _errors(res, ref)
    (ex6, ea6), (ex9, ea9) = errs[1e-6], errs[1e-9]
    for what, value, bound in (("states at 1e-9", ex9, CONVERGED[0]), ("accelerations at 1e-9", ea9, CONVERGED[1]),
                               ("states 1e-9 vs 1e-6/3", ex9, max(ex6 / 3, 1e-5)),
                               ("accelerations 1e-9 vs 1e-6/3", ea9, max(ea6 / 3, 1e-4))):
        chaos_stats.record(f"{form} {method}: {what}", value, bound)
    assert ex9 < CONVERGED[0] and ea9 < CONVERGED[1], errs
    # errors shrink with the tolerance, unless rtol 1e-6 is already at the 1e-5 / 1e-4 floor (5x
    # the bound on the reference's own error)
    assert ex9 < max(ex6 / 3, 1e-5) and ea9 < max(ea6 / 3, 1e-4), errs


# ---------------------------------------------------------------------------------------------
# Stick phases
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("lub", LUBS)
def test_stickslip_clutch_stuck_phases_are_exact(sims, lub):
    """H_2 = 10: the clutch is stuck most of the time; while stuck its relative speed and
    acceleration are exactly 0 and |F| <= H/2 of the current stage; while slipping |F| = H/2 and
    friction dissipates (F * w_rel >= 0).  Observed over 4 starts per lubrication (chaotic 1 s
    runs): stuck fraction 0.987-0.992 (bound 0.9), peak stuck torque 0.98-1.0 of the limit (bound
    0.1), 272-486 mode switches (bound 10): no chance failure to speak of."""
    sim = sims("stickslip", lub, (0.2, 10.0))
    res = sim.solve(1.0, x0=chaos_stats.start(sim))
    w = res.window(TRANSIENT)
    mode = res.mode[w, 0]
    v, a, F = res["clutch.w_rel"][w], res["clutch.a_rel"][w], res["clutch.friction_torque"][w]
    stage = res["clutch.stage"][w]
    limit = np.where(stage == 1, 0.2 / 2, 10.0 / 2)
    stuck = mode == 0
    chaos_stats.record(f"{lub}: stuck fraction", stuck.mean(), 0.9)
    chaos_stats.record(f"{lub}: max stuck |F| / limit", np.max(np.abs(F[stuck])) / limit.max(), 0.1)
    chaos_stats.record(f"{lub}: mode switches", res.stats["mode_switches"], 10)
    assert stuck.mean() > 0.9
    assert np.all(v[stuck] == 0.0) and np.all(a[stuck] == 0.0)
    assert np.all(np.abs(F[stuck]) <= limit[stuck] * (1 + 1e-12))
    assert np.max(np.abs(F[stuck])) > 0.1 * limit.max()          # the stuck clutch carries torque
    slip = ~stuck
    assert slip.any()
    np.testing.assert_allclose(np.abs(F[slip]), limit[slip], rtol=1e-12)
    assert np.all(F[slip] * v[slip] >= 0)
    assert res.stats["mode_switches"] > 10


@pytest.mark.parametrize("lub", LUBS)
def test_smooth_law_stuck_phase_acceleration_is_small_with_rodas4(sims, lub):
    """The smoothed law's stick phases (H_2 = 10, |slip speed| < 1e-3 rad/s) solved by RODAS4: a
    stick, not a chatter -- the typical stuck-phase clutch relative acceleration is ~0 (median
    < 1 rad/s^2) and its rms is far below the slipping phases' (a chatter: ~1e5 rad/s^2, DOPRI5 on
    the same law, see the benchmark).  Rare spikes (the solution briefly leaves the creep manifold:
    atol on the slip speed = 1/sigma) are numerical: at 10x tighter tolerance the 99th percentile
    of the stuck-phase |acceleration| is a few rad/s^2 and below the default tolerance's.

    Over 16 starts per lubrication (1e-9 rad apart; these are chaotic 1 s runs) observed: stuck
    fraction 0.985-0.992, median 4e-4 rad/s^2, rms / slipping rms 2.5e-5 - 5.3e-3, 99th
    percentile 0.45-5.2 rad/s^2 at 10x tighter tolerance and 0.03-0.15 of the default's.  The
    rms itself is set by the largest spike or two and is no statistic to bound: its ratio between
    the tolerances spread over 0.01-1.1 (> 1/3 in 4 of 32 starts).  Failure probabilities, from a
    log-normal fit of each quantity and a t_15 predictive bound: < 1e-4 for p99 (tight) <
    p99 (default), < 1e-5 for every other assertion; < 2e-4 for the test."""
    sim = sims("smooth", lub, (0.2, 10.0))
    p99 = {}
    x0 = chaos_stats.start(sim)
    for scale in (1.0, TIGHT):
        res = sim.solve(1.0, method="rodas4", rtol=RTOL * scale, atol_scale=scale, x0=x0)
        w = res.window(TRANSIENT)
        v, a = res["clutch.w_rel"][w], res["clutch.a_rel"][w]
        stuck = np.abs(v) < 1e-3
        rms = float(np.sqrt(np.mean(a[stuck] ** 2)))
        slipping = float(np.sqrt(np.mean(a[np.abs(v) > 1e-2] ** 2)))   # ~4e4 rad/s^2
        p99[scale] = float(np.percentile(np.abs(a[stuck]), 99))
        chaos_stats.record(f"{lub} tol x{scale:g}: stuck fraction", stuck.mean(), 0.9)
        chaos_stats.record(f"{lub} tol x{scale:g}: median stuck |a|", np.median(np.abs(a[stuck])), 1.0)
        chaos_stats.record(f"{lub} tol x{scale:g}: stuck rms / slipping rms", rms / slipping, 0.1)
        assert stuck.mean() > 0.9                                  # locked like the stick/slip law
        assert np.median(np.abs(a[stuck])) < 1.0
        assert rms < 0.1 * slipping, (rms, slipping)
    chaos_stats.record(f"{lub}: stuck p99 |a| at tol x0.1", p99[TIGHT], 20.0)
    chaos_stats.record(f"{lub}: stuck p99 |a| x0.1 / x1", p99[TIGHT] / p99[1.0], 1.0)
    assert p99[TIGHT] < 20.0, p99
    assert p99[TIGHT] < p99[1.0], p99


# ---------------------------------------------------------------------------------------------
# Compiled path == Python path
# ---------------------------------------------------------------------------------------------
def _random_states(rng, n, b_over_rS):
    """States over both clutch stages, the gap and both flanks of each mesh; a third stuck."""
    xs = []
    for k in range(n):
        x = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.08, 0.08),
                      rng.uniform(-1.6, 1.6) * b_over_rS[0], rng.uniform(-2e-4, 2e-4),
                      rng.uniform(-1.6, 1.6) * b_over_rS[1], rng.uniform(-20, 20), rng.uniform(-3, 3),
                      rng.uniform(-0.3, 0.3), rng.uniform(-1, 1), rng.uniform(-0.3, 0.3)])
        if k % 3 == 0:
            x[6] = 0.0
        xs.append((rng.uniform(0, 3), x))
    return xs


@pytest.mark.parametrize("form", list(FORMULATIONS))
def test_compiled_rhs_and_jacobian_equal_the_python_path(sims, form):
    from gearrattle.solver.compiled_methods import compiled_model
    s = sims(form).system
    cm = compiled_model(s)
    rng = np.random.default_rng(3)
    b_over_rS = [s.p0[s.index("param", f"{m}.b")] / s.p0[s.index("param", f"{m}.r_S")] for m in ("mesh1", "mesh2")]
    samples = []
    for t, x in _random_states(rng, 30, b_over_rS):
        p = s.parameter_vector({"clutch.H_1": rng.uniform(0, 1), "clutch.H_2": rng.uniform(0, 20),
                                "mesh1.mu": rng.uniform(0.004, 0.5), "mesh1.a": rng.uniform(1e-5, 3e-3),
                                "mesh2.mu": rng.uniform(0.004, 0.5), "mesh2.a": rng.uniform(1e-5, 3e-3)})
        for mode in ([[-1], [0], [1]] if s.nm else [None]):
            samples.append((s.rhs(t, x, p, None, mode), cm.rhs(t, x, p, None, mode),
                            s.jac(t, x, p, None, mode), cm.jac(t, x, p, None, mode)))
    f_py, f_c, j_py, j_c = (np.array(z) for z in zip(*samples))
    row_f = np.max(np.abs(f_py), axis=0)                   # each rhs row's scale over the samples
    row_j = np.max(np.abs(j_py), axis=(0, 2))              # each Jacobian row's scale
    assert np.all(row_f > 0) and np.all(row_j > 0)
    assert np.all(np.abs(f_c - f_py) <= 1e-12 * row_f), np.max(np.abs(f_c - f_py) / row_f)
    assert np.all(np.abs(j_c - j_py) <= 1e-12 * row_j[None, :, None]), \
        np.max(np.abs(j_c - j_py) / row_j[None, :, None])


# ---------------------------------------------------------------------------------------------
# Budgets and reproducibility
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("budget", [{"max_steps": 20000}, {"max_wall": 1e-3}])
@pytest.mark.parametrize("form", list(FORMULATIONS))
def test_budget_raises_solve_error_and_keeps_the_partial_result(sims, form, budget):
    sim = sims(form)
    full = sim.solve(3.0, method=FORMULATIONS[form])    # the same steps up to the failure (to the same end)
    with pytest.raises(SolveError) as e:
        sim.solve(3.0, method=FORMULATIONS[form], **budget)
    msg, part = str(e.value), e.value.result
    assert ("step budget" in msg) if "max_steps" in budget else ("wall-time budget" in msg)
    assert part is not None and 0 < len(part.t) < 30001 and not part.ok
    k = min(len(part.t), len(full.t))
    assert np.array_equal(part.x[:k], full.x[:k]) and np.array_equal(part.y[:k], full.y[:k])
    if "max_steps" in budget:
        assert part.stats["steps"] + part.stats["rejected"] <= budget["max_steps"]


_SIGNALS = ["mesh1.s", "mesh1.a_rel", "mesh2.a_rel", "flywheel.a", "clutch.friction_torque"]


def test_identical_inputs_give_bitwise_identical_results_in_and_across_processes():
    case = {"model": MODEL, "preset": "full", "parameters": {"clutch.H_1": 0.2, "clutch.H_2": 1.0},
            "t_end": 0.3, "member": 3, "outputs": _SIGNALS}
    here = run_cases([case, case], workers=0, progress=False)
    there = run_cases([case, case], workers=2, progress=False)[:1]      # a fresh worker process
    assert there[0]["pid"] != os.getpid() == here[0]["pid"]
    for r in here + there:
        assert r["ok"], r["error"]
    for name in ["t"] + _SIGNALS:
        a, b, c = here[0]["signals"][name], here[1]["signals"][name], there[0]["signals"][name]
        assert a.tobytes() == b.tobytes() == c.tobytes(), name
    assert here[0]["gi"] == here[1]["gi"] == there[0]["gi"]
    assert {k: here[0]["stats"][k] for k in ("steps", "n_rhs", "events")} == \
           {k: there[0]["stats"][k] for k in ("steps", "n_rhs", "events")}


# ---------------------------------------------------------------------------------------------
# No compiler
# ---------------------------------------------------------------------------------------------
def test_without_a_compiler_auto_falls_back_to_scipy_and_compiled_methods_say_how_to_get_one(
        sims, monkeypatch, tmp_path):
    from gearrattle.solver import compiled_methods, default_method
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setattr(compiled_methods, "_LOADED", {})       # nothing loaded in this process
    ss, sm = sims("stickslip"), sims("smooth")
    assert default_method(ss.system).startswith("scipy-")
    assert default_method(sm.system) in ("scipy-Radau", "scipy-BDF", "scipy-LSODA")   # a stiff one
    res = ss.solve(0.002)                                      # method="auto": the numeric path works
    assert res.ok and res.method.startswith("scipy-") and len(res.t) == 21
    for method in ("dopri5", "rodas4"):
        with pytest.raises(CompilerNotFoundError) as e:
            ss.solve(0.002, method=method)
        msg = str(e.value)
        assert "no-such-cc" in msg and "apt-get install gcc" in msg and "scipy" in msg
        assert "\n" not in msg
