"""Model files (TOML): the paper model in SI, presets, and one-line errors naming file and key."""
import math
from pathlib import Path

import pytest

from gearrattle.assembly import assemble
from gearrattle.assembly.model_file import ModelFileError, load_model, parse_value
from gearrattle.components import BearingDrag, Clutch, GearMesh, HarmonicTorque, Inertia, SpringDamper

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "models" / "paper_idle.toml"
DEG = math.pi / 180


@pytest.fixture(scope="module")
def paper():
    return load_model(PAPER)


def test_paper_model_has_the_papers_topology(paper):
    model, _ = paper
    types = {n: type(c) for n, c in model.components.items()}
    assert types == {"flywheel": Inertia, "pinion1": Inertia, "wheel1": Inertia, "pinion2": Inertia,
                     "wheel2": Inertia, "shaft": SpringDamper, "clutch": Clutch, "mesh1": GearMesh,
                     "mesh2": GearMesh, "drag1": BearingDrag, "drag2": BearingDrag, "engine": HarmonicTorque}
    conns = {frozenset(c) for c in model.connections()}
    for a, b in [("engine.flange", "flywheel.flange_a"), ("flywheel.flange_b", "clutch.flange_a"),
                 ("clutch.flange_b", "pinion1.flange_a"), ("pinion1.flange_b", "mesh1.flange_a"),
                 ("mesh1.flange_b", "wheel1.flange_a"), ("shaft.flange_b", "pinion2.flange_a"),
                 ("pinion2.flange_b", "mesh2.flange_a"), ("mesh2.flange_b", "wheel2.flange_a")]:
        assert frozenset((a, b)) in conns
    assert model.analysis == {"reference": "flywheel", "meshes": ["mesh1", "mesh2"]}
    assert model.experiment["speed"] == pytest.approx(750 * 2 * math.pi / 60, rel=1e-14)
    assert model.experiment["sample_rate"] == 1e4
    assert model.source == str(PAPER)


def test_paper_model_values_are_converted_to_si(paper):
    model, _ = paper
    c = model["clutch"].values
    assert c["k_c1"] == pytest.approx(0.087 / DEG, rel=1e-14)
    assert c["k_c1"] == pytest.approx(4.98, abs=0.005)            # 0.087 N*m/deg
    assert c["k_c2"] == pytest.approx(61.0 * 180 / math.pi, rel=1e-14)
    assert c["phi"] == pytest.approx(2 * DEG, rel=1e-14)
    # Table 1
    assert model["flywheel"].values["J"] == 0.1
    assert model["pinion1"].values["J"] == pytest.approx(1.38e-5)
    assert model["wheel1"].values["J"] == pytest.approx(1.36e-3)
    assert model["pinion2"].values["J"] == pytest.approx(5.08e-5)
    assert model["wheel2"].values["J"] == pytest.approx(8.49e-4)
    assert model["shaft"].values["k"] == pytest.approx(2.5e4)
    assert model["shaft"].values["d"] == pytest.approx(0.31)
    # Table 2 through from_gear_data (mm, deg -> m, rad)
    m1 = model["mesh1"].values
    assert m1["b"] == pytest.approx(0.04e-3, rel=1e-12)
    assert m1["r_P"] == pytest.approx(13.24e-3 * math.cos(24.1 * DEG), rel=1e-12)
    assert m1["r_S"] == pytest.approx(51.76e-3 * math.cos(24.1 * DEG), rel=1e-12)
    assert m1["Z"] == pytest.approx(13.8e-3, rel=1e-12)
    assert m1["h_min"] == pytest.approx(1e-6, rel=1e-12)
    assert model["mesh2"].values["Z"] == pytest.approx(12.8e-3, rel=1e-12)
    assert model["mesh2"].values["r_P"] == pytest.approx(20.58e-3 * math.cos(17.5 * DEG), rel=1e-12)


@pytest.mark.parametrize("preset, mu, a", [("starved", 0.004, 0.01e-3), ("full", 0.02, 3e-3), ("full_cold", 0.5, 3e-3)])
def test_presets_set_the_lubrication_of_both_meshes(paper, preset, mu, a):
    model, presets = paper
    assert presets[preset] == pytest.approx({"mesh1.mu": mu, "mesh1.a": a, "mesh2.mu": mu, "mesh2.a": a}, rel=1e-12)


def test_presets_apply_to_the_assembled_parameter_vector(paper):
    model, presets = paper
    s = assemble(model)
    p = dict(zip(s.param_names, s.parameter_vector(presets["full_cold"])))
    assert p["mesh1.mu"] == 0.5 and p["mesh2.a"] == pytest.approx(3e-3)
    # the assembled system's start values follow the file
    assert dict(zip(s.param_names, s.p0))["clutch.k_c1"] == pytest.approx(0.087 / DEG, rel=1e-14)


