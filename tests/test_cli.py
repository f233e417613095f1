"""The `gearrattle` command line: simulate / info / components, exit codes, one-line errors."""
import re
import subprocess
import sys

import pytest

from gearrattle.cli import EXIT_USER, build_parser, main
from gearrattle.simulation import Simulation

TINY = """\
[model]
name = "tiny"
connections = [
  ["engine.flange", "fly.flange_a"],
  ["fly.flange_b", "shaft.flange_a"],
  ["shaft.flange_b", "pinion.flange_a"],
  ["pinion.flange_b", "mesh.flange_a"],
  ["mesh.flange_b", "wheel.flange_a"],
  ["wheel.flange_b", "drag.flange"],
]
[experiment]
t_end = "0.05 s"
sample_rate = "2000 Hz"
speed = "750 rev/min"
[analysis]
reference = "fly"
meshes = ["mesh"]
[components.engine]
type = "HarmonicTorque"
mean = "balance"
w_c = "750 rev/min"
orders = [2]
amplitudes = [5.0]
[components.fly]
type = "Inertia"
J = "0.01 kg*m^2"
[components.shaft]
type = "SpringDamper"
k = "500 N*m/rad"
d = "0.01 N*m*s/rad"
[components.pinion]
type = "Inertia"
J = "1e-4 kg*m^2"
[components.wheel]
type = "Inertia"
J = "1e-3 kg*m^2"
[components.drag]
type = "BearingDrag"
T_0 = "0.02 N*m"
[components.mesh]
type = "GearMesh"
r_P = "12 mm"
r_S = "40 mm"
b = "0.04 mm"
k_p = "1e6 N/m"
Z = "10 mm"
R = "8 mm"
z_P = 11
eps = 1.5
eps_alpha = 1.2
[presets.oily]
"mesh.mu" = "0.5 Pa*s"
"mesh.a" = "3 mm"
"""

METHOD = ["--method", "scipy-DOP853"]     # the Python path: no compiler needed, fast on this model


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    f = tmp_path_factory.mktemp("cli") / "tiny.toml"
    f.write_text(TINY)
    return f


@pytest.fixture(scope="module")
def reference_gi(tiny):
    res = Simulation(str(tiny)).solve(0.05, method="scipy-DOP853", rtol=1e-6)
    return res.gear_indices()["mesh"]


def test_simulate_prints_the_gear_index_and_exits_0(tiny, reference_gi, capsys):
    rc = main(["simulate", str(tiny), "--t-end", "0.05", *METHOD])
    out, err = capsys.readouterr()
    assert rc == 0
    assert err == ""
    assert out.startswith("tiny: 0.05 s simulated by scipy-DOP853")
    m = re.search(r"G\.I\. mesh: ([0-9.]+)", out)
    assert m, out
    gi = float(m.group(1))
    assert gi > 0
    # the printed value is the gear index of the same run (3 decimals)
    assert gi == pytest.approx(reference_gi, abs=6e-4)


def test_simulate_json_and_npz_outputs(tiny, reference_gi, tmp_path, capsys):
    import json

    import numpy as np
    out_file = tmp_path / "run.npz"
    rc = main(["simulate", str(tiny), *METHOD, "--json", "--out", str(out_file)])
    out, _ = capsys.readouterr()
    assert rc == 0
    data = json.loads(out.strip().splitlines()[-1])
    assert data["gear_index"]["mesh"] == pytest.approx(reference_gi, rel=1e-9)
    with np.load(out_file) as z:
        assert z["t"][-1] == pytest.approx(0.05)
        assert len(z["t"]) == 101                 # 2 kHz over 0.05 s from the file's experiment
        assert "mesh.a_rel" in z.files               # keyed by signal name (gearrattle.results)
        assert len(z["mesh.a_rel"]) == 101


def test_simulate_with_preset_and_set(tiny, capsys):
    rc = main(["simulate", str(tiny), *METHOD, "--preset", "oily", "--set", "drag.T_0=0.05"])
    out, err = capsys.readouterr()
    assert rc == 0 and "G.I. mesh:" in out and err == ""


