"""Basel Face Model files as exemplar sources: the SHBMM built from faces sampled from a BFM.

The paper builds its model from 3D scans (Zhang, Wang & Samaras [1]_ Sec. 2.2); a Basel Face
Model [2]_ [3]_ is the usual licensed stand-in. :func:`read_bfm` reads one of two layouts,
:func:`sample_faces` draws exemplar faces from its shape and colour PCA
(``mean + basis · (sd ⊙ z)``, ``z ~ N(0, I)`` from :func:`shbmm._util.rng.named_rng`), and
:func:`build_bfm_model` builds the SHBMM from them exactly as :func:`shbmm.model.build_model`
does from synthetic exemplars: shape vectors and ``albedo · Y(normals)`` SH-basis vectors,
each through :func:`shbmm.model.pca`. The model keeps the BFM's triangles and landmark
vertices as its topology (:mod:`shbmm.geometry.topology`), so it fits images from disk; it
renders no synthetic rig images (those are on the synthetic grid mesh).

Layouts (checked; a wrong one is one line naming the file and the key):

* **BFM 2009** ``01_MorphableModel.mat`` (MATLAB, :func:`scipy.io.loadmat`): ``shapeMU``
  (3n, 1), ``shapePC`` (3n, k), ``shapeEV`` (k, 1) standard deviations, ``texMU``, ``texPC``,
  ``texEV`` likewise (RGB 0-255), ``tl`` (t, 3) triangles counted from 1. Coordinates are in
  micrometres (converted to mm).
* **BFM 2017** ``model2017-1_*.h5`` (statismo HDF5, needs ``h5py``: ``pip install
  'shbmm[bfm]'``): ``/shape/model/mean`` (3n,), ``/shape/model/pcaBasis`` (3n, k) orthonormal,
  ``/shape/model/pcaVariance`` (k,) variances, ``/color/model/...`` likewise (RGB 0-1),
  ``/shape/representer/cells`` (3, t) triangles counted from 0 (``(t, 3)`` accepted too). mm.

Vectors are vertex-major ``(x1, y1, z1, x2, ...)`` in both. Colour becomes albedo as luminance
(0.299 R + 0.587 G + 0.114 B) on a 0-1 scale. The triangles' winding is made to point the
normals out of the face (flipped when most normals of the mean face point inward).

References
----------
.. [1] L. Zhang, S. Wang, D. Samaras, CVPR 2005. :doi:`10.1109/CVPR.2005.153`
.. [2] P. Paysan, R. Knothe, B. Amberg, S. Romdhani, T. Vetter, "A 3D face model for pose and
   illumination invariant face recognition", AVSS 2009. :doi:`10.1109/AVSS.2009.58`
.. [3] T. Gerig, A. Morel-Forster, C. Blumer, B. Egger, M. Lüthi, S. Schönborn, T. Vetter,
   "Morphable face models - an open framework", FG 2018. :doi:`10.1109/FG.2018.00021`
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shbmm import __version__
from shbmm._util.rng import named_rng
from shbmm._util.validation import check_choice, check_int, check_str, check_table, fail
from shbmm.data.ibug import IBUG68_NAMES
from shbmm.geometry import sh
from shbmm.geometry.mesh import vertex_normals
from shbmm.geometry.topology import free_mesh
from shbmm.model import FORMAT_VERSION, SHBMM, pca

__all__ = [
    "MorphableModel",
    "bfm_exemplar_vectors",
    "bfm_model_args",
    "build_bfm_model",
    "cached_bfm_model_path",
    "read_bfm",
    "sample_faces",
]

_LUMA = np.array([0.299, 0.587, 0.114])


@dataclass(frozen=True)
class MorphableModel:
    """A linear face model read from a file (shape in mm, colour RGB on 0-1).

    Attributes
    ----------
    shape_mean : (n, 3) ndarray
    shape_basis : (3n, k) ndarray
    shape_sd : (k,) ndarray
    color_mean : (n, 3) ndarray
    color_basis : (3n, kc) ndarray
    color_sd : (kc,) ndarray
    triangles : (t, 3) ndarray of int
        Counted from 0, wound so that normals point out of the face.
    version : str
        ``'2009'`` or ``'2017'``.
    sha256 : str
        Of the file's bytes.
    """

    shape_mean: np.ndarray
    shape_basis: np.ndarray
    shape_sd: np.ndarray
    color_mean: np.ndarray
    color_basis: np.ndarray
    color_sd: np.ndarray
    triangles: np.ndarray
    version: str
    sha256: str

    @property
    def n_vertices(self) -> int:
        return len(self.shape_mean)


def _mat(path: Path) -> dict:
    from scipy.io import loadmat

    try:
        data = loadmat(str(path))
    except (ValueError, TypeError, OSError, NotImplementedError) as exc:
        fail(None, str(path), f"not a readable MATLAB .mat file ({exc})")
    keys = ("shapeMU", "shapePC", "shapeEV", "texMU", "texPC", "texEV", "tl")
    missing = [k for k in keys if k not in data]
    if missing:
        fail(None, str(path), f"not a BFM 2009 file: lacks {missing}", list(keys))
    arr = {k: np.asarray(data[k]) for k in keys}
    return {
        "shape": (arr["shapeMU"], arr["shapePC"], arr["shapeEV"], False),
        "color": (arr["texMU"], arr["texPC"], arr["texEV"], False),
        "cells": arr["tl"].astype(np.int64) - 1,
        "scale": 1e-3,
        "color_scale": 1 / 255,
        "names": ("shapeMU", "shapePC", "shapeEV", "texMU", "texPC", "texEV", "tl"),
    }


def _h5(path: Path) -> dict:
    try:
        import h5py
    except ImportError:
        fail(
            None,
            str(path),
            "reading a BFM 2017 .h5 file needs h5py: python -m pip install 'shbmm[bfm]'",
        )
    try:
        fh = h5py.File(path, "r")
    except OSError as exc:
        fail(None, str(path), f"not a readable HDF5 file ({exc})")
    with fh:
        keys = (
            "shape/model/mean",
            "shape/model/pcaBasis",
            "shape/model/pcaVariance",
            "color/model/mean",
            "color/model/pcaBasis",
            "color/model/pcaVariance",
            "shape/representer/cells",
        )
        missing = [k for k in keys if k not in fh]
        if missing:
            fail(None, str(path), f"not a BFM 2017 file: lacks /{missing[0]}", list(keys))
        a = {k: np.asarray(fh[k]) for k in keys}
    cells = a["shape/representer/cells"].astype(np.int64)
    cells = cells.T if cells.ndim == 2 and cells.shape[0] == 3 and cells.shape[1] != 3 else cells
    return {
        "shape": (a[keys[0]], a[keys[1]], a[keys[2]], True),
        "color": (a[keys[3]], a[keys[4]], a[keys[5]], True),
        "cells": cells,
        "scale": 1.0,
        "color_scale": 1.0,
        "names": keys,
    }


def _pcs(path, names, mean, basis, spread, variance: bool, scale: float):
    """Mean (n, 3), basis (3n, k), SDs (k,) of one PCA model, checked and scaled."""
    mean = np.asarray(mean, dtype=float).ravel()
    basis = np.asarray(basis, dtype=float)
    spread = np.asarray(spread, dtype=float).ravel()
    if mean.size % 3 or mean.size == 0:
        fail(path, names[0], f"expected 3n values (x, y, z per vertex), got {mean.size}")
    if basis.ndim != 2 or basis.shape[0] != mean.size:
        fail(path, names[1], f"expected ({mean.size}, k), got {basis.shape}")
    if spread.shape != (basis.shape[1],):
        fail(path, names[2], f"expected {basis.shape[1]} values, got {spread.size}")
    for n, a in zip(names, (mean, basis, spread), strict=True):
        if not np.isfinite(a).all():
            fail(path, n, "contains NaN or infinite values")
    if (spread < 0).any():
        fail(path, names[2], "expected variances or SDs >= 0")
    sd = np.sqrt(spread) if variance else spread
    return mean.reshape(-1, 3) * scale, basis * scale, sd * scale


def read_bfm(path: str | os.PathLike) -> MorphableModel:
    """Read a BFM 2009 ``.mat`` or 2017 ``.h5`` file (module docstring), by its suffix.

    Raises
    ------
    ValueError
        One line naming the file and the key: missing, unreadable, of the wrong shape, NaN,
        triangles outside the vertices; a 2017 file without h5py installed.
    """
    path = Path(path)
    if not path.is_file():
        fail(None, str(path), "morphable model file not found")
    suffix = check_choice(None, f"{path}: suffix", path.suffix.lower(), (".mat", ".h5"))
    raw = _mat(path) if suffix == ".mat" else _h5(path)
    names = raw["names"]
    s_mean, s_basis, s_sd = _pcs(path, names[0:3], *raw["shape"], raw["scale"])
    c_mean, c_basis, c_sd = _pcs(path, names[3:6], *raw["color"], raw["color_scale"])
    if len(c_mean) != len(s_mean):
        fail(path, names[3], f"colour of {len(c_mean)} vertices, shape of {len(s_mean)}")
    tris = raw["cells"]
    n = len(s_mean)
    if tris.ndim != 2 or tris.shape[1] != 3 or tris.min() < 0 or tris.max() >= n:
        base = " counted from 1" if suffix == ".mat" else ""
        fail(
            path,
            names[6],
            f"expected (t, 3) triangles of vertices 0..{n - 1}{base}, got shape {tris.shape}",
        )
    normals = vertex_normals(s_mean, tris)
    if np.mean(np.sum(normals * (s_mean - s_mean.mean(0)), axis=1) < 0) > 0.5:
        tris = tris[:, ::-1]  # wound clockwise: flip so that normals point out of the face
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return MorphableModel(
        s_mean,
        s_basis,
        s_sd,
        c_mean,
        c_basis,
        c_sd,
        np.ascontiguousarray(tris, dtype=np.int32),
        "2009" if suffix == ".mat" else "2017",
        digest,
    )


def sample_faces(bfm: MorphableModel, n: int, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` faces drawn from the model: shapes (n, V, 3) in mm and albedos (n, V) on 0-1.

    Coefficients are standard normal from ``named_rng("bfm-exemplars", seed)`` (one draw for
    shape, one for colour); albedo is the colour's luminance, clipped to [0, 1].
    """
    n = check_int(None, "n_exemplars", n, low=2)
    rng = named_rng("bfm-exemplars", check_int(None, "seed", seed, low=0))
    zs = rng.standard_normal((n, len(bfm.shape_sd)))
    zc = rng.standard_normal((n, len(bfm.color_sd)))
    shapes = bfm.shape_mean.ravel() + (zs * bfm.shape_sd) @ bfm.shape_basis.T
    colors = bfm.color_mean.ravel() + (zc * bfm.color_sd) @ bfm.color_basis.T
    albedo = np.clip(colors.reshape(n, -1, 3) @ _LUMA, 0.0, 1.0)
    return shapes.reshape(n, -1, 3), albedo


