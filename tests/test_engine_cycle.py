"""Engine excitation: slider-crank kinematics, gas and inertia torque, orders, CSV traces."""
import math

import numpy as np
import pytest

from gearrattle.analysis.plots import plot_harmonics
from gearrattle.components.source_engine_cycle import (
    CrankGeometry,
    DieselCycle,
    EngineCycle,
    PressureTrace,
    PressureTraceError,
    fourier_torque,
    load_pressure_csv,
    write_pressure_csv,
)

OMEGA_IDLE = 750.0 * 2.0 * math.pi / 60.0


@pytest.fixture(scope="module")
def engine():
    return EngineCycle()


def _periodic_mean(f, period, n=4096):
    th = period * np.arange(n) / n
    return float(np.mean(f(th)))


# ------------------------------------------------------------------ kinematics
def test_piston_position_at_dead_centres_and_derivatives_by_finite_differences():
    g = CrankGeometry()
    assert g.piston_position(0.0) == pytest.approx(0.0, abs=1e-15)
    assert g.piston_position(math.pi) == pytest.approx(g.stroke_m, rel=1e-14)
    assert g.displacement_m3 * 4 == pytest.approx(1.910e-3, rel=2e-3)  # a 1.9 L engine
    th = np.linspace(-7.0, 7.0, 1001)
    h = 1e-5
    dx_num = (g.piston_position(th + h) - g.piston_position(th - h)) / (2 * h)
    d2x_num = (g.dx_dtheta(th + h) - g.dx_dtheta(th - h)) / (2 * h)
    assert np.allclose(g.dx_dtheta(th), dx_num, rtol=0, atol=1e-9 * g.crank_radius_m)
    assert np.allclose(g.d2x_dtheta2(th), d2x_num, rtol=0, atol=1e-8 * g.crank_radius_m)
    # the exact x' differs from the first-order series r(sin + lambda/2 sin 2th) by O(lambda^3)
    series = g.crank_radius_m * (np.sin(th) + 0.5 * g.rod_ratio * np.sin(2 * th))
    assert np.max(np.abs(g.dx_dtheta(th) - series)) > 1e-4 * g.crank_radius_m


def test_constant_gauge_pressure_does_no_net_work_per_revolution():
    g = CrankGeometry()
    p = 7.5e5
    mean = _periodic_mean(lambda th: g.gas_torque(th, p), 2 * math.pi)
    peak = p * g.piston_area_m2 * g.crank_radius_m
    assert abs(mean) < 1e-12 * peak
    # half a revolution (TDC -> BDC) is not zero: it is p * V_d / pi
    th = np.linspace(0.0, math.pi, 20001)
    half = np.trapezoid(g.gas_torque(th, p), th)
    assert half == pytest.approx(p * g.displacement_m3, rel=1e-8)


def test_gas_torque_equals_p_dV_dtheta_by_numerical_differentiation(engine):
    g = engine.geometry
    th = np.linspace(0.0, 4 * math.pi, 3001)
    h = 1e-6
    for cyl in (1, 3):
        local = th - engine.firing_phase(cyl)
        dV = (g.volume(local + h) - g.volume(local - h)) / (2 * h)
        p_gauge = engine.cylinder_pressure(th, cyl) - engine.crankcase_pressure_Pa
        ref = p_gauge * dV
        got = engine.cylinder_gas_torque(th, cyl)
        assert np.max(np.abs(got - ref)) < 1e-6 * np.max(np.abs(ref))


# ------------------------------------------------------------------ inertia torque
def test_reciprocating_inertia_torque_zero_mean_and_orders():
    g = CrankGeometry()
    n = 4096
    th = 2 * math.pi * np.arange(n) / n
    t1 = g.inertia_torque(th, OMEGA_IDLE)
    base = g.reciprocating_mass_kg * OMEGA_IDLE ** 2 * g.crank_radius_m ** 2
    c = 2 * np.abs(np.fft.rfft(t1)) / n
    assert abs(np.mean(t1)) < 1e-12 * base
    lam = g.rod_ratio
    # classical single-cylinder series: orders 1, 2, 3 ~ lambda/4, 1/2, 3 lambda/4 of m w^2 r^2
    assert c[2] == pytest.approx(0.5 * base, rel=1e-2)
    assert c[1] == pytest.approx(0.25 * lam * base, rel=6e-2)
    assert c[3] == pytest.approx(0.75 * lam * base, rel=6e-2)

    eng = EngineCycle(geometry=g, speed_rpm=750.0)
    spec = eng.orders(12, which="inertia")
    assert abs(spec.mean) < 1e-12 * base
    assert spec.order[np.argmax(spec.amplitude)] == 2.0
    assert spec.amplitude_at(2) == pytest.approx(4 * 0.5 * base, rel=1e-2)
    # speed scaling: omega^2
    spec2 = EngineCycle(geometry=g, speed_rpm=1500.0).orders(12, which="inertia")
    assert spec2.amplitude_at(2) == pytest.approx(4 * spec.amplitude_at(2), rel=1e-9)


