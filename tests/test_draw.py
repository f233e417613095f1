"""The driveline drawn (gearrattle.analysis.schematic, plot_driveline, gearrattle draw): laid out from
the model graph for every shipped model, each component drawn where its connections say."""
import numpy as np
import pytest

from gearrattle.analysis.plots import COLUMN, DISC_WIDTH, ROW, plot_driveline
from gearrattle.analysis.schematic import driveline_schematic
from gearrattle.assembly.model_file import load_model
from gearrattle.cli import main
from gearrattle.runs.assembled import find_model_file

MODELS = ["paper_idle", "single_pair", "three_pairs", "loaded_in_gear", "dual_mass_flywheel"]


def _gids(fig):
    ax = fig.axes[0]
    return {a.get_gid(): a for a in [*ax.get_lines(), *ax.patches, *ax.texts, *ax.get_children()] if a.get_gid()}


@pytest.mark.parametrize("name", MODELS)
def test_every_component_is_drawn_from_the_graph(name, tmp_path):
    model = load_model(find_model_file(name))[0]
    sch = driveline_schematic(model)
    fig = plot_driveline(sch, tmp_path / "d.png")
    gids = _gids(fig)
    assert set(sch.bodies) <= set(gids)
    assert {link.name for link in sch.links} <= set(gids)
    assert {a.name for a in sch.attachments} <= set(gids)
    # each spring/clutch zigzag runs from the edge of one of its bodies' discs to the other's
    for link in sch.links:
        line = gids[link.name]
        (x0, y0), (x1, y1) = np.array(line.get_xydata())[[0, -1]]
        a, b = sch.bodies[link.a], sch.bodies[link.b]
        if link.kind != "mesh" and a.y == b.y:
            lo, hi = sorted([a.x, b.x])
            assert sorted([x0, x1]) == pytest.approx([lo * COLUMN + DISC_WIDTH / 2, hi * COLUMN - DISC_WIDTH / 2])
        if link.kind == "mesh":                  # on the segment between the centres, pinion end first
            ca, cb = np.array([a.x * COLUMN, a.y * ROW]), np.array([b.x * COLUMN, b.y * ROW])
            for point in ((x0, y0), (x1, y1)):
                d, e = np.subtract(point, ca), cb - ca
                assert abs(d[0] * e[1] - d[1] * e[0]) < 1e-9 * np.dot(e, e) and 0 < np.dot(d, e) < np.dot(e, e)
            assert np.hypot(x0 - ca[0], y0 - ca[1]) < np.hypot(x1 - ca[0], y1 - ca[1])
    # every component's name is in a label
    text = "\n".join(t.get_text() for t in fig.axes[0].texts)
    assert all(c in text for c in model.components)
    assert (tmp_path / "d.png").stat().st_size > 20_000


@pytest.mark.parametrize("name", ["paper_idle", "three_pairs", "loaded_in_gear", "dual_mass_flywheel"])
def test_engine_on_the_left_and_wheels_below_their_pinions(name):
    model = load_model(find_model_file(name))[0]
    sch = driveline_schematic(model)
    (engine,) = [a for a in sch.attachments if a.kind == "engine"]
    assert sch.bodies[engine.body].x == min(b.x for b in sch.bodies.values())
    for link in sch.links:
        if link.kind == "mesh":
            assert sch.bodies[link.b].y < sch.bodies[link.a].y         # wheel (flange_b) below the pinion
        else:
            assert sch.bodies[link.b].x != sch.bodies[link.a].x or sch.bodies[link.b].y != sch.bodies[link.a].y
    kinds = {link.name: link.kind for link in sch.links}
    if name == "paper_idle":
        assert kinds == {"clutch": "clutch", "shaft": "spring", "mesh1": "mesh", "mesh2": "mesh"}
        assert [a.kind for a in sch.attachments].count("load") == 2


def test_draw_command_writes_svg_and_png_and_refuses_bad_requests(tmp_path, capsys):
    for suffix in ("svg", "png"):
        out = tmp_path / f"d.{suffix}"
        assert main(["draw", "paper_idle", "--out", str(out)]) == 0
        assert out.stat().st_size > 10_000
    assert 'id="mesh1' in (tmp_path / "d.svg").read_text()
    capsys.readouterr()
    for argv in (["no_such_model", "--out", str(tmp_path / "x.svg")], ["paper_idle", "--out", str(tmp_path / "x.txt")]):
        assert main(["draw", *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("gearrattle draw"), err
