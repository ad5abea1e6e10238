"""``shbmm synth | model | figure | stats | bench``: the scene, the model and their benchmarks."""

from __future__ import annotations

import time
from pathlib import Path

from shbmm.cli._common import Progress, count, load_model_arg, noise

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    """Register this part's sub-commands on an argparse sub-parser set."""
    s = sub.add_parser("synth", help="render a rig's images to PNG with a CSV manifest")
    s.add_argument(
        "--rig", choices=["pie", "yaleb"], help="camera and light rig (default pie; --layout's own)"
    )
    s.add_argument("--subjects", type=count(1), default=4, help="number of subjects (seeds 0..N-1)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--poses", help="comma-separated pose names (default all)")
    s.add_argument("--illuminations", help="comma-separated illumination names (default all)")
    s.add_argument("--no-shadows", action="store_true", help="turn cast shadows off")
    s.add_argument("--specular", action="store_true", help="add specular highlights")
    s.add_argument("--no-noise", action="store_true", help="turn sensor noise off")
    s.add_argument(
        "--truth",
        action="store_true",
        help="also write per-image ground truth .npz (--layout: the true 68 landmarks as a CSV, "
        "truth_landmarks.csv, in `shbmm landmarks`'s columns)",
    )
    s.add_argument(
        "--layout",
        choices=["manifest", "croppedyale", "pie"],
        default="manifest",
        help="files named and stored as this archive's, no landmarks (croppedyale: the yaleb "
        "rig, 192 x 168 PGM; pie: the pie rig, <subject>_<camera>_<flash>.jpg), to try "
        "eval/croppedyale.toml or eval/pie_folder.toml with --data",
    )
    s.set_defaults(func=_cmd_synth)

    m = sub.add_parser("model", help="build an SHBMM from synthetic exemplars")
    m.add_argument("--exemplars", type=count(2), default=100, help="exemplar faces in the PCA")
    m.add_argument("--resolution", type=count(16), default=113, help="mesh columns")
    m.add_argument("--order", type=int, choices=[0, 1, 2], default=2, help="SH order")
    m.add_argument(
        "--n-shape", type=count(1), default=None, help="shape components kept (default all)"
    )
    m.add_argument(
        "--n-shb", type=count(1), default=None, help="SH-basis components kept (default all)"
    )
    m.add_argument("--out", default="shbmm_model.npz", help="model file to write")
    m.add_argument("--bfm", help="sample the exemplars from a Basel Face Model file (.mat, .h5)")
    m.add_argument(
        "--bfm-landmarks",
        help="the BFM's iBUG landmark vertices: 68 integers, or an eos mapping file (N = vertex)",
    )
    m.add_argument("--seed", type=count(0), default=0, help="of the BFM exemplar draw")
    m.set_defaults(func=_cmd_model)

    f = sub.add_parser("figure", help="regenerate a figure")
    f.add_argument("name", choices=["scene", "shadows"], help="which figure")
    f.add_argument("--out", help="default reports/NAME.png")
    f.add_argument("--model", help="model file (shadows); default: the cached default model")
    f.set_defaults(func=_cmd_figure)

    st = sub.add_parser("stats", help="how synthetic identities differ (anthropometry, PCA)")
    st.add_argument("--subjects", type=count(2), default=200, help="synthetic subjects measured")
    st.add_argument("--exemplars", type=count(2), default=100, help="exemplars of the PCA")
    st.set_defaults(func=_cmd_stats)
    b = sub.add_parser("bench", help="benchmark the scene and model stages, or a whole run")
    b.add_argument(
        "what",
        nargs="?",
        choices=["scene", "fit", "pose", "raster", "run", "compare"],
        default="scene",
        help="which stages to time (run: a whole experiment; compare: a whole "
        "experiment with this code and with --against's, side by side)",
    )
    b.add_argument("experiment", nargs="?", help="experiment file (bench run)")
    b.add_argument(
        "--repeats",
        type=count(1),
        default=None,
        help="timings per stage, median (default 7; bench run: 1)",
    )
    b.add_argument(
        "--cold",
        action="store_true",
        help="bench run from an empty temporary cache (model build included)",
    )
    b.add_argument(
        "--cache",
        help="bench run: cache folder (default $SHBMM_CACHE, else $XDG_CACHE_HOME/shbmm, "
        "else ~/.cache/shbmm)",
    )
    b.add_argument("--out", help="bench run: output folder (default a temporary one)")
    b.add_argument("--workers", type=count(1), default=None, help="bench run: joblib workers")
    b.add_argument(
        "--subjects",
        type=count(2),
        default=None,
        help="bench run: this many subjects (seeds 0..N-1) instead of the protocol's, "
        "to measure how time and memory scale",
    )
    b.add_argument("--against", help="bench compare: a git revision (or a checkout folder)")
    b.add_argument(
        "--edit",
        help="bench compare: 'OLD=NEW', time reruns of the experiment "
        "with OLD replaced by NEW (e.g. a recognizer's metric)",
    )
    b.add_argument("--model", help="model .npz for fit/pose (default: the cached default model)")
    b.add_argument("--model-repeats", type=count(1), default=3, help="timings of the model build")
    b.add_argument("--noise", type=noise, default=0.0, help="landmark noise SD (pose), pixels")
    b.set_defaults(func=_cmd_bench)


