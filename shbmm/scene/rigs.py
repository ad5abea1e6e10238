"""Capture rigs: named camera poses and named lights.

Two rigs ship, each stated here in full so that every number is visible:

``pie``
    A CMU-PIE-like rig: the head sits still, three cameras (frontal, side, profile) look at it
    from yaws 0°, 30° and 60°, and 21 flashes fixed in the room light it, each with the room's
    ambient light; illumination ``f01`` is ambient only (no flash). PIE's own camera yaws are
    not in our references, so these angles are ours.
``yaleb``
    A Yale-B-like rig: one frontal camera and the 64 light directions of the Yale B database
    (REFERENCE.md), named ``A+000E+00`` etc., each with a weak ambient term, plus ``ambient``.
    Subsets 1-5 follow the published protocol.
``pie-yaw``
    The PIE-like rig's flashes and ambient seen by seven cameras at yaws 0°, 15°, ..., 90°
    (poses ``yaw00`` ... ``yaw90``), for accuracy against the yaw between gallery and probe.

Light directions are unit vectors from the face toward the light, in the **room frame**, which is
the model frame of a frontal head (x image right, y up, z toward the frontal camera). Azimuth
``A`` is positive toward the subject's right (image left, −x), elevation ``E`` positive above
the horizon: ``d = (−sin A cos E, sin E, cos A cos E)``. Because the lights are fixed in the room,
a camera at yaw ψ sees them rotated with the head: the camera-frame direction is ``R(ψ) d``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from shbmm.geometry.camera import rotation_matrix

__all__ = ["RIGS", "Illumination", "Rig", "get_rig", "light_direction"]


def light_direction(azimuth: float, elevation: float) -> np.ndarray:
    """Unit vector (3,) toward a light at ``azimuth``, ``elevation`` degrees (module frame)."""
    a, e = np.deg2rad(azimuth), np.deg2rad(elevation)
    return np.array([-np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)])


@dataclass(frozen=True)
class Illumination:
    """One named illumination: zero or one directional light plus ambient.

    Attributes
    ----------
    name : str
    direction : (3,) ndarray or None
        Room-frame unit vector toward the light; None for ambient only.
    intensity : float
        Irradiance of the light on a surface facing it (linear 0-255 scale for albedo 1).
    ambient : float
        Uniform ambient irradiance.
    azimuth, elevation : float
        Degrees (NaN for ambient only).
    subset : int
        Yale-B subset 1-5 (0 where not applicable).
    """

    name: str
    direction: np.ndarray | None
    intensity: float
    ambient: float
    azimuth: float = float("nan")
    elevation: float = float("nan")
    subset: int = 0

    @property
    def kind(self) -> str:
        """``'ambient'`` (no directional light) or ``'single'`` (one light plus ambient)."""
        return "ambient" if self.direction is None else "single"

    @property
    def angle(self) -> float:
        """Angle (degrees) between the light and the frontal camera axis."""
        if self.direction is None:
            return float("nan")
        return float(np.rad2deg(np.arccos(np.clip(self.direction[2], -1.0, 1.0))))


@dataclass(frozen=True)
class Rig:
    """Cameras (pose name -> yaw, pitch in degrees) and illuminations of one capture set-up."""

    name: str
    poses: dict[str, tuple[float, float]]
    illuminations: dict[str, Illumination]
    scale: float = 0.58
    shape: tuple[int, int] = (128, 128)

    def resized(self, side: int) -> Rig:
        """This rig with square ``side`` x ``side`` images and its scale (px/mm) changed in
        proportion to the width, so a face fills the same share of the frame; the rig itself
        when ``side`` is its own square size (the images are then the same)."""
        if self.shape == (side, side):
            return self
        return replace(self, shape=(int(side), int(side)), scale=self.scale * side / self.shape[1])

    @property
    def ambient(self) -> str:
        """Name of the rig's ambient-only illumination (multi-light sums count it once)."""
        return next(n for n, ill in self.illuminations.items() if ill.kind == "ambient")

    def rotation(self, pose: str) -> np.ndarray:
        """(3, 3) model-to-camera rotation of a named pose."""
        if pose not in self.poses:
            raise ValueError(f"pose: expected one of {sorted(self.poses)}, got {pose!r}")
        return rotation_matrix(*self.poses[pose])

    def lights(self, pose: str, illumination: str) -> tuple[np.ndarray, np.ndarray, float]:
        """Camera-frame lights of one image.

        Returns
        -------
        directions : (k, 3) ndarray
            Unit vectors toward the lights in the camera frame (k is 0 or 1).
        intensities : (k,) ndarray
        ambient : float
        """
        if illumination not in self.illuminations:
            raise ValueError(
                f"illumination: expected one of the {self.name} rig's "
                f"{len(self.illuminations)} names (e.g. {next(iter(self.illuminations))!r}), "
                f"got {illumination!r}"
            )
        ill = self.illuminations[illumination]
        if ill.direction is None:
            return np.zeros((0, 3)), np.zeros(0), ill.ambient
        d = self.rotation(pose) @ ill.direction
        return d[None, :], np.array([ill.intensity]), ill.ambient


