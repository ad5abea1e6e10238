"""Benchmarks: medians over repeats of the scene and model stages, with the machine.

Run with ``shbmm bench``. Speed goals live here, never in tests.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from shbmm._util.provenance import machine
from shbmm._util.rng import named_rng
from shbmm._util.validation import check_int

__all__ = [
    "bench_fit",
    "bench_pose",
    "bench_raster",
    "bench_scene",
    "gemm_rate",
    "grid_mesh",
    "median_time",
    "solve_flops",
]


def median_time(fn: Callable[[], object], repeats: int = 7, warmup: int = 1) -> float:
    """Median wall time (s) of ``fn()`` over ``repeats`` runs after ``warmup`` runs."""
    repeats = check_int(None, "repeats", repeats, low=1)
    warmup = check_int(None, "warmup", warmup, low=0)
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def bench_scene(repeats: int = 7, *, model_repeats: int = 3, exemplars: int = 100) -> dict:
    """Time the synthetic scene: one face, one image (raster + shading), the default model.

    Returns
    -------
    dict
        Stage name -> median seconds, plus ``machine``.
    """
    from shbmm.model import build_model
    from shbmm.scene.faces import make_face
    from shbmm.scene.render import RenderOptions, prepare, rig_camera, shade
    from shbmm.scene.rigs import get_rig

    rig = get_rig("pie")
    face = make_face(0)
    out: dict[str, object] = {"machine": machine()}
    out["make_face"] = median_time(lambda: make_face(0), repeats)
    for pose, ill in [("frontal", "f08"), ("profile", "f02")]:
        cam = rig_camera(rig, pose)
        geom = prepare(face, cam)
        lights = rig.lights(pose, ill)
        out[f"prepare[{pose}]"] = median_time(lambda cam=cam: prepare(face, cam), repeats)
        for shadows in (False, True):
            o = RenderOptions(cast_shadows=shadows)
            out[f"shade[{pose},{ill},shadows={shadows}]"] = median_time(
                lambda g=geom, lt=lights, o=o: shade(g, *lt, options=o), repeats
            )
    out[f"build_model[m={exemplars}]"] = median_time(
        lambda: build_model(exemplars), model_repeats, warmup=0
    )
    return out


def solve_flops(n_samples: int, n_terms: int, n_beta: int, iterations: int) -> float:
    """Floating-point operations of the β/ℓ solve of :func:`shbmm.fitting.fit.estimate_beta_ell`.

    Per iteration: ``b = b̄ + Bβ`` (2 v T k), ``A = ℓ·B`` (2 T v k), the Gram matrix ``AᵀA``
    (2 v k²), the Wiberg projection ``QᵀA`` (2 T v k), the QR and least squares of the (v, T)
    basis (about 6 v T²) and the small k-sized solves (about 4 k³).
    """
    v, t, k = n_samples, n_terms, n_beta
    per = 2 * v * t * k + 2 * t * v * k + 2 * v * k * k + 2 * t * v * k + 6 * v * t * t + 4 * k**3
    return float(iterations * per)


def gemm_rate(n: int = 10000, k: int = 99, dtype=np.float32, repeats: int = 7) -> float:
    """FLOP/s of this machine's ``AᵀA`` for an (n, k) matrix, the solve's largest product."""
    a = named_rng("bench", "gemm", n, k).standard_normal((n, k)).astype(dtype)
    return 2 * n * k * k / median_time(lambda: a.T @ a, repeats)


def bench_fit(repeats: int = 7, model=None, *, threads: int | None = 1) -> dict:
    """Time :func:`shbmm.fitting.fit.fit_image` at the default model, by stage, with its FLOPs.

    Parameters
    ----------
    repeats : int
        Fits per case; medians are reported.
    model : SHBMM, optional
        Default: the cached default model.
    threads : int or None
        BLAS threads for the fits and the matmul rate alike (1, as each worker of ``shbmm run``
        has; None leaves the library's default).

    Returns
    -------
    dict
        Per case (``frontal``, ``profile``): median total and per-stage seconds of one fit,
        ``in_batch_s`` (the median time of :func:`shbmm.fitting.fit.fit_images` on the subject's
        22 lightings in that pose, per image: pose, sampling and solve shared by the batch),
        samples, iterations, the one-image solve's GFLOP and the share of the machine's matmul
        rate it reaches, and the seconds of the cast-shadow detection that ``shbmm fit`` runs
        after the fit (``shadows_s``, not part of the total).
    """
    from threadpoolctl import threadpool_limits

    from shbmm.data.synthetic import render_subject
    from shbmm.fitting.fit import fit_image, fit_images
    from shbmm.fitting.shadows import cast_shadow_mask
    from shbmm.model import cached_model
    from shbmm.scene.faces import make_face
    from shbmm.scene.render import render_rig
    from shbmm.scene.rigs import get_rig

    model = model or cached_model()
    rig = get_rig("pie")
    with threadpool_limits(threads):
        rate = gemm_rate()
        out: dict[str, object] = {"machine": machine(), "gemm_gflops": rate / 1e9}
        for pose, ill in [("frontal", "f05"), ("profile", "f05")]:
            r = render_rig(make_face(0), rig, pose, ill)
            fits = []

            def run(r=r, fits=fits):
                fits.append(fit_image(r.image, r.landmarks, model))

            total = median_time(run, repeats)
            timed = fits[-repeats:]  # the warm-up fit is not timed by median_time either
            f = timed[-1]
            stages = {k: float(np.median([x.timings[k] for x in timed])) for k in f.timings}
            flops = solve_flops(int(f.visible.sum()), len(f.ell), len(f.beta), f.iterations)
            shadows = median_time(lambda f=f, r=r: cast_shadow_mask(f, model, r.image), repeats)
            batch = render_subject(0, rig, pose, list(rig.illuminations))  # its 22 lightings
            images, lm = [b.image for b in batch], batch[0].landmarks
            in_batch = median_time(lambda im=images, lm=lm: fit_images(im, lm, model), repeats)
            out[pose] = {
                "total_s": total,
                "in_batch_s": in_batch / len(images),
                **{f"{k}_s": v for k, v in stages.items()},
                "shadows_s": shadows,
                "samples": int(f.visible.sum()),
                "iterations": f.iterations,
                "solve_gflop": flops / 1e9,
                "solve_share_of_gemm_rate": flops / stages["solve"] / rate,
            }
    return out


def grid_mesh(n: int = 90, shape: tuple[int, int] = (128, 128)):
    """A bumpy height-field grid in image coordinates, for the geometry benchmarks.

    Returns
    -------
    vertices : (n*n, 3) ndarray
        (u, v, z) covering most of an image of ``shape``.
    triangles : (2 (n-1)², 3) ndarray of int
    """
    s = np.linspace(-1.0, 1.0, n)
    x, y = np.meshgrid(s, s)
    z = 0.6 * np.exp(-(x**2 + y**2) * 1.5) + 0.15 * np.sin(3 * x) * np.cos(4 * y)
    h, w = shape
    u = w / 2 - 0.5 + 50.0 * x
    v = h / 2 - 0.5 - 55.0 * y
    vertices = np.stack([u, v, 40.0 * z], axis=-1).reshape(-1, 3)
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()
    triangles = np.concatenate(
        [np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)]
    )
    return vertices, triangles


def bench_raster(repeats: int = 15) -> dict:
    """Median seconds of the rasteriser, interpolation and ray occlusion on :func:`grid_mesh`.

    Returns
    -------
    dict
        Stage -> median seconds, plus ``mesh`` (a description) and ``machine``.
    """
    from shbmm.geometry.occlusion import occluded, visible_vertices
    from shbmm.geometry.raster import interpolate, rasterize

    shape = (128, 128)
    vertices, triangles = grid_mesh(shape=shape)
    raster = rasterize(vertices, triangles, shape)
    rows, cols = np.nonzero(raster.mask)
    points = np.stack([cols, rows, raster.depth[rows, cols]], axis=1).astype(np.float64)
    colour = named_rng("bench", "colour").random((len(vertices), 3)).astype(np.float32)
    theta = np.deg2rad(60.0)
    light = np.array([np.sin(theta), 0.0, np.cos(theta)])
    stages = {
        "rasterize": lambda: rasterize(vertices, triangles, shape),
        "interpolate (3 channels)": lambda: interpolate(raster, colour, triangles),
        "occluded (every pixel, light at 60°)": lambda: occluded(
            points, vertices, triangles, light
        ),
        "visible_vertices": lambda: visible_vertices(vertices, triangles, shape),
    }
    out: dict[str, object] = {
        "machine": machine(),
        "mesh": f"{len(vertices)} vertices, {len(triangles)} triangles, "
        f"{int(raster.mask.sum())} covered pixels of {shape}",
    }
    out |= {k: median_time(fn, repeats) for k, fn in stages.items()}
    return out


def bench_pose(repeats: int = 15, model=None, *, noise: float = 0.0) -> dict:
    """Median seconds of :func:`shbmm.fitting.pose.fit_pose_shape` on subject 0's landmarks.

    Parameters
    ----------
    repeats : int
    model : SHBMM, optional
        Default: the cached default model.
    noise : float
        Landmark noise SD in pixels (seeded from the pose's name); the fit assumes
        ``max(noise, 1)``.

    Returns
    -------
    dict
        Per pose (``frontal``, ``profile``): ``seconds``, ``landmarks`` used, ``iterations``,
        ``rotation_error`` (degrees), ``converged``; plus ``machine``.
    """
    from shbmm.fitting.pose import fit_pose_shape, rotation_error
    from shbmm.model import cached_model
    from shbmm.scene.faces import make_face
    from shbmm.scene.render import prepare, rig_camera
    from shbmm.scene.rigs import get_rig

    model = model or cached_model()
    rig = get_rig("pie")
    face = make_face(0, resolution=model.resolution)
    sigma = max(noise, 1.0)
    out: dict[str, object] = {"machine": machine()}
    for pose in ("frontal", "profile"):
        camera = rig_camera(rig, pose)
        x = prepare(face, camera).landmarks
        x = x + noise * named_rng("bench", "landmark-noise", pose).standard_normal(x.shape)
        fit = fit_pose_shape(x, model, landmark_sigma=sigma)
        out[pose] = {
            "seconds": median_time(
                lambda x=x: fit_pose_shape(x, model, landmark_sigma=sigma), repeats
            ),
            "landmarks": fit.n_used,
            "iterations": fit.iterations,
            "rotation_error": rotation_error(fit.rotation, camera.rotation),
            "converged": fit.converged,
        }
    return out
