"""Renderer of synthetic faces: z-buffer, Lambertian shading, exact cast shadows, specular
highlights and a camera sensor, each effect a switch, with full ground truth.

Image formation, per pixel of the face, in linear radiance on the 0-255 scale::

    L = albedo * (ambient + sum_k E_k * max(0, n . l_k) * lit_k) + specular
    I = sensor(gain * L)

``n`` is the interpolated unit normal in the camera frame, ``l_k`` the camera-frame direction
toward light ``k``, ``lit_k`` is 0 where the face itself blocks light ``k`` (exact cast shadow:
a ray from the surface point toward the light hits the mesh) and 1 elsewhere. ``specular`` is
Blinn–Phong, ``ks * E_k * max(0, n . h_k)^shininess`` for lit points, with the half vector
toward the camera (+z). The sensor adds read and shot noise, applies a display gamma if asked,
rounds to 8 bits and clips to [0, 255].

With cast shadows, specular, noise, gamma, quantisation and saturation all off, ``I`` equals
``gain * albedo * (ambient + sum E_k max(0, n . l_k))`` exactly, and the order-2 SH image
``albedo * sh_basis(n) @ ell`` approximates it to within the kernel truncation bound
(0.09375 of each light's irradiance). ``Rendering.ell`` is that order-2 truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import numpy as np

from shbmm._util.validation import check_bool, check_fields, check_float, check_int
from shbmm.geometry import sh
from shbmm.geometry.camera import Camera
from shbmm.geometry.occlusion import cast_shadow, visible_vertices
from shbmm.geometry.raster import Raster, interpolate, rasterize
from shbmm.scene.faces import Face
from shbmm.scene.rigs import Rig

__all__ = [
    "MAX_RESOLUTION",
    "Geometry",
    "RenderOptions",
    "Rendering",
    "apply_gamma",
    "prepare",
    "render",
    "render_rig",
    "rig_camera",
    "shade",
    "undo_gamma",
]

#: Most grid columns of a mesh (a model's ``resolution``, a scene's ``mesh``): about 1.2 million
#: vertices, 85 times the default's; every array of a face or a model grows with its square.
#: (Here, not in :mod:`shbmm.geometry.mesh`: that module's code is part of every model's hash.)
MAX_RESOLUTION = 1024


@dataclass(frozen=True)
class RenderOptions:
    """Switches and settings of the renderer and sensor.

    Parameters
    ----------
    cast_shadows : bool
        Exact cast shadows from the face onto itself.
    band_limited : bool
        Shade with the order-2 SH irradiance of the lights (``sh_basis(n) @ ell``) instead of
        the exact clamped cosine: no attached-shadow terminator, so the shading lies in the
        SHBMM's lighting class and only texture and geometry are left for a fit to miss
        (a diagnostic scene; on a directional light the order-2 irradiance is off the exact one
        by up to 0.094 of the light at the terminator and +6 % facing it). Cast shadows and
        highlights, when on, still apply.
    specular : bool
        Blinn–Phong highlights with the face's own strength and exponent.
    shadow_strength : float
        Share of a light that a cast shadow blocks, in [0, 1] (1: exact, opaque shadows; 0: as
        without cast shadows). Only with ``cast_shadows``.
    specular_strength : float
        Factor (>= 0) on the face's own highlight strength. Only with ``specular``.
    gain : float
        Camera gain applied to linear radiance.
    gamma : float or None
        Display gamma: ``255 * (x / 255) ** (1 / gamma)``; None for a linear camera.
    noise : bool
        Gaussian read noise (``read_noise`` levels) plus shot noise (variance ``shot_noise * x``).
    read_noise, shot_noise : float
        Read noise SD (levels) and shot-noise variance per level, both >= 0.
    quantize : bool
        Round to whole intensity levels.
    saturate : bool
        Clip to [0, 255].
    background : float
        Linear level (>= 0) of pixels off the face.
    landmark_noise : float
        SD in pixels (>= 0) of Gaussian noise on each landmark coordinate a fit of a rendered
        image is given, as from a landmark detector
        (:func:`shbmm.data.synthetic.detected_landmarks`: one draw per subject and pose, seeded
        from their names); 0 gives the exact projections.
    image_size : int or None
        Side (pixels, 16-1024: a face needs no more) of the square images a rig renders, the
        scale changed in proportion (:meth:`sized`); None: the rig's own (128 at 0.58 px/mm).
    mesh : int or None
        Mesh columns (16 to ``MAX_RESOLUTION``) of the rendered faces; None: the fitted
        model's (the runner).

    Raises
    ------
    ValueError
        ``<field>: <problem>`` for a switch that is not true/false, or a number of the wrong type
        or range (``gain`` and ``gamma`` > 0, ``shadow_strength`` in [0, 1], the others >= 0;
        all finite and at most ``MAX_FLOAT``, :mod:`shbmm._util.validation`).
    """

    cast_shadows: bool = True
    band_limited: bool = False
    specular: bool = False
    gain: float = 1.0
    gamma: float | None = None
    noise: bool = True
    read_noise: float = 1.0
    shot_noise: float = 0.05
    quantize: bool = True
    saturate: bool = True
    background: float = 0.0
    shadow_strength: float = 1.0
    specular_strength: float = 1.0
    landmark_noise: float = 0.0
    image_size: int | None = None
    mesh: int | None = None

    def __post_init__(self):
        """Check every field's type and range (ValueError ``<field>: <problem>``)."""
        positive = partial(check_float, low=0, low_open=True)
        non_negative = partial(check_float, low=0)
        switches = ("cast_shadows", "band_limited", "specular", "noise", "quantize", "saturate")
        check_fields(
            self,
            {
                **dict.fromkeys(switches, check_bool),
                "gain": positive,
                "gamma": partial(positive, none=True),
                "read_noise": non_negative,
                "shot_noise": non_negative,
                "background": non_negative,
                "shadow_strength": partial(non_negative, high=1),
                "specular_strength": non_negative,
                "landmark_noise": non_negative,
                "image_size": partial(check_int, low=16, high=1024, none=True),
                "mesh": partial(check_int, low=16, high=MAX_RESOLUTION, none=True),
            },
        )

    def sized(self, rig: Rig) -> Rig:
        """The rig whose camera renders these images (:meth:`Rig.resized` to ``image_size``)."""
        return rig if self.image_size is None else rig.resized(self.image_size)

    @classmethod
    def ideal(cls, **changes) -> RenderOptions:
        """Every effect off: the exact Lambertian image without shadows or sensor."""
        base = dict(cast_shadows=False, specular=False, noise=False, quantize=False, saturate=False)
        return cls(**{**base, **changes})


