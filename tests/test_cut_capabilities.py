"""fmu_export/cut.py reads what components declare: a balanced source (capability 'balance') of any
class gets its monolithic mean as a plain parameter in its part, and the clutch's interface name
follows the 'friction' capability, not a class name."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gearrattle.assembly import Model, assemble
from gearrattle.components import BearingDrag, HarmonicTorque, Inertia, SpringDamper
from gearrattle.fmu_export.cut import cut_model
from component_doubles import Pulsator

ROOT = Path(__file__).resolve().parent.parent


def _driveline(source_cls):
    m = Model("line", [source_cls("src", mean="balance", w_c=20.0, orders=[1.0], amplitudes=[2.0]),
                       Inertia("fly", J=0.1), SpringDamper("shaft", k=500.0, d=0.5), Inertia("wheel", J=0.05),
                       BearingDrag("drag", c_v=0.01)],
              [("src.flange", "fly.flange_a"), ("fly.flange_b", "shaft.flange_a"),
               ("shaft.flange_b", "wheel.flange_a"), ("wheel.flange_b", "drag.flange")])
    m.experiment["speed"] = 20.0
    m.analysis["reference"] = "fly"
    return m


def test_a_balanced_source_of_any_class_gets_the_monolithic_mean_in_its_part():
    means = []
    for cls in (HarmonicTorque, Pulsator):
        model = _driveline(cls)
        mono = assemble(model)
        balanced_mean = float(mono.p0[mono.param_names.index("src.mean")])
        assert balanced_mean > 0                                   # the drag's loss at the start speed
        cut = cut_model(model, "shaft", system=mono)
        part = next(n for n, m in cut.parts.items() if "src" in m.components)
        src = cut.parts[part].components["src"]
        assert type(src) is cls and not src.balanced() and src.values["mean"] == 0.0
        assert cut.overrides[part]["src.mean"] == balanced_mean
        assert any("src.mean fixed" in n for n in cut.notes)
        assert model.components["src"].balanced()                  # the input model is not changed
        means.append(balanced_mean)
    assert means[0] == means[1]


def test_the_motion_input_is_named_input_shaft_only_at_a_friction_element():
    cut = cut_model(_driveline(HarmonicTorque), "shaft")
    assert cut.motion_input == "shaft_motion"                     # a spring has no 'friction' capability
    assert np.isfinite(cut.p_mono).all()


def test_a_clutch_under_another_class_name_still_gives_the_input_shaft():
    from gearrattle.assembly.model_file import load_model
    from gearrattle.components import Clutch

    DryClutch = type("DryClutch", (Clutch,), {})
    model, _ = load_model(ROOT / "models" / "paper_idle.toml")
    renamed = Model(model.name, [DryClutch(c.name, **c.values) if c.name == "clutch" else c
                                 for c in model.components.values()],
                    [(a.path, b.path) for a, b in model.port_connections()])
    renamed.experiment, renamed.analysis = dict(model.experiment), dict(model.analysis)
    assert cut_model(renamed, "clutch").motion_input == "input_shaft"
