"""``shbmm world-size``: accuracy of the learned recognizers against the size of the world set."""

from __future__ import annotations

import time
from pathlib import Path

from shbmm.cli._common import Progress, check_workers, count

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    """Register this part's sub-commands on an argparse sub-parser set."""
    ws = sub.add_parser(
        "world-size",
        help="accuracy of the learned recognizers of an experiment "
        "against the number of world identities they learn on",
    )
    ws.add_argument("experiment", help="an experiment file whose protocol has a [world]")
    ws.add_argument(
        "--sizes",
        type=count(4),
        nargs="+",
        default=None,
        help="world sizes (default 5 10 20 40 80), at most the protocol's world",
    )
    ws.add_argument("--out", help="output folder (default reports/world_size)")
    ws.add_argument(
        "--cache",
        help="cache folder (default $SHBMM_CACHE, else $XDG_CACHE_HOME/shbmm, else ~/.cache/shbmm)",
    )
    ws.add_argument("--workers", type=count(1), default=None, help="override [run] workers")
    ws.add_argument("--force", action="store_true", help="allow --workers beyond the cores")
    ws.set_defaults(func=_cmd_world_size)


def _cmd_world_size(args) -> int:
    from shbmm._util.io import check_output
    from shbmm._util.provenance import cache_root
    from shbmm.experiment.config import load_experiment
    from shbmm.studies.worldsize import SIZES, world_size_curve, write_world_size

    exp = load_experiment(args.experiment)
    out = Path(args.out) if args.out else Path("reports") / "world_size"
    check_output(out)
    check_output(cache_root(args.cache), key="--cache")
    check_workers(args.workers, exp.workers, force=args.force, source=args.experiment)
    t = time.perf_counter()
    sizes = args.sizes or list(SIZES)
    curve = world_size_curve(
        exp, sizes, cache=args.cache, workers=args.workers, progress=lambda n: Progress(n, "images")
    )
    command = f"shbmm world-size {args.experiment} --out {out}"
    if args.sizes:
        command += " --sizes " + " ".join(map(str, sizes))
    paths = write_world_size(curve, out, command=command)
    print(
        f"world-size: {len(sizes)} sizes, {time.perf_counter() - t:.1f} s; wrote "
        + ", ".join(str(p) for p in paths.values())
    )
    print(paths["md"].read_text())
    return 0
