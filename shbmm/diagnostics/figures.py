"""Figures: the synthetic scene overview, fit overviews (the paper's Figure 1), de-lighting /
re-lighting rows (Figures 3-5), cast-shadow detection rows and overlays. All are written by
:mod:`shbmm._util.plotting` (no pyplot, no backend change)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from shbmm._util.plotting import new_figure, save_figure
from shbmm.data.synthetic import render_subject, subject_name
from shbmm.scene.rigs import get_rig

__all__ = [
    "FACE_MARGIN",
    "face_box",
    "fit_overview",
    "overview_figure",
    "relight_figure",
    "scene_figure",
    "shadow_figure",
    "shadow_overlay",
]

#: Lights of the overview: frontal, 60° to each side, and grazing (90°) from the side.
SCENE_LIGHTS = ("f08", "f04", "f12", "f02")
#: One Yale light per subset, moving away from the axis: subsets 1..5.
YALE_LIGHTS = ("A+000E+00", "A+020E+10", "A+050E+00", "A+070E+00", "A+110E+15")


def scene_figure(path: str | os.PathLike, *, subjects=(0, 1, 2, 3), yale_subjects=(4, 5)) -> Path:
    """Overview of the synthetic scene.

    Rows: PIE-like images of several identities in the three poses under four flashes (cast
    shadows of the nose and brows show under the side flashes); then Yale-B-like rows, one light
    from each of subsets 1-5, for two more identities. Every image is rendered with the default
    options (cast shadows, sensor noise, 8-bit) exactly as ``shbmm synth`` writes it.
    """
    pie, yale = get_rig("pie"), get_rig("yaleb")
    poses = list(pie.poses)
    n_cols = len(poses) * len(SCENE_LIGHTS)
    n_rows = len(subjects) + len(yale_subjects)
    fig, axes = new_figure(n_rows, n_cols, figsize=(1.45 * n_cols, 1.6 * n_rows + 0.6))
    for ax in axes.flat:
        ax.axis("off")
    for i, s in enumerate(subjects):
        for j, pose in enumerate(poses):
            imgs = render_subject(s, pie, pose, SCENE_LIGHTS)
            for k, r in enumerate(imgs):
                ax = axes[i, j * len(SCENE_LIGHTS) + k]
                ax.imshow(r.image, cmap="gray", vmin=0, vmax=255)
                if i == 0:
                    ill = pie.illuminations[SCENE_LIGHTS[k]]
                    ax.set_title(
                        f"{pose}\n{ill.name} A{ill.azimuth:+.0f} E{ill.elevation:+.0f}", fontsize=6
                    )
        axes[i, 0].text(-8, 64, subject_name(s), fontsize=7, ha="right", va="center")
    for i, s in enumerate(yale_subjects, start=len(subjects)):
        imgs = render_subject(s, yale, "frontal", YALE_LIGHTS)
        for k, r in enumerate(imgs):
            ax = axes[i, k]
            ax.imshow(r.image, cmap="gray", vmin=0, vmax=255)
            sub = yale.illuminations[YALE_LIGHTS[k]].subset
            ax.set_title(f"Yale {YALE_LIGHTS[k]}\nsubset {sub}", fontsize=6)
        axes[i, 0].text(-8, 64, subject_name(s), fontsize=7, ha="right", va="center")
    fig.suptitle(
        "shbmm synthetic scene: PIE-like rig (3 poses x 4 of 21 flashes) and Yale-B-like rig "
        "(subsets 1-5); regenerate with `shbmm figure scene`",
        fontsize=8,
    )
    fig.tight_layout(rect=(0.02, 0, 1, 0.97))
    return save_figure(fig, path)


def shadow_overlay(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The image dimmed to 80 % in grey with the pixels of ``mask`` in red.

    Parameters
    ----------
    image : (H, W) ndarray
        0-255 grey levels.
    mask : (H, W) ndarray of bool

    Returns
    -------
    (H, W, 3) ndarray
        BGR (OpenCV order, for :func:`shbmm._util.io.write_png`).
    """
    img = np.asarray(image, dtype=float)
    if np.shape(mask) != img.shape:
        raise ValueError(f"mask: expected shape {img.shape}, got {np.shape(mask)}")
    tint = np.repeat(img[..., None], 3, axis=2) * 0.8
    tint[np.asarray(mask, dtype=bool)] = [40.0, 40.0, 255.0]
    return tint