# ------------------------------------------------------------------ orders of the 4-cylinder total
def test_identical_cylinders_give_only_even_orders(engine):
    spec = engine.orders(24)
    even = np.isclose(np.mod(spec.order, 2.0), 0.0)
    assert spec.amplitude[even].min() > 0.0
    big = spec.amplitude.max()
    assert np.all(spec.amplitude[~even] < 1e-9 * big)
    assert spec.order[np.argmax(spec.amplitude)] == 2.0
    # the check has teeth: one weaker cylinder brings in half and odd orders
    weak = DieselCycle(fuel_mass_kg=3e-6).pressure_trace(engine.geometry)
    strong = DieselCycle().pressure_trace(engine.geometry)
    uneven = EngineCycle(pressure=(strong, strong, weak, strong)).orders(24)
    assert uneven.amplitude_at(0.5) > 1e-3 * big
    assert uneven.amplitude_at(1.0) > 1e-3 * big


def test_mean_indicated_torque_equals_cycle_work(engine):
    g = engine.geometry
    th = np.linspace(0.0, 4 * math.pi, 400001)
    work = []
    for cyl in (1, 2, 3, 4):
        local = th - engine.firing_phase(cyl)
        work.append(np.trapezoid(engine.cylinder_pressure(th, cyl), g.volume(local)))  # closed loop: int p dV
    expected = sum(work) / (4 * math.pi)
    assert engine.indicated_mean_torque() == pytest.approx(expected, rel=1e-6)
    assert engine.orders(4).mean == pytest.approx(expected, rel=1e-6)  # inertia adds no mean
    # plausible idle: IMEP between 1 and 4 bar, peak pressure 45..90 bar
    assert 1e5 < engine.imep_Pa() < 4e5
    assert 45e5 < engine.cylinder_pressure(th, 1).max() < 90e5


def test_motored_cycle_is_the_analytic_polytrope():
    g = CrankGeometry()
    c = DieselCycle(fuel_mass_kg=0.0)
    tr = c.pressure_trace(g)
    n, p_in = c.polytropic_exponent, c.intake_pressure_Pa
    assert tr(0.0) == pytest.approx(p_in * g.compression_ratio ** n, rel=1e-9)
    th = np.radians(np.linspace(-179.0, 125.0, 97))  # closed part, before exhaust opening
    assert np.allclose(tr(th), p_in * (g.volume(math.pi) / g.volume(th)) ** n, rtol=1e-9, atol=0)
    th = np.radians(np.linspace(-125.0, 125.0, 97))
    assert np.allclose(tr(th), tr(-th), rtol=1e-9, atol=0)  # compression mirrors expansion
    assert tr(math.radians(270.0)) == pytest.approx(c.exhaust_pressure_Pa, rel=1e-12)
    assert tr(math.radians(450.0)) == pytest.approx(p_in, rel=1e-12)
    # burning fuel raises the pressure after TDC only
    fired = DieselCycle().pressure_trace(g)
    assert fired(math.radians(-10.0)) == pytest.approx(tr(math.radians(-10.0)), rel=1e-12)
    assert fired(math.radians(20.0)) > 1.2 * tr(math.radians(20.0))


def test_harmonic_coefficients_reconstruct_the_trace(engine):
    coeffs = engine.harmonic_coefficients(100)
    assert set(coeffs) == {"mean", "orders", "amplitudes", "phases"}
    assert all(k % 2 == 0 for k in coeffs["orders"])
    assert all(a >= 0 for a in coeffs["amplitudes"])
    # off the FFT grid, so this checks convergence and the cos(k theta + phi) convention
    th = (np.arange(5000) + 0.37) / 5000 * 4 * math.pi
    ref = engine.torque(th)
    err = np.sqrt(np.mean((fourier_torque(coeffs, th) - ref) ** 2)) / np.sqrt(np.mean(ref ** 2))
    assert err < 1e-6
    # written out by hand, not through fourier_torque
    c6 = engine.harmonic_coefficients(6)
    manual = c6["mean"] + sum(a * np.cos(k * th + p) for k, a, p in zip(c6["orders"], c6["amplitudes"], c6["phases"]))
    err6 = np.sqrt(np.mean((manual - ref) ** 2)) / np.sqrt(np.mean(ref ** 2))
    # Parseval: what orders 2, 4, 6 leave out is the power of the higher orders, A^2/2 each
    k = np.array(coeffs["orders"])
    a = np.array(coeffs["amplitudes"])
    left_out = np.sqrt(np.sum(a[k > 6] ** 2 / 2)) / np.sqrt(np.mean(ref ** 2))
    assert err6 == pytest.approx(left_out, rel=1e-4)
    assert 0.01 < err6 < 0.3


