"""models/msl/*.toml against the Modelica Association's regression reference results
(tests/data/msl/README.md: MAP-LIB_ReferenceResults, Dymola 2020x, DASSL at tolerance 1e-6, MSL
4.0.0-beta.2; the files keep the event rows and a subset of the 0.5 ms rows).

Trajectories.  DASSL holds the local error of each variable to about 1e-6 of its size; over the
steps of a run and through its events the global error grows to a few tens of that.  We compare at
the reference's rows with a tolerance K * 1e-6 * (range of the variable in the reference), K set
with a margin over what was measured (our runs at rtol 1e-10; rtol 1e-6 changes nothing visible):

  example           K      measured max |ours - reference|
  First            1000    inertia3.w 2.1e-4 rad/s (4.1e-4 of its range), damper.w_rel 3.5e-5 rad/s,
                   (100    inertia3.phi 2.9e-6 rad, damper.phi_rel 7.1e-7 rad
                   angles)
  Friction           50    clutch.w_rel 2.4e-4, inertia3.w 1.6e-4, spring.w_rel 1.8e-4 rad/s (of ~100);
                           clutch.phi_rel 1.5e-4 rad (of 47), spring.phi_rel 5.3e-6 rad
  Backlash           50    springDamper.w_rel 9.7e-4 rad/s, .phi_rel 1.7e-5 rad (1.1e-5 of the ranges);
                           elastoBacklash up to its first impact (0.038 s): 1.2e-4 rad/s, 5.8e-7 rad
  LossyGearDemo1     10    Inertia2.w 2.0e-8 rad/s, Inertia2.phi 3.6e-9 rad (1e-6, 3e-6 of the ranges)

First's error is the reference's own: our run agrees with an independent scipy integration to 1e-6
of the range (tests/test_msl_examples.py), and the difference to Dymola grows linearly in time
(4e-5 rad/s at 0.2 s, 2.1e-4 at 1 s) - the phase drift of DASSL on the undamped 16 Hz load mode.

CoupledClutches, the third tool: the tolerance is that of tests/test_msl_coupled_clutches.py, 4 D
with D = 5.1e-5 rad/s the disagreement of SystemModeler 5 and MapleSim 2019.  Dymola ran MSL 4,
whose example has sin2.phase = pi/2 (the other two tools: 1.57, as the model file says); with pi/2
we differ from Dymola by 5.8e-5 rad/s at most (J1.w, at clutch2's lock-up), about D, as the other
tools do (9e-6 and 5.3e-5).  With 1.57 we differ by 4.7e-3 rad/s (clutch1.w_rel; 91 D): the phase,
not the tools.

Backlash: elastoBacklash (Modelica's ElastoBacklash law, tau_c + min(tau_c, tau_d), continuous at
contact) follows the reference's over the whole file: 7.2e-4 rad/s and 1.1e-5 rad at most (6e-6 and
4e-6 of the ranges, as springDamper's 9.7e-4 rad/s).  (Until this comparison the repository's
ElastoBacklash had ElastoBacklash2's law, max(tau_c + tau_d, 0): it agreed only until the first
impact with speed, 0.038 s, and was 0.078 rad and 4.4 rad/s off by 0.37 s.)  MSL 4's example has a
third oscillator on an ElastoBacklash2 (columns not in the file, but its events are rows of it):
every contact and release instant of our elastoBacklash2 is one of the reference's event rows.

Event instants (lock-up, breakaway, stuck/rolling, contact): ours from a 100 kHz run (to 1e-5 s),
the reference's from its event rows; required within 1 ms, measured <= 1.2e-5 s everywhere (the
sampling; LossyGearDemo1 7e-6, Friction 1.0e-5 and 6e-6, CoupledClutches 1.2e-5, 9e-6, 4e-7 s)
(elastoBacklash's contacts after its first impact excepted, see above).  Modelica's mode 2 ("free",
no normal force) has no counterpart here (a clutch without normal force slips), so only the changes
into and out of the stuck mode with a normal force on are compared.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import gearrattle

HERE = Path(__file__).resolve().parent
DATA = HERE / "data" / "msl"
MSL = HERE.parent / "models" / "msl"
TOL = 1e-6                      # the reference's DASSL tolerance (creation.txt)
EVENT_ATOL = 1e-3               # s


def reference(example):
    path = DATA / f"{example}_MAP-LIB.csv"
    names = [n.strip('"') for n in path.read_text().splitlines()[0].split(",")]
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {n: data[:, k] for k, n in enumerate(names)}


def run(model, t_end, t, **parameters):
    sim = gearrattle.Simulation(MSL / model, parameters=parameters or None)
    return sim.solve(t_end=t_end, t_out=np.unique(t), rtol=1e-10)


def worst(res, ref, name, mask=None):
    """max |ours - reference| of one variable at the reference's rows (within mask), and its range."""
    t = ref["time"] if mask is None else ref["time"][mask]
    y = ref[name] if mask is None else ref[name][mask]
    return np.abs(np.interp(t, res.t, res[name]) - y).max(), np.ptp(ref[name])


