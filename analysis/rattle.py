"""Rattle measures on sampled time histories (the paper samples at 10 kHz over 1 s).

* :func:`gear_index` -- the paper's G.I. = rms(relative acceleration) / rms(flywheel acceleration).
* :func:`psd` -- one-sided power spectral density (Welch), normalised so that integrating over
  frequency gives the mean-square value (a sine of amplitude A gives A^2/2).
* :func:`impacts` -- contact entries on each flank of a backlash gap, approach speeds, counts,
  rates, impact energies and the rattle power.
* :func:`stuck_fraction` -- the share of samples in which a friction element sticks (slip speed
  below 1e-3 rad/s), a measure that does not depend on how the element's modes are represented.
* :func:`ensemble_stats` -- mean, standard deviation and standard error of a set of runs (the
  motion is chaotic: compare ensemble means, not single runs).

Their figures are in :mod:`gearrattle.analysis.plots`.

Only numpy and scipy.  SI units: s, m, m/s, rad/s^2, J, W.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..solver.solution import _as_1d, gear_index, rms  # noqa: F401  (the G.I. metric, re-exported)

__all__ = [
    "rms",
    "gear_index",
    "psd",
    "FlankImpacts",
    "ImpactStats",
    "impacts",
    "EnsembleStats",
    "ensemble_stats",
    "STUCK_SPEED",
    "stuck_fraction",
]

#: slip speed below which a friction element counts as stuck [rad/s] (a stick/slip mode holds it at
#: 0; the smoothed law within ~1/sigma = 1e-6 rad/s): far below the slip of a slipping clutch
STUCK_SPEED = 1e-3


def psd(x, fs: float, *, nperseg: int | None = None, window: str = "hann",
        detrend: str | bool = "constant"):
    """One-sided power spectral density ``(f, Pxx)`` by Welch's method (scipy.signal.welch).

    Normalisation: ``scaling="density"``, so ``Pxx`` is in (unit of x)^2/Hz and
    ``sum(Pxx) * (f[1] - f[0])`` is the mean-square value of the (detrended) signal: a sine of
    amplitude A gives total power A^2/2, whatever the window (its power gain is divided out).

    ``nperseg`` defaults to one second of data (``round(fs)`` samples, 1 Hz resolution) or the
    whole record if shorter; segments overlap by half.  ``detrend="constant"`` removes each
    segment's mean (the rest position inside the backlash is of no interest in a spectrum);
    pass ``False`` to keep it.
    """
    a = _as_1d(x, "signal")
    if not (math.isfinite(fs) and fs > 0.0):
        raise ValueError(f"fs must be > 0, got {fs!r}")
    if nperseg is None:
        nperseg = min(a.size, max(8, int(round(fs))))
    nperseg = int(min(nperseg, a.size))
    from scipy import signal as _signal   # here: the G.I. of a run needs no scipy
    return _signal.welch(a, fs=fs, window=window, nperseg=nperseg, noverlap=nperseg // 2,
                         detrend=detrend, return_onesided=True, scaling="density")


# --------------------------------------------------------------------------------------------
# Impacts
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FlankImpacts:
    """Contact entries on one flank.

    ``times`` (s) and ``velocities`` (approach speed, m/s, positive toward the flank: -ds/dt on
    the drive flank, +ds/dt on the coast flank) per impact; ``energies`` = 1/2 m_eq v^2 (J) per
    impact, or None without ``m_eq``.  ``rate`` in impacts/s, ``power`` in J/s (W) or None.
    """

    times: np.ndarray
    velocities: np.ndarray
    energies: np.ndarray | None
    count: int
    rate: float
    power: float | None


@dataclass(frozen=True)
class ImpactStats:
    """Impacts on the drive flank (s = -b) and the coast flank (s = +b) over ``duration`` s."""

    drive: FlankImpacts
    coast: FlankImpacts
    duration: float

    @property
    def count(self) -> int:
        """Impacts on both flanks."""
        return self.drive.count + self.coast.count

    @property
    def rate(self) -> float:
        """Impacts per second on both flanks."""
        return self.count / self.duration

    @property
    def rattle_power(self) -> float | None:
        """Impact energy per second on both flanks, W (None without ``m_eq``)."""
        if self.drive.power is None:
            return None
        return self.drive.power + self.coast.power


def _entries(outside_before: np.ndarray, dist: np.ndarray, v: np.ndarray, sign: float, fs, t0,
             m_eq, duration) -> FlankImpacts:
    """Crossings k -> k+1 flagged in ``outside_before``; dist = signed distance to the flank."""
    k = np.flatnonzero(outside_before)
    d0, d1 = dist[k], dist[k + 1]
    alpha = d0 / (d0 - d1)  # fraction of the sample interval at which the flank is reached
    vel = sign * (v[k] + alpha * (v[k + 1] - v[k]))
    times = t0 + (k + alpha) / fs
    energies = None if m_eq is None else 0.5 * m_eq * vel ** 2
    power = None if energies is None else float(np.sum(energies)) / duration
    return FlankImpacts(times=times, velocities=vel, energies=energies, count=int(k.size),
                        rate=k.size / duration, power=power)


def impacts(s, s_dot, b: float, *, fs: float, m_eq: float | None = None, t0: float = 0.0) -> ImpactStats:
    """Detect tooth impacts in a sampled line-of-action displacement.

    ``s`` (m) is the relative displacement along the line of action with the free gap
    ``|s| < b`` (``b`` = half the backlash); ``s_dot`` (m/s) its rate at the same samples taken
    at ``fs`` Hz from ``t0``.  A *drive-flank* impact is an entry into ``s <= -b`` from above
    (``s[k] > -b >= s[k+1]``), a *coast-flank* impact an entry into ``s >= +b`` from below
    (``s[k] < b <= s[k+1]``).  The instant and the approach velocity are interpolated linearly
    between the two samples at the crossing.  A record that starts in contact has no entry
    until it leaves and returns; two crossings within one sample interval are not resolved.

    Rates and powers are per ``duration = (len(s) - 1)/fs``, the time spanned by the samples.
    With ``m_eq`` (kg, equivalent mass of the pair along the line of action, e.g.
    ``1/(r_P^2/I_P + r_S^2/I_S)``) each impact carries the energy 1/2 m_eq v^2 and the flank
    its rattle power (energy per second).
    """
    x = _as_1d(s, "s")
    v = _as_1d(s_dot, "s_dot")
    if x.shape != v.shape:
        raise ValueError(f"s and s_dot differ in length ({x.size} vs {v.size})")
    if x.size < 2:
        raise ValueError("need at least two samples")
    if not (math.isfinite(b) and b > 0.0):
        raise ValueError(f"b must be > 0, got {b!r}")
    if not (math.isfinite(fs) and fs > 0.0):
        raise ValueError(f"fs must be > 0, got {fs!r}")
    if m_eq is not None and not (math.isfinite(m_eq) and m_eq > 0.0):
        raise ValueError(f"m_eq must be > 0, got {m_eq!r}")
    duration = (x.size - 1) / fs
    d_drive = x + b  # > 0 in the gap side, <= 0 in drive contact
    d_coast = x - b  # < 0 in the gap side, >= 0 in coast contact
    drive = _entries((d_drive[:-1] > 0.0) & (d_drive[1:] <= 0.0), d_drive, v, -1.0, fs, t0, m_eq, duration)
    coast = _entries((d_coast[:-1] < 0.0) & (d_coast[1:] >= 0.0), d_coast, v, +1.0, fs, t0, m_eq, duration)
    return ImpactStats(drive=drive, coast=coast, duration=duration)


# --------------------------------------------------------------------------------------------
# Ensembles
# --------------------------------------------------------------------------------------------
class EnsembleStats(NamedTuple):
    """Mean, sample standard deviation (ddof=1), standard error std/sqrt(n), and n."""

    mean: float
    std: float
    sem: float
    n: int


def stuck_fraction(slip_speed, threshold: float = STUCK_SPEED) -> float:
    """Share of the samples of a slip speed [rad/s] whose magnitude is below ``threshold``."""
    v = _as_1d(slip_speed, "slip_speed")
    if not (math.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold = {threshold!r}: must be a positive speed [rad/s]")
    return float(np.mean(np.abs(v) < threshold))


def ensemble_stats(values) -> EnsembleStats:
    """Statistics of one scalar over an ensemble of runs (e.g. the G.I. of 8 runs).

    ``std`` uses ddof=1 and ``sem = std / sqrt(n)``; with a single value both are NaN.
    """
    a = _as_1d(np.ravel(np.asarray(values, dtype=float)), "values")
    n = int(a.size)
    mean = float(np.mean(a))
    if n < 2:
        return EnsembleStats(mean, math.nan, math.nan, n)
    std = float(np.std(a, ddof=1))
    return EnsembleStats(mean, std, std / math.sqrt(n), n)
