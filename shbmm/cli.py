"""The ``shbmm`` command.

Bad input ends with one line on stderr naming the file, row or key and what was expected, and
exit status 2; finished files are never lost (every file is written atomically).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

__all__ = ["main"]


class _Progress:
    """A one-line progress counter on stderr, silent when stderr is not a terminal."""

    def __init__(self, total: int, label: str):
        self.total, self.label, self.t0 = total, label, time.perf_counter()
        self.on = sys.stderr.isatty()

    def __call__(self, done: int) -> None:
        if self.on:
            el = time.perf_counter() - self.t0
            eta = el / max(done, 1) * (self.total - done)
            sys.stderr.write(f"\r{self.label}: {done}/{self.total}  {el:5.0f}s  eta {eta:4.0f}s")
            sys.stderr.flush()
            if done >= self.total:
                sys.stderr.write("\n")


def _cmd_synth(args) -> int:
    from shbmm.data.synthetic import synthetic_table, write_synthetic
    from shbmm.scene.render import RenderOptions

    opts = RenderOptions(
        cast_shadows=not args.no_shadows, specular=args.specular, noise=not args.no_noise
    )
    poses = args.poses.split(",") if args.poses else None
    ills = args.illuminations.split(",") if args.illuminations else None
    total = len(synthetic_table(args.rig, args.subjects, poses=poses, illuminations=ills))
    t = time.perf_counter()
    man = write_synthetic(
        args.out,
        args.rig,
        args.subjects,
        poses=poses,
        illuminations=ills,
        options=opts,
        truth=args.truth,
        progress=_Progress(total, "rendering"),
    )
    print(
        f"wrote {len(man)} images and {Path(args.out) / 'manifest.csv'} "
        f"in {time.perf_counter() - t:.1f} s"
    )
    return 0


def _cmd_model(args) -> int:
    from shbmm.model import build_model

    t = time.perf_counter()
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
    from shbmm.diagnostics.figures import scene_figure, shadow_figure

    out = Path(args.out or f"reports/{args.name}.png")
    path = scene_figure(out) if args.name == "scene" else shadow_figure(out, _model(args))
    print(f"wrote {path}")
    return 0


def _cmd_stats(args) -> int:
    from shbmm.diagnostics.stats import anthropometry, identity_spread, image_spread, pca_shares
    from shbmm.evaluation.report import markdown_table
    from shbmm.model import exemplar_vectors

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

    if args.what == "fit":
        res = bench.bench_fit(args.repeats, model=_model(args))
        print(f"machine: {res.pop('machine')}")
        print(f"float32 AᵀA (10000 x 99) rate: {res.pop('gemm_gflops'):.1f} GFLOP/s")
        print(f"median over {args.repeats} fits (subject 0, flash f05)\n")
        _print_rows(res)
    elif args.what == "pose":
        res = bench.bench_pose(args.repeats, model=_model(args), noise=args.noise)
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


def _model(args):
    from shbmm.model import cached_model, load_model

    return load_model(args.model) if args.model else cached_model()


def _fit_one(image_path, landmark_path, model, gamma):
    """Read an image (linearised) and its landmarks, and fit it."""
    from shbmm.data.images import read_image
    from shbmm.data.landmarks import read_landmarks
    from shbmm.fitting.fit import fit_image

    img = read_image(image_path, gamma=gamma)
    lms = read_landmarks(landmark_path, model.mesh.landmark_names, image=image_path)
    return img, lms, fit_image(img, lms, model)


def _detect_shadows(fit, model, img):
    """``(CastShadows, "")`` for the fit, or ``(None, why)`` when the detector refuses it (no
    pose, no order-2 lighting, or no light that explains ℓ)."""
    from shbmm.fitting.shadows import cast_shadow_mask

    try:
        return cast_shadow_mask(fit, model, img), ""
    except ValueError as e:
        return None, str(e)


def _light_line(found, why: str) -> str:
    if found is None:
        return f" no shadow detection ({why});"
    az, el = found.light.azimuth_elevation
    share = found.light.ambient / max(found.light.intensity, 1e-12)
    return (
        f" light az {az:+.0f} el {el:+.0f}, ambient/light {share:.2f},"
        f" {int(found.mask.sum())} shadow pixels;"
    )


def _cmd_fit(args) -> int:
    import numpy as np

    from shbmm._util.io import atomic_write, write_png
    from shbmm.diagnostics.figures import fit_overview, shadow_overlay
    from shbmm.fitting.lighting import delight

    model = _model(args)
    img, lms, fit = _fit_one(args.image, args.landmarks, model, args.gamma)
    out = Path(args.out)
    arrays = fit.arrays()
    if not fit.posed:  # nothing to draw: say why, keep fit.npz
        atomic_write(out / "fit.npz", lambda fh: np.savez(fh, **arrays))
        print(f"{args.image}: not fitted ({fit.reason}); wrote {out / 'fit.npz'}", file=sys.stderr)
        return 1
    found, why = _detect_shadows(fit, model, img)
    if found is not None:
        arrays |= found.arrays()
        write_png(out / "shadows.png", shadow_overlay(img, found.mask))
    atomic_write(out / "fit.npz", lambda fh: np.savez(fh, **arrays))
    fit_overview(img, lms, fit, model, out / "overview.png")
    mask = None if found is None else found.mask
    write_png(
        out / "delit.png", 255.0 * np.nan_to_num(delight(fit, model, image=img, cast_mask=mask))
    )
    y, p, r = fit.pose.angles
    print(
        f"{args.image}: converged={fit.converged}{' (' + fit.reason + ')' if fit.reason else ''}"
        f" yaw {y:+.1f} pitch {p:+.1f} roll {r:+.1f}, residual {fit.residual_rms:.2f} levels,"
        f" {fit.used_share:.0%} of {int(fit.visible.sum())} samples, {fit.iterations} iterations;"
        f"{_light_line(found, why)} wrote {out / 'fit.npz'}, overview.png, delit.png"
        + (", shadows.png" if found is not None else "")
    )
    return 0


def _cmd_relight(args) -> int:
    import numpy as np

    from shbmm._util.io import write_png
    from shbmm.diagnostics.figures import relight_figure
    from shbmm.fitting.lighting import delight, frontal_frame, relight

    model = _model(args)
    lm_t = args.target_landmarks or args.landmarks
    img_s, _, fit_s = _fit_one(args.input, args.landmarks, model, args.gamma)
    img_t, _, fit_t = _fit_one(args.target, lm_t, model, args.gamma)
    for name, f in ((args.input, fit_s), (args.target, fit_t)):
        if not f.posed:
            print(f"{name}: not fitted ({f.reason}); nothing written", file=sys.stderr)
            return 1
    out = Path(args.out)
    panels = {"input": img_s, "target": img_t}
    found, _ = _detect_shadows(fit_s, model, img_s)
    mask = None if found is None else found.mask
    for cs, eq in ((False, "9"), (True, "13")):
        d = 255.0 * np.nan_to_num(
            delight(fit_s, model, image=img_s, cast_shadows=cs, cast_mask=mask)
        )
        write_png(out / f"delit_eq{eq}.png", d)
        panels[f"de-lit (Eq. {eq})"] = d
    for cs, eq in ((False, "12"), (True, "14")):
        rl = np.nan_to_num(
            relight(fit_s, fit_t, model, image=img_s, cast_shadows=cs, cast_mask=mask)
        )
        write_png(out / f"relit_eq{eq}.png", rl)
        panels[f"re-lit (Eq. {eq})"] = rl
    d = delight(fit_s, model, frame=frontal_frame(model))
    write_png(out / "delit_frontal.png", 255.0 * np.nan_to_num(d))
    relight_figure(
        panels,
        out / "relight.png",
        title=f"{Path(args.input).name} re-lit as {Path(args.target).name}",
    )
    print(
        f"input converged={fit_s.converged}, target converged={fit_t.converged}; wrote "
        f"delit_eq9/13.png, relit_eq12/14.png, delit_frontal.png, relight.png to {out}"
    )
    return 0


def _cmd_delight(args) -> int:
    from shbmm.diagnostics.truth import delighting_variance

    model = _model(args)
    res = delighting_variance(model, args.subject, pose=args.pose)
    p = res["paper"]
    print(
        f"per-pixel SD across {res['n_images']} lightings of subject {args.subject} "
        f"({args.pose}), mean over {res['n_pixels']} face pixels, intensity levels:"
    )
    print("| | original | de-lit (Eq. 13) | ratio |\n|---|---|---|---|")
    print(
        f"| shbmm, synthetic PIE | {res['original']:.2f} | {res['delit']:.2f} | "
        f"{res['ratio']:.3f} |"
    )
    print(f"| paper, CMU-PIE | {p['original']:.2f} | {p['delit']:.2f} | {p['ratio']:.3f} |")
    print(f"fits converged: {res['converged']}/{res['n_images']}")
    return 0


def _cmd_fit_report(args) -> int:
    from shbmm.diagnostics.truth import fit_accuracy, fit_accuracy_table
    from shbmm.evaluation.report import markdown_table
    from shbmm.scene.render import RenderOptions

    model = _model(args)
    if args.effects:
        opts, label = RenderOptions(), "default render (shadows, noise, 8 bit)"
    elif args.band_limited:
        opts, label = RenderOptions.ideal(band_limited=True), "ideal render, order-2 SH shading"
    else:
        opts, label = RenderOptions.ideal(), "ideal render"
    df = fit_accuracy(model, range(args.subjects), options=opts, landmark_noise=args.noise)
    print(
        f"fit accuracy, {args.subjects} subjects, {label}, landmark noise {args.noise} px: "
        "median (max) per pose and flash\n"
    )
    print(markdown_table(fit_accuracy_table(df)))
    print(f"\nconverged: {int(df['converged'].sum())}/{len(df)}")
    return 0


def _cmd_shadow_report(args) -> int:
    from shbmm.diagnostics.truth import shadow_report, shadow_summary
    from shbmm.evaluation.report import markdown_table

    model = _model(args)
    table, s = shadow_summary(shadow_report(model, range(args.subjects), rig=args.rig))
    print(
        f"cast shadows on side-lit images ({args.rig}), {args.subjects} subjects: "
        "median per pose and light\n"
    )
    print(markdown_table(table))
    print(
        f"\nEq. 13 closer to the true albedo than Eq. 9 in {s['eq13_better']:.0%} of {s['n']} "
        f"images ({s['eq13_mask_better']:.0%} removing the detected mask); "
        f"median IoU {s['iou']:.3f} (all true shadow pixels), "
        f"{s['iou_visible']:.3f} (pixels losing >= 40 % of their light); "
        f"E_cast alone {s['iou_ecast']:.3f}"
    )
    return 0


def _cmd_run(args) -> int:
    from shbmm.evaluation import load_experiment, run_experiment

    exp = load_experiment(args.experiment)
    out = Path(args.out) if args.out else Path("reports") / exp.name
    t = time.perf_counter()
    res = run_experiment(
        exp, out, cache=args.cache, workers=args.workers, progress=lambda n: _Progress(n, "images")
    )
    prov = res["provenance"]
    print(
        f"{exp.name}: {prov['images']} images ({prov['fits_cached']} fits from the cache), "
        f"{len(res['skipped'])} not converged, {time.perf_counter() - t:.1f} s; wrote {out}/"
        f"results.json, per_probe.csv, {exp.name}.md/.csv/.tex, cmc.png, per_illumination.png,"
        f" report.html"
    )
    print((out / f"{exp.name}.md").read_text())
    return 0


def _cmd_check(args) -> int:
    from shbmm.evaluation.gate import check_results, make_baseline
    from shbmm.evaluation.report import markdown_table

    if args.update:
        path = make_baseline(args.results, args.baseline)
        print(f"wrote baseline {path}")
        return 0
    ok, table = check_results(args.results, args.baseline, alpha=args.alpha)
    print(markdown_table(table, index=False))
    print("OK: no cell below its baseline" if ok else "FAIL: some cells fell below the baseline")
    return 0 if ok else 1


def build_parser() -> argparse.ArgumentParser:
    from shbmm._util.validation import arg_type, check_float, check_int

    def count(low: int):  # an integer >= low: "argument --subjects: expected an integer >= 1, ..."
        return arg_type(int, check_int, low=low)

    positive = arg_type(float, check_float, low=0, low_open=True)
    p = argparse.ArgumentParser(prog="shbmm", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("synth", help="render a rig's images to PNG with a CSV manifest")
    s.add_argument("--rig", choices=["pie", "yaleb"], default="pie")
    s.add_argument("--subjects", type=count(1), default=4, help="number of subjects (seeds 0..N-1)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--poses", help="comma-separated pose names (default all)")
    s.add_argument("--illuminations", help="comma-separated illumination names (default all)")
    s.add_argument("--no-shadows", action="store_true", help="turn cast shadows off")
    s.add_argument("--specular", action="store_true", help="add specular highlights")
    s.add_argument("--no-noise", action="store_true", help="turn sensor noise off")
    s.add_argument("--truth", action="store_true", help="also write per-image ground truth .npz")
    s.set_defaults(func=_cmd_synth)

    m = sub.add_parser("model", help="build an SHBMM from synthetic exemplars")
    m.add_argument("--exemplars", type=count(2), default=100)
    m.add_argument("--resolution", type=count(16), default=113)
    m.add_argument("--order", type=int, choices=[0, 1, 2], default=2)
    m.add_argument("--n-shape", type=count(1), default=None)
    m.add_argument("--n-shb", type=count(1), default=None)
    m.add_argument("--out", default="shbmm_model.npz")
    m.set_defaults(func=_cmd_model)

    f = sub.add_parser("figure", help="regenerate a figure")
    f.add_argument("name", choices=["scene", "shadows"])
    f.add_argument("--out", help="default reports/NAME.png")
    f.add_argument("--model", help="model file (shadows); default: the cached default model")
    f.set_defaults(func=_cmd_figure)

    st = sub.add_parser("stats", help="how synthetic identities differ (anthropometry, PCA)")
    st.add_argument("--subjects", type=count(2), default=200)
    st.add_argument("--exemplars", type=count(2), default=100)
    st.set_defaults(func=_cmd_stats)

    ft = sub.add_parser("fit", help="fit (alpha, beta, ell) to one image")
    ft.add_argument("image")
    ft.add_argument("--landmarks", required=True, help="CSV: name,u,v rows or a synth manifest")
    ft.add_argument("--model", help="model .npz (default: the cached default model)")
    ft.add_argument("--gamma", type=positive, default=None, help="undo this display gamma first")
    ft.add_argument("--out", required=True)
    ft.set_defaults(func=_cmd_fit)

    rl = sub.add_parser("relight", help="de-light INPUT and re-light it as TARGET")
    rl.add_argument("input")
    rl.add_argument("target")
    rl.add_argument("--landmarks", required=True, help="landmarks of INPUT (and TARGET)")
    rl.add_argument("--target-landmarks", help="landmarks of TARGET if in another file")
    rl.add_argument("--model")
    rl.add_argument("--gamma", type=positive, default=None)
    rl.add_argument("--out", required=True)
    rl.set_defaults(func=_cmd_relight)

    dv = sub.add_parser(
        "delight-variance", help="per-pixel variation over 40 lightings, before/after de-lighting"
    )
    dv.add_argument("--subject", type=count(0), default=0)
    dv.add_argument("--pose", default="frontal")
    dv.add_argument("--model")
    dv.set_defaults(func=_cmd_delight)

    rn = sub.add_parser("run", help="run an experiment file (eval/*.toml) end to end")
    rn.add_argument("experiment")
    rn.add_argument("--out", help="output folder (default reports/<name>)")
    rn.add_argument("--cache", help="cache folder (default $SHBMM_CACHE or ~/.cache/shbmm)")
    rn.add_argument("--workers", type=count(1), default=None, help="override [run] workers")
    rn.set_defaults(func=_cmd_run)

    ck = sub.add_parser("check", help="compare results.json with a baseline")
    ck.add_argument("results")
    ck.add_argument("--baseline", required=True)
    ck.add_argument("--update", action="store_true", help="write the baseline from the results")
    alpha = arg_type(float, check_float, low=0, high=1, low_open=True, high_open=True)
    ck.add_argument("--alpha", type=alpha, default=0.05, help="paired-test significance level")
    ck.set_defaults(func=_cmd_check)

    fr = sub.add_parser("fit-report", help="fit accuracy against the truth per pose and flash")
    fr.add_argument("--subjects", type=count(1), default=3)
    kind = fr.add_mutually_exclusive_group()
    kind.add_argument("--effects", action="store_true", help="render with shadows and noise")
    kind.add_argument(
        "--band-limited",
        action="store_true",
        help="ideal render shaded with the lights' order-2 SH irradiance (no terminator)",
    )
    noise = arg_type(float, check_float, low=0)
    fr.add_argument("--noise", type=noise, default=0.0, help="landmark noise SD in pixels")
    fr.add_argument("--model")
    fr.set_defaults(func=_cmd_fit_report)

    sr = sub.add_parser(
        "shadow-report", help="cast-shadow detection against the truth (IoU, Eq. 13 vs Eq. 9)"
    )
    sr.add_argument("--subjects", type=count(1), default=3)
    sr.add_argument("--rig", choices=["pie", "yaleb"], default="pie")
    sr.add_argument("--model")
    sr.set_defaults(func=_cmd_shadow_report)

    b = sub.add_parser("bench", help="benchmark the scene and model stages")
    b.add_argument("what", nargs="?", choices=["scene", "fit", "pose", "raster"], default="scene")
    b.add_argument("--repeats", type=count(1), default=7)
    b.add_argument("--model", help="model .npz for fit/pose (default: the cached default model)")
    b.add_argument("--model-repeats", type=count(1), default=3)
    b.add_argument("--noise", type=noise, default=0.0, help="landmark noise SD (pose), pixels")
    b.set_defaults(func=_cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``shbmm`` command; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"shbmm {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