@pytest.mark.parametrize("value, unit, expect", [
    ("0.087 N*m/deg", "N*m/rad", 0.087 * 180 / math.pi), ("2 deg", "rad", 2 * DEG), ("750 rev/min", "rad/s", 25 * math.pi),
    ("20 N/(mm*um)", "N/m^2", 20e9), ("1 um", "m", 1e-6), ("0.3", "m", 0.3), (1.5, "m", 1.5),
    ({"value": 2.0, "unit": "mm"}, "m", 2e-3), (["1 mm", "2 mm"], "m", [1e-3, 2e-3]),
])
def test_value_parsing_with_units(value, unit, expect):
    assert parse_value(value, unit, "x") == pytest.approx(expect, rel=1e-14)


# ------------------------------------------------------------------ malformed files
TINY = """\
[model]
name = "tiny"
connections = [
  ["src.flange", "fly.flange_a"],
  ["fly.flange_b", "spring.flange_a"],
  ["spring.flange_b", "gear.flange_a"],
]
[experiment]
t_end = "0.1 s"
[components.src]
type = "HarmonicTorque"
w_c = "100 rad/s"
orders = [1]
amplitudes = [1.0]
[components.fly]
type = "Inertia"
J = "0.1 kg*m^2"
[components.spring]
type = "SpringDamper"
k = "1000 N*m/rad"
[components.gear]
type = "Inertia"
J = "0.001 kg*m^2"
"""


def test_the_tiny_file_loads_and_assembles(tmp_path):
    f = tmp_path / "tiny.toml"
    f.write_text(TINY)
    model, presets = load_model(f)
    assert presets == {}
    s = assemble(model)
    assert s.state_names == ["fly.dphi", "spring.phi_rel", "fly.dw", "spring.w_rel"]


def test_speed_atol_sets_the_speed_tolerances_but_not_a_smoothed_slip_speed(tmp_path):
    f = tmp_path / "tiny.toml"
    f.write_text(TINY.replace('t_end = "0.1 s"', 't_end = "0.1 s"\nspeed_atol = "3e-5 rad/s"'))
    s = assemble(load_model(f)[0])
    assert dict(zip(s.state_names, s.atol)) == pytest.approx(
        {"fly.dphi": 1e-8, "spring.phi_rel": 1e-9, "fly.dw": 3e-5, "spring.w_rel": 3e-5}, rel=1e-15)
    assert s.content_hash != assemble(load_model(_tiny(tmp_path))[0]).content_hash    # the C differs
    sy = assemble(load_model(PAPER)[0])
    paper = dict(zip(sy.state_names, sy.atol))
    assert paper["clutch.w_rel"] == paper["shaft.w_rel"] == paper["flywheel.dw"] == 1e-4
    assert paper["mesh1.w_rel"] == paper["mesh2.w_rel"] == 1e-5          # mesh_speed_atol
    smooth, _ = load_model(PAPER)
    smooth.components["clutch"].values["formulation"] = "smooth"
    sy = assemble(smooth)
    assert dict(zip(sy.state_names, sy.atol))["clutch.w_rel"] == pytest.approx(0.1 / 1e6)   # 0.1/sigma kept


def test_mesh_speed_atol_sets_only_the_gear_meshes_relative_speeds():
    model, _ = load_model(PAPER)
    model.experiment["mesh_speed_atol"] = 2e-6
    s = assemble(model)
    atol = dict(zip(s.state_names, s.atol))
    assert atol["mesh1.w_rel"] == atol["mesh2.w_rel"] == 2e-6
    assert atol["shaft.w_rel"] == atol["clutch.w_rel"] == 1e-4 and atol["mesh1.phi_rel"] < 1e-8
    assert s.content_hash != assemble(load_model(PAPER)[0]).content_hash              # the C differs


def _tiny(tmp_path):
    f = tmp_path / "tiny_plain.toml"
    f.write_text(TINY)
    return f


