"""Grid topology of the face region, vertex normals and landmark vertex sets.

Every synthetic face shares one topology: the vertices of a regular grid over a canonical face
region (millimetres, model frame of :mod:`shbmm.geometry.camera`, origin at the subnasale), two
triangles per grid cell, wound counter-clockwise seen from +z so that normals point out of the face.
A face
identity moves the vertices; it never changes the topology, so vertex ``i`` of every face is the
same anatomical point (dense correspondence).

Landmarks are fixed vertices: *major* features (eye corners, nose, mouth, chin, ...) that a person
would click, and *secondary* features along the face contour, as in Figure 1 of Zhang, Wang &
Samaras (2005). Names use the anthropometric abbreviations of Farkas (en, ex, al, ch, zy, go,
n, sn, sto, me, ...); suffix ``_r`` is the subject's right (image left, −x), ``_l`` the left.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.interpolate import PchipInterpolator

__all__ = [
    "CANONICAL_LANDMARKS",
    "FaceMesh",
    "face_mesh",
    "feature_x",
    "lateral_axis",
    "triangle_normals",
    "vertex_normals",
]

#: Canonical (mean-face) position (x, y) in mm of each major landmark.
CANONICAL_LANDMARKS: dict[str, tuple[float, float]] = {
    "ex_r": (-47.5, 45.5),
    "en_r": (-16.5, 44.0),
    "en_l": (16.5, 44.0),
    "ex_l": (47.5, 45.5),
    "ps_r": (-32.0, 44.5),
    "ps_l": (32.0, 44.5),
    "br_in_r": (-17.0, 58.0),
    "br_mid_r": (-36.0, 63.0),
    "br_out_r": (-55.0, 58.0),
    "br_in_l": (17.0, 58.0),
    "br_mid_l": (36.0, 63.0),
    "br_out_l": (55.0, 58.0),
    "n": (0.0, 51.0),
    "prn": (0.0, 13.0),
    "sn": (0.0, 0.0),
    "al_r": (-20.0, 5.0),
    "al_l": (20.0, 5.0),
    "ls": (0.0, -13.0),
    "sto": (0.0, -24.0),
    "li": (0.0, -33.0),
    "ch_r": (-26.5, -24.0),
    "ch_l": (26.5, -24.0),
    "sl": (0.0, -45.0),
    "pg": (0.0, -60.0),
    "me": (0.0, -74.0),
    "zy_r": (-67.0, 36.0),
    "zy_l": (67.0, 36.0),
    "go_r": (-53.0, -42.0),
    "go_l": (53.0, -42.0),
    "tr": (0.0, 108.0),
}

# Lateral semi-axis ax(y) (mm) of the elliptic cylinder the face wraps around: (y, ax).
_AXIS_KNOTS = np.array(
    [
        (-86.0, 14.0),
        (-78.0, 25.0),
        (-68.0, 37.0),
        (-55.0, 47.0),
        (-40.0, 55.0),
        (-20.0, 61.0),
        (0.0, 66.0),
        (20.0, 69.5),
        (36.0, 70.5),
        (55.0, 68.0),
        (80.0, 63.0),
        (100.0, 56.0),
        (113.0, 48.0),
        (123.0, 38.0),
    ]
)
Y_MIN, Y_MAX = float(_AXIS_KNOTS[0, 0]), float(_AXIS_KNOTS[-1, 0])
PHI_MAX = 1.9
"""Wrap angle (rad) at the mesh's lateral edge: the surface reaches past the ear line (109°)."""
_COLUMN_WARP = 0.43  # phi = PHI_MAX * (s + c s^5) / (1 + c): denser columns in front


def lateral_axis(y: np.ndarray) -> np.ndarray:
    """Lateral semi-axis ax(y) (mm) of the canonical head at heights ``y`` (any shape)."""
    y = np.clip(np.asarray(y, dtype=float), Y_MIN, Y_MAX)
    return PchipInterpolator(_AXIS_KNOTS[:, 0], _AXIS_KNOTS[:, 1])(y)


def feature_x(phi: np.ndarray, ax: np.ndarray) -> np.ndarray:
    """Canonical feature coordinate x (mm) of wrap angle ``phi``: the frontal x = ax sin(phi)
    in front of the ear line, continued linearly (monotone) past it."""
    phi = np.asarray(phi, dtype=float)
    a = np.abs(phi)
    front = ax * np.sin(np.minimum(a, np.pi / 2))
    return np.sign(phi) * np.where(a <= np.pi / 2, front, ax * (1.0 + (a - np.pi / 2)))


@dataclass(frozen=True)
class FaceMesh:
    """Topology shared by all faces.

    Attributes
    ----------
    uv : (n, 2) ndarray
        Canonical feature coordinates (x, y) of each vertex, mm: on the front of the face these
        are the frontal-view position on the mean face (see :func:`feature_x`).
    phi : (n,) ndarray
        Wrap angle of each vertex around the head's vertical axis, radians (0 on the midline,
        positive toward +x).
    triangles : (t, 3) ndarray of int32
        Vertex indices, counter-clockwise seen from outside the face.
    grid : (n, 2) ndarray of int
        (row, column) of each vertex in the structured grid; row 0 is the bottom (chin).
    shape : (int, int)
        Grid (rows, columns).
    spacing : float
        Grid step in front of the face (mm), both directions.
    landmarks : dict of str to int
        Major landmark name to vertex index.
    contour : (k,) ndarray of int
        Secondary landmark vertices along the face contour, from the subject's right temple over
        the jaw and chin to the left temple.
    """

    uv: np.ndarray
    phi: np.ndarray
    triangles: np.ndarray
    grid: np.ndarray
    shape: tuple[int, int]
    spacing: float
    landmarks: dict[str, int] = field(default_factory=dict)
    contour: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    @property
    def n_vertices(self) -> int:
        """Number of vertices."""
        return len(self.uv)

    @property
    def landmark_names(self) -> list[str]:
        """Names of all landmarks, major then secondary (``c00``, ``c01``, ...)."""
        return list(self.landmarks) + [f"c{i:02d}" for i in range(len(self.contour))]

    @property
    def landmark_vertices(self) -> np.ndarray:
        """(L,) vertex index of every landmark, in :attr:`landmark_names` order."""
        return np.concatenate([np.fromiter(self.landmarks.values(), dtype=int), self.contour])

    @property
    def n_major(self) -> int:
        """Number of major landmarks (they come first)."""
        return len(self.landmarks)


