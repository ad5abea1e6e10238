"""``shbmm error-budget``: Table 1 with one stage at a time given the truth."""

from __future__ import annotations

import time
from pathlib import Path

from shbmm.cli._common import Progress, check_workers, count

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    """Register this part's sub-commands on an argparse sub-parser set."""
    eb = sub.add_parser(
        "error-budget",
        help="what each stage costs: the experiment's cells "
        "with one stage at a time given the truth",
    )
    eb.add_argument("experiment", help="experiment file on a synthetic protocol")
    eb.add_argument(
        "--rows",
        nargs="+",
        default=None,
        metavar="ROW",
        help="budget rows to run besides the baseline (default those of "
        "shbmm.studies.budget.ROWS; also landmark-noise)",
    )
    eb.add_argument("--out", help="output folder (default reports/error_budget)")
    eb.add_argument(
        "--keep",
        action="store_true",
        help="keep the rows of the budget already in "
        "--out (same experiment, same baseline) instead of running them again",
    )
    eb.add_argument(
        "--cache",
        help="cache folder (default $SHBMM_CACHE, else $XDG_CACHE_HOME/shbmm, else ~/.cache/shbmm)",
    )
    eb.add_argument("--workers", type=count(1), default=None, help="override [run] workers")
    eb.add_argument("--force", action="store_true", help="allow --workers beyond the cores")
    eb.set_defaults(func=_cmd_error_budget)


def _cmd_error_budget(args) -> int:
    from shbmm._util.io import check_output
    from shbmm._util.provenance import cache_root
    from shbmm._util.validation import check_choice
    from shbmm.experiment.config import load_experiment
    from shbmm.studies.budget import LANDMARK_NOISE, ROWS, run_budget

    exp = load_experiment(args.experiment)
    out = Path(args.out) if args.out else Path("reports") / "error_budget"
    check_output(out)
    check_output(cache_root(args.cache), key="--cache")
    check_workers(args.workers, exp.workers, force=args.force, source=args.experiment)
    known = [*ROWS, LANDMARK_NOISE]
    for i, name in enumerate(args.rows or []):
        check_choice(None, f"--rows[{i}]", name, [r.name for r in known[1:]])
    rows = ROWS if args.rows is None else [r for r in known if r.name in ("baseline", *args.rows)]
    t = time.perf_counter()
    run_budget(
        exp,
        out,
        cache=args.cache,
        workers=args.workers,
        rows=rows,
        progress=lambda row, n: Progress(n, f"{row}: images"),
        keep=args.keep,
    )
    print(
        f"error-budget: {len(rows)} rows, {time.perf_counter() - t:.1f} s; wrote {out}/"
        "error_budget.csv, .md, .json"
    )
    print((out / "error_budget.md").read_text())
    return 0