def bfm_exemplar_vectors(bfm: MorphableModel, n: int, *, order: int = 2, seed: int = 0):
    """Shape (n, 3V) and SH-basis (n, T V) vectors of sampled faces, as
    :func:`shbmm.model.exemplar_vectors` makes them from synthetic faces."""
    shapes, albedo = sample_faces(bfm, n, seed=seed)
    normals = vertex_normals(shapes, bfm.triangles)
    shbs = np.stack(
        [
            sh.sh_basis(nm, order=order, albedo=a).ravel()
            for nm, a in zip(normals, albedo, strict=True)
        ]
    )
    return shapes.reshape(n, -1), shbs


def _landmarks(landmarks, n_vertices: int) -> dict[str, int]:
    """Name -> vertex of the model's landmarks: 68 indices (iBUG order), a mapping, a text file
    of 68 integers, or None (no landmarks: the model cannot fit a pose until given some)."""
    if landmarks is None:
        return {}
    if isinstance(landmarks, str | os.PathLike):
        p = Path(landmarks)
        try:
            landmarks = [int(x) for x in p.read_text().split()]
        except (OSError, ValueError) as exc:
            fail(
                None,
                str(p),
                f"expected 68 vertex indices (iBUG order), whitespace-separated ({exc})",
            )
    if isinstance(landmarks, Mapping):
        out = {str(k): int(v) for k, v in landmarks.items()}
    else:
        idx = list(np.asarray(landmarks).ravel())
        if len(idx) != 68:
            fail(None, "landmarks", f"expected 68 vertex indices (iBUG order), got {len(idx)}")
        out = dict(zip(IBUG68_NAMES, map(int, idx), strict=True))
    bad = {k: v for k, v in out.items() if not 0 <= v < n_vertices}
    if bad:
        some = dict(list(bad.items())[:3])
        fail(None, "landmarks", f"vertex indices outside 0..{n_vertices - 1}: {some}")
    return out


