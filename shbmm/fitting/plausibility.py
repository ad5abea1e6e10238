"""Plausibility of landmarks and fitted poses: what keeps degenerate input from being reported
as a fit.

A landmark set can be fitted to numbers without describing a face: points on a line (one
coordinate typed twice), points piled on one spot (missing landmarks written as ``0, 0``),
landmarks of another image, or of an image shifted off the picture. The least-squares pose fit
then still "converges", e.g. at a pitch of -89.5° for collinear points. The checks here turn
such input into ``converged = False`` with a reason (:func:`shbmm.fitting.pose.fit_pose_shape`
for the landmarks and the pose, :func:`shbmm.fitting.fit.fit_image` for what needs the image
size). Every check returns ``""`` when it passes, else the reason, one line.

The thresholds are set far from what the synthetic rigs produce, so that they refuse only input
no view of a face gives. Measured on the PIE-like rig (subjects 0-11, frontal / side / profile,
exact landmarks, default model): singular-value ratio of the landmarks 0.60-1.0, RMS spread
31-38 px, nearest two landmarks 1.7-3.7 px apart, every visible landmark inside the 128 x 128
image, fitted ``|yaw|`` <= 63°, ``|pitch|`` <= 1.5°, ``|roll|`` <= 0.9°, the face's RMS
landmark radius 0.21 of the image diagonal (``tests/fitting/test_pose.py`` and
``tests/fitting/test_fit.py`` check that no rig image is refused).
"""

from __future__ import annotations

import numpy as np

from shbmm.geometry.camera import angles_from_rotation

__all__ = [
    "COINCIDENT_PX",
    "MAX_COORDINATE",
    "MAX_FACE_SHARE",
    "MAX_LANDMARK_MEDIAN",
    "MAX_LANDMARK_OUTLIER",
    "MAX_OUTSIDE_SHARE",
    "MAX_PILE_SHARE",
    "MAX_PITCH",
    "MAX_ROLL",
    "MAX_YAW",
    "MIN_ASPECT",
    "MIN_FACE_IN_FRAME",
    "MIN_FACE_PX",
    "MIN_SPREAD_PX",
    "consistency_problem",
    "fit_problem",
    "frame_problem",
    "landmark_problem",
    "outside_problem",
    "pose_problem",
    "scale_problem",
]

MAX_COORDINATE = 1e6
"""Largest landmark coordinate (pixels, absolute) accepted: over two hundred times the largest
image side the command reads (:data:`shbmm._util.io.MAX_IMAGE_SIDE`, 4096); beyond it a
coordinate is a unit or parsing error, and the least-squares fit on such numbers overflows or
loses the face's detail to round-off (before this check, 1e300 made the SVD fail)."""

MIN_SPREAD_PX = 2.0
"""Smallest RMS distance (pixels) of the landmarks from their centroid. Below it they coincide:
no pose or shape can be read from them (the rig's faces spread 31-38 px)."""

COINCIDENT_PX = 0.01
"""Landmarks closer than this (pixels, per coordinate) count as one position."""

MAX_PILE_SHARE = 0.25
"""Most landmarks (share of the usable ones, and at least 3) allowed at one position. More is
not a face but a fill value: missing landmarks written as ``0, 0`` or ``-1, -1`` instead of
empty. Distinct anatomical points never coincide to 0.01 px (the rig's nearest pair is 1.7 px
apart)."""

MIN_ASPECT = 0.05
"""Smallest ratio of the smallest to the largest singular value of the centred (L, 2) image
landmarks. Under a scaled-orthographic camera the singular values of a projected point set
interlace with those of the 3D set, so every view of the model's landmarks has a ratio of at
least their 3D ``s3 / s1``: 0.48 for all 49, 0.17 for the ~31 a 60° profile shows; the rig's
images measure 0.60-1.0. Below 0.05 the points lie on a line (one coordinate constant, a column
typed twice) and the fit would turn the face edge-on (pitch near ±90°) to match them."""