# ------------------------------------------------------------------ CSV
def test_csv_round_trip_gives_the_same_torque(tmp_path, engine):
    trace = engine.combustion.pressure_trace(engine.geometry)
    th = np.linspace(0.0, 4 * math.pi, 2001)
    ref = engine.torque(th)
    path = tmp_path / "cyl.csv"
    write_pressure_csv(trace, path)
    e2 = EngineCycle.from_csv(path)
    assert np.max(np.abs(e2.torque(th) - ref)) < 1e-9 * np.max(np.abs(ref))

    # same data in Pa, no header, 0..720 with the firing TDC at 360 and the closing row repeated
    a = np.mod(trace.angle_deg + 360.0, 720.0)
    order = np.argsort(a)
    a, p = a[order], trace.pressure_Pa[order]
    path2 = tmp_path / "cyl_pa.txt"
    rows = [f"{float(x)!r} {float(y)!r}" for x, y in zip(a, p)] + [f"720.0 {float(p[0])!r}"]
    path2.write_text("# measured, firing TDC at 360 deg\n" + "\n".join(rows) + "\n")
    e3 = EngineCycle.from_csv(path2, unit="Pa", firing_tdc_deg=360.0)
    assert np.max(np.abs(e3.torque(th) - ref)) < 1e-9 * np.max(np.abs(ref))
    with pytest.raises(PressureTraceError, match="unit"):
        load_pressure_csv(path2)  # no header, no unit: refused, not guessed


GOOD_HEAD = "crank_angle_deg,pressure_bar\n"


def _rows(n=72, start=0.0):
    a = start + 10.0 * np.arange(n)
    p = 1.0 + 50.0 * np.exp(-((np.mod(a + 360.0, 720.0) - 360.0) / 40.0) ** 2)
    return [f"{x:g},{y:.6f}" for x, y in zip(a, p)]


@pytest.mark.parametrize(
    "mutate, lineno, words",
    [
        (lambda r: r.__setitem__(5, "40.0,1.2"), 7, "not greater"),  # 40 after 40
        (lambda r: r.__setitem__(9, "90,nan"), 11, "non-finite"),
        (lambda r: r.__setitem__(3, "30,-0.5"), 5, "not positive"),
        (lambda r: r.__setitem__(12, "120;abc"), 14, "cannot read"),
        (lambda r: r.__setitem__(20, "200"), 22, "columns"),
        (lambda r: r.__delitem__(slice(60, None)), 61, "cover"),
    ],
)
def test_malformed_csv_gives_one_line_error_naming_file_and_row(tmp_path, mutate, lineno, words):
    rows = _rows()
    mutate(rows)
    path = tmp_path / "bad_trace.csv"
    path.write_text(GOOD_HEAD + "\n".join(rows) + "\n")
    with pytest.raises(PressureTraceError) as info:
        load_pressure_csv(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert str(path) in msg
    assert f"line {lineno}:" in msg
    assert words in msg


def test_good_small_csv_loads_and_wrong_unit_is_caught(tmp_path):
    path = tmp_path / "ok.csv"
    path.write_text(GOOD_HEAD + "\n".join(_rows()) + "\n")
    tr = load_pressure_csv(path)
    assert tr(0.0) == pytest.approx(51e5, rel=1e-6)  # firing TDC peak, bar -> Pa
    with pytest.raises(PressureTraceError, match="unit=") as info:
        load_pressure_csv(path, unit="Pa")  # header says bar
    assert str(path) in str(info.value)
    path_pa = tmp_path / "pa_as_bar.csv"
    path_pa.write_text(GOOD_HEAD + "\n".join(f"{10 * i},{5e6}" for i in range(72)) + "\n")
    with pytest.raises(PressureTraceError, match="implausible"):
        load_pressure_csv(path_pa)  # 5e6 bar: surely Pa


def test_pressure_trace_validates_arrays():
    a = np.arange(0.0, 720.0, 10.0)
    with pytest.raises(PressureTraceError):
        PressureTrace(a, -np.ones_like(a))
    with pytest.raises(ValueError):
        EngineCycle(pressure=(PressureTrace(a, np.ones_like(a)),) * 3)


def test_plot_harmonics_writes_a_png(tmp_path, engine):
    out = tmp_path / "harmonics.png"
    plot_harmonics(engine, out)
    assert out.stat().st_size > 10_000
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
