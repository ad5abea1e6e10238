"""Checks of face synthesis on synthetic scenes with truth (Sec. 5.1 of Zhang et al. 2005).

* :func:`delighting_variance`: over the 40 lightings of one subject in one pose (22 single-light
  images with ambient and 18 multi-light sums, as the paper's data), the per-pixel standard
  deviation across the images, in intensity levels, averaged over face pixels, before and after
  de-lighting; the de-lit images are scaled to the inputs' mean intensity. The paper reports
  24.55 before and 6.34 after (ratio 0.258) on CMU-PIE.
* :func:`fit_accuracy`: pose, lighting and residual of fits against the truth, per pose and
  illumination.
* :func:`shadow_agreement`: on side-lit images, the intersection over union of the detected cast
  shadows (:func:`shbmm.fitting.shadows.cast_shadow_mask`; ``E_cast < 0`` beside it) with the true
  cast-shadow mask, and whether Eq. 13 brings the de-lit image closer to the true albedo than
  Eq. 9.
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from shbmm._util.rng import image_seed, named_rng
from shbmm._util.validation import check_choice
from shbmm.data.multilight import combine, draw_combinations
from shbmm.fitting.fit import Fit, FitSettings, fit_image
from shbmm.fitting.lighting import cast_error, delight, frame_of_fit, vertex_terms
from shbmm.fitting.shadows import cast_shadow_mask
from shbmm.model import SHBMM
from shbmm.scene.faces import make_face
from shbmm.scene.render import Rendering, RenderOptions, prepare, render_rig, rig_camera
from shbmm.scene.rigs import get_rig

__all__ = [
    "PAPER_DELIGHT",
    "SHADOW_CASES",
    "delighting_variance",
    "fit_accuracy",
    "fit_accuracy_table",
    "shadow_agreement",
    "shadow_report",
    "shadow_summary",
    "subject_lightings",
]

#: Side-lit cases of :func:`shadow_report` per rig: poses, and lights by name or by Yale subset
#: (PIE flashes at ±45° and ±60°; Yale-B every light of subsets 3 and 4, 35-76° off axis).
SHADOW_CASES = {
    "pie": {"poses": ("frontal", "side"), "lights": ("f04", "f05", "f11", "f12")},
    "yaleb": {"poses": ("frontal",), "subsets": (3, 4)},
}

#: Sec. 5.1 of the paper: per-pixel variation before / after de-lighting, intensity levels.
PAPER_DELIGHT = {"original": 24.55, "delit": 6.34, "ratio": 6.34 / 24.55}


def subject_lightings(
    seed: int,
    *,
    pose: str = "frontal",
    n_multi: int = 18,
    mix_seed: int = 0,
    options: RenderOptions | None = None,
    resolution: int = 113,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str], Rendering]:
    """The paper's 40 lightings of one PIE-like subject and pose.

    Returns
    -------
    images : (22 + n_multi, H, W) ndarray
        The 21 flashes and the ambient image, then ``n_multi`` random 2-4 light sums.
    shadows : (22 + n_multi, H, W) ndarray of bool
        True cast-shadow masks (union over the lights used).
    albedo : (H, W) ndarray
        True albedo under each face pixel (NaN off the face).
    names : list of str
        Illumination names (``multi00 = f03+f11``-style for the sums).
    first : Rendering
        The first rendering (for the geometry and landmarks).
    """
    rig = get_rig("pie")
    face = make_face(seed, resolution=resolution)
    geom = prepare(face, rig_camera(rig, pose))
    names = list(rig.illuminations)
    renders = {
        n: render_rig(
            face, rig, pose, n, options=options, geometry=geom, seed=image_seed(seed, pose, n)
        )
        for n in names
    }
    flashes = [n for n in names if rig.illuminations[n].direction is not None]
    amb = renders[rig.ambient].image
    images = [renders[n].image for n in names]
    shadows = [renders[n].shadow.any(0) for n in names]
    labels = list(names)
    rng = named_rng("truth-multilight", mix_seed, seed, pose)
    for i, (used, w) in enumerate(draw_combinations(flashes, n_multi, rng)):
        images.append(combine(np.stack([renders[n].image for n in used]), amb, w))
        shadows.append(np.logical_or.reduce([renders[n].shadow.any(0) for n in used]))
        labels.append(f"multi{i:02d}=" + "+".join(used))
    albedo = np.full(geom.raster.shape, np.nan)
    albedo[geom.pixels[:, 0], geom.pixels[:, 1]] = geom.albedo
    return np.stack(images), np.stack(shadows), albedo, labels, renders["f08"]


def delighting_variance(
    model: SHBMM,
    seed: int = 0,
    *,
    pose: str = "frontal",
    cast_shadows: bool = True,
    options: RenderOptions | None = None,
    settings: FitSettings | None = None,
) -> dict:
    """Per-pixel variation across one subject's 40 lightings, before and after de-lighting.

    Returns
    -------
    dict
        ``original``, ``delit`` (mean per-pixel SD, levels), ``ratio``, ``n_images``,
        ``n_pixels``, ``converged`` (how many fits converged), ``paper`` (the paper's numbers).
    """
    images, _, _, _, first = subject_lightings(
        seed, pose=pose, options=options, resolution=model.resolution
    )
    lms = first.landmarks
    fits = [fit_image(img, lms, model, settings=settings) for img in images]
    delit = np.stack(
        [
            delight(f, model, image=img, cast_shadows=cast_shadows)
            for f, img in zip(fits, images, strict=True)
        ]
    )
    mask = first.mask & np.isfinite(delit).all(0)
    target = images[:, mask].mean()
    scaled = delit[:, mask] * (target / delit[:, mask].mean(1, keepdims=True))
    orig = float(images[:, mask].std(0).mean())
    out = float(scaled.std(0).mean())
    return {
        "original": orig,
        "delit": out,
        "ratio": out / orig,
        "n_images": len(images),
        "n_pixels": int(mask.sum()),
        "converged": int(sum(f.converged for f in fits)),
        "paper": PAPER_DELIGHT,
    }


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def shadow_agreement(
    fit: Fit, model: SHBMM, image: np.ndarray, render: Rendering, *, found=None
) -> dict:
    """Compare the fit's cast-shadow detection with the truth of a rendering.

    ``found`` is the :class:`shbmm.fitting.shadows.CastShadows` of this fit if already at hand. The
    light each true shadow takes away is computed with the exact clamped cosine, as the default
    renderer shades (on a ``band_limited`` render it is approximate).

    The detection is :func:`shbmm.fitting.shadows.cast_shadow_mask` (ray-cast prior from the fitted
    light decomposition, checked by the expected shadow loss); the Sec. 4.1 error test
    ``E_cast < 0`` (:func:`shbmm.fitting.lighting.cast_error`) is kept as ``iou_ecast`` for
    comparison.

    Returns
    -------
    dict
        Over the face pixels seen by the fit: ``iou``, ``precision``, ``recall`` of the detected
        mask against the true cast-shadow mask (``shadow_pixels`` of them); ``iou_visible``
        against the pixels losing at least ``1 - settings.shadow_ratio`` of their light
        (``visible_shadow_pixels``); ``iou_ecast``; ``undetectable_share``: share of the true
        shadow pixels whose true loss is below 2 sensor-noise SDs (no photometric test can see
        them; a diagnostic, the truth is unchanged); ``light_error_deg``: angle between the
        fitted light direction and the true light (NaN unless exactly one light);
        ``shadow_s``: seconds of the detection; ``albedo_error_eq9``, ``albedo_error_eq13`` and
        ``albedo_error_eq13_mask`` (Eq. 13 removing the detected mask rather than ``E_cast``):
        relative RMS difference of the de-lit image from the true albedo (after the best scale).
    """
    fr = frame_of_fit(fit, model, np.shape(image))
    shading = fr.draw(vertex_terms(fit, model)["shading"], model.triangles)
    seen = np.isfinite(fr.draw(np.where(fit.visible, 0.0, np.nan), model.triangles))
    seen &= render.mask
    e_cast = np.nan_to_num(cast_error(np.asarray(image, float) - shading, fit, shading), nan=0) < 0
    found = found if found is not None else cast_shadow_mask(fit, model, image, frame=fr)
    det = found.mask & seen
    g = render.geometry
    rows, cols = g.pixels[:, 0], g.pixels[:, 1]
    # share of each pixel's irradiance that its cast shadows take away
    direct = np.maximum(g.normals @ render.directions.T, 0.0) * render.intensities  # (p, k)
    taken = (direct * render.shadow[:, rows, cols].T).sum(1)
    lost = taken / (render.ambient + direct.sum(1))
    truth = render.shadow.any(0)
    strong = np.zeros_like(truth)
    strong[rows, cols] = lost >= 1.0 - fit.settings.shadow_ratio
    o = render.options
    faint = np.zeros_like(truth)
    lit = g.albedo * (render.ambient + direct.sum(1)) * o.gain
    noise_sd = np.sqrt(o.read_noise**2 + o.shot_noise * lit) if o.noise else np.full_like(lit, 0.5)
    faint[rows, cols] = g.albedo * taken * o.gain < 2.0 * noise_sd
    t = truth & seen
    if len(render.directions) == 1:
        cos = np.clip(found.light.direction @ render.directions[0], -1.0, 1.0)
        light_error = float(np.degrees(np.arccos(cos)))
    else:
        light_error = float("nan")
    albedo = np.zeros(render.mask.shape)
    albedo[rows, cols] = g.albedo
    errs = {}
    for name, cs, cm in (
        ("eq9", False, None),
        ("eq13", True, None),
        ("eq13_mask", True, found.mask),
    ):
        d = delight(fit, model, image=image, cast_shadows=cs, cast_mask=cm)
        ok = seen & np.isfinite(d)
        x, y = d[ok], albedo[ok]
        c = (x @ y) / (x @ x)
        errs[f"albedo_error_{name}"] = float(np.linalg.norm(c * x - y) / np.linalg.norm(y))
    hit = int((det & t).sum())
    return {
        "iou": _iou(det, t),
        "shadow_pixels": int(t.sum()),
        "iou_visible": _iou(det, strong & seen),
        "visible_shadow_pixels": int((strong & seen).sum()),
        "precision": hit / det.sum() if det.any() else 1.0,
        "recall": hit / t.sum() if t.any() else 1.0,
        "iou_ecast": _iou(e_cast & seen, t),
        "undetectable_share": float((faint & t).sum() / t.sum()) if t.any() else 0.0,
        "light_error_deg": light_error,
        "shadow_s": found.seconds,
        **errs,
    }


def shadow_report(model: SHBMM, subjects=(0, 1, 2), *, rig: str = "pie") -> pd.DataFrame:
    """:func:`shadow_agreement` over the side-lit cases of a rig (:data:`SHADOW_CASES`).

    Parameters
    ----------
    model : SHBMM
    subjects : iterable of int
        Subject seeds (never exemplars).
    rig : {'pie', 'yaleb'}

    Returns
    -------
    pandas.DataFrame
        One row per image, rendered with the default options (cast shadows, noise, 8 bit) and
        its noise seeded from its names: ``subject, pose, light, group`` (the flash for PIE, the
        subset for Yale-B) and the columns of :func:`shadow_agreement`.
    """
    if rig not in SHADOW_CASES:
        raise ValueError(f"rig: expected one of {sorted(SHADOW_CASES)}, got {rig!r}")
    r_, case = get_rig(rig), SHADOW_CASES[rig]
    lights = case.get("lights") or [
        n for n, i in r_.illuminations.items() if i.subset in case["subsets"]
    ]
    rows = []
    for s in subjects:
        face = make_face(int(s), resolution=model.resolution)
        for pose in case["poses"]:
            geom = prepare(face, rig_camera(r_, pose))
            for ill in lights:
                r = render_rig(
                    face, r_, pose, ill, geometry=geom, seed=image_seed(int(s), pose, ill)
                )
                f = fit_image(r.image, r.landmarks, model)
                group = ill if "lights" in case else f"subset {r_.illuminations[ill].subset}"
                rows.append(
                    {
                        "subject": int(s),
                        "pose": pose,
                        "light": ill,
                        "group": group,
                        **shadow_agreement(f, model, r.image, r),
                    }
                )
    return pd.DataFrame(rows)


def fit_accuracy(
    model: SHBMM,
    subjects=(0, 1, 2),
    *,
    poses=("frontal", "side", "profile"),
    illuminations=("f08", "f04", "f12", "f16"),
    options: RenderOptions | None = None,
    landmark_noise: float = 0.0,
    settings: FitSettings | None = None,
    landmark_set: str = "shbmm",
) -> pd.DataFrame:
    """Fit accuracy against the truth, one row per (subject, pose, illumination).

    ``landmark_set`` drives the fit by the model's own landmarks (``shbmm``), by the 68 iBUG
    points (``ibug68``) or by dlib's 5 of them (``dlib5``), each projected from the face's mesh
    (:mod:`shbmm.data.ibug`), hidden ones NaN.

    Columns: ``rotation_error`` (degrees), ``rotation_sd`` (the pose fit's posterior SD,
    degrees), ``ell_error`` (scale-free, as irradiance on the
    visible face's normals), ``ell_error_coef`` (scale-free, on the 9 coefficients),
    ``residual_rms``, ``used_share``, ``converged``, ``iterations``, ``fit_s``.
    """
    from shbmm.data.ibug import DLIB5_IN_IBUG68, landmark_model
    from shbmm.fitting.fit import lighting_error
    from shbmm.fitting.pose import rotation_error

    check_choice(None, "landmark_set", landmark_set, ("shbmm", "ibug68", "dlib5"))
    rig = get_rig("pie")
    rows = []
    if landmark_set != "shbmm":
        model = landmark_model(model, "ibug68")
    for s in subjects:
        face = make_face(int(s), resolution=model.resolution)
        for pose in poses:
            geom = prepare(face, rig_camera(rig, pose))
            for ill in illuminations:
                r = render_rig(
                    face,
                    rig,
                    pose,
                    ill,
                    options=options,
                    geometry=geom,
                    seed=image_seed(int(s), pose, ill),
                )
                lm = r.landmarks
                if landmark_set != "shbmm":  # the model's landmark vertices, projected
                    idx = model.mesh.landmark_vertices
                    lm = np.where(geom.visible[idx, None], geom.screen[idx, :2], np.nan)
                    keep = list(DLIB5_IN_IBUG68) if landmark_set == "dlib5" else slice(None)
                    lm[np.setdiff1d(np.arange(len(lm)), np.arange(len(lm))[keep])] = np.nan
                noise = named_rng("landmark-noise", int(s), pose, ill).standard_normal(lm.shape)
                lm = lm + landmark_noise * noise
                t = time.perf_counter()
                f = fit_image(r.image, lm, model, settings=settings)
                dt = time.perf_counter() - t
                normals = geom.normals_cam[f.visible]
                rows.append(
                    {
                        "subject": int(s),
                        "pose": pose,
                        "illumination": ill,
                        "rotation_error": rotation_error(f.rotation, rig.rotation(pose)),
                        "rotation_sd": f.pose.rotation_sd if f.pose else np.nan,
                        "ell_error": lighting_error(f.ell, r.ell, normals=normals)[0]
                        if len(normals)
                        else np.nan,  # an unposed fit sees no vertex
                        "ell_error_coef": lighting_error(f.ell, r.ell)[0],
                        "residual_rms": f.residual_rms,
                        "used_share": f.used_share,
                        "converged": f.converged,
                        "iterations": f.iterations,
                        "fit_s": dt,
                    }
                )
    return pd.DataFrame(rows)


FIT_COLUMNS = (
    "rotation_error",
    "rotation_sd",
    "ell_error",
    "ell_error_coef",
    "residual_rms",
    "fit_s",
)


def fit_accuracy_table(df: pd.DataFrame) -> pd.DataFrame:
    """``"median (max)"`` of each :func:`fit_accuracy` error column per (pose, illumination)."""
    cols = list(FIT_COLUMNS)
    g = df.groupby(["pose", "illumination"], sort=False)[cols]
    med, mx = g.median(), g.max()
    table = med.copy().astype(object)
    for c in cols:
        table[c] = [f"{a:.3f} ({b:.3f})" for a, b in zip(med[c], mx[c], strict=True)]
    return table


def shadow_summary(df: pd.DataFrame) -> tuple[pd.DataFrame, dict]:
    """Medians of :func:`shadow_report` per (pose, light group), and the headline figures.

    Returns
    -------
    table : pandas.DataFrame
    summary : dict
        ``eq13_better`` and ``eq13_mask_better`` (share of images whose Eq. 13 de-lit albedo is
        closer to the truth than Eq. 9's, with E_cast / with the detected mask), ``iou``,
        ``iou_visible``, ``iou_ecast`` (medians), ``n`` (images).
    """
    cols = [c for c in df.columns if c not in ("subject", "light", "pose", "group")]
    table = df.groupby(["pose", "group"], sort=False)[cols].median()
    summary = {
        "n": len(df),
        "eq13_better": float((df["albedo_error_eq13"] < df["albedo_error_eq9"]).mean()),
        "eq13_mask_better": float((df["albedo_error_eq13_mask"] < df["albedo_error_eq9"]).mean()),
        "iou": float(df["iou"].median()),
        "iou_visible": float(df["iou_visible"].median()),
        "iou_ecast": float(df["iou_ecast"].median()),
    }
    return table, summary
