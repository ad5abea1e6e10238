"""The synthetic identities are faces: anatomy in the right places, realistic spread."""

import numpy as np
import pytest

from shbmm.diagnostics.stats import REFERENCE_MEASURES, image_spread
from shbmm.scene.faces import EXEMPLAR, GROUPS, MEASURES, SUBJECT, make_face, measure_face


def test_same_seed_same_face_and_namespaces_differ():
    a, b = make_face(7), make_face(7)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.albedo, b.albedo)
    c = make_face(8)
    d = make_face(7, namespace=EXEMPLAR)
    assert not np.allclose(a.vertices, c.vertices)
    assert not np.allclose(a.vertices, d.vertices)
    assert SUBJECT != EXEMPLAR


def test_anatomy_is_where_a_face_has_it(face):
    lm = face.mesh.landmarks
    v = face.vertices
    front = np.abs(face.mesh.phi) < 0.6
    # the nose tip is the most protruding point of the face
    assert v[lm["prn"], 2] >= v[front, 2].max() - 1.0
    assert v[lm["prn"], 2] - v[lm["zy_l"], 2] > 15
    # vertical order: brows > eyes > nose tip > mouth > chin
    ys = {k: v[lm[k], 1] for k in ("br_mid_l", "ps_l", "prn", "sto", "me")}
    assert ys["br_mid_l"] > ys["ps_l"] > ys["prn"] > ys["sto"] > ys["me"]
    # eyes sit in sockets: the eye centre lies well behind the nasal bridge
    assert v[lm["n"], 2] - v[lm["ps_l"], 2] > 8
    # left/right pairs mirror each other about the midline
    for k in ("ex", "en", "al", "ch", "zy", "go"):
        assert v[lm[k + "_l"], 0] == pytest.approx(-v[lm[k + "_r"], 0], abs=2.5)
    assert np.allclose(np.linalg.norm(face.normals, axis=1), 1)
    assert (face.normals[front, 2] > 0).mean() > 0.97


@pytest.mark.slow
def test_brow_ridge_overhangs_the_eyes_in_most_faces(population):
    faces = population[:20]
    lm = faces[0].mesh.landmarks
    d = [f.vertices[lm["br_mid_l"], 2] - f.vertices[lm["ps_l"], 2] for f in faces]
    assert np.median(d) > 0.5 and np.mean(np.array(d) > 0) >= 0.7


def test_albedo_has_eyes_brows_and_lips(face):
    uv, a = face.mesh.uv, face.albedo
    near = lambda x, y, r=2.0: np.hypot(uv[:, 0] - x, uv[:, 1] - y) < r  # noqa: E731
    skin = np.median(a[near(0, 85, 10)])  # forehead
    iris = a[near(32.3, 44.7, 3.0) & ~near(32.3, 44.7, 2.0)].mean()
    sclera = a[near(42, 44.7, 1.5)].mean()
    brow = a[near(36, 61.5, 1.5)].mean()
    lip = a[near(0, -28, 2.0)].mean()
    assert sclera > skin > brow and sclera > iris and lip < skin
    assert 0 <= a.min() and a.max() <= 1


def test_identity_texture_is_specific():
    # fine texture (spots, grain) differs between identities even at equal skin tone
    a, b = make_face(1), make_face(2)
    ra = a.albedo / a.albedo.mean()
    rb = b.albedo / b.albedo.mean()
    assert np.corrcoef(ra, rb)[0, 1] < 0.95


@pytest.mark.slow
def test_proportions_vary_like_real_faces(population):
    faces = population
    meas = {k: np.array([measure_face(f)[k] for f in faces]) for k in MEASURES}
    group_a = np.array([f.params["group"] == GROUPS[0][0] for f in faces])
    assert group_a.sum() >= 8
    for k, (mean, sd) in REFERENCE_MEASURES.items():
        x = meas[k][group_a]
        assert abs(x.mean() / mean - 1) < 0.06, k  # group a is modelled on this sample
        cv_all = meas[k].std() / meas[k].mean()
        assert 0.5 * sd / mean < cv_all < 2.5 * sd / mean, k  # neither clones nor caricatures


@pytest.mark.slow
def test_lighting_changes_a_face_more_than_identity_does():
    d = image_spread(range(4))
    assert d["within"] > 2 * d["between"] > 0


def test_bad_seed():
    with pytest.raises(ValueError, match="seed"):
        make_face(-1)
