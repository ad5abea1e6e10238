"""``shbmm run | check``: experiments end to end and the regression gate."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from shbmm.cli._common import Progress, check_workers, count, share

__all__ = [
    "CHECK_STATUS",
    "RUN_STATUS",
    "add_commands",
    "bench_compare",
    "bench_run",
    "skipped_summary",
]


#: ``shbmm check``'s exit statuses by :data:`shbmm.reporting.gate.EXIT` name, for its
#: ``--help`` (here, not imported from the gate: ``--help`` should not load pandas).
CHECK_STATUS = {
    "ok": (0, "pass: every baseline cell is present and none fails"),
    "regression": (1, "regression: a cell below its interval, a paired drop, or missing"),
    "usage": (2, "bad arguments"),
    "invalid": (3, "an unreadable or invalid results, baseline or per_probe.csv file"),
    "incompatible": (4, "the baseline is of another experiment or protocol"),
    "empty": (5, "the baseline gates nothing (no recognizer or no cell)"),
    "self_update": (6, "--update onto its own input"),
    "config_changed": (
        7,
        "another experiment file or model than the baseline's, unless --allow-config-change",
    ),
}

#: ``shbmm run``'s exit statuses, for its ``--help``.
RUN_STATUS = (
    (0, "the run finished and its files are written"),
    (1, "an unexpected error (a traceback on stderr)"),
    (2, "bad input: one line on stderr naming the file, key or argument"),
    (130, "interrupted (Ctrl-C): the workers stopped, the files written so far whole"),
)


def _epilog(statuses) -> str:
    """``exit status: 0 ...; 1 ...`` as one paragraph (argparse re-wraps an epilog)."""
    return "exit status: " + "; ".join(f"{code} {text}" for code, text in statuses)


def add_commands(sub) -> None:
    """Register this part's sub-commands on an argparse sub-parser set."""
    ls = sub.add_parser(
        "list",
        help="the experiments and sweeps that ship with shbmm (shbmm run NAME runs one)",
    )
    ls.set_defaults(func=_cmd_list)
    rn = sub.add_parser(
        "run",
        help="run an experiment file (eval/*.toml), or a shipped one by name, end to end",
        epilog=_epilog(RUN_STATUS) + "; with -q nothing on stdout (the tables are in the files)",
    )
    rn.add_argument(
        "experiment", help="experiment file (TOML), or a shipped experiment's name (shbmm list)"
    )
    rn.add_argument("--out", help="output folder (default reports/<name>)")
    rn.add_argument(
        "--cache",
        help="cache folder (default $SHBMM_CACHE, else $XDG_CACHE_HOME/shbmm, else ~/.cache/shbmm)",
    )
    rn.add_argument(
        "--data",
        help="a data set on disk: its folder (or manifest) in place of the protocol's [data] path",
    )
    rn.add_argument(
        "--workers",
        type=count(1),
        default=None,
        help="override [run] workers (at most the cores unless --force)",
    )
    rn.add_argument("--force", action="store_true", help="allow --workers beyond the cores")
    rn.add_argument(
        "--scheduler",
        help="fit on a Dask cluster: local:N or a scheduler address (optional extra shbmm[dask])",
    )
    rn.set_defaults(func=_cmd_run)

    ck = sub.add_parser(
        "check",
        help="compare results.json with a baseline",
        epilog=_epilog(sorted(CHECK_STATUS.values())),
    )
    ck.add_argument("results", help="results.json of a run")
    ck.add_argument("--baseline", required=True, help="baseline JSON (eval/baselines/*.json)")
    ck.add_argument("--update", action="store_true", help="write the baseline from the results")
    ck.add_argument("--alpha", type=share, default=0.05, help="paired-test significance level")
    ck.add_argument(
        "--allow-config-change",
        action="store_true",
        help="gate results of another experiment file or model than the baseline's (exit 7 "
        "without it); the change is printed",
    )
    ck.set_defaults(func=_cmd_check)

    ex = sub.add_parser(
        "export",
        help="write a finished run in another toolkit's formats",
        description="Write a finished run (a `shbmm run` output folder) in "
        "another toolkit's formats. bob: bob.bio.base's CSVDatabase protocol "
        "files per cell and bob's score files (CSV and four-column text) per "
        "recognizer and cell; scores are similarities, higher is more alike.",
    )
    ex.add_argument("format", choices=["bob"], help="target format")
    ex.add_argument("run", metavar="RUN", help="a `shbmm run` output folder")
    ex.add_argument("--out", required=True, help="output folder")
    ex.set_defaults(func=_cmd_export)


