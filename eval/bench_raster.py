"""Benchmark of :mod:`shbmm.geometry.raster` on a face-sized mesh.

A 90 × 90 grid (8100 vertices, 15842 triangles) with a smooth bumpy surface is projected to fill
about 100 × 110 pixels of a 128 × 128 image.  Prints the median wall time over repeats of
``rasterize``, ``interpolate`` (3 channels), ``occluded`` of every covered pixel's surface point for
one light at 60° from the view axis, and ``visible_vertices``.

Run ``python eval/bench_raster.py [--repeats N]``.  Targets on one core: rasterize < 15 ms,
occluded < 40 ms.
"""

import argparse

import numpy as np

from shbmm.diagnostics.bench import median_time
from shbmm.geometry.occlusion import occluded, visible_vertices
from shbmm.geometry.raster import interpolate, rasterize


def grid_mesh(n=90, shape=(128, 128)):
    """Bumpy height-field grid in image coordinates: (n*n, 3) vertices, (2(n-1)², 3) triangles."""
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


def median_ms(fn, repeats):
    return 1e3 * median_time(fn, repeats, warmup=0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args(argv)
    shape = (128, 128)
    vertices, triangles = grid_mesh(shape=shape)
    raster = rasterize(vertices, triangles, shape)
    rows, cols = np.nonzero(raster.mask)
    points = np.stack([cols, rows, raster.depth[rows, cols]], axis=1).astype(np.float64)
    colour = np.random.default_rng(0).random((len(vertices), 3)).astype(np.float32)
    theta = np.deg2rad(60.0)
    light = np.array([np.sin(theta), 0.0, np.cos(theta)])
    print(
        f"mesh: {len(vertices)} vertices, {len(triangles)} triangles, "
        f"{raster.mask.sum()} covered pixels of {shape}"
    )
    timings = {
        "rasterize": lambda: rasterize(vertices, triangles, shape),
        "interpolate (3 ch)": lambda: interpolate(raster, colour, triangles),
        "occluded (pixels, 60°)": lambda: occluded(points, vertices, triangles, light),
        "visible_vertices": lambda: visible_vertices(vertices, triangles, shape),
    }
    for name, fn in timings.items():
        fn()
        print(f"{name:24s} {median_ms(fn, args.repeats):8.2f} ms (median of {args.repeats})")
    print(f"shadowed pixels: {occluded(points, vertices, triangles, light).sum()}")


if __name__ == "__main__":
    main()