def _cmd_synth(args) -> int:
    from shbmm._util.io import check_output
    from shbmm.data.synthetic import synthetic_table, write_synthetic
    from shbmm.scene.render import RenderOptions

    check_output(args.out)
    opts = RenderOptions(
        cast_shadows=not args.no_shadows, specular=args.specular, noise=not args.no_noise
    )
    poses = args.poses.split(",") if args.poses else None
    ills = args.illuminations.split(",") if args.illuminations else None
    if args.layout != "manifest":
        return _synth_archive(args, opts, ills)
    rig = args.rig or "pie"
    total = len(synthetic_table(rig, args.subjects, poses=poses, illuminations=ills))
    t = time.perf_counter()
    man = write_synthetic(
        args.out,
        rig,
        args.subjects,
        poses=poses,
        illuminations=ills,
        options=opts,
        truth=args.truth,
        progress=Progress(total, "rendering"),
    )
    print(
        f"wrote {len(man)} images and {Path(args.out) / 'manifest.csv'} "
        f"in {time.perf_counter() - t:.1f} s"
    )
    return 0


def _synth_archive(args, opts, ills) -> int:
    """``shbmm synth --layout``: an archive's files (:func:`shbmm.data.synthetic.write_archive`)."""
    import numpy as np
    import pandas as pd

    from shbmm._util.io import atomic_write
    from shbmm._util.validation import fail
    from shbmm.data.detect import ibug_columns
    from shbmm.data.synthetic import PIE_CAMERAS, write_archive
    from shbmm.scene.rigs import get_rig

    rig = "yaleb" if args.layout == "croppedyale" else "pie"
    if args.poses or args.rig not in (None, rig):
        fail(None, "--layout", f"{args.layout} has the {rig} rig and its own poses")
    views = args.subjects * (1 if args.layout == "croppedyale" else len(PIE_CAMERAS))
    per_view = len(ills) if ills else len(get_rig(rig).illuminations)
    t = time.perf_counter()
    rows = write_archive(
        args.out,
        args.layout,
        args.subjects,
        illuminations=ills,
        options=opts,
        progress=Progress(views * per_view, "rendering"),
    )
    said = f"wrote {len(rows)} {args.layout} images under {args.out}"
    if args.truth:  # the shbmm landmarks columns, counted from 0
        pts = np.stack(rows["landmarks"].to_numpy())
        xy = np.concatenate([pts[:, :, 0], pts[:, :, 1]], axis=1)
        table = pd.DataFrame(xy, columns=ibug_columns(68))
        table.insert(0, "path", rows["file"])
        csv = table.to_csv(index=False, float_format="%.3f")
        atomic_write(Path(args.out) / "truth_landmarks.csv", csv)
        said += " and truth_landmarks.csv"
    print(f"{said} in {time.perf_counter() - t:.1f} s")
    return 0


def _cmd_model(args) -> int:
    from shbmm._util.io import check_output
    from shbmm.model import build_model

    check_output(args.out, folder=False)
    t = time.perf_counter()
    if args.bfm:
        from shbmm.data.bfm import build_bfm_model

        m = build_bfm_model(
            args.bfm,
            args.exemplars,
            order=args.order,
            n_shape=args.n_shape,
            n_shb=args.n_shb,
            seed=args.seed,
            landmarks=args.bfm_landmarks,
        )
    else:
        m = build_model(
            args.exemplars,
            resolution=args.resolution,
            order=args.order,
            n_shape=args.n_shape,
            n_shb=args.n_shb,
        )
    path = m.save(args.out)
    print(
        f"built SHBMM from {args.exemplars} exemplars in {time.perf_counter() - t:.1f} s: "
        f"{m.n_vertices} vertices, {m.shape_basis.shape[1]} shape and {m.shb_basis.shape[1]} "
        f"SHB components, order {m.order}; wrote {path} (hash {m.hash[:12]})"
    )
    return 0