def build_bfm_model(
    path: str | os.PathLike,
    n_exemplars: int = 100,
    *,
    order: int = 2,
    n_shape: int | None = None,
    n_shb: int | None = None,
    seed: int = 0,
    landmarks: Sequence[int] | Mapping[str, int] | str | None = None,
    dtype: type = np.float32,
) -> SHBMM:
    """The SHBMM of ``n_exemplars`` faces sampled from a Basel Face Model file.

    Parameters
    ----------
    path : path-like
        ``.mat`` (2009) or ``.h5`` (2017).
    n_exemplars, order, n_shape, n_shb, dtype
        As :func:`shbmm.model.build_model`.
    seed : int
        Of the exemplar draw (:func:`sample_faces`).
    landmarks : sequence of 68 int, mapping, path or None
        The model's landmark vertices: iBUG-68 order (a sequence or a text file of 68
        integers) or named; none leaves the model without landmarks.

    Returns
    -------
    SHBMM
        ``resolution`` 0 and the BFM's triangles and landmarks as ``topology``; the provenance
        names the file's SHA-256, the draw and the landmark vertices.
    """
    bfm = read_bfm(path)
    order = int(check_choice(None, "order", order, sorted(sh.N_TERMS)))
    n_exemplars = check_int(None, "n_exemplars", n_exemplars, low=2)
    n_shape, n_shb = (
        check_int(None, k, v, low=1, high=n_exemplars - 1, none=True)
        for k, v in (("n_shape", n_shape), ("n_shb", n_shb))
    )
    lm = _landmarks(landmarks, bfm.n_vertices)
    shapes, shbs = bfm_exemplar_vectors(bfm, n_exemplars, order=order, seed=seed)
    s_mean, s_basis, s_sigma = pca(shapes, n_shape)
    b_mean, b_basis, b_sigma = pca(shbs, n_shb)
    prov = {
        "format_version": FORMAT_VERSION,
        "shbmm": __version__,
        "bfm": {"version": bfm.version, "sha256": bfm.sha256, "file": Path(path).name},
        "exemplars": {"draw": "bfm-exemplars", "seed": int(seed), "count": n_exemplars},
        "resolution": 0,
        "order": order,
        "n_shape": s_basis.shape[1],
        "n_shb": b_basis.shape[1],
        "dtype": np.dtype(dtype).name,
        "landmarks": lm,
    }
    return SHBMM(
        mean_shape=s_mean.reshape(-1, 3).astype(dtype),
        shape_basis=s_basis.astype(dtype),
        shape_sigma=s_sigma,
        mean_shb=b_mean.reshape(-1, sh.n_terms(order)).astype(dtype),
        shb_basis=b_basis.astype(dtype),
        shb_sigma=b_sigma,
        order=order,
        resolution=0,
        provenance=prov,
        topology=free_mesh(s_mean.reshape(-1, 3), bfm.triangles, lm),
    )


