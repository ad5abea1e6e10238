import numpy as np
import pytest

from shbmm import model as model_mod
from shbmm.model import FORMAT_VERSION, build_model, exemplar_vectors, load_model, pca
from shbmm.scene.faces import EXEMPLAR, SUBJECT, make_face


def test_pca_with_all_components_reconstructs_exemplars(small_model):
    shapes, shbs = exemplar_vectors(range(12), resolution=41)
    m = small_model
    for data, mean, basis in [
        (shbs, m.mean_shb.ravel(), m.shb_basis),
        (shapes, m.mean_shape.ravel(), m.shape_basis),
    ]:
        coef = (data - mean) @ basis
        rec = mean + coef @ basis.T
        assert np.linalg.norm(rec - data) / np.linalg.norm(data) < 1e-8
    # the model API rebuilds exemplar 3 from its coefficients
    beta = (shbs[3] - m.mean_shb.ravel()) @ m.shb_basis
    assert np.allclose(m.shb(beta).ravel(), shbs[3], atol=1e-8)


def test_pca_basis_is_orthonormal_and_sigma_is_the_spread(small_model):
    b = small_model.shb_basis
    assert np.allclose(b.T @ b, np.eye(b.shape[1]), atol=1e-10)
    s = small_model.shb_sigma
    assert np.all(np.diff(s) <= 1e-9) and len(s) == 11
    _, shbs = exemplar_vectors(range(12), resolution=41)
    total = ((shbs - shbs.mean(0)) ** 2).sum() / (len(shbs) - 1)
    assert (s**2).sum() == pytest.approx(total, rel=1e-9)


def test_shb_vectors_are_albedo_times_sh_of_normals(small_model):
    from shbmm.geometry import sh

    f = make_face(0, namespace=EXEMPLAR, resolution=41)
    _, shbs = exemplar_vectors([0], resolution=41)
    want = sh.sh_basis(f.normals, order=2, albedo=f.albedo)
    assert np.allclose(shbs[0].reshape(-1, 9), want)
    # vertex-major: the first 9 numbers belong to vertex 0
    assert np.allclose(shbs[0][:9], want[0])


def test_exemplars_are_not_test_subjects():
    a = make_face(0, namespace=EXEMPLAR, resolution=41)
    b = make_face(0, namespace=SUBJECT, resolution=41)
    assert not np.allclose(a.vertices, b.vertices)


@pytest.mark.parametrize(("order", "terms"), [(0, 1), (1, 4)])
def test_lower_orders(order, terms):
    m = build_model(4, resolution=21, order=order, n_shb=2)
    assert m.mean_shb.shape[1] == terms and m.shb_basis.shape == (m.n_vertices * terms, 2)


def test_save_load_round_trip_and_hash(tmp_path, small_model):
    p = small_model.save(tmp_path / "m.npz")
    m2 = load_model(p)
    assert m2.hash == small_model.hash
    for k in ("mean_shape", "shape_basis", "mean_shb", "shb_basis", "shb_sigma"):
        assert np.array_equal(getattr(m2, k), getattr(small_model, k))
    other = build_model(4, resolution=21, order=1)
    assert other.hash != small_model.hash
    assert not list(tmp_path.glob("*.tmp"))  # atomic write leaves no temporary file