@dataclass(frozen=True)
class Geometry:
    """What does not depend on the lights: the face seen by one camera.

    Attributes
    ----------
    face : Face
    camera : Camera
    screen : (n, 3) ndarray
        Vertex (u, v, z) in pixels.
    vertices_cam, normals_cam : (n, 3) ndarray
        Camera-frame vertex positions (mm) and unit normals.
    raster : Raster
    pixels : (p, 2) ndarray of int
        (row, column) of the face pixels.
    points, normals, albedo : (p, 3), (p, 3), (p,) ndarray
        Surface point (camera frame, mm), unit normal and albedo under each face pixel.
    visible : (n,) ndarray of bool
        Vertices in the image, facing the camera and not hidden.
    """

    face: Face
    camera: Camera
    screen: np.ndarray
    vertices_cam: np.ndarray
    normals_cam: np.ndarray
    raster: Raster
    pixels: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    visible: np.ndarray

    @property
    def landmarks(self) -> np.ndarray:
        """(L, 2) image (u, v) of every landmark, NaN where the landmark is not visible."""
        idx = self.face.mesh.landmark_vertices
        uv = self.screen[idx, :2].copy()
        uv[~self.visible[idx]] = np.nan
        return uv


@dataclass(frozen=True)
class Rendering:
    """One rendered image and its ground truth.

    Attributes
    ----------
    image : (H, W) ndarray of float32
        What the camera delivers (after the sensor).
    linear : (H, W) ndarray of float32
        Gain times linear radiance, before noise, gamma, quantisation and clipping.
    geometry : Geometry
        Raster (per-pixel triangle and barycentrics), visibility, landmarks.
    shadow : (k, H, W) ndarray of bool
        Cast-shadow mask of each light (False everywhere when cast shadows are off).
    directions, intensities : (k, 3), (k,) ndarray
        Camera-frame lights; ``ambient`` the ambient irradiance.
    ell : (9,) ndarray
        Order-2 SH lighting of the image in the camera frame, gain included.
    saturated : (H, W) ndarray of bool
        Pixels clipped at 255.
    """

    image: np.ndarray
    linear: np.ndarray
    geometry: Geometry
    shadow: np.ndarray
    directions: np.ndarray
    intensities: np.ndarray
    ambient: float
    ell: np.ndarray
    saturated: np.ndarray
    options: RenderOptions = field(repr=False, default_factory=RenderOptions)

    @property
    def mask(self) -> np.ndarray:
        """(H, W) face pixels."""
        return self.geometry.raster.mask

    @property
    def landmarks(self) -> np.ndarray:
        """(L, 2) image landmarks, NaN where not visible."""
        return self.geometry.landmarks


