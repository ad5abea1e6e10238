"""``shbmm fit | relight | delight-variance | fit-report | shadow-report``: single images and the
checks against the synthetic truth."""

from __future__ import annotations

import sys
from pathlib import Path

from shbmm._util.validation import arg_type, check_int
from shbmm.cli._common import count, load_model_arg, noise, positive
from shbmm.fitting.settings import MAX_ITER, FitSettings

__all__ = ["add_commands"]

#: argparse type of ``--max-iter``: an integer from 1 to :data:`MAX_ITER`.
_max_iter = arg_type(int, check_int, low=1, high=MAX_ITER)
_MAX_ITER_HELP = (
    "most iterations of the ell / beta alternation before the fit stops unconverged "
    f"(1 to {MAX_ITER}; a hard fit, e.g. near profile, may need more)"
)


def add_commands(sub) -> None:
    """Register this part's sub-commands on an argparse sub-parser set."""
    status = (
        "exit status: 0 every fit converged; 1 not fitted (nothing to pose); 2 bad input; "
        "3 fitted and written, but a fit did not converge (one line each on stderr)"
    )
    ft = sub.add_parser("fit", help="fit (alpha, beta, ell) to one image", epilog=status)
    ft.add_argument("image", help="image file (PNG, JPEG, ...)")
    ft.add_argument(
        "--landmarks",
        required=True,
        help="CSV: name,u,v rows or a synth manifest; an iBUG .pts file; or 'detect' (dlib's "
        "68 points on the largest face: pip install 'shbmm[detect]')",
    )
    ft.add_argument("--model", help="model .npz (default: the cached default model)")
    ft.add_argument("--gamma", type=positive, default=None, help="undo this display gamma first")
    ft.add_argument("--max-iter", type=_max_iter, default=FitSettings.max_iter, help=_MAX_ITER_HELP)
    ft.add_argument("--out", required=True, help="output folder")
    ft.set_defaults(func=_cmd_fit)

    rl = sub.add_parser("relight", help="de-light INPUT and re-light it as TARGET", epilog=status)
    rl.add_argument("input", help="image to de-light")
    rl.add_argument("target", help="image whose lighting INPUT takes")
    rl.add_argument(
        "--landmarks",
        required=True,
        help="landmarks of INPUT (as for fit); a manifest with a row per image also gives "
        "TARGET's row, and 'detect' detects on each image",
    )
    rl.add_argument(
        "--target-landmarks",
        help="landmarks of TARGET; required unless --landmarks is 'detect' or a manifest with "
        "a path or image_id column",
    )
    rl.add_argument("--model", help="model .npz (default: the cached default model)")
    rl.add_argument("--gamma", type=positive, default=None, help="undo this display gamma first")
    rl.add_argument("--max-iter", type=_max_iter, default=FitSettings.max_iter, help=_MAX_ITER_HELP)
    rl.add_argument("--out", required=True, help="output folder")
    rl.set_defaults(func=_cmd_relight)

    dv = sub.add_parser(
        "delight-variance", help="per-pixel variation over 40 lightings, before/after de-lighting"
    )
    dv.add_argument("--subject", type=count(0), default=0, help="subject seed")
    dv.add_argument("--pose", default="frontal", help="PIE pose")
    dv.add_argument("--model", help="model .npz (default: the cached default model)")
    dv.set_defaults(func=_cmd_delight)
    fr = sub.add_parser("fit-report", help="fit accuracy against the truth per pose and flash")
    fr.add_argument("--subjects", type=count(1), default=3, help="subjects 0..N-1")
    kind = fr.add_mutually_exclusive_group()
    kind.add_argument("--effects", action="store_true", help="render with shadows and noise")
    kind.add_argument(
        "--band-limited",
        action="store_true",
        help="ideal render shaded with the lights' order-2 SH irradiance (no terminator)",
    )
    fr.add_argument("--noise", type=noise, default=0.0, help="landmark noise SD in pixels")
    fr.add_argument(
        "--landmark-set",
        choices=["shbmm", "ibug68", "dlib5"],
        default="shbmm",
        help="landmarks that drive the fit: the model's own, iBUG 68, dlib's 5",
    )
    fr.add_argument("--model", help="model .npz (default: the cached default model)")
    fr.set_defaults(func=_cmd_fit_report)

    sr = sub.add_parser(
        "shadow-report", help="cast-shadow detection against the truth (IoU, Eq. 13 vs Eq. 9)"
    )
    sr.add_argument("--subjects", type=count(1), default=3, help="subjects 0..N-1")
    sr.add_argument("--rig", choices=["pie", "yaleb"], default="pie", help="camera and light rig")
    sr.add_argument("--model", help="model .npz (default: the cached default model)")
    sr.set_defaults(func=_cmd_shadow_report)


