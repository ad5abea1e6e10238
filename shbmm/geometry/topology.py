"""Meshes other than the grid of :func:`shbmm.geometry.mesh.face_mesh`, as arrays in a file.

A model may carry its own :class:`~shbmm.geometry.mesh.FaceMesh` (``SHBMM.topology``): the grid
with another landmark set (iBUG 68 points, :mod:`shbmm.data.ibug`), or the triangles of an
imported morphable model (:mod:`shbmm.data.bfm`). :func:`free_mesh` makes one from triangles and
named landmark vertices; :func:`mesh_arrays` / :func:`mesh_from_arrays` store it in a model
file (keys ``mesh_*``) and read it back, checked.
"""

from __future__ import annotations

import json
from collections.abc import Mapping

import numpy as np

from shbmm._util.validation import fail
from shbmm.geometry.mesh import FaceMesh

__all__ = ["free_mesh", "mesh_arrays", "mesh_from_arrays"]

_KEYS = (
    "mesh_triangles",
    "mesh_uv",
    "mesh_phi",
    "mesh_grid",
    "mesh_landmarks",
    "mesh_contour",
    "mesh_info",
)


def free_mesh(
    vertices: np.ndarray, triangles: np.ndarray, landmarks: Mapping[str, int] | None = None
) -> FaceMesh:
    """A :class:`FaceMesh` of any triangles (no grid: ``grid`` zeros, ``shape`` (0, 0)).

    Parameters
    ----------
    vertices : (n, 3) ndarray
        A shape of the mesh (model frame, mm); gives ``uv`` (x, y) and ``phi`` (the wrap angle
        ``atan2(x, z)``), which only figures use.
    triangles : (t, 3) array_like of int
        Counter-clockwise seen from outside.
    landmarks : mapping of str to int, optional
        Landmark name -> vertex index (the model's landmark set, in order).
    """
    v = np.asarray(vertices, dtype=float)
    tris = np.asarray(triangles)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices: expected shape (n, 3), got {v.shape}")
    if tris.ndim != 2 or tris.shape[1] != 3 or tris.dtype.kind not in "iu":
        raise ValueError(f"triangles: expected (t, 3) integers, got {tris.dtype} {tris.shape}")
    if tris.size and (tris.min() < 0 or tris.max() >= len(v)):
        raise ValueError(f"triangles: expected vertex indices in [0, {len(v) - 1}]")
    lm = {str(k): int(i) for k, i in (landmarks or {}).items()}
    bad = [k for k, i in lm.items() if not 0 <= i < len(v)]
    if bad:
        raise ValueError(f"landmarks: vertex index out of range for {bad[:3]}")
    centre = v - v.mean(0)
    return FaceMesh(
        uv=v[:, :2].copy(),
        phi=np.arctan2(centre[:, 0], centre[:, 2]),
        triangles=tris.astype(np.int32),
        grid=np.zeros((len(v), 2), int),
        shape=(0, 0),
        spacing=float("nan"),
        landmarks=lm,
    )


def mesh_arrays(mesh: FaceMesh | None) -> dict[str, np.ndarray]:
    """The ``mesh_*`` arrays that store ``mesh`` in a model file (none for None)."""
    if mesh is None:
        return {}
    info = {"names": list(mesh.landmarks), "shape": list(mesh.shape), "spacing": mesh.spacing}
    return {
        "mesh_triangles": np.asarray(mesh.triangles, np.int32),
        "mesh_uv": np.asarray(mesh.uv, float),
        "mesh_phi": np.asarray(mesh.phi, float),
        "mesh_grid": np.asarray(mesh.grid, np.int64),
        "mesh_landmarks": np.fromiter(mesh.landmarks.values(), dtype=np.int64),
        "mesh_contour": np.asarray(mesh.contour, np.int64),
        "mesh_info": np.array(json.dumps(info)),
    }


def mesh_from_arrays(path, data: Mapping[str, np.ndarray], n_vertices: int) -> FaceMesh | None:
    """The mesh stored by :func:`mesh_arrays` in ``data`` (None when it holds none), checked
    against ``n_vertices``; a problem is one line ``<path>: <key>: <problem>``."""
    if "mesh_triangles" not in data:
        return None
    missing = [k for k in _KEYS if k not in data]
    if missing:
        fail(path, "<file>", f"model file lacks key(s) {missing}")
    try:
        info = json.loads(str(data["mesh_info"]))
        names, shape, spacing = info["names"], tuple(info["shape"]), float(info["spacing"])
    except (ValueError, KeyError, TypeError):
        fail(path, "mesh_info", "expected a JSON object with names, shape and spacing")
    tris, lm, contour = data["mesh_triangles"], data["mesh_landmarks"], data["mesh_contour"]
    for key, a, cols in (
        ("mesh_triangles", tris, 3),
        ("mesh_landmarks", lm, None),
        ("mesh_contour", contour, None),
    ):
        ok = a.dtype.kind in "iu" and (a.ndim == 2 and a.shape[1] == cols if cols else a.ndim == 1)
        if not ok or (a.size and (a.min() < 0 or a.max() >= n_vertices)):
            fail(
                path,
                key,
                f"expected vertex indices in [0, {n_vertices - 1}], got {a.dtype} {a.shape}",
            )
    if len(names) != len(lm):
        fail(path, "mesh_info", f"{len(names)} landmark names for {len(lm)} vertices")
    for key in ("mesh_uv", "mesh_phi", "mesh_grid"):
        if len(data[key]) != n_vertices:
            fail(path, key, f"expected {n_vertices} rows, got {len(data[key])}")
    return FaceMesh(
        uv=data["mesh_uv"],
        phi=data["mesh_phi"],
        triangles=tris.astype(np.int32),
        grid=data["mesh_grid"],
        shape=shape,
        spacing=spacing,
        landmarks=dict(zip(names, map(int, lm), strict=True)),
        contour=contour.astype(int),
    )
