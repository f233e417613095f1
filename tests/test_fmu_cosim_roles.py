"""``gearrattle cosim --fmus``: what the run is rated by (meshes, reference inertia, the friction
element at the cut) comes from the analysis roles that ``export-fmu --pairing`` writes beside the
pairing (fmu_export/pairing.py), never from variable names: a driveline whose components are named
nothing like the paper's gets its gear indices and stuck fraction all the same, and a pairing file
without roles gets none (instead of a guess)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RENAMES = {"flywheel": "disc", "clutch": "damper", "mesh1": "low_pair", "mesh2": "high_pair", "pinion1": "gear_a"}
WINDOW_START = 0.02            # the window: [transient, t_end] with the transient below


def _renamed_model(tmp_path) -> Path:
    import re
    text = (ROOT / "models" / "paper_idle.toml").read_text()
    for old, new in RENAMES.items():
        text = re.sub(rf"\b{old}\b", new, text)
    text = text.replace('transient = "2 s"', f'transient = "{WINDOW_START} s"')
    path = tmp_path / "renamed.toml"
    path.write_text(text)
    return path


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "gearrattle.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=1200)


def test_cosim_of_given_fmus_rates_the_run_by_the_declared_roles(tmp_path):
    model = _renamed_model(tmp_path)
    hyst = ["--set", "damper.H_1=0.2", "--set", "damper.H_2=1"]
    for side in ("engine", "gearbox"):
        r = _cli("export-fmu", model, "--cut", "damper", "--keep", "b", "--side", side, *hyst,
                 "--out", tmp_path / f"{side}.fmu", "--pairing", tmp_path / "pairing.json", cwd=tmp_path)
        assert r.returncode == 0, r.stderr[-2000:]
    roles = json.loads((tmp_path / "pairing.json").read_text())["analysis"]
    assert roles == {"transient": WINDOW_START, "reference": "disc", "meshes": ["low_pair", "high_pair"],
                     "friction": {"element": "damper", "part": "gearbox", "slip_speed": "damper.w_rel_out"}}
    r = _cli("cosim", "--fmus", tmp_path / "engine.fmu", tmp_path / "gearbox.fmu", "--pairing", tmp_path / "pairing.json",
             "--t-end", 0.05, "--json", "--out", tmp_path / "run.npz", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    report = json.loads(r.stdout)
    assert sorted(report["gear_index"]) == ["high_pair", "low_pair"]
    # the same numbers from the recorded signals, by the analysis functions
    from gearrattle.analysis.rattle import gear_index, stuck_fraction
    from gearrattle.results import Result
    res = Result.load(tmp_path / "run.npz")
    w = res.t >= WINDOW_START - 1e-12
    for mesh in ("low_pair", "high_pair"):
        gi = gear_index(res[f"gearbox.{mesh}.a_rel"][w], res["engine.disc.a"][w])
        assert np.isclose(report["gear_index"][mesh], gi, rtol=1e-12)
    assert report["stuck_fraction"] == stuck_fraction(res["gearbox.damper.w_rel_out"][w])

    # a pairing file without roles (a bare list of rows): no rating, and a note saying why
    rows = json.loads((tmp_path / "pairing.json").read_text())["pairing"]
    (tmp_path / "bare.json").write_text(json.dumps(rows))
    r = _cli("cosim", "--fmus", tmp_path / "engine.fmu", tmp_path / "gearbox.fmu", "--pairing", tmp_path / "bare.json",
             "--t-end", 0.01, "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    report = json.loads(r.stdout)
    assert report["gear_index"] == {} and report["stuck_fraction"] is None
    assert "declares no analysis roles" in r.stderr


def test_a_pairing_file_with_malformed_roles_is_one_line_exit_2(tmp_path, capsys):
    from gearrattle.cli_fmu import cosim_main
    (tmp_path / "p.json").write_text(json.dumps({"pairing": [["a", "y", "b", "u"]], "analysis": {"meshes": "mesh1"}}))
    rc = cosim_main(["--fmus", "a.fmu", "b.fmu", "--pairing", str(tmp_path / "p.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "p.json: analysis.meshes must be a list" in err[0]