MAX_OUTSIDE_SHARE = 0.5
"""Most usable landmarks (share) allowed outside the image. Beyond it the face is mostly not in
the picture, or the landmarks belong to another image or are shifted: the fit would sample
little or nothing of the face."""

MAX_YAW = 95.0
"""Largest ``|yaw|`` (degrees) of a fitted pose: a little beyond a full profile (90°), so that
noisy profiles pass; a face turned further shows the back of the head, whose landmarks an
image cannot have."""

MAX_PITCH = 60.0
"""Largest ``|pitch|`` (degrees). Beyond it the eyes are hidden under the brows (up) or the face
under the forehead (down) and the landmarks crowd onto a band: such a pose is what a fit to
near-collinear points returns (the reported -89.5°), not a view of a face."""

MAX_ROLL = 60.0
"""Largest ``|roll|`` (degrees, in the image plane). Roll is fully determined by landmarks, so it
is not a degeneracy; the bound refuses u and v exchanged (roll near ±90°) and an upward v axis
(near 180°) while keeping tilted heads (the pose tests cover ±45°)."""

MAX_FACE_SHARE = 1.0
"""Largest RMS landmark radius of the fitted face (``scale`` times the model's mean-shape
landmark radius, 66 mm for the default model) as a share of the image diagonal. A face larger
than that cannot have most of its landmarks in the image; the rig's faces are at 0.21."""

MIN_FACE_PX = 1.0
"""Smallest RMS landmark radius (pixels) of the fitted face: below one pixel the scale is not a
face's but a fit that collapsed."""


MAX_LANDMARK_OUTLIER = 0.4
"""Largest distance of one landmark from the fitted face's projection, as a share of the usable
image landmarks' RMS radius about their centroid (the face's size, whatever the resolution).
Measured with correct landmarks (default settings, 12 subjects of both rigs, every pose, 3 noise
draws): at most 0.22 exact, 0.27 / 0.30 / 0.34 with 1 / 2 / 3 px noise on the rigs' 31-38 px
radii; 0.13-0.26 on three photographs with hand-placed iBUG 68 points. One point moved by 0.6
radii (30 % of the face's diameter) is refused in 89 % of cases exact, 83 % with 2 px noise
(the rest the fit absorbs in pose and shape, and is near that correct fit)."""

MAX_LANDMARK_MEDIAN = 0.25
"""Largest median landmark distance from the fitted face (share of the RMS radius as for
:data:`MAX_LANDMARK_OUTLIER`). The rigs measure at most 0.04 exact and 0.13 with 3 px noise,
the photographs 0.04-0.09; beyond it most landmarks disagree with any face the model makes
(points of two images mixed, or in another order)."""

MIN_FACE_IN_FRAME = 0.5
"""Smallest share of the fitted face's vertices whose projection lies inside the image. The
rigs' faces lie wholly inside; below a half the fit would sample little of a face, or the
landmarks place the face where the image has none (another image's, another scale's)."""


def consistency_problem(landmarks: np.ndarray, residuals: np.ndarray | None) -> str:
    """Why the fitted face disagrees with its landmarks, or ``""``: the robust reprojection test.

    Parameters
    ----------
    landmarks : (L, 2) ndarray
        Image landmarks (NaN rows unused).
    residuals : (L,) ndarray or None
        Distance (pixels) of each landmark from the fitted shape's projection
        (:attr:`shbmm.fitting.pose.PoseShape.residuals`); None skips the test.

    Returns
    -------
    str
        ``"inconsistent with the image (...)"`` when the median distance exceeds
        :data:`MAX_LANDMARK_MEDIAN` or the largest :data:`MAX_LANDMARK_OUTLIER` of the
        landmarks' RMS radius (relative, so that the test is the same at every resolution),
        else ``""``.
    """
    if residuals is None:
        return ""
    x = np.asarray(landmarks, dtype=float)
    r = np.asarray(residuals, dtype=float)
    ok = np.isfinite(x).all(1) & np.isfinite(r)
    if ok.sum() < 4:
        return ""
    xc = x[ok] - x[ok].mean(0)
    radius = float(np.sqrt(np.mean(np.sum(xc * xc, axis=1))))
    if radius <= 0:
        return ""
    med = float(np.median(r[ok])) / radius
    if med > MAX_LANDMARK_MEDIAN:
        return (
            f"inconsistent with the image (median landmark residual {med:.2f} of the "
            f"landmarks' RMS radius, at most {MAX_LANDMARK_MEDIAN:g}: landmarks of another "
            "face, or in another order?)"
        )
    k = int(np.nanargmax(np.where(ok, r, -np.inf)))
    top = float(r[k]) / radius
    if top > MAX_LANDMARK_OUTLIER:
        return (
            f"inconsistent with the image (landmark {k} lies {r[k]:.3g} px = {top:.2f} of the "
            f"landmarks' RMS radius off the fitted face, at most {MAX_LANDMARK_OUTLIER:g}: "
            "misplaced?)"
        )
    return ""


