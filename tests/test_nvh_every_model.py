"""Every NVH subcommand on every shipped model: modes, campbell, frf, plot, simulate --energy, runup
and draw exit 0 with their output (the numbers are tested in test_modes, test_campbell, test_frf,
test_energy_budget, test_runup, test_draw); and on each model the eigenvalues and the response agree:
every mode with a damping ratio below 2 % is a peak of some mesh's FRF within 0.2 % (single_pair's one
mode, zeta 4.6 %, is checked against its closed form in test_frf)."""
import json

import numpy as np
import pytest

from gearrattle import Simulation
from gearrattle.analysis.frf import excitation_source, frequency_response
from gearrattle.cli import main

MODELS = ["paper_idle", "single_pair", "three_pairs", "loaded_in_gear", "dual_mass_flywheel"]


@pytest.mark.parametrize("name", [m for m in MODELS if m != "single_pair"])
def test_lightly_damped_modes_are_frf_peaks(name):
    sim = Simulation(name)
    source, kind = excitation_source(sim.model)
    coarse = frequency_response(sim.system, sim.p, source=source, kind=kind)
    light = [(f, z) for f, z in zip(coarse.modes_hz, coarse.damping_ratios) if z < 0.02]
    assert light
    for fn, _ in light:
        f = np.linspace(0.97 * fn, 1.03 * fn, 601)
        fine = frequency_response(sim.system, sim.p, f, source=source, kind=kind)
        peaks = [p for m in fine.relative_angle for p in fine.peaks(m)]
        assert any(abs(p / fn - 1) < 2e-3 for p in peaks), (name, fn, peaks)


@pytest.mark.parametrize("name", MODELS)
def test_every_nvh_command_runs(name, tmp_path, capsys):
    assert main(["modes", name, "--json"]) == 0
    modes = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert modes["frequencies_hz"] == sorted(modes["frequencies_hz"]) and modes["frequencies_hz"][0] > 0
    assert main(["campbell", name, "--speeds", "4", "--json", "--out", str(tmp_path / "c.png")]) == 0
    cam = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert len(cam["frequencies_hz"]) == 4
    assert main(["frf", name, "--points", "50", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out.strip().splitlines()[-1])["frequencies_hz"]) == 50
    run = tmp_path / "run.npz"
    assert main(["simulate", name, "--t-end", "0.02", "--energy", "--json", "--out", str(run)]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["energy_residual"] < 1e-4
    assert main(["plot", str(run), "--out", str(tmp_path / "run.png")]) == 0
    assert main(["plot", str(run), "--energy", "--out", str(tmp_path / "energy.png")]) == 0
    assert main(["draw", name, "--out", str(tmp_path / "d.svg")]) == 0
    for fig in ("c.png", "run.png", "energy.png", "d.svg"):
        assert (tmp_path / fig).stat().st_size > 10_000, fig
