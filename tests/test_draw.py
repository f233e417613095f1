"""The driveline drawn (issue 15): the schematic's geometry follows the component graph (never the
names), and ``gearrattle draw`` writes it for every shipped model with every component labelled."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from gearrattle.analysis.schematic import disc_heights, layout
from gearrattle.assembly.model_file import load_model, parse_model
from gearrattle.cli import main

MODELS = sorted((Path(__file__).resolve().parent.parent / "models").glob("*.toml"))
MSL = sorted((Path(__file__).resolve().parent.parent / "models" / "msl").glob("*.toml"))


def neighbours(model, name: str, port: str) -> list[str]:
    out = []
    for pa, pb in model.port_connections():
        for mine, other in ((pa, pb), (pb, pa)):
            if mine.component.name == name and mine.name == port:
                out.append(other.component.name)
    return out


@pytest.mark.parametrize("path", MODELS, ids=lambda p: p.stem)
def test_the_layout_places_every_component_once_and_hangs_each_mesh_between_its_shafts(path):
    model, _ = load_model(path)
    sch = layout(model)
    assert set(sch.placed) == set(model.components)
    cells = [(p.x, p.y) for p in sch.placed.values()]
    assert len(set(cells)) == len(cells)                               # no two on one spot
    (root,) = [p for p in sch.placed.values() if (p.x, p.y) == (0, 0)]
    assert root.symbol in ("torque", "motion")                         # the driver on the left
    assert all(p.x >= 0 for p in sch.placed.values())
    meshes = [n for n, c in model.components.items() if "mesh" in c.CAPABILITIES]
    assert meshes
    for m in meshes:
        p = sch.placed[m]
        assert p.vertical and p.symbol == "mesh"
        (above,), (below,) = neighbours(model, m, "flange_a"), neighbours(model, m, "flange_b")
        a, b = sch.placed[above], sch.placed[below]
        assert (a.x, a.y) == (p.x, p.y - 1) and (b.x, b.y) == (p.x, p.y + 1)   # pinion above, wheel below
    assert len(sch.connections) == len(model.connections())


def test_the_layout_does_not_depend_on_the_names():
    """The same driveline with every component renamed is drawn the same."""
    path = next(p for p in MODELS if p.stem == "paper_idle")
    text = path.read_text(encoding="utf-8")
    model, _ = load_model(path)
    names = sorted(model.components, key=len, reverse=True)
    renamed = {n: f"part_{k:02d}" for k, n in enumerate(reversed(names))}
    pattern = re.compile(r"\b(" + "|".join(map(re.escape, names)) + r")\b(?=[.\]\"])")
    other, _ = parse_model(pattern.sub(lambda m: renamed[m.group(1)], text), str(path))
    assert set(other.components) == set(renamed.values())
    ours, theirs = layout(model), layout(other)
    assert {renamed[n]: (p.x, p.y, p.symbol) for n, p in ours.placed.items()} == \
        {n: (p.x, p.y, p.symbol) for n, p in theirs.placed.items()}


SIGNALS = """
[model]
name = "braked"
connections = [["drive.flange", "J1.flange_a"], ["J1.flange_b", "clutch.flange_a"], ["clutch.flange_b", "J2.flange_a"],
               ["force.y", "clutch.f_normalized"], ["torque_signal.y", "drive.tau"]]
[experiment]
speed = "0 rad/s"
[components.J1]
type = "Inertia"
J = 1.0
[components.J2]
type = "Inertia"
J = 2.0
[components.clutch]
type = "FrictionClutch"
fn_max = 20.0
[components.force]
type = "Step"
startTime = 0.1
[components.drive]
type = "Torque"
[components.torque_signal]
type = "Constant"
k = 1.0
"""


def test_a_signal_source_sits_above_what_it_drives_and_its_line_is_a_signal():
    model, _ = parse_model(SIGNALS, "braked.toml")
    sch = layout(model)
    for source, consumer in (("force", "clutch"), ("torque_signal", "drive")):
        s, c = sch.placed[source], sch.placed[consumer]
        assert s.symbol == "signal" and (s.x, s.y) == (c.x, c.y - 1)
    assert sch.signal_ports == {("clutch", "f_normalized"), ("drive", "tau"), ("force", "y"), ("torque_signal", "y")}
    assert [sch.placed[n].x for n in ("drive", "J1", "clutch", "J2")] == [0, 1, 2, 3]


def test_every_registered_component_declares_a_known_symbol():
    from gearrattle.analysis.schematic import SYMBOLS
    from gearrattle.components import COMPONENT_TYPES
    assert {t: cls.SYMBOL for t, cls in COMPONENT_TYPES.items() if cls.SYMBOL not in SYMBOLS} == {}


def test_discs_grow_with_their_inertia():
    model, _ = load_model(next(p for p in MODELS if p.stem == "paper_idle"))
    h = disc_heights(model, low=0.3, high=0.9)
    J = {n: model.components[n].values["J"] for n in h}
    order = sorted(h, key=lambda n: J[n])
    assert [h[n] for n in order] == sorted(h.values())
    assert h[order[0]] == pytest.approx(0.3) and h[order[-1]] == pytest.approx(0.9)


@pytest.mark.parametrize("path", MODELS + MSL, ids=lambda p: p.stem)
def test_gearrattle_draw_writes_every_component_as_searchable_text(path, tmp_path):
    out = tmp_path / f"{path.stem}.svg"
    assert main(["draw", str(path), "--out", str(out)]) == 0
    svg = out.read_text(encoding="utf-8")
    model, _ = load_model(path)
    texts = set(re.findall(r"<text[^>]*>([^<]*)</text>", svg))
    assert set(model.components) <= texts


def test_gearrattle_draw_writes_png_and_refuses_a_bad_output_in_one_line(tmp_path):
    png = tmp_path / "d.png"
    assert main(["draw", "single_pair", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = subprocess.run([sys.executable, "-m", "gearrattle.cli", "draw", "single_pair", "--out", str(tmp_path / "d.txt")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