def assert_follows(res, ref, names, k, mask=None):
    for name in names:
        err, span = worst(res, ref, name, mask)
        assert err < k * TOL * span, f"{name}: {err:.3g} from the reference, allowed {k * TOL * span:.3g}"


def stuck_changes(t, mode, active=None):
    """(instant, new mode) where a mode history enters or leaves 0 (stuck): the first row in the new
    mode; with active (bool per row), only where it holds before and after."""
    change = np.nonzero(np.diff(mode) != 0)[0]
    out = []
    for i in change:
        if (mode[i] == 0) != (mode[i + 1] == 0) and (active is None or (active[i] and active[i + 1])):
            out.append((t[i + 1], int(mode[i + 1])))
    return out


def assert_same_events(ours, theirs, what):
    assert len(ours) == len(theirs) and len(ours) >= 1, (what, ours, theirs)
    for (t1, m1), (t2, m2) in zip(ours, theirs):
        assert m1 == m2 and abs(t1 - t2) < EVENT_ATOL, (what, ours, theirs)


def fine(model, t_end, **parameters):
    return gearrattle.Simulation(MSL / model, parameters=parameters or None).solve(t_end=t_end, sample_rate=1e5)


# ----------------------------------------------------------------------------------------------
def test_first_follows_dymola():
    ref = reference("First")
    res = run("first.toml", 1.0, ref["time"])
    assert_follows(res, ref, ("inertia3.w", "damper.w_rel"), 1000)
    assert_follows(res, ref, ("inertia3.phi", "damper.phi_rel"), 100)
    # the difference is a drift that grows with time (the reference's phase error), small at the start
    early = ref["time"] < 0.2
    err_early, span = worst(res, ref, "inertia3.w", early)
    err_all, _ = worst(res, ref, "inertia3.w")
    assert err_early < 0.4 * err_all


def test_lossy_gear_demo1_follows_dymola_and_sticks_when_it_does():
    ref = reference("LossyGearDemo1")
    res = run("lossy_gear_demo1.toml", 0.5, ref["time"])
    assert_follows(res, ref, ("Inertia2.w", "Inertia2.phi"), 10)
    f = fine("lossy_gear_demo1.toml", 0.5)
    late = ref["time"] > 1e-3              # Dymola starts stuck and rolls backward after 5e-11 s; we start rolling
    ours = stuck_changes(f.t, f.mode[:, 0])
    theirs = stuck_changes(ref["time"][late], ref["gear.mode"][late])
    assert_same_events(ours, theirs, "gear")
    assert [m for _, m in ours] == [0, 1, 0, -1]       # stuck, rolling forward, stuck, rolling backward
    # stuck: exactly at rest here; Dymola holds 5e-11 rad/s (its nominal-scaled tolerance)
    stuck = f.mode[:, 0] == 0
    assert np.all(f["Inertia2.w"][stuck] == 0.0)


def test_friction_follows_dymola_with_its_lock_ups_and_breakaways():
    ref = reference("Friction")
    res = run("friction.toml", 1.7, ref["time"])
    assert_follows(res, ref, ("clutch.w_rel", "inertia3.w", "spring.w_rel", "clutch.phi_rel", "spring.phi_rel"), 50)
    f = fine("friction.toml", 1.7)
    for k, name in enumerate(("clutch", "brake")):
        ours = stuck_changes(f.t, f.mode[:, k], f[f"{name}.fn"] > 0)
        theirs = stuck_changes(ref["time"], ref[f"{name}.mode"], ref[f"{name}.mode"] != 2)
        assert_same_events(ours, theirs, name)
    assert len(stuck_changes(f.t, f.mode[:, 0])) == 5      # the clutch locks three times and breaks away twice


CLUTCHES = ("clutch1", "clutch2", "clutch3")


def tools_disagreement():
    """D: SystemModeler 5 against MapleSim 2019 on the common grid (tests/test_msl_coupled_clutches.py)."""
    a, b = (np.loadtxt(DATA / f"{tool}_CoupledClutches_ref.csv", delimiter=",", skiprows=1)
            for tool in ("systemmodeler5", "maplesim2019"))
    grid = np.unique(b[:, 0])
    return max(np.abs(np.interp(grid, a[:, 0], a[:, k]) - np.interp(grid, b[:, 0], b[:, k])).max() for k in (1, 2, 3, 4))


