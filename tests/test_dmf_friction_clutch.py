"""models/dmf_friction_clutch.toml (issue 14): a dual-mass flywheel whose arc spring has a friction
ring next to the paper's hysteretic clutch damper, both stick/slip: two friction elements coupled
through the driveline, with exact stick phases in each, and its FMU."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gearrattle import Simulation
from gearrattle.solver.build import find_compiler

MODEL = Path(__file__).resolve().parent.parent / "models" / "dmf_friction_clutch.toml"

try:
    find_compiler()
    HAVE_CC = True
except Exception:
    HAVE_CC = False
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler")


@pytest.fixture(scope="module")
def run():
    sim = Simulation(MODEL)
    return sim, sim.solve(t_end=1.0)


def stage_limits(sim, name: str, phi_rel: np.ndarray) -> np.ndarray:
    """H/2 of the stage each sample is in (the Clutch law: H_1 inside |theta| < phi, else H_2)."""
    p = dict(zip(sim.system.param_names, sim.p))
    h1, h2, phi = p[f"{name}.H_1"], p[f"{name}.H_2"], p[f"{name}.phi"]
    return np.where(np.abs(phi_rel) < phi, h1, h2) / 2.0


@needs_cc
def test_both_friction_elements_are_stick_slip_and_switch(run):
    sim, res = run
    assert [f.name for f in sim.system.frictions] == ["arc_spring", "clutch"]
    for k in range(2):
        assert np.count_nonzero(np.diff(res.mode[:, k])) >= 20          # both change mode within 1 s
    assert 0.02 < np.mean(res.mode[:, 1] == 0) < 0.98                   # the clutch damper sticks and slips


@needs_cc
def test_every_sample_is_an_exact_stick_or_a_slip_at_the_friction_limit(run):
    sim, res = run
    for k, f in enumerate(sim.system.frictions):
        limit = stage_limits(sim, f.name, res[f"{f.name}.phi_rel"])
        F, stuck = res[f"{f.name}.friction_torque"], res.mode[:, k] == 0
        assert np.all(res[f"{f.name}.w_rel"][stuck] == 0.0), f.name
        assert np.all(np.abs(F[stuck]) <= limit[stuck] * (1 + 1e-12)), f.name
        np.testing.assert_allclose(F[~stuck], limit[~stuck] * res.mode[~stuck, k], rtol=1e-12, atol=0, err_msg=f.name)


@needs_cc
def test_its_fmu_validates_and_runs_as_model_exchange_and_co_simulation(tmp_path):
    from fmpy import simulate_fmu
    from fmpy.validation import validate_fmu
    from gearrattle.fmu_export.export import export_fmu

    fmu = export_fmu(str(MODEL), tmp_path / "DmfFrictionClutch.fmu")
    assert validate_fmu(str(fmu)) == []
    for kind in ("ModelExchange", "CoSimulation"):
        res = simulate_fmu(str(fmu), fmi_type=kind, stop_time=0.05, output_interval=1e-4,
                           output=["mesh1.s", "clutch.w_rel", "arc_spring.w_rel"])
        assert len(res) > 400 and all(np.all(np.isfinite(res[n])) for n in res.dtype.names), kind
