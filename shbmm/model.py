"""The Spherical Harmonic Basis Morphable Model (SHBMM): build, save, load.

An SHBMM (Zhang, Wang & Samaras 2005, Sec. 2.2) holds two linear models learnt from ``m``
exemplar faces in dense correspondence:

* shape: ``s = s_mean + S @ alpha`` over shape vectors ``(X1, Y1, Z1, ..., Xn, Yn, Zn)`` (mm);
* spherical-harmonic basis (SHB): ``b = b_mean + B @ beta`` over SHB vectors, vertex-major,
  ``(b_1^1 .. b_1^T, ..., b_n^1 .. b_n^T)`` with ``b_i^k = albedo_i * Y_k(normal_i)`` in the
  canonical SH order of :mod:`shbmm.geometry.sh` (``T`` = 1, 4 or 9 for SH order 0, 1, 2).

Both are PCA models: the columns of ``S`` and ``B`` are orthonormal principal directions and
``shape_sigma``, ``shb_sigma`` the standard deviations of the exemplars along them, so the
priors are ``alpha ~ N(0, diag(shape_sigma**2))`` and ``beta ~ N(0, diag(shb_sigma**2))``.

A model file is one ``.npz`` (no pickle) with a ``format_version`` and a ``provenance`` JSON
that names everything that built it (exemplar seeds and name space, mesh resolution, SH order,
component counts, dtype, package version and a hash of the face generator's source); its
SHA-256 is the model's ``hash``, the key under which fits are cached.

References
----------
.. [1] L. Zhang, S. Wang, D. Samaras, "Face Synthesis and Recognition from a Single Image under
   Arbitrary Unknown Lighting using a Spherical Harmonic Basis Morphable Model", CVPR 2005.
.. [2] V. Blanz, T. Vetter, "A morphable model for the synthesis of 3D faces", SIGGRAPH 1999.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import scipy.linalg

from shbmm import __version__
from shbmm._util.io import children_ignore_ctrl_c
from shbmm._util.provenance import cache_root, code_version
from shbmm._util.store import (
    file_lock,
    load_checked_npz,
    remove_stale_temporaries,
    save_checked_npz,
)
from shbmm._util.validation import check_choice, check_int, fail
from shbmm.geometry import sh
from shbmm.geometry.mesh import FaceMesh, face_mesh, vertex_normals
from shbmm.geometry.topology import mesh_arrays, mesh_from_arrays
from shbmm.scene.faces import EXEMPLAR, make_face
from shbmm.scene.render import MAX_RESOLUTION

__all__ = [
    "FORMAT_VERSION",
    "MAX_EXEMPLARS",
    "MAX_MODEL_SIZE",
    "SHBMM",
    "build_model",
    "cached_model",
    "cached_model_path",
    "exemplar_vectors",
    "load_model",
    "model_provenance",
    "pca",
    "provenance_key",
]

FORMAT_VERSION = 1

#: Most exemplar faces of a synthetic model (a hundred times the default's).
MAX_EXEMPLARS = 10_000

#: Most ``n_exemplars * resolution**2``: the build holds about 12 float64 values per exemplar
#: and vertex (shape and SHB vectors, ~1.1 resolution² vertices), here about 1.8 GB; the
#: default model (100 exemplars, 113 columns) is 1.3e6.
MAX_MODEL_SIZE = 2**24


def _generator_hash(root=None) -> str:
    """The version of the code that defines the faces: the mesh, the faces, the SH basis and the
    identities' seeding (:func:`shbmm._util.provenance.code_version` of these four modules alone,
    as the files were hashed before), so a comment, a docstring, the layout or a helper they
    import for argument checks leaves the model's identity, and every cache and baseline keyed
    by it, alone."""
    return code_version(
        "shbmm.geometry.mesh",
        "shbmm.scene.faces",
        "shbmm.geometry.sh",
        "shbmm._util.rng",
        root=root,
        imports=False,
    )


def pca(data: np.ndarray, n_components: int | None = None):
    """Principal components of the rows of ``data``.

    Parameters
    ----------
    data : (m, d) ndarray
        One sample per row.
    n_components : int, optional
        How many to keep, at most ``m - 1`` (default: all ``m - 1``).

    Returns
    -------
    mean : (d,) ndarray
    basis : (d, k) ndarray
        Orthonormal principal directions, by decreasing variance.
    sigma : (k,) ndarray
        Standard deviation of the samples along each direction (``ddof=1``).
    """
    x = np.asarray(data, dtype=float)
    m = len(x)
    if x.ndim != 2 or m < 2:
        raise ValueError(f"data: expected at least 2 samples in a 2-D array, got shape {x.shape}")
    k = check_int(None, "n_components", n_components, low=1, high=m - 1, none=True) or m - 1
    mean = x.mean(0)
    # SVD of the small m x m Gram matrix: the data are short and very wide.
    xc = x - mean
    gram = xc @ xc.T
    evals, evecs = np.linalg.eigh(gram)
    order = np.argsort(evals)[::-1][:k]
    evals = np.maximum(evals[order], 0.0)
    sv = np.sqrt(evals)
    basis = (xc.T @ evecs[:, order]) / np.where(sv > 0, sv, 1.0)
    return mean, _orthonormal(basis), sv / np.sqrt(m - 1)


def _orthonormal(basis: np.ndarray) -> np.ndarray:
    """The Q (positive diagonal of R) of the QR of a tall, nearly orthonormal ``basis`` (d, k).

    Cholesky QR twice (CholeskyQR2): k × k factors and matrix products, where Householder QR of
    the tall basis was the largest part of a model build. A basis with a zero column (a
    direction without variance) has no Cholesky factor and goes to Householder QR, whose
    column there stays zero.
    """
    try:
        q = basis
        for _ in range(2):
            chol = np.linalg.cholesky(q.T @ q)
            q = q @ scipy.linalg.solve_triangular(chol, np.eye(len(chol)), lower=True).T
        return q
    except np.linalg.LinAlgError:
        q, r = np.linalg.qr(basis)
        return q * np.sign(np.diag(r))


def exemplar_vectors(
    seeds, *, resolution: int = 113, order: int = 2, namespace: int = EXEMPLAR, workers: int = 1
):
    """Shape and SHB vectors of exemplar faces (on ``workers`` joblib processes: the same).

    Returns
    -------
    shapes : (m, 3n) ndarray
    shbs : (m, T n) ndarray
        ``albedo * sh_basis(normals)``, vertex-major.
    """
    if (n := min(workers, len(seeds := [int(s) for s in seeds]))) > 1:  # no empty chunk
        from joblib import Parallel, delayed  # a run's workers, started here, reused by its fits

        with children_ignore_ctrl_c():  # Ctrl-C stops them from here (shbmm.cli)
            parts = Parallel(n_jobs=n)(
                delayed(exemplar_vectors)(
                    c, resolution=resolution, order=order, namespace=namespace
                )
                for c in np.array_split(seeds, n)
            )
        return tuple(np.concatenate(p) for p in zip(*parts, strict=True))
    faces = [make_face(int(s), namespace=namespace, resolution=resolution) for s in seeds]
    shapes = np.stack([f.vertices.ravel() for f in faces])
    shbs = np.stack([sh.sh_basis(f.normals, order=order, albedo=f.albedo).ravel() for f in faces])
    return shapes, shbs


@dataclass(frozen=True)
class SHBMM:
    """A built model (see the module docstring). Arrays are read-only by convention.

    Attributes
    ----------
    mean_shape : (n, 3) ndarray
    shape_basis : (3n, ks) ndarray
    shape_sigma : (ks,) ndarray
    mean_shb : (n, T) ndarray
    shb_basis : (T n, kb) ndarray
    shb_sigma : (kb,) ndarray
    order : int
        SH order 0, 1 or 2.
    resolution : int
        Mesh resolution of :func:`shbmm.geometry.mesh.face_mesh`.
    provenance : dict
        What built the model.
    topology : FaceMesh, optional
        The mesh if not ``face_mesh(resolution)`` (another landmark set,
        :mod:`shbmm.data.ibug`; a BFM's triangles, :mod:`shbmm.data.bfm`); saved with the model.
    """

    mean_shape: np.ndarray
    shape_basis: np.ndarray
    shape_sigma: np.ndarray
    mean_shb: np.ndarray
    shb_basis: np.ndarray
    shb_sigma: np.ndarray
    order: int
    resolution: int
    provenance: dict = field(repr=False)
    topology: FaceMesh | None = field(default=None, repr=False, compare=False)

    @property
    def mesh(self) -> FaceMesh:
        """The shared :class:`shbmm.geometry.mesh.FaceMesh` (or the model's ``topology``)."""
        return face_mesh(self.resolution) if self.topology is None else self.topology

    @property
    def triangles(self) -> np.ndarray:
        """(t, 3) triangles."""
        return self.mesh.triangles

    @property
    def n_vertices(self) -> int:
        return len(self.mean_shape)

    @property
    def n_terms(self) -> int:
        """SH terms per vertex (1, 4 or 9)."""
        return self.mean_shb.shape[1]

    @property
    def hash(self) -> str:
        """SHA-256 of the provenance: the model's identity for caches."""
        blob = json.dumps(self.provenance, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()

    def shape(self, alpha: np.ndarray | None = None) -> np.ndarray:
        """Vertices ``(n, 3)`` of ``s_mean + S alpha`` (``alpha`` may be shorter than ``ks``)."""
        if alpha is None:
            return self.mean_shape.copy()
        a = np.asarray(alpha, dtype=float)
        return self.mean_shape + (self._shape_basis64[:, : len(a)] @ a).reshape(-1, 3)

    @cached_property
    def _shape_basis64(self) -> np.ndarray:
        """``shape_basis`` in float64, made once: the product with a float64 α cast the whole
        float32 matrix into fresh pages each call (same bits)."""
        return np.asarray(self.shape_basis, dtype=float)

    def shb(self, beta: np.ndarray | None = None) -> np.ndarray:
        """Per-vertex SH basis ``(n, T)`` of ``b_mean + B beta``."""
        if beta is None:
            return self.mean_shb.copy()
        b = np.asarray(beta, dtype=float)
        return self.mean_shb + (self.shb_basis[:, : len(b)] @ b).reshape(self.mean_shb.shape)

    def normals(self, alpha: np.ndarray | None = None) -> np.ndarray:
        """Unit vertex normals ``(n, 3)`` of a model shape."""
        return vertex_normals(self.shape(alpha), self.triangles)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model atomically to ``path`` (.npz, no pickle, with the SHA-256 of its
        arrays, :func:`shbmm._util.io.save_checked_npz`; readable by every user the umask
        allows, so a shared cache works); returns the path."""
        arrays = {k: getattr(self, k) for k in _ARRAYS}
        meta = {"order": self.order, "resolution": self.resolution, "provenance": self.provenance}
        return save_checked_npz(
            path,
            {
                "format_version": np.int64(FORMAT_VERSION),
                "meta": np.array(json.dumps(meta)),
                **arrays,
                **mesh_arrays(self.topology),
            },
        )


_ARRAYS = ("mean_shape", "shape_basis", "shape_sigma", "mean_shb", "shb_basis", "shb_sigma")


def load_model(path: str | os.PathLike, *, checksum: bool = False) -> SHBMM:
    """Read a model written by :meth:`SHBMM.save`, checking everything it holds.

    Checked: the archive (readable, no pickle, the file opened and closed here), the format
    version, every key, the metadata, each array's dtype (floating) and shape against the others
    and the mesh (``n`` vertices of ``face_mesh(resolution)``, ``T`` terms of the SH order, the
    component counts of the provenance), finite values, non-negative SDs and the SHA-256 of the
    arrays.

    Parameters
    ----------
    path : path-like
    checksum : bool
        Require the stored checksum (the model cache does); files written before checksums
        are otherwise read without one.

    Raises
    ------
    ValueError
        One line ``<path>: <key>: <problem>`` (:mod:`shbmm._util.validation`) if the file is not
        a readable model, misses a key, has another format version or fails a check.
    """
    path = Path(path)
    data = load_checked_npz(path, checksum=checksum)
    if "format_version" not in data:
        fail(path, "format_version", "not an shbmm model (no 'format_version' key)")
    fv = data["format_version"]
    version = int(fv) if fv.shape == () and fv.dtype.kind in "iu" else f"{fv!r}"
    if version != FORMAT_VERSION:
        fail(
            path,
            "format_version",
            f"model format version {version}, this shbmm "
            f"{__version__} reads version {FORMAT_VERSION}; rebuild the model with this version",
        )
    if missing := [k for k in (*_ARRAYS, "meta") if k not in data]:
        fail(path, "<file>", f"model file lacks key(s) {missing}")
    meta = _read_meta(path, data["meta"])
    arrays = {k: data[k] for k in _ARRAYS}
    topology = mesh_from_arrays(path, data, len(arrays["mean_shape"]))  # None: face_mesh's
    _check_arrays(path, arrays, meta, topology)
    return SHBMM(
        **arrays,
        order=meta["order"],
        resolution=meta["resolution"],
        provenance=meta["provenance"],
        topology=topology,
    )


def _read_meta(path: Path, raw: np.ndarray) -> dict:
    """The ``meta`` JSON of a model file: ``order`` (0-2), ``resolution`` and ``provenance``."""
    try:
        meta = json.loads(str(raw)) if raw.shape == () and raw.dtype.kind == "U" else None
    except json.JSONDecodeError:
        meta = None
    ok = isinstance(meta, dict) and isinstance(meta.get("provenance"), dict)
    ok = ok and type(meta.get("order")) is int and meta["order"] in sh.N_TERMS
    ok = ok and type(meta.get("resolution")) is int
    if not ok:
        fail(path, "meta", "expected a JSON object with order (0, 1 or 2), resolution, provenance")
    return meta


def _check_arrays(path: Path, a: dict, meta: dict, topology: FaceMesh | None = None) -> None:
    """Dtypes, shapes (against each other, the mesh and the provenance) and values of a model's
    arrays; the first problem raises ``<path>: <key>: <problem>``."""
    for k in _ARRAYS:
        if a[k].dtype.kind != "f":
            fail(path, k, f"expected floating-point values, got dtype {a[k].dtype}")
    n = (face_mesh(meta["resolution"]) if topology is None else topology).n_vertices
    t = sh.n_terms(meta["order"])
    ks, kb = (meta["provenance"].get(k) for k in ("n_shape", "n_shb"))
    if type(ks) is not int or type(kb) is not int:
        fail(path, "meta", "expected the provenance's component counts n_shape and n_shb")
    expected = {
        "mean_shape": (n, 3),
        "shape_basis": (3 * n, ks),
        "shape_sigma": (ks,),
        "mean_shb": (n, t),
        "shb_basis": (t * n, kb),
        "shb_sigma": (kb,),
    }
    for k, shape in expected.items():
        if a[k].shape != shape:
            fail(path, k, f"expected shape {shape}, got {a[k].shape}")
        if not np.isfinite(a[k]).all():
            fail(path, k, "contains NaN or infinite values")
    for k in ("shape_sigma", "shb_sigma"):
        if (a[k] < 0).any():
            fail(path, k, "expected standard deviations >= 0")


def model_provenance(
    n_exemplars: int = 100,
    *,
    resolution: int = 113,
    order: int = 2,
    n_shape: int | None = None,
    n_shb: int | None = None,
    first_seed: int = 0,
    dtype: type = np.float32,
) -> dict:
    """What :func:`build_model` with these arguments records as provenance.

    Every argument is validated here (:mod:`shbmm._util.validation`; ``resolution`` by the rule
    of :func:`shbmm.geometry.mesh.face_mesh`), so a bad one fails before anything is built.
    """
    n_exemplars = check_int(None, "n_exemplars", n_exemplars, low=2, high=MAX_EXEMPLARS)
    resolution = check_int(None, "resolution", resolution, low=16, high=MAX_RESOLUTION)
    if n_exemplars * resolution**2 > MAX_MODEL_SIZE:
        fail(
            None,
            "n_exemplars",
            f"{n_exemplars} exemplars on a {resolution}-column mesh exceed "
            f"exemplars x resolution^2 = {MAX_MODEL_SIZE:.0e}",
        )
    order = int(check_choice(None, "order", order, sorted(sh.N_TERMS)))
    n_shape, n_shb = (
        check_int(None, name, k, low=1, high=n_exemplars - 1, none=True)
        for name, k in (("n_shape", n_shape), ("n_shb", n_shb))
    )
    first_seed = check_int(None, "first_seed", first_seed, low=0)
    return {
        "format_version": FORMAT_VERSION,
        "shbmm": __version__,
        "generator_sha256": _generator_hash(),
        "exemplars": {"namespace": EXEMPLAR, "first_seed": first_seed, "count": n_exemplars},
        "resolution": resolution,
        "order": order,
        "n_shape": n_exemplars - 1 if n_shape is None else int(n_shape),
        "n_shb": n_exemplars - 1 if n_shb is None else int(n_shb),
        "dtype": np.dtype(dtype).name,
    }


def cached_model_path(
    cache: str | os.PathLike | None = None, *, workers: int = 1, **kwargs
) -> Path:
    """Path of the model built with ``kwargs`` (see :func:`build_model`) in the cache, building
    and saving it first when absent. The file name carries the provenance hash, so changing any
    argument or the face generator builds a new model.

    The cache folder is :func:`cache_root` of ``cache``. A cached file is checked
    (:func:`load_model` with its checksum required); a damaged one is reported once (a warning
    on the ``shbmm.cache`` logger), removed and rebuilt. Concurrent callers build a model once
    (a lock beside it); temporary files that killed writers left in the folder are removed.
    """
    key = provenance_key(model_provenance(**kwargs))
    folder = cache_root(cache) / "models"
    path = folder / f"shbmm-{key}.npz"
    if folder.is_dir():
        remove_stale_temporaries(folder)
    if _good(path, key):  # a shared cache may be read-only: no lock needed to read
        return path
    with file_lock(folder / f".shbmm-{key}.lock"):
        if not _good(path, key, report=True):  # not built meanwhile by another process
            path.unlink(missing_ok=True)
            build_model(**kwargs, workers=workers).save(path)
    return path


def provenance_key(provenance: dict) -> str:
    """The 16 hex digits a cached model file is named by: of its provenance's canonical JSON."""
    return hashlib.sha256(json.dumps(provenance, sort_keys=True).encode()).hexdigest()[:16]


def _good(path: Path, key: str, *, report: bool = False) -> bool:
    """Whether ``path`` is a model file that passes every check of :func:`load_model` with its
    checksum and is the model its name says (its provenance's key: a file copied over another's
    name would change every number); with ``report``, a bad one is reported (``shbmm.cache``
    logger)."""
    if not path.is_file():
        return False
    try:
        held = provenance_key(load_model(path, checksum=True).provenance)
        if held != key:
            fail(path, "provenance", f"holds the model {held}, not the {key} of its name")
        return True
    except ValueError as exc:
        if report:
            logging.getLogger("shbmm.cache").warning(
                "shbmm: cache: %s; removed, rebuilding the model", exc
            )
        return False


def cached_model(cache: str | os.PathLike | None = None, **kwargs) -> SHBMM:
    """The model of :func:`cached_model_path`, loaded."""
    return load_model(cached_model_path(cache, **kwargs))


def build_model(
    n_exemplars: int = 100,
    *,
    resolution: int = 113,
    order: int = 2,
    n_shape: int | None = None,
    n_shb: int | None = None,
    first_seed: int = 0,
    dtype: type = np.float32,
    workers: int = 1,
) -> SHBMM:
    """Build an SHBMM from synthetic exemplar faces.

    Parameters
    ----------
    n_exemplars : int
        ``m``, the number of exemplars (>= 2). Their seeds are ``first_seed ..
        first_seed + m - 1`` in the :data:`shbmm.scene.faces.EXEMPLAR` name space, which no
        test subject uses.
    resolution : int
        Mesh resolution.
    order : {0, 1, 2}
        SH order of the basis (1, 4 or 9 terms per vertex).
    n_shape, n_shb : int, optional
        Components kept (default all, ``m - 1``).
    dtype : numpy dtype
        Storage type of means and bases (float32 halves the file; float64 for exact tests).
    workers : int
        joblib processes making the exemplar faces (the same model).

    Returns
    -------
    SHBMM
    """
    provenance = model_provenance(
        n_exemplars,
        resolution=resolution,
        order=order,
        n_shape=n_shape,
        n_shb=n_shb,
        first_seed=first_seed,
        dtype=dtype,
    )
    seeds = range(first_seed, first_seed + n_exemplars)
    shapes, shbs = exemplar_vectors(seeds, resolution=resolution, order=order, workers=workers)
    s_mean, s_basis, s_sigma = pca(shapes, n_shape)
    b_mean, b_basis, b_sigma = pca(shbs, n_shb)
    t = sh.n_terms(order)
    return SHBMM(
        mean_shape=s_mean.reshape(-1, 3).astype(dtype),
        shape_basis=s_basis.astype(dtype),
        shape_sigma=s_sigma,
        mean_shb=b_mean.reshape(-1, t).astype(dtype),
        shb_basis=b_basis.astype(dtype),
        shb_sigma=b_sigma,
        order=order,
        resolution=resolution,
        provenance=provenance,
    )
