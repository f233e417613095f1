"""Stick/slip across the clutch cut (fmu_export/cut.py, Stick/slip friction next to the cut).

With ``keep="b"`` the gearbox keeps the clutch with its stick/slip modes and receives the
flywheel's angle, speed and acceleration; stuck, the pinion follows the flywheel and the
constraint torque goes to the engine.  The co-simulation then sticks as often as the monolithic
model (before: |slip speed| < 1e-3 rad/s in 0.06 % of the samples against 10-12 %).  With
``keep="a"`` the stuck clutch would make the flywheel follow the pinion (an explicit coupling
through the heavier inertia): there the clutch stays smoothed, as the cut says in its notes.
The default ``keep="auto"`` picks the side with the lighter follower.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
MODEL = str(ROOT / "models" / "paper_idle.toml")
HYSTERESIS = {"clutch.H_1": 0.2, "clutch.H_2": 1.0}


def _cut(keep, parameters=None, at="clutch", formulation=None):
    from gearrattle.fmu_export.cut import cut_model
    from gearrattle.fmu_export.export import load_for_export
    sim = load_for_export(MODEL, preset="starved", parameters={**HYSTERESIS, **(parameters or {})},
                          formulation=formulation)
    kw = {} if keep is None else {"keep": keep}
    return cut_model(sim.model, at, system=sim.system, p=sim.p, **kw)


def test_keep_auto_gives_the_clutch_to_the_side_whose_own_body_is_lighter():
    default = _cut(None)               # the default is auto: the pinion (1.4e-5 kg*m^2) follows the flywheel (0.1)
    assert default.keep == "b" and default.element_part == "gearbox"
    assert default.system("gearbox").mode_names == ["clutch"] and not default.notes[0].startswith("engine: clutch uses")
    assert [c.input for c in default.pairing] == [c.input for c in _cut("b").pairing]
    # the inertias the other way round: the engine side moves the lighter body, so it keeps the clutch
    light = _cut("auto", {"flywheel.J": 1e-6})
    assert light.keep == "a" and light.system("engine").mode_names == ["clutch"]
    # no stick/slip at the cut (the smooth law), or a cut at a connection: keep's own default side a
    assert _cut("auto", formulation="smooth").keep == "a"
    assert _cut("auto", at="flywheel.flange_b--clutch.flange_a").keep == "a"


def test_keep_must_be_one_of_its_choices():
    import pytest
    from gearrattle.fmu_export.cut import CutError
    with pytest.raises(CutError, match="keep must be one of auto, a, b, got 'c'"):
        _cut("c")
    r = subprocess.run([sys.executable, "-m", "gearrattle.cli", "export-fmu", MODEL, "--cut", "clutch", "--keep", "c",
                        "--out", "x.fmu"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 2 and "invalid choice: 'c' (choose from 'auto', 'a', 'b')" in r.stderr


def test_the_side_with_the_lighter_follower_keeps_the_stick_slip_modes():
    b = _cut("b")
    gearbox = b.system("gearbox")
    assert gearbox.mode_names == ["clutch"] and "clutch.w_rel" in gearbox.state_names
    assert "input_shaft.a" in gearbox.input_names
    row = [c for c in b.pairing if c.input == "input_shaft.a"]
    assert [(c.source, c.output, c.target) for c in row] == [("engine", "flywheel.a", "gearbox")]
    assert b.analysis_roles()["friction"] == {"element": "clutch", "part": "gearbox", "slip_speed": "clutch.w_rel_out"}
    # the engine keeps it: the stuck flywheel would follow the 7000x lighter pinion -> smoothed, said
    a = _cut("a")
    engine = a.system("engine")
    assert engine.mode_names == [] and engine.info["smooth_friction"]
    assert "input_shaft.a" not in engine.input_names
    assert any("formulation='smooth'" in n and "unstable" in n for n in a.notes)
    # the same side with the inertias the other way round (a flywheel lighter than the pinion) keeps them
    light = _cut("a", {"flywheel.J": 1e-6})
    assert light.system("engine").mode_names == ["clutch"]


def test_stuck_fraction_and_gear_index_across_the_cut_match_the_monolithic_ensemble(tmp_path):
    """6 co-simulation runs (the default keep, auto: b; starved, H = (0.2, 1) N*m, 1e-4 s, 1.6 s, window [0.8, 1.6] s)
    against 6 monolithic ones, through ``gearrattle cosim --json --compare``.  Each share of stuck
    samples (|slip speed| < 1e-3 rad/s) must agree with the monolithic one to 20 %, each G.I. to
    5 %, up to the sampling error: Welch-t bounds of P = 1e-3 / 6 both tails (three checks), so the
    test fails by chance with probability below 1e-3 for true differences within those margins.
    Measured at 3 s (8 + 8 runs): stuck 11.3 +- 0.4 % vs 11.0 +- 0.5 %; the smoothed clutch
    across the cut gave 0.06 %, which fails here by > 10 standard errors."""
    from cosim_ensemble import disagreements, run_compare
    report, lines = run_compare([], HYSTERESIS, 6, tmp_path)           # keep auto: b
    assert len(lines) == 1, lines[-20:]
    co = report["runs"]
    assert len(co) == len(report["monolithic"]["runs"]) == 6
    bad = disagreements(report, 0.05, "across the cut")
    assert not bad, "co-simulation vs monolithic: " + "; ".join(bad)
    assert abs(report["stuck_fraction"] - sum(x["stuck_fraction"] for x in co) / 6) < 1e-12
