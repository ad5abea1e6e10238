import numpy as np
import pytest

from shbmm.data.multilight import combine, draw_combinations
from shbmm.scene.faces import make_face
from shbmm.scene.render import RenderOptions, prepare, rig_camera, shade


def test_combination_equals_rendering_under_both_lights(pie):
    # linear images: A + sum w_k (I_k - A) is the image under lights of intensity w_k E
    face = make_face(0, resolution=41)
    geom = prepare(face, rig_camera(pie, "frontal"))
    o = RenderOptions.ideal(cast_shadows=True)
    names = ["f05", "f11", "f16"]
    singles = [shade(geom, *pie.lights("frontal", n), options=o).image for n in names]
    amb = shade(geom, *pie.lights("frontal", "f01"), options=o).image
    w = np.array([0.5, 0.3, 0.2])
    got = combine(np.stack(singles), amb, w)
    dirs = np.concatenate([pie.lights("frontal", n)[0] for n in names])
    e = np.array([pie.lights("frontal", n)[1][0] for n in names]) * w
    want = shade(geom, dirs, e, pie.lights("frontal", "f01")[2], options=o).image
    assert np.allclose(got, want, atol=1e-3)  # ambient counted once


def test_draw_combinations():
    rng = np.random.default_rng(0)
    names = [f"f{i:02d}" for i in range(2, 23)]
    combos = draw_combinations(names, 200, rng)
    sizes = [len(c) for c, _ in combos]
    assert min(sizes) == 2 and max(sizes) == 4
    for c, w in combos:
        assert len(set(c)) == len(c) and w.sum() == pytest.approx(1) and (w > 0).all()
    again = draw_combinations(names, 200, np.random.default_rng(0))
    pairs = zip(combos, again, strict=True)
    assert all(a[0] == b[0] and np.array_equal(a[1], b[1]) for a, b in pairs)


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_lights"):
        draw_combinations(["a", "b"], 1, np.random.default_rng(0), n_lights=(2, 4))
    with pytest.raises(ValueError, match="weights"):
        draw_combinations(["a", "b"], 1, np.random.default_rng(0), n_lights=(1, 2), weights=(0, 1))
    with pytest.raises(ValueError, match="singles"):
        combine(np.zeros((2, 3, 3)), np.zeros((3, 4)), np.ones(2))