def test_load_rejects_other_versions_and_non_models(tmp_path, small_model):
    p = small_model.save(tmp_path / "m.npz")
    with np.load(p) as d:
        arrays = dict(d)
    del arrays["sha256"]  # files as another version or tool would write them
    arrays["format_version"] = np.int64(FORMAT_VERSION + 1)
    np.savez(tmp_path / "v2.npz", **arrays)
    with pytest.raises(ValueError, match=r"v2\.npz: format_version: model format version 2"):
        load_model(tmp_path / "v2.npz")
    np.savez(tmp_path / "junk.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match=r"junk\.npz: format_version: not an shbmm model"):
        load_model(tmp_path / "junk.npz")
    del arrays["shb_basis"]
    arrays["format_version"] = np.int64(FORMAT_VERSION)
    np.savez(tmp_path / "short.npz", **arrays)
    with pytest.raises(
        ValueError,
        match=r"short\.npz: <file>: model file lacks key\(s\) "
        r"\['shb_basis'\]$",
    ):
        load_model(tmp_path / "short.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(ValueError, match=r"text\.npz: <file>: not a readable \.npz archive"):
        load_model(tmp_path / "text.npz")


def test_bad_build_arguments():
    with pytest.raises(ValueError, match="n_exemplars"):
        build_model(1)
    with pytest.raises(ValueError, match="n_components"):
        pca(np.random.default_rng(0).normal(size=(5, 8)), 5)
    with pytest.raises(ValueError, match="order"):
        build_model(3, order=3)
    assert model_mod.FORMAT_VERSION == 1


def test_build_arguments_are_checked_in_the_one_form():
    for kwargs, message in [
        (
            {"n_exemplars": True},
            "n_exemplars: expected an integer from 2 to 10000, got True (bool)",
        ),
        (
            {"n_exemplars": 3, "resolution": 8},
            "resolution: expected an integer from 16 to 1024, got 8",
        ),
        ({"n_exemplars": 3, "order": 3}, "order: unknown value 3; allowed: 0, 1, 2"),
        ({"n_exemplars": 3, "n_shb": 3}, "n_shb: expected an integer from 1 to 2 or None, got 3"),
        (
            {"n_exemplars": 3, "n_shape": True},
            "n_shape: expected an integer from 1 to 2 or None, got True (bool)",
        ),
        ({"n_exemplars": 3, "first_seed": -1}, "first_seed: expected an integer >= 0, got -1"),
    ]:
        with pytest.raises(ValueError) as info:
            model_mod.model_provenance(**kwargs)
        assert str(info.value) == message
    with pytest.raises(ValueError, match=r"^n_components: expected an integer from 1 to 4 or None"):
        pca(np.random.default_rng(0).normal(size=(5, 8)), 0)


@pytest.mark.slow
@pytest.mark.parametrize(
    "module", ["_util/rng.py", "geometry/mesh.py", "geometry/sh.py", "scene/faces.py"]
)
def test_generator_hash_covers_the_code_that_draws_faces(tmp_path, module):
    """Editing the code of any module that draws an identity (its seeding included) changes the
    model key; a comment or the layout does not (the fit cache's rule, code_version)."""
    import shutil

    from shbmm._util.provenance import PACKAGE_ROOT, code_version
    from shbmm.model import _generator_hash

    root = tmp_path / "shbmm"
    shutil.copytree(PACKAGE_ROOT, root, ignore=shutil.ignore_patterns("__pycache__"))
    before = _generator_hash(root)
    assert before == _generator_hash()  # the copy is the same code
    path = root / module
    text = path.read_text()
    path.write_text("# edited\n" + text + "\n# edited too\n")
    code_version.cache_clear()
    assert _generator_hash(root) == before
    path.write_text(text + "\n_PLANTED = 1\n")
    code_version.cache_clear()
    assert _generator_hash(root) != before
    path.write_text(text)
    helper = root / "_util" / "validation.py"  # imported for argument checks only
    helper.write_text(helper.read_text() + "\n_PLANTED = 1\n")
    code_version.cache_clear()
    assert _generator_hash(root) == before  # the gate's baseline keeps its model


# ---------------------------------------------------------------- checks on load, the model cache


def _rewrite(path, change):
    """Rewrite a model file after ``change(arrays)`` with a valid checksum."""
    from shbmm._util.store import load_checked_npz, save_checked_npz

    arrays = load_checked_npz(path)
    change(arrays)
    path.unlink()
    save_checked_npz(path, arrays)


BAD_MODELS = {
    "nan-basis": (
        lambda a: a["shb_basis"].__setitem__((0, 0), np.nan),
        "shb_basis: contains NaN or infinite values",
    ),
    "short-sigma": (
        lambda a: a.__setitem__("shb_sigma", a["shb_sigma"][:-1]),
        "shb_sigma: expected shape (11,), got (10,)",
    ),
    "negative-sigma": (
        lambda a: a["shape_sigma"].__setitem__(0, -1.0),
        "shape_sigma: expected standard deviations >= 0",
    ),
    "integer-mean": (
        lambda a: a.__setitem__("mean_shape", a["mean_shape"].astype(np.int64)),
        "mean_shape: expected floating-point values, got dtype int64",
    ),
    "other-mesh": (
        lambda a: a.__setitem__(
            "meta", np.array(str(a["meta"]).replace('"resolution": 41', '"resolution": 43'))
        ),
        "mean_shape: expected shape",
    ),
    "bad-meta": (
        lambda a: a.__setitem__("meta", np.array("{not json")),
        "meta: expected a JSON object",
    ),
    "bool-order": (
        lambda a: a.__setitem__(
            "meta", np.array(str(a["meta"]).replace('"order": 2', '"order": true'))
        ),
        "meta: expected a JSON object",
    ),
    "array-version": (
        lambda a: a.__setitem__("format_version", np.array([1, 1])),
        "format_version: model format version array([1, 1])",
    ),
}


@pytest.mark.parametrize("bad", list(BAD_MODELS))
def test_load_checks_shapes_dtypes_and_values(bad, tmp_path, small_model):
    p = small_model.save(tmp_path / "m.npz")
    change, message = BAD_MODELS[bad]
    _rewrite(p, change)
    with pytest.raises(ValueError) as info:
        load_model(p)
    assert str(info.value).startswith(f"{p}: {message}")


def test_a_flipped_byte_or_a_missing_checksum_is_caught(tmp_path, small_model):
    p = small_model.save(tmp_path / "m.npz")
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0x01
    p.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"m\.npz: (sha256|<file>): "):
        load_model(p)
    q = small_model.save(tmp_path / "q.npz")
    with np.load(q) as z:
        legacy = {k: z[k] for k in z.files if k != "sha256"}
    np.savez(q, **legacy)  # as shbmm wrote models before checksums: still readable
    assert load_model(q).hash == small_model.hash
    with pytest.raises(ValueError, match=r"q\.npz: sha256: no checksum stored"):
        load_model(q, checksum=True)


def _truncate(p):
    p.write_bytes(p.read_bytes()[:1000])


def _flip(p):
    data = bytearray(p.read_bytes())
    data[int(0.7 * len(data))] ^= 0x10
    p.write_bytes(bytes(data))


def _legacy(p):
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files if k != "sha256"}
    np.savez(p, **arrays)