def frame_problem(screen: np.ndarray, shape: tuple[int, int]) -> str:
    """Why the fitted face (its vertices' screen positions ``screen`` (n, >=2)) lies mostly
    outside an image of ``shape`` (H, W), or ``""``: fewer than :data:`MIN_FACE_IN_FRAME` of
    the vertices inside ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``."""
    uv = np.asarray(screen, dtype=float)[:, :2]
    h, w = shape
    inside = (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5)
    share = float(np.mean(inside & (uv[:, 1] <= h - 0.5))) if len(uv) else 0.0
    if share < MIN_FACE_IN_FRAME:
        return (
            f"inconsistent with the image (only {share:.0%} of the fitted face inside the "
            f"{w} x {h} frame, at least {MIN_FACE_IN_FRAME:.0%}): landmarks of another image?"
        )
    return ""


def landmark_problem(x: np.ndarray) -> str:
    """Why the usable image landmarks ``x`` (n, 2), all finite, cannot be a face's, or ``""``.

    Checks, in order: coordinates beyond :data:`MAX_COORDINATE`, an RMS spread below
    :data:`MIN_SPREAD_PX` (coincident), more than :data:`MAX_PILE_SHARE` of them (and at least
    3) at one position or fewer than 4 distinct positions, and a singular-value ratio below
    :data:`MIN_ASPECT` (collinear).
    """
    x = np.asarray(x, dtype=float)
    n = len(x)
    big = float(np.abs(x).max()) if n else 0.0
    if big > MAX_COORDINATE:
        return f"landmark coordinates up to {big:.3g} px, beyond ±{MAX_COORDINATE:.0e} px"
    xc = x - x.mean(0)
    spread = float(np.sqrt(np.mean(np.sum(xc * xc, axis=1))))
    if spread < MIN_SPREAD_PX:
        return (
            f"the image landmarks all coincide (RMS spread {spread:.2g} px, "
            f"at least {MIN_SPREAD_PX:g} px)"
        )
    cells, first, counts = np.unique(
        np.round(x / COINCIDENT_PX), axis=0, return_index=True, return_counts=True
    )
    k = int(counts.argmax())
    if counts[k] >= 3 and counts[k] > MAX_PILE_SHARE * n:
        u, v = x[first[k]]
        return (
            f"{counts[k]} of {n} landmarks at one position ({u:.6g}, {v:.6g}): missing "
            "landmarks written as a coordinate? (leave them empty)"
        )
    if len(cells) < 4:
        return f"only {len(cells)} distinct landmark positions among {n} (need 4)"
    sv = np.linalg.svd(xc, compute_uv=False)
    if sv[1] < MIN_ASPECT * sv[0]:
        return (
            f"the image landmarks lie on a line (singular-value ratio {sv[1] / sv[0]:.3g}, "
            f"at least {MIN_ASPECT:g})"
        )
    return ""


