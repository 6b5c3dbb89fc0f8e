"""``auv-excite reproduce``: the command line of :func:`auv_excite.reproduce.report.reproduce`."""

from __future__ import annotations

import sys
from pathlib import Path

from auv_excite.reproduce.report import ReproduceError, ReproduceOptions, reproduce, rerender


def add_reproduce_arguments(parser) -> None:
    """Arguments of ``auv-excite reproduce``."""
    parser.add_argument(
        "--quick",
        action="store_true",
        help="fewer runs, iterations and samples (same code), for CI",
    )
    parser.add_argument(
        "--out",
        default=None,
        help="report folder; default reports/full, or reports/quick with --quick",
    )
    parser.add_argument("--seed", type=int, default=0, help="base seed")
    parser.add_argument(
        "--redesign", action="store_true", help="design every input now instead of reusing profiles"
    )
    parser.add_argument("--designs", default=None, help="folder of design profiles to reuse first")
    parser.add_argument("--workers", type=int, default=2, help="CPU workers")
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="recompute the claims and rewrite report.md from the results.json in --out",
    )


def run_reproduce_cli(args) -> int:
    """Run ``auv-excite reproduce``; returns 0 when it completed (whatever the verdicts)."""
    out = args.out or ("reports/quick" if args.quick else "reports/full")
    try:
        opts = ReproduceOptions(
            out=Path(out),
            quick=args.quick,
            seed=args.seed,
            redesign=args.redesign,
            designs_dir=args.designs,
            workers=args.workers,
        )
    except ReproduceError as exc:
        print(f"auv-excite reproduce: {exc}", file=sys.stderr)
        return 2
    if args.report_only:
        path = opts.out / "results.json"
        if not path.is_file():
            print(f"auv-excite reproduce: {path} does not exist", file=sys.stderr)
            return 2
        rerender(opts.out)
        print(f"report: {opts.out / 'report.md'} (re-rendered from {path})")
        return 0
    cmd = "auv-excite reproduce" + (" --quick" if args.quick else "") + f" --out {out}"
    cmd += f" --seed {args.seed}" + (" --redesign" if args.redesign else "")
    res = reproduce(opts, command=cmd)
    for c in res.claims:
        print(f"{'REPRODUCED' if c.reproduced else 'NOT REPRODUCED'}: {c.sentence}")
    print(f"report: {opts.out / 'report.md'}")
    return 0