BROKEN = {
    "toml_syntax": (('J = "0.1 kg*m^2"', 'J = "0.1 kg*m^2'), [r"TOML syntax error", r"line 17"]),
    "unknown_type": (('type = "SpringDamper"', 'type = "SpringDampr"'),
                     [r"components\.spring\.type", "SpringDampr"]),
    "unknown_param": (('k = "1000 N*m/rad"', 'k = "1000 N*m/rad"\nkk = 3.0'), [r"components\.spring\.kk", "unknown"]),
    "missing_param": (('k = "1000 N*m/rad"\n', ''), [r"spring\.k\b", "missing"]),
    "wrong_unit": (('J = "0.1 kg*m^2"', 'J = "0.1 m"'), [r"fly\.J", r"'m'", r"kg\*m\^2"]),
    "unknown_unit": (('J = "0.1 kg*m^2"', 'J = "0.1 slug*ft^2"'), [r"fly\.J", "slug"]),
    "not_a_number": (('J = "0.1 kg*m^2"', 'J = true'), [r"fly\.J"]),
    "bad_port": (('["spring.flange_b", "gear.flange_a"]', '["spring.flange_b", "gear.flange_c"]'),
                 [r"connections\[2\]", "gear", "flange_c"]),
    "bad_component": (('["spring.flange_b", "gear.flange_a"]', '["spring.flange_b", "gears.flange_a"]'),
                      [r"connections\[2\]", "gears"]),
    "bad_pair": (('["spring.flange_b", "gear.flange_a"]', '["spring.flange_b"]'), [r"connections\[2\]"]),
    "out_of_range": (('J = "0.1 kg*m^2"', 'J = "-0.1 kg*m^2"'), [r"fly\.J", "out of range", r"\(0\.0, inf\)"]),
    "out_of_range_zero": (('k = "1000 N*m/rad"', 'k = "0 N*m/rad"'), [r"spring\.k", "out of range"]),
    "unknown_top_level": (("[experiment]", "[experimnt]"), ["experimnt"]),
    "unknown_experiment_key": (('t_end = "0.1 s"', 't_stop = "0.1 s"'), [r"experiment\.t_stop"]),
    "bad_experiment_value": (('t_end = "0.1 s"', 't_end = "-1 s"'), [r"experiment\.t_end"]),
    "experiment_unit": (('t_end = "0.1 s"', 't_end = "0.1 m"'), [r"experiment\.t_end"]),
    "speed_atol_zero": (('t_end = "0.1 s"', 't_end = "0.1 s"\nspeed_atol = "0 rad/s"'), [r"experiment\.speed_atol"]),
    "speed_atol_unit": (('t_end = "0.1 s"', 't_end = "0.1 s"\nspeed_atol = "1e-5 rad"'), [r"experiment\.speed_atol"]),
    "mesh_speed_atol_negative": (('t_end = "0.1 s"', 't_end = "0.1 s"\nmesh_speed_atol = "-1e-5 rad/s"'),
                                 [r"experiment\.mesh_speed_atol"]),
    "missing_type": (('type = "SpringDamper"\n', ''), [r"components\.spring\.type", "missing"]),
    "bad_orders": (("amplitudes = [1.0]", "amplitudes = [1.0, 2.0]"), [r"src\.amplitudes"]),
    "preset_unknown": (("", '\n[presets.hot]\n"fly.JJ" = 1.0\n'), [r"presets\.hot\.fly\.JJ"]),
    "preset_range": (("", '\n[presets.hot]\n"fly.J" = "-1 kg*m^2"\n'), [r"presets\.hot\.fly\.J", "out of range"]),
    "preset_unit": (("", '\n[presets.hot]\n"fly.J" = "1 m"\n'), [r"presets\.hot\.fly\.J"]),
    "analysis_reference": (("", '\n[analysis]\nreference = "flywheel"\n'), [r"analysis\.reference", "flywheel"]),
    "analysis_meshes": (("", '\n[analysis]\nmeshes = ["spring"]\n'), [r"analysis\.meshes"]),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_malformed_file_gives_one_line_naming_file_and_key(case, tmp_path):
    import re
    (old, new), patterns = BROKEN[case]
    if old:
        assert old in TINY
        text = TINY.replace(old, new, 1)
    else:
        text = TINY + new
    f = tmp_path / f"{case}.toml"
    f.write_text(text)
    with pytest.raises(ModelFileError) as e:
        load_model(f)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(f"{f}: ")
    for pat in patterns:
        assert re.search(pat, msg), (pat, msg)


def test_gear_data_errors_name_the_key(tmp_path):
    text = PAPER.read_text()
    bad = text.replace('face_width_P = "17 mm"', 'face_width_P = "17 deg"', 1)
    f = tmp_path / "gd.toml"
    f.write_text(bad)
    with pytest.raises(ModelFileError, match=r"components\.mesh1\.face_width_P") as e:
        load_model(f)
    assert "\n" not in str(e.value)
    f.write_text(text.replace("z_P = 11\n", "z_P = 11\nz_Q = 3\n", 1))
    with pytest.raises(ModelFileError, match=r"components\.mesh1\.z_Q"):
        load_model(f)
    f.write_text(text.replace("z_P = 11\n", "", 1))
    with pytest.raises(ModelFileError, match=r"components\.mesh1.*z_P"):
        load_model(f)
    f.write_text(text.replace('a = "0.01 mm"', 'a = "6 mm"', 1))      # beyond the 5.42 mm tooth height
    with pytest.raises(ModelFileError, match=r"mesh1\.a"):
        load_model(f)


def test_missing_file_is_a_model_file_error(tmp_path):
    with pytest.raises(ModelFileError, match="nope.toml"):
        load_model(tmp_path / "nope.toml")