def _show(ax, img, title, box=None, **kw):
    """``img`` on ``ax``; with ``box`` (:func:`face_box`) only that window of it, drawn at its
    frame coordinates (so overlays in frame pixels land where they belong)."""
    img = np.asarray(img)
    if box is not None:
        top, bottom, left, right = box
        img = img[top:bottom, left:right]
        kw["extent"] = (left - 0.5, right - 0.5, bottom - 0.5, top - 0.5)
    ax.imshow(np.ma.masked_invalid(img), cmap=kw.pop("cmap", "gray"), **kw)
    ax.set_title(title, fontsize=7)
    ax.axis("off")


def _hold(ax, box) -> None:
    """Keep ``ax`` on the window ``box`` (overlays outside it must not widen the axes)."""
    top, bottom, left, right = box
    ax.set_xlim(left - 0.5, right - 0.5)
    ax.set_ylim(bottom - 0.5, top - 0.5)


#: Margin of the face window of the fit overview on each side, as a share of the landmark box's
#: larger side.
FACE_MARGIN = 0.25


def face_box(points, shape, *, margin: float = FACE_MARGIN) -> tuple[int, int, int, int]:
    """The window of a frame that holds a face: the box of its 2-D landmarks grown by ``margin``
    of the box's larger side on each side, clipped to the frame.

    Parameters
    ----------
    points : (L, 2) array_like
        Image ``(u, v)`` of the landmarks (columns, rows in pixels); rows with a NaN are left
        out.
    shape : (int, int)
        ``(H, W)`` of the frame.
    margin : float
        Share (>= 0) of the box's larger side added on each side.

    Returns
    -------
    (top, bottom, left, right) : tuple of int
        Half-open pixel bounds, ``image[top:bottom, left:right]``; at least one pixel, inside
        the frame. The whole frame when no landmark is finite or the box lies outside it.
    """
    h, w = (int(n) for n in shape[:2])
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if not len(pts) or not margin >= 0:
        return 0, h, 0, w
    (u0, v0), (u1, v1) = pts.min(axis=0), pts.max(axis=0)
    pad = margin * max(u1 - u0, v1 - v0, 1.0)
    left, right = max(int(np.floor(u0 - pad)), 0), min(int(np.ceil(u1 + pad)) + 1, w)
    top, bottom = max(int(np.floor(v0 - pad)), 0), min(int(np.ceil(v1 + pad)) + 1, h)
    if right <= left or bottom <= top:  # the landmarks are all outside the frame
        return 0, h, 0, w
    return top, bottom, left, right


