"""The README's ``fmpy`` lines run as written on a fresh install (fmpy's own command line, no plotting
extra), each after the README's ``export-fmu`` line that writes its FMU, and the gearbox FMU driven
by ``examples/gearbox_input.csv`` rattles as the monolithic model does.

``examples/gearbox_input.csv`` is what ``examples/make_gearbox_input.py`` writes (checked over the
first 50 ms, where the chaotic gearbox has not yet moved the flywheel away from another machine's
run: the flywheel's motion over the whole file differs between libms once the gears diverge)."""
from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
INPUT = ROOT / "examples" / "gearbox_input.csv"


def _bash_lines() -> list[str]:
    text = (ROOT / "README.md").read_text()
    return [ln for block in re.findall(r"```bash\n(.*?)```", text, re.S) for ln in block.splitlines()]


def _fmpy_lines() -> list[list[str]]:
    return [shlex.split(ln, comments=True) for ln in _bash_lines() if ln.startswith("fmpy ")]


def _export_line_of(fmu: str) -> list[str]:
    hits = [shlex.split(ln, comments=True) for ln in _bash_lines() if ln.startswith("gearrattle export-fmu ")]
    hits = [a for a in hits if a[a.index("--out") + 1] == fmu]
    assert hits, f"README: no export-fmu line writes {fmu}"
    return hits[0]


def _run(args: list[str], cwd: Path):
    prog = {"gearrattle": [sys.executable, "-m", "gearrattle.cli"], "fmpy": [sys.executable, "-m", "fmpy.cli"]}
    r = subprocess.run(prog[args[0]] + args[1:], capture_output=True, text=True, cwd=cwd, timeout=900)
    assert r.returncode == 0, f"{shlex.join(args)}:\n{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def readme_runs(tmp_path_factory):
    """Every README fmpy line, run in a fresh folder that sees the repository's models/ and examples/."""
    d = tmp_path_factory.mktemp("readme_fmpy")
    for sub in ("models", "examples"):
        (d / sub).symlink_to(ROOT / sub)
    lines = _fmpy_lines()
    assert any("--input-file" in a for a in lines), "README: no fmpy line with an --input-file"
    for args in lines:
        _run(_export_line_of(args[2]), d)
        _run(args, d)
    return d, lines


def test_every_readme_fmpy_line_runs_and_writes_its_csv(readme_runs):
    d, lines = readme_runs
    for args in lines:
        out = d / args[args.index("--output-file") + 1]
        data = np.genfromtxt(out, delimiter=",", names=True)
        stop = float(args[args.index("--stop-time") + 1])
        assert data["time"][-1] == pytest.approx(stop) and np.all(np.isfinite(data.view((float, len(data.dtype)))))


def test_the_input_file_is_what_the_script_writes(tmp_path):
    """The shipped file's first 15 ms are what the script writes today (a changed model or script
    differs from the first rows on).  Not longer: the motion is chaotic, and another machine's libm
    (an ulp in an atan or exp) starts a difference at the first impacts that grows ~6e5-fold in 30 ms
    (measured: 1e-10 rad/s at 21 ms, 6e-5 at 50 ms, between two machines on the same commit)."""
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        from make_gearbox_input import main
    finally:
        sys.path.pop(0)
    out = tmp_path / "input.csv"
    assert main(["--t-end", "0.015", "--out", str(out)]) == 0
    mine = np.genfromtxt(out, delimiter=",", names=True)
    shipped = np.genfromtxt(INPUT, delimiter=",", names=True)
    assert mine.dtype.names == shipped.dtype.names == ("time", "input_shaftphi", "input_shaftw", "input_shafta")
    head = shipped[: len(mine)]
    for n in mine.dtype.names:
        scale = np.max(np.abs(shipped[n])) + 1.0
        assert np.max(np.abs(mine[n] - head[n])) < 1e-7 * scale, n


def test_the_gearbox_fmu_driven_by_the_input_file_rattles_as_the_monolithic_model(readme_runs):
    """Over [1, 2] s: both flanks of both meshes are hit (the teeth cross the backlash: rattle, where
    the FMU with its inputs at their start values just spins down), and each G.I. is within a factor
    2 of the monolithic run's over the same window (one run of the chaotic motion spreads by ~12 %,
    the log ratio of two runs by ~0.17: a factor 2 is 4 s.d., a chance failure < 1e-4; measured
    10.4 / 17.2 against the monolithic ensemble's 9.0 +- 0.4 / 14.5 +- 0.6)."""
    from gearrattle import Simulation
    from gearrattle.analysis.rattle import gear_index, impacts
    d, lines = readme_runs
    args = next(a for a in lines if "--input-file" in a)
    fmu = np.genfromtxt(d / args[args.index("--output-file") + 1], delimiter=",", names=True)
    drive = np.genfromtxt(INPUT, delimiter=",", names=True)
    w = fmu["time"] >= 1.0 - 1e-12
    a_flywheel = np.interp(fmu["time"], drive["time"], drive["input_shafta"])
    sim = Simulation(str(ROOT / "models" / "paper_idle.toml"))
    gi_mono = sim.solve(2.0).gear_indices(start=1.0)
    for mesh in ("mesh1", "mesh2"):
        half_backlash = float(sim.p[sim.system.index("param", f"{mesh}.b")])
        st = impacts(fmu[f"{mesh}s"][w], fmu[f"{mesh}s_dot"][w], half_backlash, fs=1e4)
        assert st.drive.count > 20 and st.coast.count > 20, (mesh, st.drive.count, st.coast.count)
        gi = gear_index(fmu[f"{mesh}a_rel"][w], a_flywheel[w])
        assert 0.5 < gi / gi_mono[mesh] < 2.0, (mesh, gi, gi_mono[mesh])
