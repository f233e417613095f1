"""Engine excitation: slider-crank torque of a four-stroke, four-cylinder engine (a source model).

Not a component: :meth:`gearrattle.components.HarmonicTorque.from_engine_cycle` (``from =
"engine_cycle"`` in a model file) turns an :class:`EngineCycle` into the orders of a torque source.

The seed paper drove the flywheel with a torque derived from a measured pressure cycle of a
1.9 L four-cylinder diesel at 750 rev/min idle.  That trace is not available, so this module
builds the standard substitute and also accepts a measured trace in its place:

* :class:`CrankGeometry` -- slider-crank kinematics of one cylinder (exact, no series in lambda),
  its swept volume, the gas torque ``p_gauge * A * dx/dtheta`` and the reciprocating inertia
  torque at constant crank speed.
* :class:`DieselCycle` -- a synthetic in-cylinder pressure: polytropic compression and expansion
  with a Wiebe heat release, smooth blow-down and gas exchange.
* :class:`PressureTrace` -- absolute pressure over the 720 deg cycle of one cylinder, either
  synthesised or loaded from CSV with :func:`load_pressure_csv`
  (:mod:`gearrattle.components.source_pressure_trace`, re-exported here).
* :class:`EngineCycle` -- four cylinders, firing order 1-3-4-2, total torque over crank angle,
  its order spectrum and the coefficient dict for a Fourier-series torque source.

Angles
    ``theta`` is the crank angle in rad of the crankshaft, zero at the firing TDC of cylinder 1.
    A cylinder's *local* angle is ``theta - phase``, zero at its own firing TDC; the cycle runs
    over 0..4*pi (720 deg): expansion 0-180 deg, exhaust 180-360, intake 360-540,
    compression 540-720.

Fourier convention (used by :meth:`EngineCycle.harmonic_coefficients`)
    ``T(theta) = mean + sum_k A_k * cos(k * theta + phi_k)``, ``k`` the order (multiples of 0.5,
    i.e. harmonics of the 720 deg cycle), ``A_k >= 0`` in N*m, ``phi_k`` in rad.  At constant
    speed ``theta = omega * t`` (omega = 2*pi*rpm/60), so order ``k`` is at ``k * rpm / 60`` Hz:
    order 2 at 750 rev/min is the 25 Hz firing frequency.

Only numpy and scipy are needed; the figure is :func:`gearrattle.analysis.plots.plot_harmonics`.
SI units inside.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import cumulative_simpson

from .errors import UserError
from .source_pressure_trace import (CYCLE_DEG, PressureTrace, PressureTraceError, load_pressure_csv,
                                    write_pressure_csv)

__all__ = [
    "CrankGeometry",
    "DieselCycle",
    "PressureTrace",
    "PressureTraceError",
    "load_pressure_csv",
    "write_pressure_csv",
    "OrderSpectrum",
    "EngineCycle",
    "fourier_torque",
    "FIRING_ORDER",
]

CYCLE_RAD = 4.0 * math.pi
#: Firing order of the four-cylinder engine; cylinder ``FIRING_ORDER[j]`` fires at ``j*180`` deg.
FIRING_ORDER = (1, 3, 4, 2)


# --------------------------------------------------------------------------------------------
# Slider-crank kinematics
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CrankGeometry:
    """Slider-crank of one cylinder (in-line, no pin offset).

    Defaults fit a 1.9 L four-cylinder diesel (4 x 82 mm bore x 90.4 mm stroke = 1.910 L).

    Piston position measured from TDC, ``r = S/2``, ``lambda = r/l``::

        x(theta)     = r(1 - cos theta) + l(1 - sqrt(1 - lambda^2 sin^2 theta))
        dx/dtheta    = r [sin theta + lambda sin 2theta / (2 sqrt(1 - lambda^2 sin^2 theta))]
        d2x/dtheta2  = r [cos theta + lambda (cos 2theta / W + lambda^2 sin^2 2theta / (4 W^3))],
                       W = sqrt(1 - lambda^2 sin^2 theta)
    """

    bore_m: float = 0.082
    """Cylinder bore B, m."""
    stroke_m: float = 0.0904
    """Piston stroke S = 2r, m."""
    conrod_m: float = 0.144
    """Connecting-rod length l (centre to centre), m."""
    compression_ratio: float = 19.0
    """Geometric compression ratio (V_d + V_c)/V_c, dimensionless."""
    reciprocating_mass_kg: float = 0.6
    """Reciprocating mass per cylinder (piston, rings, pin, small-end share of the rod), kg."""

    def __post_init__(self):
        for name in ("bore_m", "stroke_m", "conrod_m", "reciprocating_mass_kg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise UserError(f"CrankGeometry.{name} must be finite and > 0, got {v!r}")
        if not self.conrod_m > 0.5 * self.stroke_m:
            raise UserError("CrankGeometry: conrod_m must exceed the crank radius stroke_m/2")
        if not (math.isfinite(self.compression_ratio) and self.compression_ratio > 1.0):
            raise UserError(f"CrankGeometry.compression_ratio must be > 1, got {self.compression_ratio!r}")

    # derived quantities ---------------------------------------------------------------------
    @property
    def crank_radius_m(self) -> float:
        """Crank radius r = S/2, m."""
        return 0.5 * self.stroke_m

    @property
    def rod_ratio(self) -> float:
        """lambda = r/l, dimensionless."""
        return self.crank_radius_m / self.conrod_m

    @property
    def piston_area_m2(self) -> float:
        """Piston crown area A = pi B^2/4, m^2."""
        return 0.25 * math.pi * self.bore_m ** 2

    @property
    def displacement_m3(self) -> float:
        """Swept volume of one cylinder V_d = A S, m^3."""
        return self.piston_area_m2 * self.stroke_m

    @property
    def clearance_volume_m3(self) -> float:
        """Clearance volume V_c = V_d/(CR - 1), m^3."""
        return self.displacement_m3 / (self.compression_ratio - 1.0)

    # kinematics ------------------------------------------------------------------------------
    def piston_position(self, theta):
        """Piston displacement from TDC x(theta), m (theta in rad, 0 = TDC)."""
        th = np.asarray(theta, dtype=float)
        r, lam = self.crank_radius_m, self.rod_ratio
        s = np.sin(th)
        return r * (1.0 - np.cos(th)) + self.conrod_m * (1.0 - np.sqrt(1.0 - (lam * s) ** 2))

    def dx_dtheta(self, theta):
        """Exact dx/dtheta = r (sin th + lambda sin 2th / (2 sqrt(1 - lambda^2 sin^2 th))), m/rad."""
        th = np.asarray(theta, dtype=float)
        r, lam = self.crank_radius_m, self.rod_ratio
        s = np.sin(th)
        w = np.sqrt(1.0 - (lam * s) ** 2)
        return r * (s + lam * np.sin(2.0 * th) / (2.0 * w))

    def d2x_dtheta2(self, theta):
        """Exact d2x/dtheta2, m/rad^2 (see the class docstring)."""
        th = np.asarray(theta, dtype=float)
        r, lam = self.crank_radius_m, self.rod_ratio
        s = np.sin(th)
        w = np.sqrt(1.0 - (lam * s) ** 2)
        s2 = np.sin(2.0 * th)
        return r * (np.cos(th) + lam * (np.cos(2.0 * th) / w + lam ** 2 * s2 ** 2 / (4.0 * w ** 3)))

    def piston_velocity(self, theta, omega):
        """Piston velocity dx/dt = x'(theta) omega, m/s (omega in rad/s)."""
        return self.dx_dtheta(theta) * omega

    def piston_acceleration(self, theta, omega, alpha=0.0):
        """Piston acceleration x''(theta) omega^2 + x'(theta) alpha, m/s^2 (alpha in rad/s^2)."""
        return self.d2x_dtheta2(theta) * omega ** 2 + self.dx_dtheta(theta) * alpha

    def volume(self, theta):
        """Cylinder volume V = V_c + A x(theta), m^3."""
        return self.clearance_volume_m3 + self.piston_area_m2 * self.piston_position(theta)

    # torques ---------------------------------------------------------------------------------
    def gas_torque(self, theta, p_gauge):
        """Gas torque on the crank T = p_gauge A dx/dtheta, N*m.

        ``p_gauge`` is cylinder minus crankcase pressure, Pa (scalar or array like ``theta``).
        By virtual work T dtheta = p_gauge dV, so it equals p_gauge dV/dtheta exactly.
        """
        return np.asarray(p_gauge, dtype=float) * self.piston_area_m2 * self.dx_dtheta(theta)

    def inertia_torque(self, theta, omega):
        """Torque of the reciprocating mass on the crank at constant speed omega (rad/s), N*m.

        ``T = -m_rec x''(theta) omega^2 x'(theta)``; its mean over a revolution is zero.
        The rotating part of the rod belongs to the crank inertia, not here.
        """
        return -self.reciprocating_mass_kg * omega ** 2 * self.d2x_dtheta2(theta) * self.dx_dtheta(theta)



