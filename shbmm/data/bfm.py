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

Layouts (checked; a wrong one is one line naming the file and the key). Both hold, per model
(shape, colour), a mean, an **orthonormal** basis as stored (unit-norm, mutually orthogonal
columns; the norms of all and the orthogonality of the leading 16 are checked) and the spread
along each column, so a face is ``mean + basis · (sd ⊙ z)``; the unit conversion applies to the
mean and the SDs only (scaling the basis too would scale the spread twice).

* **BFM 2009** ``01_MorphableModel.mat`` (MATLAB <= 7.2, :func:`scipy.io.loadmat`; float32):
  ``shapeMU`` (3n, 1), ``shapePC`` (3n, k) orthonormal, ``shapeEV`` (k, 1) **standard
  deviations** (not variances), in **micrometres** (÷ 1000 → mm: a face about 1.5e5 wide);
  ``texMU``, ``texPC``, ``texEV`` likewise, RGB on **0-255** (÷ 255 → 0-1); ``tl`` (t, 3)
  integer triangles counted from 1. Other keys (``segbin``, ...) are not read. Read from
  patrikhuber/eos ``share/scripts/convert-bfm2009-to-eos.py`` (``shapePC`` unit norm and
  orthogonal, ``shapeEV``/``texEV`` "standard deviations, not eigenvalues", colour ÷ 255,
  ``tl - 1``) and sicxu/Deep3DFaceRecon_pytorch ``util/load_mats.py`` (basis × EV used as the
  scaled basis; ``shapeMU`` and basis ÷ 1e5 "to decimeter", i.e. the file is in µm).
