"""``shbmm model-order``: accuracy and time against model size, one axis at a time, on held-out
subjects (:mod:`shbmm.studies.modelorder`)."""

from __future__ import annotations

import time
from pathlib import Path

from shbmm._util.validation import arg_type, check_float
from shbmm.cli._common import Progress, check_workers, count

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    """Register this part's sub-commands on an argparse sub-parser set."""
    mo = sub.add_parser(
        "model-order",
        help="sweep the model's size (SH order, beta and alpha "
        "components, mesh resolution) and the image size on held-out subjects; "
        "table and figures",
    )
    mo.add_argument(
        "sweep",
        help="a sweep file (an experiment file with a [sweep] table, e.g. eval/model_order.toml)",
    )
    mo.add_argument("--out", help="output folder (default reports/model_order)")
    mo.add_argument(
        "--cache",
        help="cache folder (default $SHBMM_CACHE, else $XDG_CACHE_HOME/shbmm, else ~/.cache/shbmm)",
    )
    mo.add_argument("--workers", type=count(1), default=None, help="override [run] workers")
    mo.add_argument("--force", action="store_true", help="allow --workers beyond the cores")
    mo.add_argument(
        "--tolerance",
        type=arg_type(float, check_float, low=0, high=1),
        default=0.01,
        help="accuracy (a fraction) the table's auto choice may lose",
    )
    mo.add_argument(
        "--time-subjects",
        type=count(0),
        default=2,
        help="fit these many subjects' images again for each setting, one after "
        "the other on one thread, for the fit times (0: the cached fits' times)",
    )
    mo.set_defaults(func=_cmd_model_order)


def _cmd_model_order(args) -> int:
    from shbmm._util.io import check_output
    from shbmm._util.provenance import cache_root
    from shbmm.studies.modelorder import load_model_sweep, sweep_table
    from shbmm.studies.modelorder_report import write_model_order

    sweep = load_model_sweep(args.sweep)
    out = Path(args.out) if args.out else Path("reports") / "model_order"
    check_output(out)
    check_output(cache_root(args.cache), key="--cache")
    check_workers(args.workers, sweep.experiment.workers, force=args.force, source=args.sweep)
    t = time.perf_counter()
    table = sweep_table(
        sweep,
        cache=args.cache,
        workers=args.workers,
        progress=lambda n: Progress(n, "images"),
        time_subjects=args.time_subjects,
    )
    command = f"shbmm model-order {args.sweep} --out {out}"
    if args.tolerance != 0.01:
        command += f" --tolerance {args.tolerance}"
    if args.time_subjects != 2:
        command += f" --time-subjects {args.time_subjects}"
    paths = write_model_order(
        table, out, command=command, tolerance=args.tolerance, time_subjects=args.time_subjects
    )
    print(
        f"model-order: {table['setting'].nunique()} settings, "
        f"{time.perf_counter() - t:.1f} s; wrote " + ", ".join(str(p) for p in paths.values())
    )
    print(paths["md"].read_text())
    return 0