def _one_line_error(err, *fragments):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for f in fragments:
        assert f in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("argv_tail, fragments", [
    (["--preset", "dry"], ["dry", "oily"]),
    (["--set", "mesh.nope=1"], ["mesh.nope"]),
    (["--set", "drag.T_0"], ["drag.T_0"]),
    (["--set", "drag.T_0=abc"], ["abc"]),
    (["--set", "drag.T_0=-1"], ["drag.T_0"]),
    (["--t-end", "-1"], ["t_end"]),
    (["--method", "euler"], ["euler"]),
])
def test_simulate_user_errors_exit_2_with_one_line(tiny, argv_tail, fragments, capsys):
    method = [] if "--method" in argv_tail else METHOD
    rc = main(["simulate", str(tiny), *method, *argv_tail])
    out, err = capsys.readouterr()
    assert rc == EXIT_USER == 2
    line = _one_line_error(err, *fragments)
    assert line.startswith("gearrattle simulate: error: ")


def test_broken_model_file_exits_2_without_traceback_in_a_subprocess(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text(TINY.replace('J = "0.01 kg*m^2"', 'J = "0.01 m"'))
    r = subprocess.run([sys.executable, "-m", "gearrattle.cli", "simulate", str(bad), *METHOD],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stdout == ""
    line = _one_line_error(r.stderr, str(bad), "components.fly.J")
    assert line.startswith("gearrattle simulate: error: ")


@pytest.mark.parametrize("text, fragments", [
    ("[model\nname = 1", ["TOML syntax error"]),
    (TINY.replace('type = "GearMesh"', 'type = "Gear"'), ["components.mesh.type", "Gear"]),
    (TINY.replace('["mesh.flange_b", "wheel.flange_a"],', ""), ["unconnected", "mesh.flange_b"]),
    (TINY.replace("k_p = \"1e6 N/m\"\n", ""), ["mesh.k_p", "missing"]),
])
def test_broken_files_exit_2_in_process(tmp_path, text, fragments, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    for cmd in ("simulate", "info"):
        rc = main([cmd, str(bad)])
        _, err = capsys.readouterr()
        assert rc == 2
        _one_line_error(err, *fragments)


def test_missing_model_file_exits_2(tmp_path, capsys):
    rc = main(["simulate", str(tmp_path / "nope.toml")])
    _, err = capsys.readouterr()
    assert rc == 2
    _one_line_error(err, "nope")


def test_info_describes_the_assembled_system(tiny, capsys):
    rc = main(["info", str(tiny)])
    out, err = capsys.readouterr()
    assert rc == 0 and err == ""
    for name in ("fly.dphi", "shaft.phi_rel", "mesh.phi_rel", "mesh.w_rel", "mesh.k_p", "w0"):
        assert name in out
    assert "presets: oily" in out


def test_components_lists_every_component_type(capsys):
    from gearrattle.components import COMPONENT_TYPES
    rc = main(["components"])
    out, _ = capsys.readouterr()
    assert rc == 0
    for name, cls in COMPONENT_TYPES.items():
        assert f"### {name}" in out
        for p in cls.PARAMS:
            assert f"`{p}`" in out


@pytest.mark.parametrize("cmd", ["simulate", "info", "components"])
def test_help_works_for_every_subcommand(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([cmd, "--help"])
    assert e.value.code == 0
    out, _ = capsys.readouterr()
    assert out.startswith(f"usage: gearrattle {cmd}")


def test_top_level_help_lists_the_subcommands(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out, _ = capsys.readouterr()
    for cmd in ("simulate", "info", "components"):
        assert cmd in out
    sub = [a for a in build_parser()._actions if a.dest == "command"][0]
    assert {"simulate", "info", "components"} <= set(sub.choices)


def test_no_subcommand_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as e:
        main([])
    assert e.value.code == 2
