"""A co-simulation ensemble against the monolithic one through the command a user runs
(``gearrattle cosim ... --ensemble N --compare --json``), shared by the cut tests."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import chaos_stats  # tests/: the Welch-t agreement sized for P(chance failure)

ROOT = Path(__file__).resolve().parent.parent
MODEL = str(ROOT / "models" / "paper_idle.toml")


def run_compare(args: list[str], parameters: dict, n: int, tmp_path, t_end: float = 1.6) -> tuple[dict, list[str]]:
    """(the JSON report, every stdout line) of ``gearrattle cosim paper_idle --preset starved`` with
    ``args``, ``--set`` for each of ``parameters``, n runs of t_end at 1e-4 s, compared."""
    cmd = [sys.executable, "-m", "gearrattle.cli", "cosim", MODEL, "--preset", "starved", *args,
           *[a for k, v in parameters.items() for a in ("--set", f"{k}={v}")],
           "--t-end", str(t_end), "--step", "1e-4", "--ensemble", str(n), "--compare", "--json",
           "--fmu-dir", str(tmp_path)]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=1800)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = r.stdout.strip().splitlines()
    return json.loads(lines[-1]), lines


def disagreements(report: dict, gi_rel: float, label: str, stuck_rel: float = 0.2) -> list[str]:
    """The checks (stuck fraction to stuck_rel, each G.I. to gi_rel, relative) whose Welch-t statistic
    exceeds its bound of P = 1e-3 over all of them (chaos_stats.agreement), each recorded."""
    co, mono = report["runs"], report["monolithic"]["runs"]
    checks = [("stuck fraction", [x["stuck_fraction"] for x in co], [x["stuck_fraction"] for x in mono], stuck_rel)]
    checks += [(f"G.I. {m}", [x["gear_index"][m] for x in co], [x["gear_index"][m] for x in mono], gi_rel)
               for m in ("mesh1", "mesh2")]
    bad = []
    for what, a, b, rel in checks:
        stat, bound, text = chaos_stats.agreement(a, b, p_fail=1e-3, comparisons=len(checks), rel=rel)
        chaos_stats.record(f"{what} {label}: (|d| - {rel:g}) / se", stat, bound)
        if stat > bound:
            bad.append(f"{what}: {text}")
    return bad
