"""Run-up analysis on sampled arrays: a waterfall (engine speed x frequency), order cuts, G.I. and
impact rate against speed.

The record is cut into Hann windows of ``window`` seconds overlapping by half; each window is one
row at its mid-time's engine speed.  The waterfall row is the window's amplitude spectrum (a sine of
amplitude a shows as a).  An order cut follows the crank angle theta_c(t) (the run-up's own, e.g.
w_c t + ramp t^2/2): the amplitude of order k in a window is 2 |sum w x e^(-i k theta_c)| / sum w,
exact for x = a cos(k theta_c + phi) whatever the speed does inside the window, so the tracked
frequency is k times the crank speed / 2 pi by construction.  SI in: s, rad, m/s^2 (or any unit of x).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..solver.solution import gear_index
from .rattle import impacts

#: the fewest samples per window
MIN_WINDOW_SAMPLES = 16


@dataclass
class RunupRows:
    """One row per window: mid-time [s], engine speed [rev/min], and per mesh the waterfall amplitudes
    (rows x frequencies, the unit of the signal), the order amplitudes (order -> per row), G.I. [1]
    and impact rate [1/s] (both flanks)."""
    t_mid: np.ndarray
    speed_rpm: np.ndarray
    frequencies_hz: np.ndarray
    waterfall: dict[str, np.ndarray]
    orders: dict[str, dict[float, np.ndarray]]
    gear_index: dict[str, np.ndarray]
    impact_rate: dict[str, np.ndarray]
    measured_rpm: np.ndarray | None = None

    def table(self) -> tuple[list[str], np.ndarray]:
        """Columns and values of runup.csv: t_mid_s, speed_rpm (the ramp's), the reference body's mean
        speed when measured, then per mesh its G.I., impact rate and order amplitudes."""
        cols, data = ["t_mid_s", "speed_rpm"], [self.t_mid, self.speed_rpm]
        if self.measured_rpm is not None:
            cols.append("reference_speed_rpm")
            data.append(self.measured_rpm)
        for m in self.waterfall:
            cols += [f"{m}.gear_index", f"{m}.impact_rate_per_s"]
            data += [self.gear_index.get(m, np.full_like(self.t_mid, np.nan)),
                     self.impact_rate.get(m, np.full_like(self.t_mid, np.nan))]
            for k, a in self.orders[m].items():
                cols.append(f"{m}.order_{k:g}_amplitude")
                data.append(a)
        return cols, np.column_stack(data)


def window_slices(n_samples: int, fs: float, window: float) -> list[slice]:
    """Windows of ``window`` seconds overlapping by half over ``n_samples`` samples at ``fs``."""
    n = int(round(window * fs))
    if n < MIN_WINDOW_SAMPLES or n > n_samples:
        raise ValueError(f"a window of {window:g} s holds {n} samples: need {MIN_WINDOW_SAMPLES} to {n_samples}")
    hop = max(n // 2, 1)
    return [slice(i, i + n) for i in range(0, n_samples - n + 1, hop)]


def order_amplitude(x, theta, order: float, weights=None) -> float:
    """Amplitude of ``order`` of x along the crank angle ``theta`` [rad] (Hann weights by default)."""
    x, theta = np.asarray(x, dtype=float), np.asarray(theta, dtype=float)
    w = np.hanning(x.size) if weights is None else weights
    return float(2.0 * abs(np.sum(w * x * np.exp(-1j * order * theta))) / np.sum(w))


def amplitude_spectrum(x, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """(frequencies [Hz], Hann-windowed amplitude spectrum, a sine of amplitude a at a bin shows as a)."""
    x = np.asarray(x, dtype=float)
    w = np.hanning(x.size)
    spec = 2.0 * np.abs(np.fft.rfft((x - x.mean()) * w)) / np.sum(w)
    return np.fft.rfftfreq(x.size, 1.0 / fs), spec


def analyse_runup(t, speed_rpm, theta, signals, *, window: float, orders=(2, 4, 6), meshes=None,
                  reference_acc=None, reference_speed=None) -> RunupRows:
    """Rows of :class:`RunupRows` for ``signals`` ({name: x(t)}, e.g. each mesh's relative acceleration)
    sampled at the uniform times ``t`` with the engine speed ``speed_rpm`` and the crank angle ``theta``
    at the same instants.  ``meshes`` ({name: (s, s_dot, b, rel_acc)}) and ``reference_acc`` add the
    G.I. and the impact rate of each window, ``reference_speed`` [rad/s] its mean speed."""
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        raise ValueError("a run-up record needs at least two samples")
    fs = 1.0 / float(t[1] - t[0])
    cuts = window_slices(t.size, fs, window)
    mid = np.array([t[c].mean() for c in cuts])
    speed = np.array([np.asarray(speed_rpm)[c].mean() for c in cuts])
    weights = np.hanning(cuts[0].stop - cuts[0].start)
    theta = np.asarray(theta, dtype=float)
    falls, cut_orders = {}, {}
    freqs = None
    for name, x in signals.items():
        x = np.asarray(x, dtype=float)
        rows = [amplitude_spectrum(x[c], fs) for c in cuts]
        freqs = rows[0][0]
        falls[name] = np.array([r[1] for r in rows])
        cut_orders[name] = {k: np.array([order_amplitude(x[c], theta[c], k, weights) for c in cuts]) for k in orders}
    gi, rate = {}, {}
    for name, (s, s_dot, b, rel_acc) in (meshes or {}).items():
        if reference_acc is not None:
            gi[name] = np.array([gear_index(np.asarray(rel_acc)[c], np.asarray(reference_acc)[c]) for c in cuts])
        rate[name] = np.array([_impact_rate(np.asarray(s)[c], np.asarray(s_dot)[c], b, fs) for c in cuts])
    measured = (None if reference_speed is None else
                np.array([np.asarray(reference_speed)[c].mean() * 30.0 / math.pi for c in cuts]))
    return RunupRows(mid, speed, freqs, falls, cut_orders, gi, rate, measured)


def _impact_rate(s, s_dot, b: float, fs: float) -> float:
    st = impacts(s, s_dot, b, fs=fs)
    return (st.drive.count + st.coast.count) / (len(s) / fs)


def crank_angle(t, w_from: float, ramp: float):
    """theta_c(t) = w_from t + ramp t^2 / 2 [rad] (the law's crank angle of a run-up)."""
    t = np.asarray(t, dtype=float)
    return w_from * t + 0.5 * ramp * t * t


def engine_speed_rpm(t, w_from: float, ramp: float):
    return (w_from + ramp * np.asarray(t, dtype=float)) * 30.0 / math.pi
