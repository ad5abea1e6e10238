"""Figures (matplotlib, Agg backend): the synthetic scene overview."""

from __future__ import annotations

import io
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from shbmm.data.synthetic import render_subject, subject_name
from shbmm.io import atomic_write
from shbmm.scene.rigs import get_rig

__all__ = ["save_figure", "scene_figure"]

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
