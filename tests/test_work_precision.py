"""The error metric of benchmarks/bench_work_precision.py against a hand computation."""
import importlib.util
import math
from pathlib import Path

import pytest

from gearrattle.analysis.rattle import ensemble_stats

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_work_precision.py"


@pytest.fixture(scope="module")
def wp():
    spec = importlib.util.spec_from_file_location("bench_work_precision", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_gi_error_by_hand(wp):
    ens = ensemble_stats([10.0, 12.0])          # mean 11, std sqrt(2), sem 1
    ref = ensemble_stats([9.0, 10.0, 11.0, 10.0])   # mean 10, std sqrt(2/3), sem sqrt(2/3)/2
    se, pct = wp.gi_error(ens, ref)
    assert se == pytest.approx(1.0 / math.sqrt(1.0 + 2.0 / 3.0 / 4.0))
    assert pct == pytest.approx(10.0)
    # symmetric in the sign of the difference
    below = ensemble_stats([8.0, 10.0])
    assert wp.gi_error(below, ref) == pytest.approx((se, pct))


def test_worst_error_takes_each_maximum_over_meshes(wp):
    ref = {"m1": ensemble_stats([10.0, 10.0, 10.0, 10.0]), "m2": ensemble_stats([1.0, 3.0])}
    ens = {"m1": ensemble_stats([10.0, 12.0]), "m2": ensemble_stats([2.0, 2.2])}
    se, pct = wp.worst_error(ens, ref)
    # m1: d = 1, se = 1 -> 1 SE, 10 %; m2: d = 0.1, se = hypot(0.1, 1) -> ~0.0995 SE, 5 %
    assert se == pytest.approx(1.0)
    assert pct == pytest.approx(10.0)


def test_failure_kinds(wp):
    assert wp.failure_kind("m: solve failed at t = 1 s (wall-time budget of 15 s exceeded); ...") == "over budget"
    # the solver's stiffness stop names the step budget too: it is still a stiff stop
    stiff = ("m: solve failed at t = 9.3e-06 s (stiff: DOPRI5 is held at h=4.26e-09 by stability and the step "
             "budget cannot reach the end (t=9.3e-06)); the problem is stiff: use method='rodas4'")
    assert wp.failure_kind(stiff) == "stiff stop"
    assert wp.failure_kind("m: something else").startswith("failed: ")


def test_members_are_the_ensemble_starts(wp):
    ms = wp.members({"model": "paper_idle"}, range(3))
    assert [m["member"] for m in ms] == [0, 1, 2]
    assert all(m["perturbation"] == 1e-9 and m["seed"] == 0 for m in ms)


def test_noise_floor_by_hand(wp):
    ref = {"m1": ensemble_stats([9.0, 11.0]), "m2": ensemble_stats([1.0, 1.0])}   # m1: mean 10, std sqrt(2)
    # sqrt(2) * sqrt(1/4 + 1/2) / 10 * 100
    assert wp.noise_floor_pct(ref, 4) == pytest.approx(100.0 * math.sqrt(2.0) * math.sqrt(0.75) / 10.0)