* **BFM 2017** ``model2017-1_*.h5`` (statismo HDF5, needs ``h5py``: ``pip install
  'shbmm[bfm]'``), per model group ``/shape``, ``/color``: ``model/mean`` (3n,),
  ``model/pcaBasis`` (3n, k), ``model/pcaVariance`` (k,) **variances**, ``model/noiseVariance``;
  ``representer/points`` (3, n), ``representer/cells`` (3, t) triangles counted from 0 (``(t,
  3)`` accepted too). Shape in **mm**, colour RGB on **0-1** (no conversion). The basis is
  orthonormal in files of statismo version 0.9 (and 1.x), as BFM 2017 is, but *scaled* (basis ×
  SD) in version 0.8: ``/version/{majorVersion, minorVersion}`` decides (a 0.8 basis is divided
  by the SDs); a file without ``/version`` is taken as whichever of the two its column norms
  match. Read from statismo/statismo ``modules/core/include/StatismoIO.h`` (load: 0.8 "U*D",
  0.9 "U"; save writes ``GetOrthonormalPCABasisMatrix()``) and
  ``modules/core/include/StatisticalModel.hxx`` (the model is ``mean + U·diag(sqrt(variance))
  · z``), ``modules/VTK/src/vtkStandardMeshRepresenter.cxx`` (``points``/``cells`` as
  (3, n)/(3, t)), unibas-gravis/scalismo
  ``src/main/scala/scalismo/io/statisticalmodel/StatismoIO.scala`` (the same version rule;
  writes 0.9) and patrikhuber/eos ``share/scripts/convert-bfm2017-to-eos.py`` (``pcaBasis``
  norm ~1, ``pcaVariance`` passed as variances, colour used as stored where 2009's is ÷ 255).

A mean face not 30-1000 mm wide after the conversion (a file in another unit) or a colour mean
off 0-1 (beyond -0.5..1.5, or all below 0.02: a 2009 colour already on 0-1, a 2017 one on
0-255) is refused rather than sampled.

Vectors are vertex-major ``(x1, y1, z1, x2, ...)`` in both. Colour becomes albedo as luminance
(0.299 R + 0.587 G + 0.114 B) on a 0-1 scale. The triangles' winding is made to point the
normals out of the face (flipped when most normals of the mean face point inward; eos swaps
the 2009 file's, which it calls wound the wrong way round).

Landmark vertices (the BFM ships none in iBUG order; :func:`build_bfm_model` ``landmarks``):
68 vertex indices in iBUG order (a sequence, or a text file of 68 whitespace-separated
integers), a mapping name -> vertex, or an **eos landmark mapping file** (patrikhuber/eos
``share/ibug_to_bfm2009.txt``, ``share/ibug_to_bfm2017-1_bfm_nomouth.txt``): TOML with a
``[landmark_mappings]`` table of lines ``N = vertex`` (``N`` the iBUG point 1..68, ``vertex``
counted from 0 as eos indexes the mesh with it in ``include/eos/core/LandmarkMapper.hpp``),
``#`` comments and other tables (``[contour_landmarks]``) ignored. eos's files are
**partial**: they omit the jaw contour 1-8 and 10-17 (eos fits those to the silhouette) and
points not marked on the model (2009: 18 points; 2017: 26). A partial mapping gives a model
with only those landmarks, named ``ibNN`` in iBUG order: a fit takes them by name (a
``name, u, v`` CSV or a manifest's ``lm_ibNN_u/v`` columns); a 68-row ``.pts`` / ``x0..x67``
file needs all 68 (:func:`shbmm.data.ibug.landmark_model` refuses the partial model). At
least 4 landmarks are required (a pose needs 4 points).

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
import logging
import os
import re
import tomllib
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
from shbmm.model import FORMAT_VERSION, MAX_EXEMPLARS, SHBMM, pca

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
    """A linear face model read from a file (shape in mm, colour RGB on 0-1): a face is
    ``mean + basis @ (sd * z)``, ``z ~ N(0, I)``.

    Attributes
    ----------
    shape_mean : (n, 3) ndarray
        mm.
    shape_basis : (3n, k) ndarray
        Orthonormal columns (unitless), vertex-major rows.
    shape_sd : (k,) ndarray
        Standard deviation along each column, mm.
    color_mean : (n, 3) ndarray
        RGB on 0-1.
    color_basis : (3n, kc) ndarray
        Orthonormal columns.
    color_sd : (kc,) ndarray
        Standard deviation along each column, on 0-1.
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
    """Arrays of a 2009 file: µm and 0-255, orthonormal bases, SDs (module docstring)."""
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
        "shape": (arr["shapeMU"], arr["shapePC"], arr["shapeEV"], False, "orthonormal"),
        "color": (arr["texMU"], arr["texPC"], arr["texEV"], False, "orthonormal"),
        "cells": arr["tl"].astype(np.int64) - 1,
        "scale": 1e-3,  # µm -> mm
        "color_scale": 1 / 255,
        "units": ("µm", "0-255"),
        "names": keys,
    }


def _statismo_basis(path: Path, fh) -> str:
    """How the file stores ``pcaBasis``: ``'orthonormal'`` (statismo 0.9, 1.x), ``'scaled'``
    (0.8: basis times the SDs) or ``'infer'`` (no ``/version``: from the column norms)."""
    if "version/majorVersion" not in fh or "version/minorVersion" not in fh:
        return "infer"
    try:
        v = tuple(int(np.asarray(fh[f"version/{k}Version"]).ravel()[0]) for k in ("major", "minor"))
    except (TypeError, ValueError, IndexError):
        fail(path, "/version", "expected integer majorVersion and minorVersion")
    if v == (0, 8):
        return "scaled"
    if v == (0, 9) or v[0] == 1:
        return "orthonormal"
    fail(path, "/version", f"unsupported statismo version {v[0]}.{v[1]} (0.8, 0.9 or 1.x)")


def _h5(path: Path) -> dict:
    """Arrays of a 2017 statismo file: mm and 0-1, bases per the statismo version, variances."""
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
        layout = _statismo_basis(path, fh)
    cells = a["shape/representer/cells"].astype(np.int64)
    cells = cells.T if cells.ndim == 2 and cells.shape[0] == 3 and cells.shape[1] != 3 else cells
    return {
        "shape": (a[keys[0]], a[keys[1]], a[keys[2]], True, layout),
        "color": (a[keys[3]], a[keys[4]], a[keys[5]], True, layout),
        "cells": cells,
        "scale": 1.0,
        "color_scale": 1.0,
        "units": ("mm", "0-1"),
        "names": keys,
    }


def _unit_norm(norms: np.ndarray) -> bool:
    return bool(np.all(np.abs(norms - 1.0) < 1e-2))


def _pcs(path, names, mean, basis, spread, variance: bool, layout: str, scale: float):
    """Mean (n, 3) and SDs (k,) scaled to mm / 0-1, and the orthonormal basis (3n, k) unscaled:
    the spread is ``basis · sd``, so the unit scale goes on the SDs alone."""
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
    norms = np.sqrt(np.einsum("ij,ij->j", basis, basis))
    live = sd > 0
    if layout == "infer":  # no statismo version: whichever layout the column norms show
        scaled = not _unit_norm(norms) and _unit_norm(norms[live] / sd[live])
        layout = "scaled" if scaled else "orthonormal"
    if layout == "scaled":  # statismo 0.8: U·D stored; undo D
        basis = np.divide(basis, sd, out=np.zeros_like(basis), where=live)
        norms = np.where(live, norms / np.where(live, sd, 1.0), 1.0)
    if not _unit_norm(norms):
        j = int(np.argmax(np.abs(norms - 1.0)))
        fail(
            path,
            names[1],
            f"expected orthonormal columns, column {j} has norm {norms[j]:.6g} "
            "(a basis scaled by the SDs or the unit?)",
        )
    head = basis[:, : min(basis.shape[1], 16)]  # orthogonality of the leading columns
    gram = head.T @ head - np.eye(head.shape[1])
    if np.abs(gram).max() > 1e-2:
        i, j = np.unravel_index(np.argmax(np.abs(gram)), gram.shape)
        fail(path, names[1], f"expected orthonormal columns, columns {i} and {j} are not")
    return mean.reshape(-1, 3) * scale, basis, sd * scale


def _check_units(path, names, s_mean, c_mean, units) -> None:
    """Refuse a file whose numbers are not in its layout's units: sampled faces would be
    1000x too large or small, or colour 255x off, without any other sign."""
    width = float(np.ptp(s_mean[:, 0]))
    if not 30.0 <= width <= 1000.0:
        fail(
            path,
            names[0],
            f"mean face {width:.4g} mm wide after {units[0]} -> mm: expected about 150 "
            "(is the file in another unit?)",
        )
    lo, hi = float(c_mean.min()), float(c_mean.max())
    if lo < -0.5 or hi > 1.5 or hi < 0.02:  # 0.02: a 0-1 colour taken for 0-255 is <= 1/255
        fail(
            path,
            names[3],
            f"colour mean spans {lo:.4g}..{hi:.4g} after {units[1]} -> 0-1: expected 0-1 "
            "(is the colour on another scale?)",
        )


def read_bfm(path: str | os.PathLike) -> MorphableModel:
    """Read a BFM 2009 ``.mat`` or 2017 ``.h5`` file (module docstring), by its suffix.

    Parameters
    ----------
    path : path-like
        ``.mat`` (2009: µm, RGB 0-255) or ``.h5`` (2017: mm, RGB 0-1).

    Returns
    -------
    MorphableModel
        Shape in mm and colour on 0-1 (means and SDs converted), bases orthonormal as stored
        (a statismo 0.8 basis divided by its SDs).

    Raises
    ------
    ValueError
        One line naming the file and the key: missing, unreadable, of the wrong shape, NaN,
        triangles outside the vertices, a basis that is not orthonormal, a mean face or colour
        not in the layout's units, an unknown statismo version; a 2017 file without h5py.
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
    _check_units(path, names, s_mean, c_mean, raw["units"])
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


_EOS_TABLE = re.compile(r"^\s*\[landmark_mappings\]", re.MULTILINE)
_PLAIN = "expected 68 vertex indices (iBUG order), whitespace-separated"


def _eos_mapping(path: Path, text: str) -> dict[str, int]:
    """iBUG name -> vertex of an eos landmark mapping file (module docstring): the
    ``[landmark_mappings]`` lines ``N = vertex``, N the iBUG point 1..68, vertex from 0."""
    try:
        table = tomllib.loads(text).get("landmark_mappings")
    except tomllib.TOMLDecodeError as exc:
        fail(None, str(path), f"not a readable eos landmark mapping (TOML: {exc})")
    if not isinstance(table, dict) or not table:
        fail(path, "landmark_mappings", "no lines 'N = vertex' (iBUG point N of 1..68)")
    out = {}
    for key, vertex in table.items():
        if not (key.isdigit() and 1 <= int(key) <= 68):
            fail(path, f"landmark_mappings.{key}", "expected an iBUG point number 1..68")
        if isinstance(vertex, bool) or not isinstance(vertex, int):
            fail(
                path,
                f"landmark_mappings.{key}",
                f"expected a vertex index (counted from 0), got {vertex!r}; named landmark "
                "definitions are not supported",
            )
        out[int(key)] = vertex
    return {IBUG68_NAMES[k - 1]: out[k] for k in sorted(out)}


def _landmarks(landmarks, n_vertices: int) -> dict[str, int]:
    """Name -> vertex of the model's landmarks, from 68 indices (iBUG order), a mapping, a text
    file of 68 integers or an eos mapping file (module docstring; its points in iBUG order, the
    unmapped ones absent), or None (no landmarks: the model cannot fit a pose until given some).
    """
    if landmarks is None:
        return {}
    if isinstance(landmarks, str | os.PathLike):
        p = Path(landmarks)
        try:
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            fail(None, str(p), f"{_PLAIN}, or an eos [landmark_mappings] file ({exc})")
        if _EOS_TABLE.search(text):
            landmarks = _eos_mapping(p, text)
        else:
            try:
                landmarks = [int(x) for x in text.split()]
            except ValueError as exc:
                fail(None, str(p), f"{_PLAIN}, or an eos [landmark_mappings] file ({exc})")
    if isinstance(landmarks, Mapping):
        out = {str(k): int(v) for k, v in landmarks.items()}
        if len(out) < 4:
            fail(None, "landmarks", f"{len(out)} landmarks: a pose needs at least 4")
    else:
        idx = list(np.asarray(landmarks).ravel())
        if len(idx) != 68:
            fail(None, "landmarks", f"{_PLAIN}, got {len(idx)}")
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
        The model's landmark vertices (counted from 0): iBUG-68 order (a sequence or a text
        file of 68 integers), named, or an eos mapping file (``[landmark_mappings]``, iBUG
        point -> vertex; its unmapped points are absent from the model, module docstring);
        none leaves the model without landmarks.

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
    m = check_int(source, "model.exemplars", table.get("exemplars", 100), low=2, high=MAX_EXEMPLARS)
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

    want = {  # what the file's provenance must say: the model of its name, not another
        "bfm_sha256": hashlib.sha256(blobs[0]).hexdigest(),
        "exemplars": {"draw": "bfm-exemplars", "seed": int(seed), "count": n_exemplars},
        "order": order,
    }

    def good(report: bool = False) -> bool:
        try:
            prov = load_model(path, checksum=True).provenance if path.is_file() else None
        except ValueError:
            return False
        held = prov and {
            "bfm_sha256": prov.get("bfm", {}).get("sha256"),
            "exemplars": prov.get("exemplars"),
            "order": prov.get("order"),
        }
        if prov and held != want:
            if report:
                odd = {k: held[k] for k in want if held[k] != want[k]}
                logging.getLogger("shbmm.cache").warning(
                    "shbmm: cache: %s: holds another model (%s); removed, rebuilding", path, odd
                )
            return False
        return prov is not None

    if good():
        return path
    folder.mkdir(parents=True, exist_ok=True)
    with file_lock(folder / f".bfm-{key}.lock"):
        if not good(report=True):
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
