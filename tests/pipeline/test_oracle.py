"""The runner's oracle path (shbmm.pipeline.oracle): the truth read off the renders, the
landmark noise, and the code version that keys oracle fits."""

from __future__ import annotations

import numpy as np

from shbmm.data.synthetic import render_subject
from shbmm.geometry import sh
from shbmm.pipeline.oracle import oracle_code, render_truth
from shbmm.scene.rigs import get_rig


def test_truth_of_single_and_multi_light_images(small_model):
    rig = get_rig("pie")
    names = [rig.ambient, "f05", "f11"]
    renders = render_subject(2, rig, "side", names, resolution=small_model.resolution)
    by_name = dict(zip(names, renders, strict=True))
    rows = [
        {"kind": "single", "illumination": "f05"},
        {"kind": "multi", "parents": ["f05", "f11"], "weights": [0.25, 0.75]},
    ]
    truth = render_truth(renders, rows, by_name, rig.ambient, small_model.order)
    np.testing.assert_array_equal(truth.ells[0], by_name["f05"].ell)
    # independent: ambient plus the weighted flashes, projected from the rig's own lights
    expect = 0.0
    for name, w in (("f05", 0.25), ("f11", 0.75)):
        d, e, _ = rig.lights("side", name)
        expect = expect + w * sh.directional_ell(d, e, sum=True)
    expect = expect + sh.ambient_ell(rig.lights("side", rig.ambient)[2])
    np.testing.assert_allclose(truth.ells[1], expect, rtol=1e-12, atol=1e-9)
    cam = renders[0].geometry.camera
    np.testing.assert_array_equal(truth.rotation, cam.rotation)
    assert truth.scale == cam.scale and truth.basis.shape == (small_model.n_vertices, 9)
    face = renders[0].geometry.face
    np.testing.assert_allclose(truth.basis[:, 0], face.albedo / np.sqrt(4 * np.pi))


def test_oracle_code_is_a_sha256():
    code = oracle_code()
    assert len(code) == 64 and code == oracle_code()
