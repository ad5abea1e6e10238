"""The synthetic default data set: rig images of synthetic subjects, as an image table.

One row per image with the columns every adapter provides (``image_id, subject, pose,
illumination, kind``), the rig's light metadata (``azimuth, elevation, subset``), the subject's
``seed`` and, after rendering, ``path`` and the landmark columns ``lm_<name>_u``/``lm_<name>_v``
(NaN where the landmark is hidden in that view). ``kind`` is ``single`` (one flash plus ambient)
or ``ambient`` (no flash); multi-light rows are made by :mod:`shbmm.experiment.splitting`.

Every image is a pure function of (subject seed, pose, illumination, render options, noise
seed): the noise generator of each image is seeded from those names, so images come out the same
whatever order or number of workers renders them.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd

from shbmm._util.io import atomic_write, write_image, write_png
from shbmm._util.rng import image_seed, named_rng
from shbmm._util.validation import check_choice, check_int, check_list, fail
from shbmm.data.ibug import ibug_vertices
from shbmm.geometry.occlusion import cast_shadow
from shbmm.scene.faces import SUBJECT, make_face
from shbmm.scene.render import Rendering, RenderOptions, prepare, rig_camera, shade
from shbmm.scene.rigs import Rig, get_rig

__all__ = [
    "ARCHIVES",
    "detected_landmarks",
    "landmark_columns",
    "render_subject",
    "subject_name",
    "synthetic_table",
    "true_ibug_points",
    "write_archive",
    "write_synthetic",
]


def subject_name(seed: int) -> str:
    """Name of the synthetic subject with identity ``seed``: ``s000``, ``s001``, ..."""
    return f"s{int(seed):03d}"


def _subjects(subjects: int | Iterable[int]) -> list[int]:
    if isinstance(subjects, int | np.integer) and not isinstance(subjects, bool):
        return list(range(check_int(None, "subjects", subjects, low=1)))
    seed = partial(check_int, low=0)
    return check_list(None, "subjects", list(subjects), item=seed, min_len=1, unique=True)


def _check_names(values, allowed, what: str) -> list[str]:
    if values is None:
        return list(allowed)
    values = [values] if isinstance(values, str) else list(values)
    for i, v in enumerate(values):
        check_choice(None, f"{what}[{i}]", v, list(allowed))
        if v in values[:i]:  # one image and manifest row per name: a repeat would be two
            fail(None, f"{what}[{i}]", f"{v!r} is listed twice")
    return values


def synthetic_table(
    rig: str | Rig,
    subjects: int | Iterable[int],
    *,
    poses: Sequence[str] | None = None,
    illuminations: Sequence[str] | None = None,
) -> pd.DataFrame:
    """The image table of a rig for some subjects (nothing rendered yet).

    Parameters
    ----------
    rig : str or Rig
        ``'pie'`` or ``'yaleb'``.
    subjects : int or iterable of int
        A count (seeds ``0 .. N-1``) or explicit subject seeds.
    poses, illuminations : sequence of str, optional
        Subsets of the rig's names (default all).

    Returns
    -------
    pandas.DataFrame
        One row per (subject, pose, illumination).
    """
    rig = get_rig(rig) if isinstance(rig, str) else rig
    seeds = _subjects(subjects)
    poses = _check_names(poses, rig.poses, "poses")
    ills = _check_names(illuminations, rig.illuminations, "illuminations")
    rows = []
    for s in seeds:
        for p in poses:
            for name in ills:
                ill = rig.illuminations[name]
                rows.append(
                    {
                        "image_id": f"{rig.name}_{subject_name(s)}_{p}_{name}",
                        "subject": subject_name(s),
                        "seed": s,
                        "pose": p,
                        "illumination": name,
                        "kind": ill.kind,
                        "azimuth": ill.azimuth,
                        "elevation": ill.elevation,
                        "subset": ill.subset,
                        "rig": rig.name,
                    }
                )
    return pd.DataFrame(rows)


def landmark_columns(names: Sequence[str]) -> list[str]:
    """Manifest column names of landmarks: ``lm_<name>_u, lm_<name>_v`` for each name."""
    return [f"lm_{n}_{c}" for n in names for c in ("u", "v")]


def render_subject(
    seed: int,
    rig: Rig,
    pose: str,
    illuminations: Sequence[str],
    *,
    options: RenderOptions | None = None,
    noise_seed: int = 0,
    resolution: int = 113,
) -> list[Rendering]:
    """Render one subject in one pose under several illuminations: one raster, and one
    :func:`~shbmm.geometry.occlusion.cast_shadow` call for all their lights (each image equals
    :func:`~shbmm.scene.render.render_rig`'s)."""
    face = make_face(seed, namespace=SUBJECT, resolution=resolution)
    geom = prepare(face, rig_camera(rig, pose))
    lights = [rig.lights(pose, ill) for ill in illuminations]
    cuts = np.cumsum([0] + [len(d) for d, _, _ in lights])
    shadows = None
    if (options or RenderOptions()).cast_shadows and cuts[-1]:
        dirs = np.concatenate([np.reshape(d, (-1, 3)) for d, _, _ in lights])
        shadows = cast_shadow(
            geom.points, geom.normals, geom.vertices_cam, face.mesh.triangles, dirs
        )
    out = []
    for ill, (d, e, amb), a, b in zip(illuminations, lights, cuts[:-1], cuts[1:], strict=True):
        cast = None if shadows is None else shadows[:, a:b]
        seed_i = image_seed(seed, pose, ill, noise_seed)
        out.append(shade(geom, d, e, amb, options=options, seed=seed_i, shadows=cast))
    return out


def detected_landmarks(
    landmarks: np.ndarray, options: RenderOptions | None, rig: str, seed: int, pose: str
) -> np.ndarray:
    """The landmarks a fit of a rendered image is given: the exact projections plus, with
    ``options.landmark_noise`` > 0, Gaussian noise of that SD (pixels) on each coordinate, one
    draw per subject and pose (every lighting of a view gets the same detections), seeded from
    ``named_rng("landmark-detector", rig, seed, pose)``.

    Parameters
    ----------
    landmarks : (L, 2) ndarray
        Exact image (u, v), NaN where hidden (``Rendering.landmarks``).
    options : RenderOptions or None
    rig, seed, pose
        The view's names.

    Returns
    -------
    (L, 2) ndarray
        ``landmarks`` itself when the noise is 0; hidden landmarks stay NaN.
    """
    sd = (options or RenderOptions()).landmark_noise
    if sd == 0:
        return landmarks
    noise = named_rng("landmark-detector", rig, int(seed), pose).standard_normal(landmarks.shape)
    return landmarks + sd * noise


def write_synthetic(
    out: str | os.PathLike,
    rig: str | Rig,
    subjects: int | Iterable[int],
    *,
    poses: Sequence[str] | None = None,
    illuminations: Sequence[str] | None = None,
    options: RenderOptions | None = None,
    noise_seed: int = 0,
    truth: bool = False,
    progress=None,
) -> pd.DataFrame:
    """Render a rig's images to PNG files and write ``manifest.csv`` beside them.

    Parameters
    ----------
    out : path-like
        Output folder; images go to ``out/<subject>/<image_id>.png``.
    truth : bool
        Also write ``<image_id>.truth.npz`` with the per-pixel triangle, barycentrics, cast-shadow
        masks, visible vertices, landmarks and SH lighting of each image.
    progress : callable, optional
        Called with the number of images finished after each subject and pose.

    Returns
    -------
    pandas.DataFrame
        The manifest (also written, atomically, to ``out/manifest.csv``).
    """
    rig = get_rig(rig) if isinstance(rig, str) else rig
    table = synthetic_table(rig, subjects, poses=poses, illuminations=illuminations)
    out = Path(out)
    records = []
    done = 0
    for (seed, pose), grp in table.groupby(["seed", "pose"], sort=False):
        renders = render_subject(
            int(seed),
            rig,
            str(pose),
            list(grp["illumination"]),
            options=options,
            noise_seed=noise_seed,
        )
        names = renders[0].geometry.face.mesh.landmark_names
        cols = landmark_columns(names)
        for (_, row), r in zip(grp.iterrows(), renders, strict=True):
            rel = Path(row["subject"]) / f"{row['image_id']}.png"
            write_png(out / rel, r.image)
            if truth:
                _write_truth(out / rel.with_suffix(".truth.npz"), r)
            rec = row.to_dict() | {"path": rel.as_posix()}
            rec.update(zip(cols, r.landmarks.ravel(), strict=True))
            records.append(rec)
        done += len(grp)
        if progress is not None:
            progress(done)
    manifest = pd.DataFrame(records)
    front = ["path", "image_id", "subject", "pose", "illumination", "kind"]
    manifest = manifest[front + [c for c in manifest.columns if c not in front]]
    atomic_write(out / "manifest.csv", manifest.to_csv(index=False, float_format="%.3f"))
    return manifest


def _write_truth(path: Path, r: Rendering) -> None:
    g = r.geometry
    atomic_write(
        path,
        lambda fh: np.savez_compressed(
            fh,
            tri=g.raster.tri,
            bary=g.raster.bary,
            shadow=r.shadow,
            visible=g.visible,
            landmarks=r.landmarks,
            ell=r.ell,
            directions=r.directions,
            intensities=r.intensities,
            ambient=np.float64(r.ambient),
            linear=r.linear,
        ),
    )


#: File layouts of the real archives :func:`write_archive` imitates.
ARCHIVES = ("croppedyale", "pie")
#: CMU-PIE's cameras of the paper's three poses.
PIE_CAMERAS = {"frontal": "27", "side": "05", "profile": "22"}
#: CroppedYale's image size, rows x columns.
YALE_SIZE = (192, 168)


def true_ibug_points(geometry) -> np.ndarray:
    """The iBUG-68 points of a rendered view: each point's model vertex
    (:func:`shbmm.data.ibug.ibug_vertices`) projected, NaN where the head hides it.

    Parameters
    ----------
    geometry : Geometry
        ``Rendering.geometry`` of the view.

    Returns
    -------
    (68, 2) ndarray
        Image ``u, v`` in pixels.
    """
    idx = ibug_vertices(geometry.face.mesh)
    out = np.array(geometry.screen[idx, :2], dtype=float)
    out[~geometry.visible[idx]] = np.nan
    return out


def write_archive(
    out: str | os.PathLike,
    layout: str,
    subjects: int | Iterable[int],
    *,
    illuminations: Sequence[str] | None = None,
    options: RenderOptions | None = None,
    resolution: int = 113,
    progress=None,
) -> pd.DataFrame:
    """Render a rig's images named and stored as a real archive is, without landmarks, so the
    disk adapters (:mod:`shbmm.data.disk`) and the shipped experiments
    (``eval/croppedyale.toml``, ``eval/pie_folder.toml``) can be tried with known truth.

    Parameters
    ----------
    out : path-like
        The archive's folder.
    layout : {'croppedyale', 'pie'}
        ``croppedyale``: ``yaleB<ss>/yaleB<ss>_P00A<±aaa>E<±ee>.pgm`` and
        ``yaleB<ss>_P00_Ambient.pgm``, 192 x 168 grey (the Yale-B rig at 192 px, the sides
        cropped as the archive's crops are); ``pie``: ``<subject>_<camera>_<flash>.jpg``,
        cameras 27, 05, 22 for the frontal, side and profile poses (:data:`PIE_CAMERAS`),
        JPEG quality 95, 128 x 128.
    subjects : int or iterable of int
        Count (seeds 0..N-1) or seeds; archive subject ``s`` is seed ``s - 1`` (Yale) or
        ``s - 4000`` (PIE).
    illuminations : sequence of str, optional
        Default: all the rig's, ambient included.
    resolution : int
        Face mesh resolution of the renders.
    progress : callable, optional
        Called with the number of images written after each subject and pose.

    Returns
    -------
    pandas.DataFrame
        ``file, seed, pose, illumination, landmarks``: each image's relative path, its view and
        its true iBUG-68 points ((68, 2), NaN where hidden; for checking, never written).
    """
    check_choice(None, "layout", layout, ARCHIVES)
    rig = get_rig("yaleb").resized(YALE_SIZE[0]) if layout == "croppedyale" else get_rig("pie")
    ills = _check_names(illuminations, list(rig.illuminations), "illumination")
    cut = (rig.shape[1] - YALE_SIZE[1]) // 2 if layout == "croppedyale" else 0
    out, rows, done = Path(out), [], 0
    poses = ["frontal"] if layout == "croppedyale" else list(PIE_CAMERAS)
    for seed in _subjects(subjects):
        for pose in poses:
            renders = render_subject(seed, rig, pose, ills, options=options, resolution=resolution)
            truth = true_ibug_points(renders[0].geometry) - [cut, 0]
            for ill, r in zip(ills, renders, strict=True):
                img = r.image[:, cut : r.image.shape[1] - cut]
                if layout == "croppedyale":
                    name = f"yaleB{seed + 1:02d}"
                    tail = "_Ambient" if rig.illuminations[ill].kind == "ambient" else ill
                    rel = Path(name) / f"{name}_P00{tail}.pgm"
                else:
                    rel = Path(f"{4000 + seed:05d}_{PIE_CAMERAS[pose]}_{ill[1:]}.jpg")
                write_image(out / rel, img)
                rows.append((rel.as_posix(), seed, pose, ill, truth))
            done += len(ills)
            if progress is not None:
                progress(done)
    return pd.DataFrame(rows, columns=["file", "seed", "pose", "illumination", "landmarks"])