def prepare(face: Face, camera: Camera) -> Geometry:
    """Rasterise a face for one camera (the light-independent half of :func:`render`)."""
    tris = face.mesh.triangles
    screen = camera.screen(face.vertices)
    vcam = camera.to_camera(face.vertices)
    ncam = camera.to_camera(face.normals)
    raster = rasterize(screen, tris, camera.shape)
    pix = np.argwhere(raster.mask)
    attrs = np.column_stack([vcam, ncam, face.albedo])
    vals = interpolate(raster, attrs, tris)[pix[:, 0], pix[:, 1]]
    nrm = vals[:, 3:6] / np.linalg.norm(vals[:, 3:6], axis=1, keepdims=True)
    visible = visible_vertices(screen, tris, camera.shape, normals=ncam)
    return Geometry(
        face, camera, screen, vcam, ncam, raster, pix, vals[:, :3], nrm, vals[:, 6], visible
    )


def _validate_lights(directions, intensities) -> tuple[np.ndarray, np.ndarray]:
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    e = np.broadcast_to(np.asarray(intensities, dtype=float), (len(d),)).copy()
    if not np.all(np.isfinite(d)) or np.any(np.abs(np.linalg.norm(d, axis=1) - 1) > 1e-6):
        raise ValueError("directions: expected unit vectors (k, 3) toward the lights")
    if np.any(e < 0) or not np.all(np.isfinite(e)):
        raise ValueError("intensities: expected finite non-negative values")
    return d, e


def apply_gamma(linear: np.ndarray, gamma: float) -> np.ndarray:
    """A display gamma on the 0-255 scale: ``255 (x / 255) ** (1 / gamma)`` (negatives to 0).

    Parameters
    ----------
    linear : ndarray
        Linear intensities, any shape.
    gamma : float
        Display gamma (> 0).

    Returns
    -------
    ndarray
        Same shape; :func:`undo_gamma` inverts it.
    """
    return 255.0 * (np.maximum(linear, 0.0) / 255.0) ** (1.0 / gamma)


def undo_gamma(image: np.ndarray, gamma: float) -> np.ndarray:
    """Linear intensities of an image a camera wrote with display gamma ``gamma`` (inverse of
    :func:`apply_gamma`; fits and multi-light sums need linear values).

    Parameters
    ----------
    image : ndarray
        0-255 values, any shape.
    gamma : float
        The camera's display gamma (> 0).

    Returns
    -------
    ndarray
        Same shape; float32 for a float32 image (as :func:`shbmm._util.io.read_png` gives),
        else float64.
    """
    gamma = check_float(None, "gamma", gamma, low=0, low_open=True)
    x = np.asarray(image)
    x = x if np.issubdtype(x.dtype, np.floating) else x.astype(float)
    return 255.0 * (np.maximum(x, 0.0) / 255.0) ** gamma  # in the image's float type


def _sensor(x: np.ndarray, o: RenderOptions, rng: np.random.Generator) -> np.ndarray:
    if o.noise:
        sd = np.sqrt(o.read_noise**2 + o.shot_noise * np.maximum(x, 0.0))
        x = x + sd * rng.standard_normal(x.shape)
    if o.gamma is not None:
        x = apply_gamma(x, o.gamma)
    if o.quantize:
        x = np.round(x)
    if o.saturate:
        x = np.clip(x, 0.0, 255.0)
    return x