def _nan(p):
    _rewrite(p, lambda a: a["mean_shb"].__setitem__((0, 0), np.nan))


def _other(p):
    """Another good model copied over this one's name (issue 26: used without a word)."""
    from shbmm.model import build_model

    build_model(n_exemplars=3, resolution=21).save(p)


@pytest.mark.slow
@pytest.mark.parametrize(
    "damage",
    [_truncate, _flip, _legacy, _nan, lambda p: p.write_bytes(b""), _other],
    ids=["truncated", "flipped", "no-checksum", "nan", "empty", "another-model"],
)
def test_a_damaged_cached_model_is_reported_once_and_rebuilt(damage, tmp_path, caplog):
    import logging

    from shbmm.model import cached_model_path

    kwargs = {"n_exemplars": 4, "resolution": 21}
    path = cached_model_path(tmp_path, **kwargs)
    good = load_model(path, checksum=True)
    damage(path)
    with caplog.at_level(logging.WARNING, logger="shbmm.cache"):
        assert cached_model_path(tmp_path, **kwargs) == path
    assert [r.getMessage().startswith(f"shbmm: cache: {path}: ") for r in caplog.records] == [True]
    assert caplog.records[0].getMessage().endswith("; removed, rebuilding the model")
    again = load_model(path, checksum=True)
    assert again.hash == good.hash
    for k in ("mean_shape", "shape_basis", "mean_shb", "shb_basis", "shb_sigma"):
        np.testing.assert_array_equal(getattr(again, k), getattr(good, k))
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="shbmm.cache"):
        cached_model_path(tmp_path, **kwargs)  # good now: read, not rebuilt, nothing said
    assert not caplog.records
    assert sorted(p.name for p in (tmp_path / "models").iterdir()) == sorted(
        [path.name, f".{path.stem}.lock"]
    )


