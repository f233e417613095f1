"""Rattle analysis on sampled histories: PSD normalisation, gear index, impact counting, ensembles."""
import math

import numpy as np
import pytest

from gearrattle.analysis.plots import plot_impact_histogram, plot_psd, plot_time_history
from gearrattle.analysis.rattle import (
    ensemble_stats,
    gear_index,
    impacts,
    psd,
    rms,
)

FS = 10_000.0


# ------------------------------------------------------------------ PSD
@pytest.mark.parametrize("f0, dur", [(50.0, 1.0), (37.3, 4.0)])
def test_psd_of_a_sine_peaks_at_its_frequency_with_power_a2_over_2(f0, dur):
    a = 3.5e-5
    t = np.arange(int(dur * FS)) / FS
    x = a * np.sin(2 * math.pi * f0 * t + 0.4)
    f, p = psd(x, FS)
    df = f[1] - f[0]
    assert df == pytest.approx(1.0)  # default: one-second segments
    assert abs(f[np.argmax(p)] - f0) <= df / 2
    assert np.sum(p) * df == pytest.approx(a ** 2 / 2, rel=2e-3)
    # power sits at the line: +-3 Hz hold > 99 %
    near = np.abs(f - f0) <= 3.0
    assert np.sum(p[near]) / np.sum(p) > 0.99


def test_psd_detrend_choice_and_total_power_with_mean():
    t = np.arange(20000) / FS
    a, c = 2.0, 0.7
    x = c + a * np.cos(2 * math.pi * 25.0 * t)
    f, p = psd(x, FS)
    assert np.sum(p) * (f[1] - f[0]) == pytest.approx(a ** 2 / 2, rel=2e-3)  # mean removed
    f, p = psd(x, FS, detrend=False)
    assert np.sum(p) * (f[1] - f[0]) == pytest.approx(c ** 2 + a ** 2 / 2, rel=2e-3)


# ------------------------------------------------------------------ gear index
def test_gear_index_of_sines_is_the_amplitude_ratio():
    t = np.arange(10000) / FS
    fly = 120.0 * np.sin(2 * math.pi * 25.0 * t)
    rel = 840.0 * np.sin(2 * math.pi * 50.0 * t + 1.0) + 300.0 * np.sin(2 * math.pi * 150.0 * t)
    assert gear_index(rel, fly) == pytest.approx(math.hypot(840.0, 300.0) / 120.0, rel=1e-9)


def test_gear_index_includes_the_mean():
    t = np.arange(10000) / FS
    fly = 2.0 * np.sin(2 * math.pi * 25.0 * t)
    rel = np.full_like(t, -3.0)
    assert rms(rel) == pytest.approx(3.0)
    assert gear_index(rel, fly) == pytest.approx(3.0 / (2.0 / math.sqrt(2.0)), rel=1e-9)
    with pytest.raises(ValueError):
        gear_index(rel, np.zeros_like(t))
    with pytest.raises(ValueError):
        gear_index(rel[:-1], fly)


# ------------------------------------------------------------------ impacts
def _piecewise_linear(vertices, fs):
    """Sample s(t) through (t, s) vertices; s_dot is the slope of the segment holding each sample."""
    tv = np.array([v[0] for v in vertices])
    sv = np.array([v[1] for v in vertices])
    t = np.arange(int(np.floor(tv[-1] * fs)) + 1) / fs
    s = np.interp(t, tv, sv)
    seg = np.clip(np.searchsorted(tv, t, side="right") - 1, 0, len(tv) - 2)
    sd = (sv[seg + 1] - sv[seg]) / (tv[seg + 1] - tv[seg])
    return t, s, sd


