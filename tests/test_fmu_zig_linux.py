"""The linux64 binary built by ziglang's clang (the cross-compiler of ``export-fmu --platforms``)
computes exactly what the default build (the host's cc) computes: the same outputs, bit for bit,
over a short Co-Simulation run in fmpy of the paper's driveline (stick/slip clutch, tooth contact
events, the engine's harmonics through libm).  Both builds use -O2 and -ffp-contract=off (no fused
multiply-adds, fmu_export/export.py) and the same libm at run time, so a difference would be a
compiler's liberty with floating point that the other platforms' binaries could take too.
Skipped without the ziglang package; each run in a subprocess (a crashing binary cannot take pytest down)."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
T_END = 0.05

RUN = """
import json, sys
from fmpy import simulate_fmu
r = simulate_fmu(sys.argv[1], fmi_type="CoSimulation", stop_time=float(sys.argv[2]), output_interval=1e-4)
print(json.dumps({n: r[n].tobytes().hex() for n in r.dtype.names}))
"""


def _outputs(unzipped: Path) -> dict[str, np.ndarray]:
    r = subprocess.run([sys.executable, "-c", RUN, str(unzipped), str(T_END)], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return {n: np.frombuffer(bytes.fromhex(h)) for n, h in json.loads(r.stdout).items()}


def test_zig_linux64_binary_gives_bitwise_the_outputs_of_the_default_build(tmp_path):
    pytest.importorskip("ziglang")
    from gearrattle.fmu_export.build import build_library, cross_toolchain
    from gearrattle.fmu_export.export import EXTRA_CFLAGS
    fmu = tmp_path / "PaperIdle.fmu"
    r = subprocess.run([sys.executable, "-m", "gearrattle.cli", "export-fmu", str(ROOT / "models" / "paper_idle.toml"),
                        "--out", str(fmu)], capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-3000:]
    default = tmp_path / "default"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(default)
    zig = tmp_path / "zig"
    shutil.copytree(default, zig)
    lib = zig / "binaries" / "linux64" / "paper_idle.so"
    build_library(cross_toolchain("linux64"), EXTRA_CFLAGS, zig / "sources", lib)
    assert lib.read_bytes() != (default / "binaries" / "linux64" / "paper_idle.so").read_bytes()   # another compiler
    a, b = _outputs(default), _outputs(zig)
    assert a.keys() == b.keys() and len(a["time"]) == round(T_END / 1e-4) + 1
    differ = [n for n in a if a[n].tobytes() != b[n].tobytes()]
    assert not differ, f"{len(differ)} of {len(a)} signals differ, e.g. {differ[:5]}"
    assert np.ptp(a["mesh1.s"]) > 0          # the run moved
