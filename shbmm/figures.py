"""Figures (matplotlib, Agg backend): the synthetic scene overview, fit overviews (the paper's
Figure 1) and de-lighting / re-lighting rows (Figures 3-5)."""

from __future__ import annotations

import io
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from shbmm.data.synthetic import render_subject, subject_name
from shbmm.io import atomic_write
from shbmm.scene.rigs import get_rig

__all__ = ["fit_overview", "relight_figure", "save_figure", "scene_figure"]

#: Lights of the overview: frontal, 60° to each side, and grazing (90°) from the side.
SCENE_LIGHTS = ("f08", "f04", "f12", "f02")
#: One Yale light per subset, moving away from the axis: subsets 1..5.
YALE_LIGHTS = ("A+000E+00", "A+020E+10", "A+050E+00", "A+070E+00", "A+110E+15")


def save_figure(fig, path: str | os.PathLike, *, dpi: int = 110) -> Path:
    """Save a matplotlib figure atomically (PNG) and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return atomic_write(path, buf.getvalue())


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
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(1.45 * n_cols, 1.6 * n_rows + 0.6))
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


def _show(ax, img, title, **kw):
    ax.imshow(np.ma.masked_invalid(img), cmap=kw.pop("cmap", "gray"), **kw)
    ax.set_title(title, fontsize=7)
    ax.axis("off")


def fit_overview(image, landmarks, fit, model, path) -> Path:
    """The paper's Figure 1 for one fit: input with landmarks; initial fit (mean face at the
    fitted pose, over the input); the recovered SH basis images b00..b22o; the rendering
    ``(b̄ + Bβ) ℓ`` in the input frame."""
    from shbmm.relight import frame_of_fit, vertex_terms

    img = np.asarray(image, dtype=float)
    fr = frame_of_fit(fit, model, img.shape)
    terms = vertex_terms(fit, model)
    seen = np.where(fit.visible, 0.0, np.nan)
    t = terms["basis"].shape[1]
    fig = plt.figure(figsize=(2.0 * (3 + (t + 1) // 2 * 0.5 + 1), 4.4))
    grid = fig.add_gridspec(2, 3 + (t + 1) // 2 + 1)
    ax = fig.add_subplot(grid[:, 0])
    _show(ax, img, "input + landmarks", vmin=0, vmax=255)
    lm = np.asarray(landmarks, dtype=float)
    ax.plot(lm[:, 0], lm[:, 1], "r.", ms=2)
    ax = fig.add_subplot(grid[:, 1])
    _show(
        ax,
        img,
        f"initial fit (pose {fit.pose.angles[0]:+.1f}° yaw)" if fit.pose else "fit",
        vmin=0,
        vmax=255,
    )
    shape = fr.screen
    ax.plot(shape[fit.visible, 0][::7], shape[fit.visible, 1][::7], ",", color="lime", alpha=0.6)
    if fit.pose is not None:
        proj = fr.screen[model.mesh.landmark_vertices]
        ax.plot(proj[:, 0], proj[:, 1], "c+", ms=3)
    names = ("b00", "b10", "b11e", "b11o", "b20", "b21e", "b21o", "b22e", "b22o")
    for k in range(t):
        ax = fig.add_subplot(grid[k % 2, 2 + k // 2])
        _show(ax, fr.draw(terms["basis"][:, k] + seen, model.triangles), names[k], cmap="RdBu_r")
    ax = fig.add_subplot(grid[:, -1])
    title = f"rendering (b̄+Bβ)ℓ\nresidual {fit.residual_rms:.1f} levels"
    _show(ax, fr.draw(terms["shading"] + seen, model.triangles), title, vmin=0, vmax=255)
    fig.suptitle(
        f"SHBMM fit: converged={fit.converged} {fit.reason} iterations={fit.iterations} "
        f"samples used {fit.used_share:.0%}",
        fontsize=8,
    )
    fig.tight_layout()
    return save_figure(fig, path)


def relight_figure(panels: dict[str, np.ndarray], path, *, title: str = "") -> Path:
    """A row of images (name -> image on the 0-255 scale), like the paper's Figures 3-5."""
    fig, axes = plt.subplots(1, len(panels), figsize=(2.1 * len(panels), 2.6))
    for ax, (name, img) in zip(np.atleast_1d(axes), panels.items(), strict=True):
        _show(ax, img, name, vmin=0, vmax=255)
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)
