"""``shbmm stability``: stress sweeps, accuracy and convergence against severity per axis."""

from __future__ import annotations

import time
from pathlib import Path

from shbmm.cli._common import Progress, check_workers, count

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    """Register this part's sub-commands on an argparse sub-parser set."""
    st = sub.add_parser(
        "stability",
        help="run stress sweeps (a folder of sweep files) and write "
        "one figure per axis and the summary table",
    )
    st.add_argument("folder", help="folder of sweep files (eval/stability)")
    st.add_argument(
        "--only",
        nargs="+",
        default=None,
        metavar="NAME",
        help="run only these sweeps (by the name = of their file)",
    )
    st.add_argument("--out", help="output folder (default reports/stability)")
    st.add_argument(
        "--cache",
        help="cache folder (default $SHBMM_CACHE, else $XDG_CACHE_HOME/shbmm, else ~/.cache/shbmm)",
    )
    st.add_argument("--workers", type=count(1), default=None, help="override [run] workers")
    st.add_argument("--force", action="store_true", help="allow --workers beyond the cores")
    st.set_defaults(func=_cmd_stability)


def _cmd_stability(args) -> int:
    import pandas as pd

    from shbmm._util.io import check_output
    from shbmm._util.provenance import cache_root
    from shbmm.studies.stability import load_sweeps, run_sweep
    from shbmm.studies.stability_report import write_stability

    sweeps = load_sweeps(args.folder, args.only, key="--only")  # every file checked first
    out = Path(args.out) if args.out else Path("reports") / "stability"
    check_output(out)
    check_output(cache_root(args.cache), key="--cache")
    for sw in sweeps:
        check_workers(args.workers, sw.base.workers, force=args.force, source=str(sw.path))
    t0, parts = time.perf_counter(), []
    for sw in sweeps:
        t = time.perf_counter()
        parts.append(
            run_sweep(
                sw,
                cache=args.cache,
                workers=args.workers,
                progress=lambda n, name=sw.name: Progress(n, f"{name}: images"),
            )
        )
        print(f"stability: {sw.name}: {len(sw.points)} run(s), {time.perf_counter() - t:.1f} s")
    command = f"shbmm stability {args.folder} --out {out}"
    command += " --only " + " ".join(args.only) if args.only else ""
    paths = write_stability(pd.concat(parts, ignore_index=True), out, command=command)
    print(
        f"stability: {len(sweeps)} sweeps, {time.perf_counter() - t0:.1f} s; wrote "
        f"{len(paths)} files under {out}"
    )
    print(paths["summary.md"].read_text())
    return 0
