"""Benchmark of :func:`shbmm.fitting.pose.fit_pose_shape` at the default model.

Builds the default model (``build_model(100)``, mesh resolution 113, 99 shape components; about
15 s), takes the true landmarks of subject 0 in the PIE rig's frontal and profile poses (hidden
ones NaN) and prints the median wall time of the fit over repeats, with the fit's iterations and
rotation error.

Run ``python eval/bench_pose.py [--repeats N] [--noise PX]``.
"""

import argparse
import time

import numpy as np

from shbmm.diagnostics.bench import median_time
from shbmm.fitting.pose import fit_pose_shape, rotation_error
from shbmm.model import build_model
from shbmm.scene.faces import make_face
from shbmm.scene.render import prepare, rig_camera
from shbmm.scene.rigs import get_rig


def median_ms(fn, repeats):
    return 1e3 * median_time(fn, repeats, warmup=0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--noise", type=float, default=0.0, help="landmark noise SD, pixels")
    args = parser.parse_args(argv)
    if args.repeats < 7:
        parser.error("--repeats: expected at least 7")
    t0 = time.perf_counter()
    model = build_model(100)
    print(
        f"model: {model.n_vertices} vertices, {model.shape_basis.shape[1]} shape components "
        f"(built in {time.perf_counter() - t0:.1f} s)"
    )
    rig = get_rig("pie")
    face = make_face(0, resolution=model.resolution)
    rng = np.random.default_rng(0)
    sigma = max(args.noise, 1.0)
    for pose in ("frontal", "profile"):
        camera = rig_camera(rig, pose)
        x = prepare(face, camera).landmarks
        x = x + args.noise * rng.standard_normal(x.shape)
        fit = fit_pose_shape(x, model, landmark_sigma=sigma)
        ms = median_ms(lambda x=x: fit_pose_shape(x, model, landmark_sigma=sigma), args.repeats)
        print(
            f"{pose:8s} {fit.n_used:3d} landmarks  {ms:7.2f} ms (median of {args.repeats})  "
            f"iterations {fit.iterations}  rotation error "
            f"{rotation_error(fit.rotation, camera.rotation):.2f} deg  converged {fit.converged}"
        )


if __name__ == "__main__":
    main()