# --------------------------------------------------------------------------------------------
# Synthetic diesel cycle
# --------------------------------------------------------------------------------------------
def _smoothstep(u):
    """C-infinity step: 0 for u <= 0, 1 for u >= 1 (exp(-1/u) blend)."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    with np.errstate(divide="ignore", over="ignore"):
        f0 = np.where(u > 0.0, np.exp(-1.0 / np.where(u > 0.0, u, 1.0)), 0.0)
        f1 = np.where(u < 1.0, np.exp(-1.0 / np.where(u < 1.0, 1.0 - u, 1.0)), 0.0)
    return f0 / (f0 + f1)


@dataclass(frozen=True)
class DieselCycle:
    """Synthetic single-zone pressure cycle of a naturally aspirated / idling diesel.

    Closed part (from BDC at -180 deg, taken as inlet closing, to exhaust opening): the first law
    with one polytropic exponent ``n`` for compression and expansion and an apparent heat release
    ``Q(phi)``::

        dp/dphi = -n p V'/V + (n - 1) Q'/V   =>   p V^n = p_in V_bdc^n + (n - 1) int V^(n-1) Q' dphi

    Heat release (Wiebe): ``Q = Q_tot (1 - exp(-a u^(m+1)))``, ``u = (phi - phi_soc)/dphi_c``
    for ``phi > phi_soc``; 99.3 % (``1 - e^-a``, a = 5) is burnt at ``phi_soc + dphi_c``; the tail is
    kept (not truncated) so the pressure stays smooth.  ``Q_tot = fuel_mass_kg * lhv *
    apparent_heat_fraction``: an *apparent* (net) heat release, wall heat loss lumped into it and
    into ``n``.

    Gas exchange: from exhaust-valve opening the excess over the exhaust pressure decays to zero
    over ``blowdown_deg`` with a C-infinity blend; exhaust stroke at ``exhaust_pressure_Pa``;
    around gas-exchange TDC (360 deg) a C-infinity blend over ``overlap_deg`` to the intake
    pressure; intake stroke at ``intake_pressure_Pa``.  Angles are local crank angles in deg
    after the firing TDC (negative = before TDC).

    Default idle point: about 5 mg of fuel per cylinder and cycle, combustion from 2 deg BTDC
    over 40 deg; it gives about 2 bar IMEP (the indicated torque is printed by
    :meth:`EngineCycle.indicated_mean_torque`) and a peak pressure near 60 bar.
    """

    intake_pressure_Pa: float = 1.0e5
    """Pressure during the intake stroke and at the start of compression (BDC), Pa."""
    exhaust_pressure_Pa: float = 1.05e5
    """Pressure during the exhaust stroke, Pa."""
    polytropic_exponent: float = 1.35
    """Polytropic exponent n of compression and expansion, dimensionless."""
    fuel_mass_kg: float = 5.0e-6
    """Fuel burnt per cylinder and cycle, kg (idle: a few mg)."""
    lower_heating_value_J_per_kg: float = 42.8e6
    """Lower heating value of diesel fuel, J/kg."""
    apparent_heat_fraction: float = 0.8
    """Share of the fuel energy that appears as apparent (net) heat release, -; the rest is
    wall heat loss and incomplete combustion at idle."""
    wiebe_a: float = 5.0
    """Wiebe efficiency parameter a (1 - e^-a burnt at the end of the nominal duration), -."""
    wiebe_m: float = 2.0
    """Wiebe shape exponent m, -."""
    combustion_start_deg: float = -2.0
    """Start of combustion, crank deg after firing TDC (negative = before TDC)."""
    combustion_duration_deg: float = 40.0
    """Nominal Wiebe combustion duration, crank deg."""
    exhaust_opening_deg: float = 130.0
    """Exhaust-valve opening, crank deg after firing TDC (start of blow-down)."""
    blowdown_deg: float = 80.0
    """Crank-angle width of the blow-down blend to the exhaust pressure, deg."""
    overlap_deg: float = 40.0
    """Width of the exhaust-to-intake pressure blend centred on gas-exchange TDC (360 deg), deg."""

    def __post_init__(self):
        pos = ("intake_pressure_Pa", "exhaust_pressure_Pa", "lower_heating_value_J_per_kg",
               "wiebe_a", "combustion_duration_deg", "blowdown_deg", "overlap_deg")
        for name in pos:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise UserError(f"DieselCycle.{name} must be finite and > 0, got {v!r}")
        if not (self.fuel_mass_kg >= 0.0 and math.isfinite(self.fuel_mass_kg)):
            raise UserError(f"DieselCycle.fuel_mass_kg must be >= 0, got {self.fuel_mass_kg!r}")
        if not 0.0 <= self.apparent_heat_fraction <= 1.0:
            raise UserError("DieselCycle.apparent_heat_fraction must be in [0, 1]")
        if not (self.polytropic_exponent > 1.0 and self.wiebe_m >= 0.0):
            raise UserError("DieselCycle: need polytropic_exponent > 1 and wiebe_m >= 0")
        if not (-180.0 < self.combustion_start_deg < self.exhaust_opening_deg < 180.0):
            raise UserError("DieselCycle: need -180 < combustion_start_deg < exhaust_opening_deg < 180")
        if self.exhaust_opening_deg + self.blowdown_deg > 360.0 - 0.5 * self.overlap_deg:
            raise UserError("DieselCycle: blow-down must end before the gas-exchange overlap")
        if self.overlap_deg >= 360.0:
            raise UserError("DieselCycle.overlap_deg must be < 360")

    @property
    def heat_release_J(self) -> float:
        """Total apparent heat release per cylinder and cycle Q_tot, J."""
        return self.fuel_mass_kg * self.lower_heating_value_J_per_kg * self.apparent_heat_fraction

    def heat_release_rate(self, phi_deg):
        """Wiebe dQ/dphi, J/rad, at local angle(s) phi in deg."""
        u = (np.asarray(phi_deg, dtype=float) - self.combustion_start_deg) / self.combustion_duration_deg
        u = np.maximum(u, 0.0)
        a, m = self.wiebe_a, self.wiebe_m
        dxdu = a * (m + 1.0) * u ** m * np.exp(-a * u ** (m + 1.0))
        dxdu = np.where(u > 0.0, dxdu, 0.0)
        return self.heat_release_J * dxdu / math.radians(self.combustion_duration_deg)

    def pressure_trace(self, geometry: CrankGeometry, step_deg: float = 0.05) -> PressureTrace:
        """Absolute pressure on a uniform local-angle grid (0..720 deg, ``step_deg``), Pa."""
        n_pts = int(round(CYCLE_DEG / step_deg))
        if n_pts < 720 or abs(n_pts * step_deg - CYCLE_DEG) > 1e-9:
            raise UserError("step_deg must divide 720 and be <= 1 deg")
        phi = -180.0 + step_deg * np.arange(n_pts)  # BDC before firing TDC .. 540 deg
        th = np.radians(phi)
        n = self.polytropic_exponent
        vol = geometry.volume(th)
        v_bdc = geometry.volume(math.pi)
        integrand = vol ** (n - 1.0) * self.heat_release_rate(phi)
        g = cumulative_simpson(integrand, x=th, initial=0.0)
        p_closed = (self.intake_pressure_Pa * v_bdc ** n + (n - 1.0) * g) / vol ** n
        w_bd = _smoothstep((phi - self.exhaust_opening_deg) / self.blowdown_deg)
        w_ov = _smoothstep((phi - (360.0 - 0.5 * self.overlap_deg)) / self.overlap_deg)
        p_gasx = self.exhaust_pressure_Pa + (self.intake_pressure_Pa - self.exhaust_pressure_Pa) * w_ov
        p = np.where(phi < self.exhaust_opening_deg, p_closed, p_closed + (p_gasx - p_closed) * w_bd)
        p = np.where(phi >= self.exhaust_opening_deg + self.blowdown_deg, p_gasx, p)
        return PressureTrace(phi, p, "synthetic DieselCycle").shifted(0.0)


# --------------------------------------------------------------------------------------------
# Four-cylinder engine
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class OrderSpectrum:
    """Order content of a torque trace, ``T = mean + sum a_k cos k th + b_k sin k th``.

    ``order`` in multiples of 0.5 (0.5, 1.0, ...); ``amplitude = hypot(a, b)`` and
    ``phase = atan2(-b, a)`` so that ``a cos + b sin = amplitude cos(k th + phase)``.
    """

    order: np.ndarray
    cos: np.ndarray
    sin: np.ndarray
    amplitude: np.ndarray
    phase: np.ndarray
    mean: float

    def amplitude_at(self, k: float) -> float:
        """Amplitude of order ``k``, N*m."""
        i = np.flatnonzero(np.isclose(self.order, k))
        if i.size != 1:
            raise KeyError(f"order {k} not in spectrum")
        return float(self.amplitude[i[0]])


def _fourier(samples: np.ndarray, n_orders: float) -> OrderSpectrum:
    """Order spectrum of ``samples`` taken at theta_j = 4 pi j / N (one 720 deg cycle)."""
    n = samples.shape[-1]
    m_max = int(round(2 * n_orders))
    if m_max >= n // 2:
        raise UserError(f"n_orders={n_orders} needs more than {n} samples per cycle")
    c = np.fft.rfft(samples) / n
    cm = c[1:m_max + 1]
    amp = 2.0 * np.abs(cm)
    return OrderSpectrum(order=0.5 * np.arange(1, m_max + 1), cos=2.0 * cm.real, sin=-2.0 * cm.imag,
                         amplitude=amp, phase=np.angle(cm), mean=float(c[0].real))


@dataclass(frozen=True)
class EngineCycle:
    """Torque of a four-stroke, four-cylinder in-line engine on its crankshaft.

    Cylinders 1..4 fire in the order 1-3-4-2 at crank angles 0, 180, 360, 540 deg (cylinder 1 at
    0, cylinder 3 at 180, cylinder 4 at 360, cylinder 2 at 540).  Each cylinder contributes its
    gas torque ``(p - p_crankcase) A dx/dtheta`` and, if ``include_inertia``, the reciprocating
    inertia torque at the constant speed ``speed_rpm`` (the speed-dependent part; the driveline
    model keeps the crank inertia constant).

    ``pressure`` is one :class:`PressureTrace` used for all cylinders, or four traces indexed by
    cylinder *number* (1, 2, 3, 4); ``None`` synthesises one from ``combustion``.

    With the defaults (synthetic cycle, 750 rev/min) the total torque has orders 2, 4, 6, 8 of
    about 196, 120, 56 and 23 N*m (gas alone 211, 121, 56, 23; inertia 15.1, 0.8, 0.03, 0.001)
    and an indicated mean of about 30 N*m (IMEP 2.0 bar).

    The mean of :meth:`torque` is the indicated mean torque (the inertia part has zero mean).
    The driveline model does not use it to hold the idle speed: it sets its own mean to balance
    its losses; the value is reported for information by :meth:`indicated_mean_torque`.
    """

    geometry: CrankGeometry = field(default_factory=CrankGeometry)
    """Slider-crank of every cylinder."""
    combustion: DieselCycle = field(default_factory=DieselCycle)
    """Synthetic cycle used when ``pressure`` is None."""
    pressure: PressureTrace | tuple | None = None
    """Measured/explicit trace(s); overrides ``combustion``."""
    speed_rpm: float = 750.0
    """Mean crank speed for the reciprocating inertia torque, rev/min (idle 750)."""
    crankcase_pressure_Pa: float = 1.0e5
    """Pressure under the piston, Pa; the gas torque uses p - p_crankcase."""
    include_inertia: bool = True
    """Add the reciprocating inertia torque to the gas torque."""

    def __post_init__(self):
        if not (math.isfinite(self.speed_rpm) and self.speed_rpm >= 0.0):
            raise UserError(f"EngineCycle.speed_rpm must be >= 0, got {self.speed_rpm!r}")
        if not (math.isfinite(self.crankcase_pressure_Pa) and self.crankcase_pressure_Pa >= 0.0):
            raise UserError("EngineCycle.crankcase_pressure_Pa must be >= 0")
        pr = self.pressure
        if pr is None:
            traces = (self.combustion.pressure_trace(self.geometry),) * 4
        elif isinstance(pr, PressureTrace):
            traces = (pr,) * 4
        else:
            traces = tuple(pr)
            if len(traces) != 4 or not all(isinstance(t, PressureTrace) for t in traces):
                raise UserError("EngineCycle.pressure: give one PressureTrace or four (cylinders 1..4)")
        object.__setattr__(self, "pressure", pr if pr is None or isinstance(pr, PressureTrace) else traces)
        object.__setattr__(self, "_traces", traces)

    @classmethod
    def from_csv(cls, paths, *, unit: str | None = None, column: int = 1, firing_tdc_deg: float = 0.0,
                 **kwargs) -> "EngineCycle":
        """Engine with measured pressure: one CSV for all cylinders or four (cylinders 1..4)."""
        if isinstance(paths, (str, os.PathLike)):
            pressure = load_pressure_csv(paths, unit=unit, column=column, firing_tdc_deg=firing_tdc_deg)
        else:
            pressure = tuple(load_pressure_csv(p, unit=unit, column=column, firing_tdc_deg=firing_tdc_deg)
                             for p in paths)
        return cls(pressure=pressure, **kwargs)

    # ------------------------------------------------------------------------------------------
    @property
    def omega(self) -> float:
        """Mean crank speed, rad/s."""
        return self.speed_rpm * 2.0 * math.pi / 60.0

    @staticmethod
    def firing_phase(cylinder: int) -> float:
        """Crank angle (rad) of the firing TDC of cylinder 1..4 (order 1-3-4-2)."""
        return FIRING_ORDER.index(cylinder) * math.pi

    def cylinder_pressure(self, theta, cylinder: int):
        """Absolute pressure of cylinder 1..4 at crank angle(s) theta (rad), Pa."""
        return self._traces[cylinder - 1](np.asarray(theta, dtype=float) - self.firing_phase(cylinder))

    def cylinder_gas_torque(self, theta, cylinder: int):
        """Gas torque of one cylinder at crank angle(s) theta (rad), N*m."""
        th = np.asarray(theta, dtype=float) - self.firing_phase(cylinder)
        p_g = self._traces[cylinder - 1](th) - self.crankcase_pressure_Pa
        return self.geometry.gas_torque(th, p_g)

    def cylinder_inertia_torque(self, theta, cylinder: int):
        """Reciprocating inertia torque of one cylinder at ``speed_rpm``, N*m."""
        th = np.asarray(theta, dtype=float) - self.firing_phase(cylinder)
        return self.geometry.inertia_torque(th, self.omega)

    def cylinder_torques(self, theta):
        """Torque of each cylinder (gas + inertia if enabled), shape (4, ...) for cylinders 1..4."""
        out = [self.cylinder_gas_torque(theta, c) for c in (1, 2, 3, 4)]
        if self.include_inertia:
            out = [t + self.cylinder_inertia_torque(theta, c) for c, t in zip((1, 2, 3, 4), out)]
        return np.stack(out)

    def gas_torque(self, theta):
        """Total gas torque of the four cylinders, N*m."""
        return sum(self.cylinder_gas_torque(theta, c) for c in (1, 2, 3, 4))

    def inertia_torque(self, theta):
        """Total reciprocating inertia torque of the four cylinders at ``speed_rpm``, N*m."""
        return sum(self.cylinder_inertia_torque(theta, c) for c in (1, 2, 3, 4))

    def torque(self, theta):
        """Engine torque on the crankshaft at crank angle(s) theta (rad from cylinder-1 firing TDC), N*m."""
        t = self.gas_torque(theta)
        return t + self.inertia_torque(theta) if self.include_inertia else t

    # ------------------------------------------------------------------------------------------
    @staticmethod
    def cycle_grid(n_samples: int = 8192) -> np.ndarray:
        """Uniform crank angles 4 pi j / n over one cycle, rad (n a multiple of 4)."""
        if n_samples % 4 or n_samples < 16:
            raise UserError("n_samples must be a multiple of 4 and >= 16")
        return CYCLE_RAD * np.arange(n_samples) / n_samples

    def orders(self, n_orders: float = 24, *, n_samples: int = 8192, which: str = "total") -> OrderSpectrum:
        """Order spectrum up to order ``n_orders`` (orders 0.5, 1.0, ..., n_orders).

        Computed by FFT of ``n_samples`` uniform samples over the 720 deg cycle (exact for the
        sampled trace; aliasing from orders above n_samples/4 is negligible for the defaults).
        ``which`` = "total", "gas" or "inertia".  For identical cylinders only orders 2, 4, 6 ...
        are non-zero (to round-off); cylinder-to-cylinder differences bring in the others.
        """
        f = {"total": self.torque, "gas": self.gas_torque, "inertia": self.inertia_torque}[which]
        return _fourier(f(self.cycle_grid(n_samples)), n_orders)

    def indicated_mean_torque(self, *, n_samples: int = 8192) -> float:
        """Indicated mean torque of the engine, N*m = 4 cylinders * (cycle work) / (4 pi)."""
        return float(np.mean(self.gas_torque(self.cycle_grid(n_samples))))

    def imep_Pa(self) -> float:
        """Indicated mean effective pressure (mean over cylinders), Pa."""
        return self.indicated_mean_torque() * CYCLE_RAD / (4.0 * self.geometry.displacement_m3)

    def harmonic_coefficients(self, n_orders: float = 24, *, rel_tol: float = 1e-9,
                              n_samples: int = 8192) -> dict:
        """Coefficients for a Fourier-series torque source.

        Returns ``{"mean": T0, "orders": [...], "amplitudes": [...], "phases": [...]}`` (plain
        floats; N*m, -, N*m, rad) with the convention

            ``T(theta) = mean + sum_i amplitudes[i] * cos(orders[i] * theta + phases[i])``,

        ``theta`` the crank angle in rad, zero at the firing TDC of cylinder 1, i.e.
        ``theta = omega t`` at constant speed.  ``mean`` is the indicated mean torque (the
        driveline model is free to replace it to balance its losses).  Orders up to
        ``n_orders``; terms with amplitude below ``rel_tol`` times the largest are dropped (for
        identical cylinders that leaves orders 2, 4, 6, ...).
        """
        spec = self.orders(n_orders, n_samples=n_samples)
        keep = spec.amplitude >= rel_tol * spec.amplitude.max()
        return {
            "mean": float(spec.mean),
            "orders": [float(k) for k in spec.order[keep]],
            "amplitudes": [float(a) for a in spec.amplitude[keep]],
            "phases": [float(p) for p in spec.phase[keep]],
        }


def fourier_torque(coeffs: dict, theta):
    """Evaluate ``mean + sum A cos(k theta + phi)`` from a :meth:`EngineCycle.harmonic_coefficients` dict."""
    th = np.asarray(theta, dtype=float)
    out = np.full(th.shape, float(coeffs["mean"]))
    for k, a, p in zip(coeffs["orders"], coeffs["amplitudes"], coeffs["phases"]):
        out = out + a * np.cos(k * th + p)
    return out