_ARGS = ("bfm", "bfm_landmarks", "exemplars", "order", "n_shape", "n_shb", "seed")


def bfm_model_args(source, table) -> dict:
    """An experiment's ``[model]`` with ``bfm`` (``bfm*``, ``bfm_landmarks``, ``exemplars``
    [100], ``order`` [2], ``n_shape``, ``n_shb``, ``seed`` [0]; paths relative to ``source``'s
    folder) as :func:`cached_bfm_model_path` keywords; one ``<file>: model.<key>: ...`` line
    for anything wrong (files are checked to exist, not read)."""
    check_table(source, "model", table, _ARGS, required=("bfm",))
    base = Path(source).parent
    files = {}
    for key in ("bfm", "bfm_landmarks"):
        if key in table:
            f = Path(check_str(source, f"model.{key}", table[key]))
            f = f if f.is_absolute() else base / f
            if not f.is_file():
                fail(source, f"model.{key}", f"no file {f}")
            files[key] = str(f)
    m = check_int(source, "model.exemplars", table.get("exemplars", 100), low=2)
    return {
        "bfm": files["bfm"],
        "landmarks": files.get("bfm_landmarks"),
        "n_exemplars": m,
        "order": int(check_choice(source, "model.order", table.get("order", 2), [0, 1, 2])),
        "n_shape": check_int(
            source, "model.n_shape", table.get("n_shape"), low=1, high=m - 1, none=True
        ),
        "n_shb": check_int(source, "model.n_shb", table.get("n_shb"), low=1, high=m - 1, none=True),
        "seed": check_int(source, "model.seed", table.get("seed", 0), low=0),
    }