# --- PIE-like ------------------------------------------------------------------------------
PIE_POSES = {"frontal": (0.0, 0.0), "side": (30.0, 0.0), "profile": (60.0, 0.0)}
# 21 flashes (azimuth, elevation): a ring near eye level, a higher ring and three low ones.
PIE_FLASHES = [
    (90, 10),
    (75, 10),
    (60, 10),
    (45, 10),
    (30, 10),
    (15, 10),
    (0, 10),
    (-15, 10),
    (-30, 10),
    (-45, 10),
    (-60, 10),
    (-75, 10),
    (-90, 10),
    (60, 40),
    (30, 40),
    (0, 40),
    (-30, 40),
    (-60, 40),
    (40, -25),
    (0, -25),
    (-40, -25),
]
PIE_FLASH = 230.0
PIE_AMBIENT = 30.0
#: The frontal flash (azimuth 0, elevation 10): the gallery of the paper's main table.
PIE_FRONTAL = "f08"


#: Cameras of the ``pie-yaw`` rig: yaw 0° to 90° in 15° steps, the PIE flashes.
YAW_POSES = {f"yaw{a:02d}": (float(a), 0.0) for a in range(0, 91, 15)}


def _pie(name: str = "pie", poses: dict = PIE_POSES) -> Rig:
    ill = {"f01": Illumination("f01", None, 0.0, PIE_AMBIENT)}
    for i, (a, e) in enumerate(PIE_FLASHES):
        flash = f"f{i + 2:02d}"
        ill[flash] = Illumination(flash, light_direction(a, e), PIE_FLASH, PIE_AMBIENT, a, e)
    return Rig(name, poses, ill)


# --- Yale-B-like ---------------------------------------------------------------------------
YALE_NAMES = """
A+000E+00 A+000E-20 A+000E+20 A+000E-35 A+000E+45 A+000E+90 A-005E-10 A-005E+10 A+005E-10
A+005E+10 A-010E+00 A+010E+00 A-010E-20 A+010E-20 A-015E+20 A+015E+20 A-020E-10 A-020E+10
A+020E-10 A+020E+10 A-020E-40 A+020E-40 A-025E+00 A+025E+00 A-035E+15 A+035E+15 A-035E-20
A+035E-20 A-035E+40 A+035E+40 A-035E+65 A+035E+65 A-050E+00 A+050E+00 A-050E-40 A+050E-40
A-060E-20 A-060E+20 A+060E-20 A+060E+20 A-070E+00 A+070E+00 A-070E-35 A+070E-35 A-070E+45
A+070E+45 A-085E-20 A-085E+20 A+085E-20 A+085E+20 A-095E+00 A+095E+00 A-110E+15 A+110E+15
A-110E-20 A+110E-20 A-110E+40 A+110E+40 A-110E+65 A+110E+65 A-120E+00 A+120E+00 A-130E+20
A+130E+20
""".split()
# Subsets by (|azimuth|, elevation) as published protocols use them (REFERENCE.md).
YALE_SUBSETS = {
    1: {(0, 0), (5, -10), (5, 10), (10, 0)},
    2: {(0, 20), (0, -20), (10, -20), (15, 20), (20, 10), (20, -10), (25, 0)},
    3: {(0, -35), (0, 45), (20, -40), (35, 15), (35, -20), (35, 40), (50, 0)},
    4: {(35, 65), (50, -40), (60, 20), (60, -20), (70, 0), (70, -35), (70, 45)},
    5: {
        (0, 90),
        (85, 20),
        (85, -20),
        (95, 0),
        (110, 15),
        (110, -20),
        (110, 40),
        (110, 65),
        (120, 0),
        (130, 20),
    },
}
YALE_LIGHT = 230.0
YALE_AMBIENT = 10.0


def parse_yale_name(name: str) -> tuple[int, int]:
    """``'A+035E-20'`` -> ``(35, -20)``; ValueError naming the string otherwise."""
    if len(name) != 9 or name[0] != "A" or name[5] != "E":
        raise ValueError(f"illumination: expected a Yale name like 'A+035E-20', got {name!r}")
    return int(name[1:5]), int(name[6:9])


def _yaleb() -> Rig:
    ill = {"ambient": Illumination("ambient", None, 0.0, YALE_AMBIENT)}
    for name in YALE_NAMES:
        a, e = parse_yale_name(name)
        subset = next(k for k, s in YALE_SUBSETS.items() if (abs(a), e) in s)
        ill[name] = Illumination(
            name, light_direction(a, e), YALE_LIGHT, YALE_AMBIENT, a, e, subset
        )
    return Rig("yaleb", {"frontal": (0.0, 0.0)}, ill)


RIGS: dict[str, Rig] = {"pie": _pie(), "yaleb": _yaleb(), "pie-yaw": _pie("pie-yaw", YAW_POSES)}


def get_rig(name: str) -> Rig:
    """The rig called ``name`` (``'pie'``, ``'yaleb'`` or ``'pie-yaw'``)."""
    if name not in RIGS:
        raise ValueError(f"rig: expected one of {sorted(RIGS)}, got {name!r}")
    return RIGS[name]
