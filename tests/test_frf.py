"""Frequency response from the engine excitation (gearrattle.analysis.frf, plot_frf, gearrattle frf)
against closed forms and the modes of the same linearisation."""
import json
import math

import numpy as np
import pytest

from gearrattle import Simulation
from gearrattle.analysis.frf import excitation_source, frequency_response, torque_sources
from gearrattle.analysis.modes import linear_modes
from gearrattle.assembly import Model, assemble
from gearrattle.cli import main
from gearrattle.components import HarmonicTorque, Inertia, SpringDamper
from gearrattle.components.errors import UserError

MODELS = ["paper_idle", "three_pairs", "loaded_in_gear", "dual_mass_flywheel", "single_pair"]


def _two_inertias(J1, J2, k, d, constant=None):
    comps = [HarmonicTorque("engine", mean=0.0, w_c=80.0, orders=[2.0], amplitudes=[5.0]), Inertia("a", J=J1),
             SpringDamper("k", k=k, d=d), Inertia("b", J=J2)]
    conns = [("engine.flange", "a.flange_a"), ("a.flange_b", "k.flange_a"), ("k.flange_b", "b.flange_a")]
    if constant:                                   # a source without orders: not an engine
        comps.append(HarmonicTorque("load", mean=-0.1, w_c=1.0))
        conns.append(("load.flange", "b.flange_b"))
    return Model("two", comps, conns)


def test_two_inertia_chain_against_its_closed_form():
    """T on J1, spring k and damper d to J2: q = phi_2 - phi_1 obeys
    q'' = -(k q + d q') (1/J1 + 1/J2) - T/J1, so Q/T = -(1/J1) / (k/Je - w^2 + i w d/Je)."""
    J1, J2, k, d = 0.1, 0.02, 2.0e3, 0.4
    model = _two_inertias(J1, J2, k, d, constant=True)
    assert torque_sources(model) == ["engine"] and excitation_source(model) == ("engine", "torque")
    f = np.geomspace(0.5, 500.0, 301)
    fr = frequency_response(assemble(model, w0=80.0), freqs_hz=f, source="engine", elements=["k"])
    je = J1 * J2 / (J1 + J2)
    w = 2 * math.pi * f
    closed = -(1 / J1) / (k / je - w ** 2 + 1j * w * d / je)
    np.testing.assert_allclose(fr.relative_angle["k"], closed, rtol=1e-9)
    fn = math.sqrt(k / je) / (2 * math.pi)
    assert fr.modes_hz == pytest.approx([fn], rel=1e-9)
    (peak,) = fr.peaks("k")
    assert peak == pytest.approx(fn, rel=0.03)                           # the grid's spacing is 2.3 %


def test_paper_model_peaks_at_its_lightly_damped_modes():
    """Near each mode with a damping ratio below 0.06 every mesh's |s| has its peak within 2 zeta
    (0.1 % for zeta < 0.01) of the natural frequency; the largest response is the clutch mode's."""
    sim = Simulation("paper_idle")
    coarse = frequency_response(sim.system, sim.p, source="engine")
    light = [(f, z) for f, z in zip(coarse.modes_hz, coarse.damping_ratios) if z < 0.06]
    assert len(light) >= 3
    for fn, zeta in light:
        f = np.linspace(0.9 * fn, 1.1 * fn, 4001)
        fine = frequency_response(sim.system, sim.p, f, source="engine")
        for mesh, h in fine.displacement.items():
            got = f[int(np.argmax(np.abs(h)))]
            assert abs(got / fn - 1) < (1e-3 if zeta < 0.01 else 2 * zeta), (mesh, fn, got)
    for mesh, h in coarse.displacement.items():
        top = coarse.frequencies_hz[int(np.argmax(np.abs(h)))]
        assert top == pytest.approx(coarse.modes_hz[0], rel=0.01)
        acc = coarse.acceleration[mesh]
        np.testing.assert_allclose(np.abs(acc), (2 * np.pi * coarse.frequencies_hz) ** 2 * np.abs(h), rtol=1e-12)


@pytest.mark.parametrize("name", MODELS)
def test_frf_command_on_every_model_with_an_engine(name, tmp_path, capsys):
    fig = tmp_path / "frf.png"
    assert main(["frf", name, "--points", "300", "--json", "--plot", str(fig)]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    sim = Simulation(name)
    assert list(out["meshes"]) == sim.system.info["analysis"]["meshes"]
    assert len(out["frequencies_hz"]) == 300 and out["modes_hz"] == sorted(out["modes_hz"])
    assert out["input_unit"] == ("rad/s" if name == "single_pair" else "N*m")
    for rec in out["meshes"].values():
        assert all(v > 0 for v in rec["s_magnitude"])
        assert rec["peaks_hz"]
    assert fig.stat().st_size > 20_000


def test_imposed_speed_input_of_the_single_pair_against_its_closed_form():
    """single_pair: the wheel on the mesh stiffness behind an imposed pinion speed W e^(i w t).  With
    q = phi_S - n phi_P: q'' = -2 zeta wn q' - wn^2 q - n a_P, so Q/W = -n i w / (wn^2 - w^2 + 2 i zeta wn w),
    wn and zeta those of its one mode (the drag's linearised damping)."""
    sim = Simulation("single_pair")
    assert excitation_source(sim.model) == ("driver", "speed")
    lin = linear_modes(sim.system, sim.p)
    (fn,), (zeta,) = lin.frequencies_hz, lin.damping_ratios
    f = np.array([5.0, 50.0, 0.5 * fn, 2.0 * fn, 5.0 * fn])
    fr = frequency_response(sim.system, sim.p, f, source="driver", kind="speed")
    n = sim.p[sim.system.index("param", "mesh.r_P")] / sim.p[sim.system.index("param", "mesh.r_S")]
    w, wn = 2 * np.pi * f, 2 * np.pi * fn
    closed = -n * 1j * w / (wn ** 2 - w ** 2 + 2j * zeta * wn * w)
    np.testing.assert_allclose(fr.relative_angle["mesh"], closed, rtol=1e-6)
    assert fr.input_unit == "rad/s"


def test_frf_refuses_a_model_without_a_source_with_orders_and_bad_ranges(capsys):
    model = Model("quiet", [HarmonicTorque("load", mean=-0.1, w_c=1.0), Inertia("a", J=1.0)],
                  [("load.flange", "a.flange_a")])
    with pytest.raises(UserError, match="quiet: no source with engine orders"):
        excitation_source(model)
    assert main(["frf", "paper_idle", "--fmin", "100", "--fmax", "10"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--fmin" in err[0]