def _read_inputs(args, pairs):
    """Check ``--out`` and read every ``(image, landmark file)`` of ``pairs`` before any work:
    an output folder that cannot be written, an image file of an absurd size (by its header,
    :data:`shbmm._util.io.MAX_IMAGE_SIDE`) or unreadable, and a landmark file that is wrong
    (unknown or repeated names, another image's manifest row) each end the command with one
    line, exit 2. Returns the model and ``[(image array, landmarks)]``."""
    from shbmm._util.io import check_image_file, check_output
    from shbmm.data.images import read_image
    from shbmm.data.landmarks import read_landmarks

    check_output(args.out)
    for image, _ in pairs:
        check_image_file(image)
    images = [read_image(image, gamma=args.gamma) for image, _ in pairs]
    detected = {image: _detected(image) for image, lm in pairs if lm == "detect"}
    model = load_model_arg(args)
    ibug = [lm == "detect" or str(lm).lower().endswith(".pts") for _, lm in pairs]
    if any(ibug):  # iBUG 68 / dlib 5 points
        from shbmm.data.ibug import landmark_model, read_pts

        model = landmark_model(model, "ibug68")
    names = model.mesh.landmark_names
    lms = [
        detected[image]
        if lm == "detect"
        else read_pts(lm)
        if str(lm).lower().endswith(".pts")
        else read_landmarks(lm, names, image=image)
        for image, lm in pairs
    ]
    return model, list(zip(images, lms, strict=True))


def _detected(image):
    """``--landmarks detect``: the 68 iBUG points dlib finds on the image's largest face (one
    line, exit 2, when it finds none: nothing is guessed)."""
    from shbmm._util.io import read_png
    from shbmm._util.validation import fail
    from shbmm.data.detect import Detector, require_dlib
    from shbmm.data.ibug import inner_points

    require_dlib(None, "--landmarks")
    det = Detector()
    found = det.detect(read_png(image))
    if found is None:
        fail(None, str(image), f"no face found by {det.describe()}; give --landmarks a file")
    return inner_points(found.points)  # the jaw line is on the silhouette (ibug.inner_points)


def _settings(args) -> FitSettings:
    """The fit settings of ``shbmm fit`` / ``relight``: the project's, with ``--max-iter``."""
    return FitSettings(max_iter=args.max_iter)


def _fit(img, lms, model, settings: FitSettings | None = None):
    """Fit one image (:func:`shbmm.fitting.fit.fit_image`); ``settings`` default the project's."""
    from shbmm.fitting.fit import fit_image

    return fit_image(img, lms, model, settings=settings)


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

    from shbmm._util.io import atomic_write, exif_orientation, write_png
    from shbmm.diagnostics.figures import fit_overview, shadow_overlay
    from shbmm.fitting.lighting import delight

    model, [(img, lms)] = _read_inputs(args, [(args.image, args.landmarks)])
    fit = _fit(img, lms, model, _settings(args))
    out = Path(args.out)
    arrays = fit.arrays()
    with open(args.image, "rb") as fh:  # as read: turned upright (recorded with the fit)
        arrays["exif_orientation"] = np.int8(exif_orientation(fh.read(1 << 16)))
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
    return _converged_status([(args.image, fit)])