def _contour_points() -> np.ndarray:
    """Canonical positions of the secondary (contour) landmarks, right temple to left temple:
    the frontal silhouette of the mean face (92 % of the lateral axis)."""
    ys = np.array([45.0, 30.0, 15.0, 0.0, -15.0, -30.0, -45.0, -58.0, -68.0])
    right = np.column_stack([-0.92 * lateral_axis(ys), ys])
    chin = np.array([[0.0, -78.0]])
    return np.concatenate([right, chin, right[::-1] * [-1.0, 1.0]])


@lru_cache(maxsize=8)
def face_mesh(resolution: int = 113) -> FaceMesh:
    """The structured grid mesh of the canonical face and head sides.

    Rows are equally spaced heights from below the chin to the top of the forehead; columns are
    wrap angles from ``-PHI_MAX`` to ``+PHI_MAX`` around the head, denser in front so that the
    face itself has an even step. The outline is smooth (no staircase).

    Parameters
    ----------
    resolution : int
        Number of grid columns around the head (>= 16); odd numbers put a column on the midline.
        The default (113) gives a 1.7 mm step in front of the face and about 13,700 vertices.

    Returns
    -------
    FaceMesh
        Cached: the same object for the same resolution. Treat its arrays as read-only.
    """
    if not isinstance(resolution, int | np.integer) or resolution < 16:
        raise ValueError(f"resolution: expected an integer >= 16, got {resolution!r}")
    s = np.linspace(-1.0, 1.0, resolution)
    phi_cols = PHI_MAX * (s + _COLUMN_WARP * s**5) / (1.0 + _COLUMN_WARP)
    step = float(lateral_axis(40.0) * np.diff(phi_cols).min())  # the step at the midline
    n_rows = int(np.ceil((Y_MAX - Y_MIN) / step)) + 1
    ys = np.linspace(Y_MIN, Y_MAX, n_rows)
    phi, gy = np.meshgrid(phi_cols, ys)  # (rows, cols), row 0 at the chin
    rows, cols = np.indices(phi.shape)
    index = np.arange(phi.size).reshape(phi.shape)
    a, b = index[:-1, :-1], index[:-1, 1:]  # bottom-left, bottom-right
    c, d = index[1:, 1:], index[1:, :-1]  # top-right, top-left
    tris = np.concatenate(
        [
            np.stack([a.ravel(), b.ravel(), c.ravel()], 1),
            np.stack([a.ravel(), c.ravel(), d.ravel()], 1),
        ]
    ).astype(np.int32)
    phi, gy = phi.ravel(), gy.ravel()
    uv = np.column_stack([feature_x(phi, lateral_axis(gy)), gy])

    def nearest(points: np.ndarray) -> np.ndarray:
        d2 = ((uv[None, :, :] - np.asarray(points)[:, None, :]) ** 2).sum(-1)
        return d2.argmin(1)

    names = list(CANONICAL_LANDMARKS)
    lm = nearest(np.array([CANONICAL_LANDMARKS[k] for k in names]))
    return FaceMesh(
        uv=uv,
        phi=phi,
        triangles=tris,
        grid=np.column_stack([rows.ravel(), cols.ravel()]),
        shape=(n_rows, resolution),
        spacing=step,
        landmarks={k: int(i) for k, i in zip(names, lm, strict=True)},
        contour=nearest(_contour_points()),
    )


def triangle_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted triangle normals: cross products of two edges, (t, 3), length 2·area."""
    v = np.asarray(vertices)
    t = np.asarray(triangles)
    return np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit vertex normals, the area-weighted mean of the adjacent triangle normals.

    Parameters
    ----------
    vertices : (n, 3) ndarray
        Vertex positions; a leading batch axis ``(b, n, 3)`` is also accepted.
    triangles : (t, 3) ndarray of int
        Counter-clockwise triangles (normals point to the side they are wound toward).

    Returns
    -------
    normals : ndarray, same shape as ``vertices``
        Unit normals; a vertex in no triangle gets (0, 0, 1).

    Notes
    -----
    Accumulation uses ``np.bincount`` so that a vertex shared by many triangles receives every
    contribution (fancy-index ``+=`` would keep only one).
    """
    v = np.asarray(vertices, dtype=float)
    t = np.asarray(triangles)
    if v.ndim == 3:
        return np.stack([vertex_normals(x, t) for x in v])
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices: expected shape (n, 3), got {v.shape}")
    fn = triangle_normals(v, t)
    idx = t.ravel()
    acc = np.stack(
        [np.bincount(idx, weights=np.repeat(fn[:, k], 3), minlength=len(v)) for k in range(3)],
        axis=1,
    )
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    out = np.where(norm > 0, acc / np.where(norm > 0, norm, 1.0), [0.0, 0.0, 1.0])
    return out
