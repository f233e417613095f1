"""The alternative drivelines in models/ (issue 7): each assembles, runs and behaves physically.

- single_pair: the one-pair rattle model (prescribed pinion speed): settles on the drive flank
  without excitation, the analytic drag-limited threshold separates no rattle from rattle, the
  impact rate rises with the fluctuation amplitude.
- uncoupled (study/uncoupled.py): order fit of a periodic speed (against a synthetic signal), the
  loaded path's structure, and the uncoupled-vs-coupled comparison on the paper model.
- dual_mass_flywheel: the DMF isolates (its resonance is below idle firing) and lowers the G.I.
  against the clutch-damper baseline beyond the ensemble spread.
- three_pairs: all three wheels rattle on both flanks.
- loaded_in_gear: the loaded pair never leaves its drive flanks, the idle pairs still rattle.
- every model: the energy balance (input work - dissipation = change of stored energy).

The motion is chaotic; statistical claims use ensembles (means and standard errors). Runtimes
are for a warm C cache; the first run compiles each model (~3-5 s each).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import gearrattle
from gearrattle import Model, Simulation
from gearrattle.analysis.rattle import impacts, rms
from gearrattle.assembly.model_file import load_model
from gearrattle.components import GearMesh, IdealGear, PrescribedSpeed
from gearrattle.simulation import find_model_file

import chaos_stats  # tests/: seeds, perturbations and statistics for chaotic runs

MODELS = ["single_pair", "dual_mass_flywheel", "three_pairs", "loaded_in_gear"]


def _with(model: Model, name: str, new) -> Model:
    """A copy of ``model`` with component ``name`` replaced by ``new`` (order kept)."""
    out = Model(model.name)
    for c in model.components.values():
        out.add(new if c.name == name else c)
    for a, b in model.port_connections():
        out.connect(a.path, b.path)
    out.analysis, out.experiment = dict(model.analysis), dict(model.experiment)
    return out


def _flank_impacts(res, mesh_comp, start=None, stop=None):
    w = res.window(start, stop)
    fs = 1.0 / (res.t[1] - res.t[0])
    return impacts(res[f"{mesh_comp.name}.s"][w], res[f"{mesh_comp.name}.s_dot"][w], mesh_comp.values["b"], fs=fs)


# --- every model ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name", MODELS)
def test_model_assembles_and_balances_energy(name):
    """Input work minus dissipated energy equals the change of kinetic + elastic energy (0.2 s).

    The input work counts torque sources and kinematic ones (single_pair's PrescribedSpeed: the
    torque it must apply to its body times its speed); that source's power is checked against an
    independent expression, (J_P a_P + (r_P/r_S) T_mesh) w_P, sampled at 100 kHz."""
    sim = Simulation(name, energy=True)
    assert sim.system.info["analysis"]["meshes"]
    sources = [n for n, c in sim.model.components.items() if isinstance(c, PrescribedSpeed)]
    res = sim.solve(0.2, sample_rate=1e5 if sources else None)
    stored = res["total.kinetic_energy"] + res["total.potential_energy"]
    work, lost = res["energy.input_work"], res["energy.dissipated"]
    if sources:
        mesh, pinion = sim.model["mesh"], sim.model["pinion"]
        torque = pinion.values["J"] * res["pinion.a"] + mesh.values["r_P"] / mesh.values["r_S"] * res["mesh.tau"]
        power = res[f"{sources[0]}.power"]
        np.testing.assert_allclose(power, torque * res["pinion.w"], rtol=1e-9, atol=1e-9 * np.max(np.abs(power)))
    imbalance = (stored - stored[0]) - (work - lost)
    assert lost[-1] > 0
    assert np.max(np.abs(imbalance)) < 0.02 * lost[-1] + 1e-6 * np.max(np.abs(stored))


# --- single pair ---------------------------------------------------------------------------------
def _single_pair(dw):
    model, _ = load_model(find_model_file("single_pair"))
    d = model["driver"]
    drv = PrescribedSpeed("driver", w0=d.values["w0"], w_c=d.values["w_c"], orders=[2.0], amplitudes=[float(dw)],
                          phases=[0.0])
    return _with(model, "driver", drv)


def _threshold(model, T_0):
    """Fluctuation amplitude at which the pinion decelerates the wheel faster than its drag:
    (r_P/r_S) dw (2 w_c) = T_0 / J_S."""
    mesh, wheel, drv = model["mesh"], model["wheel"], model["driver"]
    order = drv.values["orders"][0]
    return T_0 * mesh.values["r_S"] / (wheel.values["J"] * mesh.values["r_P"] * order * drv.values["w_c"])


def test_single_pair_is_one_degree_of_freedom_and_settles_on_the_drive_flank():
    model = _single_pair(0.0)
    sim = Simulation(model)
    assert sim.system.state_names == ["mesh.phi_rel", "mesh.w_rel"]     # the wheel alone
    res = sim.solve(0.8)
    b = model["mesh"].values["b"]
    w = res.window(0.2)
    s = res["mesh.s"][w]
    # the drag holds the wheel on the drive flank: always in contact, no impacts
    assert np.all(s <= -b)
    st = _flank_impacts(res, model["mesh"], 0.2)
    assert st.count == 0
    # the mean tooth force balances the drag: F r_S = T_0
    F = res["mesh.F"][w]
    assert np.mean(F) * model["mesh"].values["r_S"] == pytest.approx(model["drag"].values["T_0"], rel=0.02)


def test_single_pair_rattle_threshold_is_the_drag_limit():
    """Below the analytic threshold the wheel keeps to the drive flank; above it, it crosses the
    backlash. At a fixed amplitude the threshold is crossed by changing the drag (a runtime
    parameter, no re-assembly)."""
    dw = 2.0
    model = _single_pair(dw)
    sim = Simulation(model)
    b = model["mesh"].values["b"]
    T_crit = model["drag"].values["T_0"] * dw / _threshold(model, model["drag"].values["T_0"])
    for factor, rattles in ((1.3, False), (0.6, True)):
        p = sim.system.parameter_vector({"drag.T_0": factor * T_crit})
        res = gearrattle.solve(sim.system, 1.0, p=p, x0=chaos_stats.start(sim, p))
        w = res.window(0.3)
        st = _flank_impacts(res, model["mesh"], 0.3)
        chaos_stats.record(f"T_0 x{factor}: max s / b", res["mesh.s"][w].max() / b, 1.0 if rattles else -0.9)
        if rattles:
            assert st.coast.count > 0 and res["mesh.s"][w].max() >= b
        else:
            assert st.coast.count == 0 and res["mesh.s"][w].max() < -b + 0.1 * b


def test_single_pair_impacts_increase_with_the_fluctuation():
    rates, powers = [], []
    for dw in (2.0, 5.0, 12.0):
        model = _single_pair(dw)
        sim = Simulation(model)
        res = sim.solve(1.2, x0=chaos_stats.start(sim))
        mesh = model["mesh"]
        m_eq = model["wheel"].values["J"] / mesh.values["r_S"] ** 2      # the pinion is driven: wheel alone
        w = res.window(0.4)
        st = impacts(res["mesh.s"][w], res["mesh.s_dot"][w], mesh.values["b"], fs=1e4, m_eq=m_eq)
        rates.append(st.coast.rate)
        powers.append(st.rattle_power)
    for k in (1, 2):
        chaos_stats.record(f"impact rate ratio {k}/{k - 1}", rates[k] / rates[k - 1], 1.0)
        chaos_stats.record(f"rattle power ratio {k}/{k - 1}", powers[k] / powers[k - 1], 1.0)
    assert rates[0] > 0
    assert rates[0] < rates[1] < rates[2]
    assert powers[0] < powers[1] < powers[2]


# --- uncoupled approach --------------------------------------------------------------------------
def test_fit_orders_recovers_a_periodic_signal_and_detects_period_doubling():
    from gearrattle.study.uncoupled import fit_orders
    fs, W = 1e4, 2 * math.pi * 25.0
    t = np.arange(0, 1.5, 1 / fs)
    w = 80.0 + 3.0 * np.sin(W * t + 0.4) + 0.7 * np.sin(3 * W * t - 1.1)
    f = fit_orders(t, w, W, t_start=0.3)
    assert f.period_multiple == 1 and f.w0 == pytest.approx(80.0, abs=1e-9)
    amp = dict(zip(f.harmonics, f.amplitudes))
    ph = dict(zip(f.harmonics, f.phases))
    assert amp[1.0] == pytest.approx(3.0, rel=1e-9) and ph[1.0] == pytest.approx(0.4, abs=1e-9)
    assert amp[3.0] == pytest.approx(0.7, rel=1e-9) and ph[3.0] == pytest.approx(-1.1, abs=1e-9)
    assert f.residual_rms < 1e-9
    # a subharmonic (period doubling): the fit takes two excitation periods
    w2 = w + 0.5 * np.sin(0.5 * W * t + 0.2)
    f2 = fit_orders(t, w2, W, t_start=0.3)
    assert f2.period_multiple == 2 and f2.relative_residual < 1e-9
    assert f.relative_residual < fit_orders(t, w2, W, t_start=0.3, period_multiples=(1,)).relative_residual
    # its angle integrates its speed from phi(0) = 0 (as PrescribedSpeed does)
    phi = f2.angle(t)
    assert phi[0] == 0.0
    assert np.max(np.abs(np.gradient(phi, t)[5:-5] - f2(t)[5:-5])) < 1e-3
    with pytest.raises(ValueError, match="whole number of samples"):
        fit_orders(t, w, 2 * math.pi * 23.0)


def test_loaded_path_replaces_the_unloaded_pairs_by_rigid_gears():
    from gearrattle.study.uncoupled import loaded_path, unloaded_meshes
    model, _ = load_model(find_model_file("paper_idle"))
    assert unloaded_meshes(model) == ["mesh1", "mesh2"]
    lp = loaded_path(model, wheels="reflected")
    comps = lp.components
    assert not any(isinstance(c, GearMesh) for c in comps.values())
    gear = comps["mesh1_rigid"]
    assert isinstance(gear, IdealGear)
    assert gear.values["ratio"] == pytest.approx(model["mesh1"].values["r_S"] / model["mesh1"].values["r_P"])
    assert {"wheel1", "drag1", "wheel2", "drag2"} <= set(comps)
    none = loaded_path(model, wheels="none")
    assert not {"wheel1", "drag1", "wheel2", "drag2", "mesh1", "mesh2"} & set(none.components)
    with pytest.raises(ValueError, match="wheels"):
        loaded_path(model, wheels="half")


def test_uncoupled_versus_coupled_on_the_paper_model():
    """The loaded path (clutch hysteresis H_1 = 0.2, H_2 = 1 N m: a periodic, period-doubled steady
    state) drives each pair as a 1-DOF system; the prescribed pinion motion reproduces the loaded
    path's pinion speed to the accuracy of the order fit; with contact damping in both models the
    uncoupled G.I. is the larger one (a kinematic pinion cannot recoil from an impact): Welch t > 3
    with 8 + 8 runs (+35 %, observed t = 7-13 over 4 seeds; P(t < 3) < 1e-5, noncentral t).  With
    4 + 4 runs (t = 5-8 on 3-6 degrees of freedom) it failed by chance in ~1 run of 100-500."""
    from gearrattle.study.uncoupled import compare
    n = 8
    cmp = compare("paper_idle", parameters={"clutch.H_1": 0.2, "clutch.H_2": 1.0}, n=n, meshes=["mesh1"],
                  contact_damping=1300.0, n_harmonics=20, t_end=2.0, transient=1.0, progress=False,
                  seed=chaos_stats.seed(), perturbation=chaos_stats.PERTURBATION)
    fit = cmp.fits["mesh1"]
    assert fit.period_multiple == 2                         # the loaded path's response is period-doubled
    assert fit.relative_residual < 0.1
    # the 1-DOF model's pinion speed is the fit: it misses the loaded speed by the fit residual only
    assert cmp.reproduction_rms["mesh1"] == pytest.approx(fit.residual_rms, rel=0.05, abs=1e-3)
    for stats in (cmp.coupled["mesh1"], cmp.uncoupled["mesh1"]):
        assert stats.n == n and math.isfinite(stats.mean) and stats.sem > 0
    c, u = cmp.coupled["mesh1"], cmp.uncoupled["mesh1"]
    chaos_stats.record("uncoupled - coupled G.I. / se", (u.mean - c.mean) / math.hypot(u.sem, c.sem), 3.0,
                       coupled=c.mean, uncoupled=u.mean, se=math.hypot(u.sem, c.sem))
    assert u.mean - c.mean > 3 * math.hypot(u.sem, c.sem)
    assert "mesh1" in cmp.table()


# --- dual-mass flywheel --------------------------------------------------------------------------
def test_dual_mass_flywheel_isolates_and_lowers_the_gear_index():
    model, _ = load_model(find_model_file("dual_mass_flywheel"))
    J1, J2 = model["primary"].values["J"], model["secondary"].values["J"]
    k = model["arc_spring"].values["k_c1"]
    f_dmf = math.sqrt(k * (1 / J1 + 1 / J2)) / (2 * math.pi)
    f_firing = 2 * model["engine"].values["w_c"] / (2 * math.pi)
    assert f_dmf < f_firing / math.sqrt(2)                    # above sqrt(2) f_n a spring isolates
    n = 4
    dmf_sim, base_sim = Simulation("dual_mass_flywheel"), Simulation("paper_idle")
    dmf, dmf_runs = dmf_sim.ensemble(n, seed=chaos_stats.seed(), perturbation=chaos_stats.PERTURBATION)
    base, base_runs = base_sim.ensemble(n, seed=chaos_stats.seed(), perturbation=chaos_stats.PERTURBATION)
    for mesh in ("mesh1", "mesh2"):
        d, b = dmf[mesh], base[mesh]
        chaos_stats.record(f"{mesh}: (base - dmf G.I.) / (sem_b + sem_d)", (b.mean - d.mean) / (b.sem + d.sem), 3.0,
                           dmf=d.mean, base=b.mean, sem_dmf=d.sem, sem_base=b.sem)
        assert d.mean + 3 * d.sem < b.mean - 3 * b.sem, (mesh, d, b)
        # also in absolute terms (the G.I. references differ: primary mass vs the single flywheel)
        a_d = np.mean([rms(r[f"{mesh}.a_rel"][r.window()]) for r in dmf_runs])
        a_b = np.mean([rms(r[f"{mesh}.a_rel"][r.window()]) for r in base_runs])
        chaos_stats.record(f"{mesh}: rms a_rel dmf / base", a_d / a_b, 1.0)
        assert a_d < a_b
    r = dmf_runs[0]
    w = r.window()
    chaos_stats.record("secondary / primary speed std", np.std(r["secondary.w"][w]) / np.std(r["primary.w"][w]), 0.5)
    assert np.std(r["secondary.w"][w]) < 0.5 * np.std(r["primary.w"][w])


# --- three pairs ---------------------------------------------------------------------------------
def test_three_pairs_all_rattle_on_both_flanks():
    sim = Simulation("three_pairs")
    assert sim.system.info["analysis"]["meshes"] == ["mesh1", "mesh2", "mesh3"]
    res = sim.solve(2.0, x0=chaos_stats.start(sim))
    gi = res.gear_indices(start=1.0)
    for mesh in ("mesh1", "mesh2", "mesh3"):
        st = _flank_impacts(res, sim.model[mesh], 1.0)
        chaos_stats.record(f"{mesh}: fewer of drive/coast impacts in 1 s", min(st.drive.count, st.coast.count), 0)
        assert st.drive.count > 0 and st.coast.count > 0, mesh
        assert math.isfinite(gi[mesh]) and gi[mesh] > 0
    # the third wheel idles at the pinion speed times its ratio (on average, within the backlash)
    w = res.window(1.0)
    m3 = sim.model["mesh3"]
    assert np.mean(res["wheel3.w"][w]) == pytest.approx(
        np.mean(res["pinion3.w"][w]) * m3.values["r_P"] / m3.values["r_S"], rel=1e-3)


# --- loaded in gear ------------------------------------------------------------------------------
def test_loaded_pair_stays_on_its_drive_flanks_while_the_idle_pairs_rattle():
    sim = Simulation("loaded_in_gear")
    res = sim.solve(x0=chaos_stats.start(sim))   # 3 s: the driveline take-up transient dies out in the first 2 s
    w = res.window()
    mesh2 = sim.model["mesh2"]
    s2 = res["mesh2.s"][w]
    assert np.all(s2 <= -mesh2.values["b"])                           # never leaves the drive flanks
    assert np.all(res["mesh2.F"][w] > 0)
    assert _flank_impacts(res, mesh2).count == 0
    chaos_stats.record("loaded pair: max s / b", np.max(s2) / mesh2.values["b"], -1.0)
    for mesh in ("mesh1", "mesh3"):
        st = _flank_impacts(res, sim.model[mesh])
        chaos_stats.record(f"{mesh}: fewer of drive/coast impacts in 1 s", min(st.drive.count, st.coast.count), 0)
        assert st.drive.count > 0 and st.coast.count > 0, mesh
    # the clutch transmits the drive torque in its second stage
    assert np.all(res["clutch.stage"][w] == 2)
    # the idle wheels' bearing torques are constant because the relative speeds keep their sign
    assert np.all(res["wheel1.w"] - res["output.w"] < 0)
    assert np.all(res["wheel3.w"] - res["output.w"] > 0)
    # the mean torque balances the road load: the engine holds 750 rev/min
    chaos_stats.record("mean flywheel speed / 750 rev/min - 1", np.mean(res["flywheel.w"][w]) / (750 * math.pi / 30) - 1, 2e-3)
    assert np.mean(res["flywheel.w"][w]) == pytest.approx(750 * math.pi / 30, rel=2e-3)
    # the drive torque through the loaded pair is the road load over the final drive
    ratio = sim.model["final_drive"].values["ratio"]
    T_sec = np.mean(res["mesh2.F"][w]) * mesh2.values["r_S"]
    chaos_stats.record("T_sec / (T_road / ratio) - 1", T_sec / (sim.model["road"].values["T_0"] / ratio) - 1, 0.02)
    assert T_sec == pytest.approx(sim.model["road"].values["T_0"] / ratio, rel=0.02)