def _cmd_run(args) -> int:
    from shbmm._util.io import check_output
    from shbmm._util.provenance import cache_root
    from shbmm.experiment.config import load_experiment
    from shbmm.studies.runs import run_experiment

    exp = load_experiment(args.experiment, data=args.data)
    out = Path(args.out) if args.out else Path("reports") / exp.name
    check_output(out)  # before anything is built, rendered or fitted
    check_output(cache_root(args.cache), key="--cache")
    check_workers(args.workers, exp.workers, force=args.force, source=args.experiment)
    if args.scheduler is not None:
        from shbmm.pipeline.cluster import parse_scheduler

        parse_scheduler(args.scheduler)
    t = time.perf_counter()
    res = run_experiment(
        exp,
        out,
        cache=args.cache,
        workers=args.workers,
        progress=lambda n: Progress(n, "images"),
        **({"scheduler": args.scheduler} if args.scheduler else {}),
    )
    if getattr(args, "quiet", False):  # the tables are in the files; warnings went to stderr
        return 0
    prov = res["provenance"]
    print(
        f"{exp.name}: {prov['images']} images ({prov['fits_cached']} fits from the cache), "
        f"{skipped_summary(res['skipped'])}, {time.perf_counter() - t:.1f} s; wrote {out}/"
        f"results.json, per_probe.csv, scores.npz, {exp.name}.md/.csv/.tex, "
        f"{exp.name}_cells.csv, cmc, roc, det, "
        f"per_illumination and speed_accuracy .png/.svg, report.html"
        + (f", {exp.name}_lee2005.md/.csv" if (out / f"{exp.name}_lee2005.md").is_file() else "")
    )
    print((out / f"{exp.name}.md").read_text())
    return 0


def skipped_summary(skipped: list[dict]) -> str:
    """What results.json's ``skipped`` holds, counted apart, for the run's summary line.

    Parameters
    ----------
    skipped : list of dict
        ``results["skipped"]`` (``results.schema.json``): a fit that did not converge has no
        ``stage`` (its features are still used); a file of a data set on disk left out of the
        image table has ``stage = "read"`` and a reason ``"<why>: ..."`` (``read``,
        ``landmarks``); a subject left out of a split for want of its gallery image has
        ``stage = "gallery"``.

    Returns
    -------
    str
        ``"K not converged, S skipped (reasons: 2 landmarks, 1 read)"``, the reasons by their
        first word, most frequent first (none: no parenthesis), then ``", G left out of a split
        (no gallery image)"`` when there are such entries.
    """
    from collections import Counter

    fits = [d for d in skipped if "stage" not in d]
    files = [d for d in skipped if d.get("stage") == "read"]
    gallery = [d for d in skipped if d.get("stage") == "gallery"]
    why = Counter(str(d.get("reason", "")).partition(":")[0].strip() or "unknown" for d in files)
    text = f"{len(fits)} not converged, {len(files)} skipped"
    if why:
        ranked = sorted(why.items(), key=lambda kv: (-kv[1], kv[0]))
        text += f" (reasons: {', '.join(f'{n} {reason}' for reason, n in ranked)})"
    if gallery:
        text += f", {len(gallery)} left out of a split (no gallery image)"
    return text


def _cmd_check(args) -> int:
    """Exit status as :data:`shbmm.reporting.gate.EXIT`: 0 pass, 1 regression, 3 to 7 a file
    refused (one line on stderr naming the file and key); argparse's usage errors are 2."""
    from shbmm.reporting.gate import GateError, check_results, make_baseline
    from shbmm.reporting.tables import markdown_table

    try:
        if args.update:
            from shbmm._util.io import check_output

            check_output(args.baseline, key="--baseline", folder=False)
            print(f"wrote baseline {make_baseline(args.results, args.baseline)}")
            return 0
        ok, table = check_results(
            args.results,
            args.baseline,
            alpha=args.alpha,
            allow_config_change=args.allow_config_change,
        )
    except GateError as exc:
        print(f"shbmm check: error: {exc}", file=sys.stderr)
        return exc.status
    # the cell id "<recognizer> | <cells>" as two columns: no '|' inside a printed cell
    parts = table["cell"].str.split(" | ", n=1, regex=False)
    shown = table.drop(columns="cell")
    shown.insert(0, "cell", parts.str[-1])
    shown.insert(0, "recognizer", parts.str[0])
    if not getattr(args, "quiet", False):  # -q: the verdict line alone (and the exit status)
        print(markdown_table(shown, index=False))
    for change in table.attrs.get("config_changed", []):
        print(f"CONFIG CHANGED (--allow-config-change): {change}")
    bad = int((~table["status"].isin(["ok", "new"])).sum())
    gated = int((table["status"] != "new").sum())
    if ok:
        print(f"OK: none of {gated} baseline cells fell below the baseline")
    else:
        print(f"FAIL: {bad} of {gated} baseline cells fell below the baseline or are missing")
    return 0 if ok else 1


