"""``gearrattle reproduce``: the command line of the paper's study (gearrattle.study.reproduce)."""
from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from .cli import positive_int
from .cli_sweep import DEFAULT_RESULTS_DIR, _ArgumentParser, parse, positive_float

#: the output directory without --out
DEFAULT_OUT = f"{DEFAULT_RESULTS_DIR}/reproduce"


def build_parser() -> argparse.ArgumentParser:
    p = _ArgumentParser(
        prog="gearrattle reproduce",
        description="Reproduce the seed paper's numerical study (Figs. 6-12, with ensembles and error bars): "
        "figures, report.md and results.csv in --out. Reruns with the same settings resume.",
        epilog="exit status: 0 ok, 2 usage or input error, 3 some cases failed, 130 interrupted",
    )
    p.add_argument("--out", "-o", default=DEFAULT_OUT, metavar="DIR",
                   help=f"output directory (default: {DEFAULT_OUT} in the current directory)")
    p.add_argument("--ensemble", type=positive_int, default=None, metavar="N",
                   help="runs per case with 1e-9 rad start perturbations (default 8; 4 with --quick)")
    p.add_argument("--workers", "-j", type=positive_int, default=None, metavar="N",
                   help="worker processes (default: the CPUs this process may use)")
    p.add_argument("--quick", action="store_true",
                   help="reduced grid (H_1 in {0, 0.2}, H_2 in {0, 1, 10}), 4 runs of 1 s: for tests")
    p.add_argument("--t-end", type=positive_float, default=None, metavar="S",
                   help="simulated time per run [s] (default: the model's, 3 s)")
    p.add_argument("--transient", type=float, default=None, metavar="S",
                   help="start of the analysis window [s] (default: the model's, 2 s)")
    p.add_argument("--model", default="paper_idle",
                   help="model file with presets starved, full, full_cold (default: the shipped paper_idle)")
    p.add_argument("--formulation", choices=("stickslip", "smooth"), default=None,
                   help="clutch friction law (default: the model file's, stickslip)")
    p.add_argument("--method", default="auto", help="solver method (default: auto)")
    p.add_argument("--rtol", type=positive_float, default=1e-6, help="relative tolerance (default 1e-6)")
    p.add_argument("--seed", type=int, default=0, help="seed of the start perturbations (default 0)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run the cases on this Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--fresh", action="store_true", help="discard the results of an earlier run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bars or progress lines")
    return p


def reproduce_main(argv: Sequence[str] | None = None) -> int:
    """``gearrattle reproduce`` (``argv``: the arguments after ``reproduce``); returns the exit status."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--"]:  # `gearrattle reproduce -- --out ...` (the top-level CLI passes the "--" on)
        argv = argv[1:]
    args, rc = parse(parser, argv)
    if args is None:
        return rc
    # after the arguments: a usage error answers without loading the models' code
    from .assembly.model import ModelError
    from .assembly.model_file import ModelFileError
    from .components.base import ParameterError
    from .components.units import UnitError
    from .study.reproduce import run_study
    from .runs.sweep_spec import SweepError
    try:
        return run_study(args, " ".join(argv))
    except (SweepError, ModelFileError, ModelError, ParameterError, UnitError, ValueError, FileNotFoundError) as exc:
        msg = " ".join(str(exc).split()).strip("'\"")
        print(f"{parser.prog}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted; finished cases are kept in {args.out}/reproduce.sqlite, "
              f"rerun to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(reproduce_main())