def cached_bfm_model_path(
    cache,
    *,
    bfm,
    landmarks=None,
    n_exemplars: int = 100,
    order: int = 2,
    n_shape=None,
    n_shb=None,
    seed: int = 0,
) -> Path:
    """Path of the model :func:`build_bfm_model` makes with these arguments, in the model cache
    (``<cache>/models/bfm-<key>.npz``, the key a SHA-256 of the BFM file's and landmark file's
    bytes and the arguments), built and saved first when absent or damaged (a lock beside it)."""
    from shbmm._util.provenance import cache_root, json_sha256
    from shbmm._util.store import file_lock
    from shbmm.model import load_model

    blobs = [Path(bfm).read_bytes()] + ([Path(landmarks).read_bytes()] if landmarks else [])
    doc = {
        "format_version": FORMAT_VERSION,
        "shbmm": __version__,
        "n_exemplars": n_exemplars,
        "order": order,
        "n_shape": n_shape,
        "n_shb": n_shb,
        "seed": seed,
        "suffix": Path(bfm).suffix.lower(),
        "landmarks": landmarks is not None,
    }
    key = json_sha256(doc, *(hashlib.sha256(b).digest() for b in blobs))[:16]
    folder = cache_root(cache) / "models"
    path = folder / f"bfm-{key}.npz"

    def good() -> bool:
        try:
            return path.is_file() and load_model(path, checksum=True) is not None
        except ValueError:
            return False

    if good():
        return path
    folder.mkdir(parents=True, exist_ok=True)
    with file_lock(folder / f".bfm-{key}.lock"):
        if not good():
            path.unlink(missing_ok=True)
            build_bfm_model(
                bfm,
                n_exemplars,
                order=order,
                n_shape=n_shape,
                n_shb=n_shb,
                seed=seed,
                landmarks=landmarks,
            ).save(path)
    return path