def overview_figure(image, landmarks, fit, model):
    """The figure of :func:`fit_overview` (a :class:`matplotlib.figure.Figure`, not written).

    Every image panel shows the face's window of the frame (:func:`face_box` of the given and
    the fitted landmarks), and the figure has the same size in inches whatever the frame's
    pixels: a 12-pixel face in a 1920 x 1080 photograph fills its panels as a cropped one does.

    Parameters
    ----------
    image : (H, W) array_like
        The fitted image, 0-255.
    landmarks : (L, 2) array_like
        The given landmarks ``(u, v)`` (NaN rows for missing ones).
    fit : Fit
    model : SHBMM

    Returns
    -------
    matplotlib.figure.Figure
        Axes in order: input, initial fit, the T basis images, the rendering; each image panel
        shows ``image[top:bottom, left:right]`` of the window (its array has that shape).
    """
    from shbmm.fitting.lighting import frame_of_fit, vertex_terms

    img = np.asarray(image, dtype=float)
    fr = frame_of_fit(fit, model, img.shape)
    terms = vertex_terms(fit, model)
    seen = np.where(fit.visible, 0.0, np.nan)
    t = terms["basis"].shape[1]
    lm = np.asarray(landmarks, dtype=float).reshape(-1, 2)
    proj = fr.screen[model.mesh.landmark_vertices, :2] if fit.pose is not None else None
    box = face_box(lm if proj is None else np.vstack([lm, proj]), img.shape)
    fig, _ = new_figure(0, figsize=(2.0 * (3 + (t + 1) // 2 * 0.5 + 1), 4.4))
    grid = fig.add_gridspec(2, 3 + (t + 1) // 2 + 1)
    ax = fig.add_subplot(grid[:, 0])
    _show(ax, img, "input + landmarks", box, vmin=0, vmax=255)
    ax.plot(lm[:, 0], lm[:, 1], "r.", ms=2)
    _hold(ax, box)
    ax = fig.add_subplot(grid[:, 1])
    _show(
        ax,
        img,
        f"initial fit (pose {fit.pose.angles[0]:+.1f}° yaw)" if fit.pose else "fit",
        box,
        vmin=0,
        vmax=255,
    )
    shape = fr.screen
    ax.plot(shape[fit.visible, 0][::7], shape[fit.visible, 1][::7], ",", color="lime", alpha=0.6)
    if proj is not None:
        ax.plot(proj[:, 0], proj[:, 1], "c+", ms=3)
    _hold(ax, box)
    names = ("b00", "b10", "b11e", "b11o", "b20", "b21e", "b21o", "b22e", "b22o")
    for k in range(t):
        ax = fig.add_subplot(grid[k % 2, 2 + k // 2])
        basis = fr.draw(terms["basis"][:, k] + seen, model.triangles)
        _show(ax, basis, names[k], box, cmap="RdBu_r")
    ax = fig.add_subplot(grid[:, -1])
    title = f"rendering (b̄+Bβ)ℓ\nresidual {fit.residual_rms:.1f} levels"
    shading = fr.draw(terms["shading"] + seen, model.triangles)
    _show(ax, shading, title, box, vmin=0, vmax=255)
    fig.suptitle(
        f"SHBMM fit: converged={fit.converged} {fit.reason} iterations={fit.iterations} "
        f"samples used {fit.used_share:.0%}",
        fontsize=8,
    )
    fig.tight_layout()
    return fig


def fit_overview(image, landmarks, fit, model, path) -> Path:
    """The paper's Figure 1 for one fit, written to ``path`` (PNG): input with landmarks;
    initial fit (mean face at the fitted pose, over the input); the recovered SH basis images
    b00..b22o; the rendering ``(b̄ + Bβ) ℓ`` in the input frame. Each panel shows the face's
    window of the frame (:func:`overview_figure`)."""
    return save_figure(overview_figure(image, landmarks, fit, model), path)


def relight_figure(panels: dict[str, np.ndarray], path, *, title: str = "") -> Path:
    """A row of images (name -> image on the 0-255 scale), like the paper's Figures 3-5."""
    fig, axes = new_figure(1, len(panels), figsize=(2.1 * len(panels), 2.6))
    for ax, (name, img) in zip(np.atleast_1d(axes), panels.items(), strict=True):
        _show(ax, img, name, vmin=0, vmax=255)
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


#: Cases of :func:`shadow_figure`: (rig, subject, pose, light).
SHADOW_FIGURE_CASES = (
    ("pie", 0, "frontal", "f04"),
    ("pie", 1, "frontal", "f12"),
    ("pie", 2, "side", "f12"),
    ("yaleb", 0, "frontal", "A-070E+45"),
)


def shadow_figure(path: str | os.PathLike, model, *, cases=SHADOW_FIGURE_CASES) -> Path:
    """Cast shadows found on fitted images, one row per case.

    Parameters
    ----------
    path : path-like
        PNG to write (atomically).
    model : SHBMM
    cases : sequence of (rig, subject, pose, light)
        Default :data:`SHADOW_FIGURE_CASES`; each image is rendered with the default options and
        its noise seeded from its names.

    Returns
    -------
    Path

    Columns: the input; the error image E = I − b ℓ; the paper's threshold E_cast; the detected
    cast shadows (:func:`shbmm.fitting.shadows.cast_shadow_mask`) in red over the input, with the
    ray-cast prior's outline; the true cast-shadow mask; the de-lit image by Eq. 9 and by Eq. 13
    with the
    detected shadows removed; the true albedo. Each row's title gives the IoU of both masks.
    """
    from shbmm._util.rng import image_seed
    from shbmm.diagnostics.truth import shadow_agreement
    from shbmm.fitting.fit import fit_image
    from shbmm.fitting.lighting import cast_error, delight, frame_of_fit, vertex_terms
    from shbmm.fitting.shadows import cast_shadow_mask
    from shbmm.scene.faces import make_face
    from shbmm.scene.render import render_rig

    cols = (
        "input",
        "E = I - bl",
        "E_cast (threshold)",
        "detected (red)",
        "true cast shadows",
        "de-lit, Eq. 9",
        "de-lit, Eq. 13",
        "true albedo",
    )
    fig, axes = new_figure(len(cases), len(cols), figsize=(1.5 * len(cols), 1.75 * len(cases)))
    axes = np.atleast_2d(axes)
    for i, (rig_name, s, pose, light) in enumerate(cases):
        rig = get_rig(rig_name)
        r = render_rig(
            make_face(s, resolution=model.resolution),
            rig,
            pose,
            light,
            seed=image_seed(s, pose, light),
        )
        f = fit_image(r.image, r.landmarks, model)
        fr = frame_of_fit(f, model, r.image.shape)
        shading = fr.draw(vertex_terms(f, model)["shading"], model.triangles)
        err = r.image - shading
        e_cast = np.nan_to_num(cast_error(err, f, shading), nan=0.0) < 0
        found = cast_shadow_mask(f, model, r.image, frame=fr)
        truth = r.shadow.any(0)
        tint = np.repeat(np.clip(r.image, 0, 255)[..., None] / 255.0, 3, axis=2) * 0.85
        tint[found.mask] = (1.0, 0.15, 0.15)
        albedo = np.full(r.image.shape, np.nan)
        g = r.geometry
        albedo[g.pixels[:, 0], g.pixels[:, 1]] = g.albedo
        d9 = delight(f, model, image=r.image, cast_shadows=False)
        d13 = delight(f, model, image=r.image, cast_mask=found.mask)
        top = np.nanpercentile(
            np.concatenate([d9[np.isfinite(d9)], albedo[np.isfinite(albedo)]]), 99.5
        )
        lim = max(float(np.nanpercentile(np.abs(err), 99)), 1.0)
        score = shadow_agreement(f, model, r.image, r, found=found)  # shbmm shadow-report's
        panels = [
            (r.image, dict(vmin=0, vmax=255)),
            (err, dict(cmap="RdBu_r", vmin=-lim, vmax=lim)),
            (e_cast, dict(vmin=0, vmax=1)),
            (tint, {}),
            (truth, dict(vmin=0, vmax=1)),
            (d9, dict(vmin=0, vmax=top)),
            (d13, dict(vmin=0, vmax=top)),
            (albedo, dict(vmin=0, vmax=top)),
        ]
        for j, (img, kw) in enumerate(panels):
            _show(axes[i, j], img, cols[j] if i == 0 else "", **kw)
        axes[i, 3].contour(found.predicted, levels=[0.5], colors="yellow", linewidths=0.4)
        axes[i, 0].set_title(f"{rig_name} s{s:03d} {pose} {light}", fontsize=6)
        axes[i, 3].set_title(
            (cols[3] + "\n" if i == 0 else "")
            + f"IoU {score['iou']:.2f}, E_cast {score['iou_ecast']:.2f}",
            fontsize=6,
        )
    fig.suptitle(
        "cast shadows of fitted images (yellow: ray-cast prior); regenerate with "
        "`shbmm figure shadows`",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    return save_figure(fig, path)