def test_impact_counting_is_exact_on_a_constructed_signal():
    b = 40e-6
    pen = 30e-6  # penetration beyond a flank at each turning point
    rng = np.random.default_rng(7)
    # turning points: D = beyond drive flank, C = beyond coast flank, g = inside the gap
    pattern = "DCDgDCgDDDgDCCgD" * 3  # includes gap bounces and repeated flanks
    level = {"D": -b - pen, "C": b + pen}
    tv, sv = [0.0], [0.0]
    for ch in pattern:
        s_next = level.get(ch, None)
        if s_next is None or s_next == sv[-1]:  # a bounce back into the gap, then on
            tv.append(tv[-1] + abs(sv[-1]) / rng.uniform(0.02, 0.12))
            sv.append(rng.uniform(-0.5 * b, 0.5 * b))
            if s_next is None:
                continue
        tv.append(tv[-1] + abs(s_next - sv[-1]) / rng.uniform(0.02, 0.12))  # 20..120 mm/s
        sv.append(s_next)
    tv.append(tv[-1] + 2e-3)
    sv.append(0.0)
    # expected crossings, analytically from the vertices
    exp = {"drive": [], "coast": []}
    for (ta, sa), (tb, sb) in zip(zip(tv, sv), zip(tv[1:], sv[1:])):
        slope = (sb - sa) / (tb - ta)
        if sa > -b >= sb:
            exp["drive"].append((ta + (-b - sa) / slope, -slope))
        if sa < b <= sb:
            exp["coast"].append((ta + (b - sa) / slope, slope))
    t, s, sd = _piecewise_linear(list(zip(tv, sv)), FS)
    m_eq = 0.85
    res = impacts(s, sd, b, fs=FS, m_eq=m_eq)
    duration = (len(s) - 1) / FS
    assert res.duration == pytest.approx(duration)
    for name, fl in (("drive", res.drive), ("coast", res.coast)):
        te = np.array([e[0] for e in exp[name]])
        ve = np.array([e[1] for e in exp[name]])
        assert fl.count == len(exp[name]) > 10
        assert np.allclose(fl.times, te, rtol=0, atol=1e-12)
        assert np.allclose(fl.velocities, ve, rtol=1e-9, atol=0)
        assert np.all(fl.velocities > 0)
        assert fl.rate == pytest.approx(len(te) / duration)
        assert np.allclose(fl.energies, 0.5 * m_eq * ve ** 2, rtol=1e-9)
        assert fl.power == pytest.approx(np.sum(0.5 * m_eq * ve ** 2) / duration, rel=1e-9)
    assert res.drive.count != res.coast.count  # the pattern is asymmetric
    assert res.count == len(exp["drive"]) + len(exp["coast"])
    assert res.rattle_power == pytest.approx(res.drive.power + res.coast.power)
    # no mass, no energies
    res0 = impacts(s, sd, b, fs=FS)
    assert res0.drive.energies is None and res0.rattle_power is None
    assert res0.drive.count == res.drive.count


def test_impacts_edge_cases_samples_on_the_flank_and_start_in_contact():
    b = 1.0
    # starts in drive contact (no entry), leaves, lands exactly on -b (one entry), stays, leaves,
    # re-enters through -b between samples, then the coast flank is reached exactly at a sample
    s = np.array([-1.5, -1.2, -0.5, -1.0, -1.3, -1.0, -0.2, -1.4, 0.0, 1.0, 1.0, 0.0])
    sd = np.arange(s.size, dtype=float)  # distinct values to check the interpolation
    res = impacts(s, sd, b, fs=2.0, t0=10.0)
    assert res.drive.count == 2 and res.coast.count == 1
    # entry 1 at sample 3 exactly; entry 2 between samples 6 and 7 at fraction 0.8/1.2
    alpha = 0.8 / 1.2
    assert np.allclose(res.drive.times, [10.0 + 3 / 2.0, 10.0 + (6 + alpha) / 2.0])
    assert np.allclose(res.drive.velocities, [-3.0, -(6 + alpha)])  # -ds/dt, signs kept
    assert np.allclose(res.coast.times, [10.0 + 9 / 2.0])
    assert np.allclose(res.coast.velocities, [9.0])
    assert res.duration == pytest.approx(5.5)
    with pytest.raises(ValueError):
        impacts(s, sd[:-1], b, fs=2.0)
    with pytest.raises(ValueError):
        impacts(s, sd, 0.0, fs=2.0)


# ------------------------------------------------------------------ ensembles
def test_ensemble_stats_standard_error():
    vals = [2.91, 3.07, 2.85, 3.12, 2.98, 3.02, 2.88, 3.20]
    st = ensemble_stats(vals)
    n = len(vals)
    mean = sum(vals) / n
    var = sum((v - mean) ** 2 for v in vals) / (n - 1)
    assert st.n == n
    assert st.mean == pytest.approx(mean, rel=1e-14)
    assert st.std == pytest.approx(math.sqrt(var), rel=1e-12)
    assert st.sem == pytest.approx(math.sqrt(var / n), rel=1e-12)
    m, sd, se, k = st  # unpacks as (mean, std, sem, n)
    assert (m, k) == (st.mean, n)
    one = ensemble_stats([4.2])
    assert one.mean == 4.2 and math.isnan(one.std) and math.isnan(one.sem)


# ------------------------------------------------------------------ figures
def test_plots_write_pngs(tmp_path):
    t = np.arange(5000) / FS
    s = 50e-6 * np.sin(2 * math.pi * 25.0 * t)
    sd = np.gradient(s, t)
    b = 40e-6
    plot_time_history(t, s, b, tmp_path / "s.png", "s(t)")
    f, p = psd(s, FS)
    plot_psd(f, p, tmp_path / "psd.png", "PSD")
    plot_impact_histogram(impacts(s, sd, b, fs=FS), tmp_path / "hist.png", "impacts")
    for name in ("s.png", "psd.png", "hist.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5_000