def outside_problem(landmarks: np.ndarray, shape: tuple[int, int]) -> str:
    """Why too many usable landmarks (L, 2) lie outside an image of ``shape`` (H, W), or ``""``.

    The image covers ``[-0.5, W - 0.5] x [-0.5, H - 0.5]`` (pixel centres at integers); more
    than :data:`MAX_OUTSIDE_SHARE` of the finite rows outside it is refused.
    """
    x = np.asarray(landmarks, dtype=float)
    x = x[np.isfinite(x).all(1)]
    h, w = shape
    out = (x[:, 0] < -0.5) | (x[:, 0] > w - 0.5) | (x[:, 1] < -0.5) | (x[:, 1] > h - 0.5)
    n_out = int(out.sum())
    if len(x) and n_out > MAX_OUTSIDE_SHARE * len(x):
        return (
            f"{n_out} of {len(x)} usable landmarks lie outside the {w} x {h} image "
            f"(at most {MAX_OUTSIDE_SHARE:.0%}); landmarks of another image?"
        )
    return ""


def pose_problem(scale: float, rotation: np.ndarray) -> str:
    """Why a fitted pose is not a plausible view of a face, or ``""``.

    ``scale`` must be finite and positive, ``rotation`` a finite rotation whose yaw, pitch and
    roll are within :data:`MAX_YAW`, :data:`MAX_PITCH` and :data:`MAX_ROLL`.
    """
    if not (np.isfinite(scale) and scale > 0):
        return f"implausible scale {scale:.3g} px/mm (must be positive)"
    if not np.isfinite(rotation).all():
        return "implausible rotation: not finite"
    names = ("yaw", "pitch", "roll")
    for name, angle, top in zip(
        names, angles_from_rotation(rotation), (MAX_YAW, MAX_PITCH, MAX_ROLL), strict=True
    ):
        if abs(angle) > top:
            return f"implausible {name} {angle:+.1f}° (|{name}| at most {top:g}°)"
    return ""


def scale_problem(scale: float, radius_mm: float, shape: tuple[int, int]) -> str:
    """Why a fitted ``scale`` (px/mm) is absurd for an image of ``shape`` (H, W), or ``""``.

    ``radius_mm`` is the RMS radius of the model's mean-shape landmarks; the face's radius in
    pixels must be at least :data:`MIN_FACE_PX` and at most :data:`MAX_FACE_SHARE` of the image
    diagonal.
    """
    diag = float(np.hypot(*shape))
    face = float(scale) * float(radius_mm)
    if not MIN_FACE_PX <= face <= MAX_FACE_SHARE * diag:
        return (
            f"implausible scale {scale:.3g} px/mm: it makes the face's landmark radius "
            f"{face:.3g} px, outside [{MIN_FACE_PX:g}, {MAX_FACE_SHARE * diag:.0f}] px "
            f"for the {shape[1]} x {shape[0]} image"
        )
    return ""


def fit_problem(landmarks: np.ndarray, pose, model, shape: tuple[int, int]) -> str:
    """Why :func:`shbmm.fitting.fit.fit_image` refuses these landmarks and their pose, or ``""``.

    Parameters
    ----------
    landmarks : (L, 2) ndarray
    pose : PoseShape
        Fitted to ``landmarks``.
    model : SHBMM
    shape : (int, int)
        Image (H, W).

    Returns
    -------
    str
        ``"pose: <reason>"`` when the pose fit refused the landmarks or found no plausible
        pose, ``"landmarks: <reason>"`` when most lie outside the image, disagree with the
        fitted face (:func:`consistency_problem`), else
        ``""``. A pose that only ran out of iterations is not refused here.
    """
    if not np.isfinite(pose.scale) or pose.reason.startswith("implausible"):
        return f"pose: {pose.reason or 'no pose was fitted'}"
    problem = outside_problem(landmarks, shape)
    if not problem and pose.reason.startswith("inconsistent"):
        problem = pose.reason
    if problem:
        return f"landmarks: {problem}"
    y = np.asarray(model.mean_shape, dtype=float)[model.mesh.landmark_vertices]
    radius = float(np.sqrt(np.mean(np.sum((y - y.mean(0)) ** 2, axis=1))))
    problem = pose_problem(pose.scale, pose.rotation) or scale_problem(pose.scale, radius, shape)
    return f"pose: {problem}" if problem else ""