def test_old_temporary_files_in_the_model_cache_are_removed(tmp_path):
    import os
    import time

    from shbmm.model import cached_model_path

    path = cached_model_path(tmp_path, n_exemplars=4, resolution=21)
    old, young = (path.parent / f".{path.name}.{s}.tmp" for s in ("ab12", "cd34"))
    for p in (old, young):
        p.write_bytes(b"half a model")
    t = time.time() - 7200
    os.utime(old, (t, t))
    cached_model_path(tmp_path, n_exemplars=4, resolution=21)
    assert not old.exists() and young.exists()


def test_orthonormal_is_the_q_of_qr_with_a_positive_diagonal_and_keeps_zero_columns():
    from shbmm.model import _orthonormal

    rng = np.random.default_rng(3)
    a = rng.standard_normal((2000, 12))
    a[:, 3] *= 1e-3  # ill-scaled columns: CholeskyQR2 still gives an orthonormal Q
    q, r = np.linalg.qr(a)
    want = q * np.sign(np.diag(r))
    got = _orthonormal(a)
    np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_allclose(got.T @ got, np.eye(12), atol=1e-14)
    a[:, 5] = 0.0  # no Cholesky factor: Householder QR, the zero column kept zero
    got = _orthonormal(a)
    assert not got[:, 5].any() and np.isfinite(got).all()
    keep = np.arange(12) != 5
    np.testing.assert_allclose(got[:, keep].T @ got[:, keep], np.eye(11), atol=1e-14)


@pytest.mark.slow
def test_exemplars_made_on_workers_give_the_same_model():
    one = build_model(5, resolution=21, order=1)
    two = build_model(5, resolution=21, order=1, workers=2)
    for name in ("mean_shape", "shape_basis", "shape_sigma", "mean_shb", "shb_basis", "shb_sigma"):
        np.testing.assert_array_equal(getattr(two, name), getattr(one, name), err_msg=name)
    assert two.hash == one.hash  # the workers are not part of the model's identity
    few = exemplar_vectors(range(2), resolution=21, order=1, workers=4)  # more workers than faces
    for a, b in zip(few, exemplar_vectors(range(2), resolution=21, order=1), strict=True):
        np.testing.assert_array_equal(a, b)


def test_shape_is_the_float64_product_bit_for_bit_and_converts_the_basis_once(small_model):
    """``shape`` multiplies a float64 copy of a float32 basis made once: the numbers numpy
    gives for the float32 basis times float64 α (full and shortened α), without the cast each
    call; a float64 basis is used as it is."""
    import dataclasses

    assert small_model._shape_basis64 is small_model.shape_basis  # float64: no copy
    m = dataclasses.replace(small_model, shape_basis=small_model.shape_basis.astype(np.float32))
    rng = np.random.default_rng(3)
    for k in (m.shape_basis.shape[1], 2):
        a = rng.normal(size=k)
        want = m.mean_shape + (m.shape_basis[:, :k] @ a).reshape(-1, 3)
        assert np.array_equal(m.shape(a), want)
    assert m._shape_basis64 is m._shape_basis64 and m._shape_basis64.dtype == np.float64
    assert np.array_equal(m._shape_basis64, m.shape_basis)