def shade(
    geom: Geometry,
    directions: np.ndarray,
    intensities: np.ndarray,
    ambient: float,
    *,
    options: RenderOptions | None = None,
    seed: int | np.random.Generator | None = 0,
    shadows: np.ndarray | None = None,
) -> Rendering:
    """Light a prepared face.

    Parameters
    ----------
    geom : Geometry
        From :func:`prepare`.
    directions : (k, 3) array_like
        Camera-frame unit vectors toward the lights.
    intensities : (k,) array_like or float
        Irradiance of each light on a surface facing it.
    ambient : float
        Uniform ambient irradiance (not shadowed).
    options : RenderOptions, optional
    seed : int or Generator
        Sensor noise.
    shadows : (p, k) ndarray of bool, optional
        The lights' cast-shadow masks at ``geom.points`` if taken already (``cast_shadow``).

    Returns
    -------
    Rendering
    """
    o = options or RenderOptions()
    d, e = _validate_lights(directions, intensities)
    if not np.isfinite(ambient) or ambient < 0:
        raise ValueError(f"ambient: expected a finite non-negative irradiance, got {ambient}")
    rng = np.random.default_rng(seed)
    h, w = geom.camera.shape
    cos = geom.normals @ d.T  # (p, k)
    if not (o.cast_shadows and len(d)):
        shadows = np.zeros(cos.shape, dtype=bool)
    elif shadows is None:
        tris = geom.face.mesh.triangles
        shadows = cast_shadow(geom.points, geom.normals, geom.vertices_cam, tris, d)
    if (shadow_px := np.asarray(shadows, dtype=bool)).shape != cos.shape:
        raise ValueError(f"shadows: expected shape {cos.shape}, got {shadow_px.shape}")
    # share of each light reaching each pixel: exactly ~shadow at full strength (as always was)
    passed = ~shadow_px if o.shadow_strength == 1.0 else 1.0 - o.shadow_strength * shadow_px
    if o.band_limited and len(d):  # order-2 irradiance of each light, the same shadows
        lit = (sh.sh_basis(geom.normals) @ sh.directional_ell(d, 1.0).T) * passed
    else:
        lit = np.maximum(cos, 0.0) * passed
    radiance = geom.albedo * (ambient + lit @ e)
    if o.specular and len(d):
        ks, shininess = geom.face.specular
        half = d + np.array([0.0, 0.0, 1.0])
        half /= np.linalg.norm(half, axis=1, keepdims=True)
        spec = np.maximum(geom.normals @ half.T, 0.0) ** shininess * ((cos > 0) * passed)
        ks = ks if o.specular_strength == 1.0 else ks * o.specular_strength
        radiance = radiance + ks * spec @ e
    linear = np.full((h, w), o.background, dtype=float)
    rows, cols = geom.pixels[:, 0], geom.pixels[:, 1]
    linear[rows, cols] = radiance
    linear *= o.gain
    image = _sensor(linear, o, rng)
    shadow = np.zeros((len(d), h, w), dtype=bool)
    shadow[:, rows, cols] = shadow_px.T
    ell = sh.ambient_ell(ambient, order=2)
    if len(d):
        ell = ell + sh.directional_ell(d, e, order=2, sum=True)
    return Rendering(
        image=image.astype(np.float32),
        linear=linear.astype(np.float32),
        geometry=geom,
        shadow=shadow,
        directions=d,
        intensities=e,
        ambient=float(ambient),
        ell=o.gain * ell,
        saturated=(linear >= 255.0) if o.saturate else np.zeros((h, w), dtype=bool),
        options=o,
    )


def render(
    face: Face,
    camera: Camera,
    directions: np.ndarray,
    intensities: np.ndarray,
    ambient: float = 0.0,
    *,
    options: RenderOptions | None = None,
    seed: int | np.random.Generator | None = 0,
) -> Rendering:
    """Render one face for one camera under directional lights plus ambient.

    Parameters are those of :func:`prepare` and :func:`shade`.
    """
    return shade(
        prepare(face, camera), directions, intensities, ambient, options=options, seed=seed
    )


def render_rig(
    face: Face,
    rig: Rig,
    pose: str,
    illumination: str,
    *,
    options: RenderOptions | None = None,
    seed: int | np.random.Generator | None = 0,
    geometry: Geometry | None = None,
) -> Rendering:
    """Render a face in a named pose under a named illumination of a rig.

    Pass ``geometry`` (from ``prepare(face, rig_camera(rig, pose))``) to reuse the raster
    across the illuminations of one pose.
    """
    geom = geometry if geometry is not None else prepare(face, rig_camera(rig, pose))
    d, e, amb = rig.lights(pose, illumination)
    return shade(geom, d, e, amb, options=options, seed=seed)


def rig_camera(rig: Rig, pose: str) -> Camera:
    """The camera of a named pose of a rig."""
    if pose not in rig.poses:
        raise ValueError(
            f"pose: expected one of the {rig.name} rig's {sorted(rig.poses)}, got {pose!r}"
        )
    yaw, pitch = rig.poses[pose]
    return Camera(yaw=yaw, pitch=pitch, scale=rig.scale, shape=rig.shape)