#: Exit status of ``shbmm fit`` and ``shbmm relight`` when a fit was made and written but did
#: not converge (1: not fitted at all; 2: bad input).
NOT_CONVERGED = 3


def _converged_status(fits) -> int:
    """0 when every ``(name, fit)`` converged, else :data:`NOT_CONVERGED` with one line on
    stderr per fit that did not (its files are written: the caller decides what to trust)."""
    bad = [(name, f) for name, f in fits if not f.converged]
    for name, f in bad:
        print(
            f"{name}: the fit did not converge ({f.reason or 'no reason given'})", file=sys.stderr
        )
    return NOT_CONVERGED if bad else 0


def _cmd_relight(args) -> int:
    import numpy as np

    from shbmm._util.io import write_png
    from shbmm.diagnostics.figures import relight_figure
    from shbmm.fitting.lighting import delight, frontal_frame, relight

    lm_t = _target_landmarks(args)
    model, [(img_s, lm_s), (img_t, lm_t)] = _read_inputs(
        args, [(args.input, args.landmarks), (args.target, lm_t)]
    )
    settings = _settings(args)
    fit_s, fit_t = _fit(img_s, lm_s, model, settings), _fit(img_t, lm_t, model, settings)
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
    return _converged_status([(args.input, fit_s), (args.target, fit_t)])


def _target_landmarks(args) -> str:
    """The landmark source of ``relight``'s TARGET: ``--target-landmarks``, else ``--landmarks``
    when it can legitimately hold TARGET's own points ('detect', or a manifest whose rows name
    their images, so TARGET's row is looked up); otherwise one line, exit 2, since INPUT's
    landmarks used for another image give a wrong pose and light without any error."""
    from shbmm._util.io import check_output
    from shbmm._util.validation import fail
    from shbmm.data.landmarks import read_csv_rows

    if args.target_landmarks:
        return args.target_landmarks
    lm = str(args.landmarks)
    if lm == "detect":
        return lm
    check_output(args.out)  # the output's problems first, as for every command
    if not lm.lower().endswith(".pts"):
        columns = set(read_csv_rows(Path(lm)).columns)
        if not {"name", "u", "v"} <= columns and columns & {"path", "image_id"}:
            return lm  # a manifest: read_landmarks picks TARGET's own row (or says it has none)
    fail(
        None,
        "--target-landmarks",
        f"required: {lm} holds the landmarks of one image, not TARGET's "
        "(give TARGET's file, a manifest with a row per image, or --landmarks detect)",
    )


def _cmd_delight(args) -> int:
    from shbmm.diagnostics.truth import delighting_variance

    model = load_model_arg(args)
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
    from shbmm.reporting.tables import markdown_table
    from shbmm.scene.render import RenderOptions

    model = load_model_arg(args)
    if args.effects:
        opts, label = RenderOptions(), "default render (shadows, noise, 8 bit)"
    elif args.band_limited:
        opts, label = RenderOptions.ideal(band_limited=True), "ideal render, order-2 SH shading"
    else:
        opts, label = RenderOptions.ideal(), "ideal render"
    df = fit_accuracy(
        model,
        range(args.subjects),
        options=opts,
        landmark_noise=args.noise,
        landmark_set=args.landmark_set,
    )
    print(
        f"fit accuracy, {args.subjects} subjects, {label}, landmark noise {args.noise} px, "
        f"landmarks {args.landmark_set}: "
        "median (max) per pose and flash\n"
    )
    print(markdown_table(fit_accuracy_table(df)))
    print(f"\nconverged: {int(df['converged'].sum())}/{len(df)}")
    return 0


def _cmd_shadow_report(args) -> int:
    from shbmm.diagnostics.truth import shadow_report, shadow_summary
    from shbmm.reporting.tables import markdown_table

    model = load_model_arg(args)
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
