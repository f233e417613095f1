"""The energy balance closes with the parametric work of the time-varying mesh stiffness
(gearrattle.analysis.energy, assembler.potential_rates, simulate --energy, plot --energy)."""
import json

import numpy as np
import pytest

from gearrattle import Simulation
from gearrattle.analysis.energy import energy_budget
from gearrattle.analysis.plots import plot_energy_budget
from gearrattle.assembly import Model, assemble
from gearrattle.assembly.model_file import load_model
from gearrattle.cli import main
from gearrattle.components import GearMesh
from gearrattle.runs.assembled import find_model_file
from gearrattle.solver import solve


@pytest.fixture(scope="module")
def paper_run():
    return Simulation("paper_idle", energy=True).solve(0.3, rtol=1e-9)


def test_paper_model_balance_closes_with_the_parametric_work(paper_run):
    """At rtol 1e-9 the balance closes to 1e-6 of the input work; without the parametric work it
    misses by more (measured 2.9e-6: the stiffness jumps where a pair enters or leaves the mesh)."""
    b = energy_budget(paper_run)
    assert b.residual < 1e-6
    assert b.residual_without_parametric > 1e-6
    assert set(b.parametric) == {"mesh1", "mesh2"} and all(e != 0 for e in b.parametric.values())
    assert sum(b.losses.values()) == pytest.approx(paper_run["energy.dissipated"][-1], rel=1e-12)
    assert b.losses["drag1"] > 0 and b.losses["mesh1"] > 0


def _continuous_stiffness(model):
    """``model`` with each mesh's total contact ratio an integer (2): its stiffness K(phi_P) then has no
    jump (the pair leaving at eps Theta is as stiff as the one entering)."""
    out = Model(model.name)
    for name, c in model.components.items():
        if isinstance(c, GearMesh):
            c = GearMesh(name, **{**c.values, "eps": 2.0, "eps_alpha": 1.4})
        out.add(c)
    for a, b in model.port_connections():
        out.connect(a.path, b.path)
    out.analysis, out.experiment = dict(model.analysis), dict(model.experiment)
    return out


def test_without_stiffness_jumps_the_parametric_work_is_the_law_derived_half_k_prime_quadrature():
    """With a continuous K the parametric work V - V(0) - elastic work equals the quadrature of
    1/2 K'(phi_P) w_P delta^2 differentiated from the law, to the balance's own 1e-6 of the input work
    and within 2 % of itself (measured 0.5 % apart); with the paper's contact ratios it does not."""
    model = _continuous_stiffness(load_model(find_model_file("paper_idle"))[0])
    system = assemble(model, energy=True)
    # atol 100x below the model's: paper_idle's speed_atol (1e-4 rad/s) is sized for the gear index,
    # not for an energy balance to 1e-6 of the input work
    res = solve(system, 0.2, rtol=1e-9, atol_scale=0.01)
    b = energy_budget(res)
    assert b.residual < 1e-6
    for mesh in ("mesh1", "mesh2"):
        exact, smooth = b.parametric[mesh], b.parametric_smooth[mesh]
        assert abs(exact) > 1e-7
        assert abs(smooth - exact) < min(1e-6 * b.input_work, 0.02 * abs(exact))


def test_paper_mesh_stiffness_jumps_carry_part_of_the_parametric_work(paper_run):
    b = energy_budget(paper_run)
    for mesh in ("mesh1", "mesh2"):
        assert abs(b.parametric[mesh] - b.parametric_smooth[mesh]) > 0.1 * abs(b.parametric[mesh])


def test_budget_figure_has_a_bar_per_term(paper_run, tmp_path):
    b = energy_budget(paper_run)
    fig = plot_energy_budget(b, tmp_path / "budget.png", title="paper_idle")
    (ax, *_) = fig.axes
    labels = [t.get_text() for t in ax.get_yticklabels()]
    assert labels[0] == "input work" and labels[-1].startswith("stored")
    assert {f"loss, {n}" for n, e in b.losses.items() if e} <= set(labels)
    assert {"parametric work, mesh1", "parametric work, mesh2"} <= set(labels)
    assert ax.get_xlabel() == "|energy| at the end of the run [J]"
    assert (tmp_path / "budget.png").stat().st_size > 20_000


def test_simulate_energy_json_reports_the_residual_and_plot_draws_the_budget(tmp_path, capsys):
    run = tmp_path / "run.npz"
    assert main(["simulate", "paper_idle", "--t-end", "0.1", "--rtol", "1e-9", "--energy", "--json",
                 "--out", str(run)]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert 0 <= out["energy_residual"] < 1e-6
    assert out["input_work_J"] > 0 and set(out["parametric_work_J"]) == {"mesh1", "mesh2"}
    assert main(["plot", str(run), "--energy", "--out", str(tmp_path / "b.png")]) == 0
    assert (tmp_path / "b.png").stat().st_size > 20_000
    plain = tmp_path / "plain.npz"
    assert main(["simulate", "paper_idle", "--t-end", "0.01", "--out", str(plain)]) == 0
    capsys.readouterr()
    assert main(["plot", str(plain), "--energy", "--out", str(tmp_path / "c.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--energy" in err[0]


@pytest.mark.parametrize("name", ["single_pair", "three_pairs", "loaded_in_gear", "dual_mass_flywheel"])
def test_every_model_closes_its_balance(name):
    res = Simulation(name, energy=True).solve(0.1, rtol=1e-9)
    assert energy_budget(res).residual < 1e-6
