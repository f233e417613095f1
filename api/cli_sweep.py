"""``gearrattle sweep``: the command line of the sweep runner (gearrattle.runs.sweep).

Its usage errors are one line with exit code 2 (the argparse helpers here are shared with
``gearrattle reproduce``, gearrattle.cli_reproduce).  Results go to ``--out``, by default
``gearrattle-results/<sweep file stem>.sqlite`` in the working directory (:data:`DEFAULT_RESULTS_DIR`:
a name no folder of a gearrattle checkout has)."""
from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from .cli import positive_int
from .runs.case_fn import DEFAULT_CASE_FN, resolve_case_fn
from .runs.sweep import run_sweep
from .runs.sweep_spec import SweepError

#: where `gearrattle sweep` and `gearrattle reproduce` write without --out (in the working directory)
DEFAULT_RESULTS_DIR = "gearrattle-results"


class _UsageError(Exception):
    pass


class _ArgumentParser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump, no sys.exit
        raise _UsageError(message)


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return x


def parse(parser: argparse.ArgumentParser, argv: Sequence[str]):
    """(args, None), or (None, exit status) after a one-line usage error (2) or --help (0)."""
    try:
        return parser.parse_args(list(argv)), None
    except _UsageError as exc:
        print(f"{parser.prog}: error: {exc} (see --help)", file=sys.stderr)
        return None, 2
    except SystemExit as exc:  # --help
        return None, (int(exc.code or 0) if not isinstance(exc.code, str) else 2)


def build_parser(prog: str = "gearrattle sweep") -> argparse.ArgumentParser:
    p = _ArgumentParser(
        prog=prog,
        description="Run a parameter sweep: every case of the sweep file through the case function "
        "on a pool of worker processes, results into a SQLite file. Rerunning resumes: finished "
        "cases are skipped, failed ones retried.",
        epilog="exit status: 0 all cases ok, 1 some cases failed, 2 usage or input error, 130 interrupted",
    )
    p.add_argument("sweep_file", help="sweep TOML file (model, preset, outputs, [options], [grid], [[cases]])")
    p.add_argument("-o", "--out", metavar="RESULTS.sqlite",
                   help=f"results file (default: {DEFAULT_RESULTS_DIR}/<sweep file stem>.sqlite in the current "
                   "directory)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on the Dask cluster of this scheduler, e.g. tcp://host:8786 (default: local processes)")
    p.add_argument("--executor", choices=("local", "dask"),
                   help="'dask' without --scheduler starts a private local Dask cluster")
    p.add_argument("-j", "--workers", type=positive_int, metavar="N",
                   help="worker processes (default: number of CPUs)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar or progress lines")
    reuse = p.add_mutually_exclusive_group()
    reuse.add_argument("--isolate", action="store_true",
                       help="local executor: run every case in a fresh worker process (default: the workers "
                       "live for the whole sweep and keep the assembled model between cases)")
    reuse.add_argument("--reuse-workers", action="store_true", help=argparse.SUPPRESS)  # the default now
    p.add_argument("--histories", action="store_true",
                   help="also store each case's time histories as <results stem>.histories/<case id>.npz")
    p.add_argument("--csv", metavar="FILE", help="also export the results of this sweep to a CSV file")
    p.add_argument("--case-fn", default=DEFAULT_CASE_FN, metavar="MODULE:FUNCTION",
                   help=f"case function: an importable module (the current directory is not searched) "
                   f"or path/to/file.py:function (default: {DEFAULT_CASE_FN})")
    p.add_argument("--case-timeout", type=positive_float, metavar="SECONDS",
                   help="stop a case still running after this long and record it as failed (default: "
                   "[options] case_timeout of the sweep file, else 600 s + 60 s x t_end x ensemble)")
    return p


def sweep_main(argv: Sequence[str] | None = None) -> int:
    """``gearrattle sweep`` (``argv`` are the arguments after ``sweep``); returns the exit status."""
    parser = build_parser()
    args, rc = parse(parser, sys.argv[1:] if argv is None else argv)
    if args is None:
        return rc

    try:
        resolve_case_fn(args.case_fn)
        # the sweep file is read by run_sweep, once the local workers are starting
        out = Path(args.out) if args.out else Path(DEFAULT_RESULTS_DIR) / f"{Path(args.sweep_file).stem}.sqlite"
        result = run_sweep(
            args.sweep_file,
            args.case_fn,
            out,
            executor=args.executor,
            scheduler=args.scheduler,
            workers=args.workers,
            progress=not args.no_progress,
            store_histories=args.histories,
            isolate=args.isolate,
            case_timeout=args.case_timeout,
        )
        if args.csv:
            result.to_csv(args.csv)
    except SweepError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted; finished cases are kept, rerun to resume", file=sys.stderr)
        return 130

    print(
        f"{result.spec.path.name}: {result.n_total} cases: {result.n_ok} ok, {result.n_failed} failed"
        f" ({result.n_skipped} already done, {result.n_run} run) in {result.wall_time:.1f} s -> {out}",
        file=sys.stderr,
    )
    failed = result.failed() if result.n_failed else []
    for r in failed[:5]:
        print(f"  failed {r['case_id'][:12]} {json.dumps(r['params'])}: {r['error']}", file=sys.stderr)
    if len(failed) > 5:
        print(f"  ... and {len(failed) - 5} more (see the 'cases' table)", file=sys.stderr)
    return 0 if result.ok else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(sweep_main())