def _cmd_figure(args) -> int:
    from shbmm._util.io import check_output
    from shbmm.diagnostics.figures import scene_figure, shadow_figure

    out = check_output(args.out or f"reports/{args.name}.png", folder=False)
    path = scene_figure(out) if args.name == "scene" else shadow_figure(out, load_model_arg(args))
    print(f"wrote {path}")
    return 0


def _cmd_stats(args) -> int:
    from shbmm.diagnostics.stats import anthropometry, identity_spread, image_spread, pca_shares
    from shbmm.model import exemplar_vectors
    from shbmm.reporting.tables import markdown_table

    seeds = range(args.subjects)
    print(f"## Anthropometry of {args.subjects} synthetic subjects (mm) beside the reference\n")
    print(markdown_table(anthropometry(seeds)))
    spread = identity_spread(seeds)
    print("\n## Identity spread (front of the face)\n")
    for k, v in spread.items():
        print(f"- {k}: {v:.4f}")
    img = image_spread(range(min(args.subjects, 20)))
    print("\n## Raw-image correlation distance 1 - r (PIE frontal, 21 flashes)\n")
    print(f"- between identities, same light: {img['between']:.3f}")
    print(f"- within an identity, across lights: {img['within']:.3f}")
    shapes, shbs = exemplar_vectors(range(args.exemplars))
    shares = pca_shares(shapes, shbs)
    print(f"\n## PCA of {args.exemplars} exemplars\n")
    print(f"- first 10 shape components hold {shares['shape_top_k']:.1%} of the variance")
    print(
        f"- first 10 SHB components hold {shares['shb_top_k']:.1%} "
        f"(the first alone {shares['shb_first']:.1%}: mostly overall skin tone)"
    )
    return 0


def _print_rows(rows: dict) -> None:
    """A markdown table of ``{case: {column: value}}``."""
    keys = list(next(iter(rows.values())))
    print("| | " + " | ".join(keys) + " |\n|---|" + "---|" * len(keys))
    for case, row in rows.items():
        cells = [f"{row[k]:.3f}" if isinstance(row[k], float) else str(row[k]) for k in keys]
        print(f"| {case} | " + " | ".join(cells) + " |")


def _print_stages(res: dict) -> None:
    print("| stage | median |\n|---|---|")
    for k, v in res.items():
        print(f"| {k} | {v * 1e3:.2f} ms |" if v < 1 else f"| {k} | {v:.2f} s |")


def _cmd_bench(args) -> int:
    from shbmm.diagnostics import bench

    if args.what in ("run", "compare"):
        from shbmm.cli._runs import bench_compare, bench_run

        return (bench_run if args.what == "run" else bench_compare)(args)
    if args.experiment is not None:
        raise ValueError(f"bench {args.what}: takes no experiment file (only bench run does)")
    args.repeats = args.repeats or 7
    if args.what == "fit":
        res = bench.bench_fit(args.repeats, model=load_model_arg(args))
        print(f"machine: {res.pop('machine')}")
        print(f"float32 AᵀA (10000 x 99) rate: {res.pop('gemm_gflops'):.1f} GFLOP/s")
        print(f"median over {args.repeats} fits (subject 0, flash f05)\n")
        _print_rows(res)
    elif args.what == "pose":
        res = bench.bench_pose(args.repeats, model=load_model_arg(args), noise=args.noise)
        print(f"machine: {res.pop('machine')}")
        print(f"fit_pose_shape, median over {args.repeats} (subject 0, {args.noise} px noise)\n")
        _print_rows(res)
    elif args.what == "raster":
        res = bench.bench_raster(args.repeats)
        print(f"machine: {res.pop('machine')}\nmesh: {res.pop('mesh')}")
        print(f"median over {args.repeats} repeats\n")
        _print_stages(res)
    else:
        res = bench.bench_scene(args.repeats, model_repeats=args.model_repeats)
        print(f"machine: {res.pop('machine')}")
        print(f"median over {args.repeats} repeats (model build: {args.model_repeats})\n")
        _print_stages(res)
    return 0
