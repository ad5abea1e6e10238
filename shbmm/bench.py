"""Benchmarks: medians over repeats of the scene and model stages, with the machine.

Run with ``shbmm bench``. Speed goals live here, never in tests.
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable

import numpy as np

__all__ = ["bench_scene", "machine", "median_time"]


def machine() -> str:
    """One line naming this machine: CPU, cores, Python, numpy and its BLAS."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        from threadpoolctl import threadpool_info

        blas = ",".join(sorted({f"{i['internal_api']} {i['version']}" for i in threadpool_info()}))
    except Exception:  # pragma: no cover - threadpoolctl comes with scikit-learn
        blas = "unknown BLAS"
    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {np.__version__} ({blas})"
    )


def median_time(fn: Callable[[], object], repeats: int = 7, warmup: int = 1) -> float:
    """Median wall time (s) of ``fn()`` over ``repeats`` runs after ``warmup`` runs."""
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