def coupled_clutches_error(phase):
    ref = reference("CoupledClutches")
    res = run("coupled_clutches.toml", 1.5, ref["time"], **{"sin2.phase": phase})
    return max(worst(res, ref, n)[0] for n in ("J1.w", "clutch1.w_rel", "clutch2.w_rel", "clutch3.w_rel"))


def test_coupled_clutches_follow_dymola_as_closely_as_the_other_two_tools():
    d = tools_disagreement()
    assert 1e-5 < d < 1e-4
    assert coupled_clutches_error(np.pi / 2) < 4 * d            # observed 5.8e-5 rad/s, 1.1 D


def test_dymola_ran_the_msl4_example_value_of_sin2_phase():
    """With the model file's 1.57 (the other tools' value) Dymola's speeds are 91 D away: the phase."""
    assert coupled_clutches_error(1.57) > 20 * tools_disagreement()


def test_coupled_clutches_lock_up_and_break_away_when_dymola_does():
    ref = reference("CoupledClutches")
    f = fine("coupled_clutches.toml", 1.5, **{"sin2.phase": np.pi / 2})
    for k, c in enumerate(CLUTCHES):
        ours = stuck_changes(f.t, f.mode[:, k], f[f"{c}.fn"] > 0)
        theirs = stuck_changes(ref["time"], ref[f"{c}.mode"], ref[f"{c}.mode"] != 2)
        assert_same_events(ours, theirs, c)


# ----------------------------------------------------------------------------------------------
HALF = np.pi / 8                   # b/2 = 22.5 deg
FIRST_IMPACT = 0.0381              # s: elastoBacklash hits its flank with speed (the laws part here)


def crossings(t, y, where=None):
    """Instants where y changes sign (linear interpolation between the samples), optionally only
    between two samples that both satisfy where."""
    both = np.ones(len(y) - 1, bool) if where is None else where[:-1] & where[1:]
    i = np.nonzero((np.sign(y[:-1]) * np.sign(y[1:]) < 0) & both)[0]
    return t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i])


def backlash_events(res, name="elastoBacklash2"):
    """Contact instants of a backlash element: a flank reached or left (|phi_rel| = b/2), and the damper
    cut in contact (c (phi_rel -+ b/2) + d w_rel = 0)."""
    phi, w = res[f"{name}.phi_rel"], res[f"{name}.w_rel"]
    flanks = np.concatenate([crossings(res.t, phi - HALF), crossings(res.t, phi + HALF)])
    push_b, push_a = 20e3 * (phi - HALF) + 50 * w, 20e3 * (phi + HALF) + 50 * w
    cuts = np.concatenate([crossings(res.t, push_b, phi > HALF), crossings(res.t, push_a, phi < -HALF)])
    return np.sort(flanks), np.sort(cuts)


@pytest.fixture(scope="module")
def backlash():
    ref = reference("Backlash")
    return ref, run("backlash.toml", 0.38, ref["time"]), fine("backlash.toml", 0.38)


def test_backlash_spring_damper_follows_dymola(backlash):
    ref, res, _ = backlash
    assert_follows(res, ref, ("springDamper.w_rel", "springDamper.phi_rel"), 50)


def test_backlash_elasto_backlash_follows_dymola_until_its_first_impact(backlash):
    ref, res, f = backlash
    before = ref["time"] <= FIRST_IMPACT
    assert_follows(res, ref, ("elastoBacklash.w_rel", "elastoBacklash.phi_rel"), 50, before)
    flanks, _ = backlash_events(f)
    theirs = np.unique(ref["time"][np.abs(np.abs(ref["elastoBacklash.phi_rel"]) - HALF) < 1e-8])
    np.testing.assert_allclose(flanks[:2], theirs[:2], atol=1e-5)      # observed 3e-8 s


def test_backlash_elasto_backlash_follows_dymola_after_impacts(backlash):
    ref, res, _ = backlash
    assert_follows(res, ref, ("elastoBacklash.w_rel", "elastoBacklash.phi_rel"), 50, ref["time"] > FIRST_IMPACT)


def test_backlash_contacts_are_the_reference_elasto_backlash2_events(backlash):
    """MSL 4's example also swings an inertia on an ElastoBacklash2: its
    contacts and releases are event rows of the reference (rows whose time repeats), and ours fall on them."""
    ref, _, f = backlash
    t = ref["time"]
    event_rows = np.unique(t[1:][np.diff(t) == 0])
    flanks, cuts = backlash_events(f)
    ours = np.concatenate([flanks, cuts])
    assert len(flanks) == 11 and len(cuts) == 6                 # 0 .. 0.38 s
    gap = np.abs(ours[:, None] - event_rows[None, :]).min(axis=1)
    assert gap.max() < 1e-5, gap                                # observed 1e-7 s