def bench_run(args) -> int:
    """``shbmm bench run EXPERIMENT``: the stage table of a run (median over ``--repeats``)."""
    import shutil
    import tempfile

    import numpy as np
    import pandas as pd

    from shbmm._util.io import check_output
    from shbmm._util.provenance import cache_root, machine
    from shbmm.experiment.config import load_experiment
    from shbmm.pipeline.stages import StageClock, peak_rss_mb, stage_table
    from shbmm.reporting.tables import markdown_table
    from shbmm.studies.runs import run_experiment

    if args.experiment is None:
        raise ValueError("bench run: expected an EXPERIMENT file (e.g. eval/table1.toml)")
    exp = load_experiment(args.experiment)
    if args.subjects is not None:  # a scale knob: the protocol's file is not what ran
        import dataclasses

        protocol = dataclasses.replace(exp.protocol, subjects=tuple(range(args.subjects)))
        exp = dataclasses.replace(exp, protocol=protocol)
    repeats = args.repeats or 1
    check_workers(args.workers, exp.workers, force=False, source=args.experiment)
    scratch = Path(tempfile.mkdtemp(prefix="shbmm-bench-"))
    out = check_output(args.out) if args.out else scratch / "out"
    docs, totals = [], []
    try:
        for r in range(repeats):
            cache = scratch / f"cache{r}" if args.cold else cache_root(args.cache)
            clock, t = StageClock(), time.perf_counter()
            res = run_experiment(exp, out, cache=cache, workers=args.workers, clock=clock)
            totals.append(time.perf_counter() - t)
            docs.append(res["provenance"]["stages"])
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    med = {k: float(np.median([d["wall_s"].get(k, 0.0) for d in docs])) for k in docs[0]["wall_s"]}
    doc = {**docs[-1], "wall_s": med}
    table = pd.DataFrame(
        stage_table(doc, float(np.median(totals))),
        columns=["stage", "seconds", "share", "rate", "peak RSS MB"],
    )
    print(f"machine: {machine()}")
    print(
        f"{exp.name}: {len(exp.protocol.subjects)} subjects, "
        f"{res['provenance']['images']} images, {res['provenance']['workers']} "
        f"workers, {'cold (empty cache)' if args.cold else 'cache ' + str(cache)}; median of "
        f"{repeats} run(s); peak RSS {peak_rss_mb():.0f} MB here"
        + (f", {doc['worker_peak_rss_mb']:.0f} MB in a worker" if doc["parallel_wall_s"] else "")
        + "\n"
    )
    print(markdown_table(table, index=False))
    if doc["parallel_wall_s"]:
        print(
            "\nrender, fit, de-light and store run in the workers: their seconds are their "
            f"share of the {doc['parallel_wall_s']:.2f} s the parallel section took"
        )
    return 0


def bench_compare(args) -> int:
    """``shbmm bench compare EXPERIMENT --against REV``: the run's wall time and peak memory
    with REV's code and with this checkout's, side by side (:mod:`shbmm.diagnostics.compare`)."""
    from shbmm._util.provenance import machine
    from shbmm.diagnostics.compare import compare_runs

    if args.experiment is None or not args.against:
        raise ValueError("bench compare: expected an EXPERIMENT file and --against REV")
    edit = None
    if args.edit is not None:
        old, sep, new = args.edit.partition("=")
        if not sep or not old:
            raise ValueError(f"--edit: expected 'OLD=NEW', got {args.edit!r}")
        edit = (old, new)
    res = compare_runs(
        args.experiment,
        args.against,
        repeats=args.repeats or 3,
        cold=args.cold,
        edit=edit,
        workers=args.workers,
    )
    a, b = res["against"], res["this"]
    print(f"machine: {machine()}")
    print(f"{args.experiment}: {res['mode']}, {res['repeats']} run(s) per side, alternating\n")
    print(f"| | {a['label']} | {b['label']} | ratio |\n|---|---|---|---|")
    print(
        f"| median wall time | {a['median_s']:.2f} s | {b['median_s']:.2f} s "
        f"| {res['ratio']:.2f}x |"
    )
    print(
        f"| runs | {', '.join(f'{s:.2f}' for s in a['wall_s'])} s "
        f"| {', '.join(f'{s:.2f}' for s in b['wall_s'])} s | |"
    )
    print(
        f"| peak RSS (largest process) | {a['median_peak_mb']:.0f} MB "
        f"| {b['median_peak_mb']:.0f} MB | |"
    )
    if "first_s" in a:  # the warm modes' first run, from empty caches (one run each)
        print(
            f"| first run, empty cache (model build included) | {a['first_s']:.2f} s, "
            f"{a['first_peak_mb']:.0f} MB | {b['first_s']:.2f} s, {b['first_peak_mb']:.0f} MB "
            f"| {a['first_s'] / b['first_s']:.2f}x |"
        )
    equal, total = res["cells"]
    print(f"\ncells equal (accuracy and probes, recognizers both ran): {equal}/{total}")
    return 0


def _cmd_export(args) -> int:
    from shbmm.reporting.bob import export_bob

    info = export_bob(args.run, args.out)
    print(
        f"wrote {len(info['protocols'])} protocols (bob.bio.base CSVDatabase) and "
        f"{2 * len(info['scores'])} score files under {args.out}/"
    )
    if info["original_directory"] is not None:
        print(f"their path column is relative to original_directory={info['original_directory']}")
    return 0


def _cmd_list(args) -> int:
    from shbmm.experiment.shipped import shipped_experiments, shipped_root

    found = shipped_experiments()
    if not found:
        print("shbmm list: error: no shipped experiments in this installation", file=sys.stderr)
        return 2
    width = max(len(s.name) for s in found)
    for s in found:
        print(f"{s.name:<{width}}  {s.kind:<10}  {s.description}")
    print(f"({len(found)} files in {shipped_root() / 'eval'}; protocols beside them)")
    return 0
