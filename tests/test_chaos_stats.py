"""tests/chaos_stats.py: the statistics that size the assertions on chaotic runs do what they say."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

import chaos_stats


def test_welch_is_scipys_unequal_variance_t_test():
    rng = np.random.default_rng(5)
    for na, nb, sb in ((8, 8, 1.0), (8, 24, 0.4), (32, 32, 3.0)):
        a, b = rng.normal(10.0, 1.0, na), rng.normal(10.5, sb, nb)
        d, se, df = chaos_stats.welch(a, b)
        ref = stats.ttest_ind(a, b, equal_var=False)
        assert d / se == pytest.approx(ref.statistic, rel=1e-12)
        assert 2 * stats.t.sf(abs(d / se), df) == pytest.approx(ref.pvalue, rel=1e-9)
        assert min(na, nb) - 1 <= df <= na + nb - 2


def test_t_bound_is_the_one_sided_quantile():
    assert chaos_stats.t_bound(1e-3, 7) == pytest.approx(4.785, abs=1e-3)      # the brief's t_7 reference
    assert chaos_stats.t_bound(1e-3, 1e6) == pytest.approx(3.090, abs=1e-3)    # the normal limit


@pytest.mark.parametrize("bias", [0.0, 0.02])
def test_agreement_fails_by_chance_no_more_often_than_stated(bias):
    """4000 pairs of 8-run ensembles with a true difference within the 2 % allowed, a stated
    probability of 5 % (large enough to count): at most that many fail; with the difference at
    the edge (2 %) one tail is at its bound, so about half of it does (the bound is not loose)."""
    rng = np.random.default_rng(11)
    a = rng.normal(10.0 * (1 + bias), 1.0, (4000, 8))
    b = rng.normal(10.0, 1.0, (4000, 8))
    fails = 0
    for x, y in zip(a, b):
        stat, bound, _ = chaos_stats.agreement(x, y, p_fail=0.05, comparisons=1)
        fails += stat > bound
    rate = fails / len(a)
    assert rate <= 0.05
    if bias:
        assert rate > 0.015


def test_agreement_sees_a_difference_beyond_the_allowance():
    rng = np.random.default_rng(2)
    a, b = rng.normal(11.0, 0.1, 8), rng.normal(10.0, 0.1, 8)      # 10 % apart, 1 % spread
    stat, bound, text = chaos_stats.agreement(a, b, p_fail=1e-3, comparisons=2)
    assert stat > bound and "excess over 2 %" in text
