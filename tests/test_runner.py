"""The experiment runner: fit cache keys, work items, features and the fit cache."""

import dataclasses
import gc
import shutil
import warnings

import numpy as np
import pandas as pd
import pytest

from shbmm.data.synthetic import synthetic_table
from shbmm.evaluation.runner import compute_features, fit_key, work_items
from shbmm.fitting.fit import FitSettings

# ---------------------------------------------------------------- fit_key


@pytest.fixture(scope="module")
def key_inputs():
    rng = np.random.default_rng(0)
    image = (255 * rng.random((16, 12))).astype(np.float32)
    landmarks = rng.random((10, 2)) * 12
    return image, landmarks, "a" * 64, FitSettings()


def test_fit_key_is_a_sha256_hex_digest(key_inputs):
    key = fit_key(*key_inputs)
    assert len(key) == 64 and set(key) <= set("0123456789abcdef")


def _bump_pixel(image):
    out = image.copy()
    out[3, 4] += 0.5
    return out


CHANGES = {
    "one pixel": lambda im, lm, h, s: (_bump_pixel(im), lm, h, s),
    "image scaled": lambda im, lm, h, s: (2 * im, lm, h, s),
    "one landmark": lambda im, lm, h, s: (im, lm + np.eye(10, 2)[::-1] * 0.01, h, s),
    "landmarks swapped": lambda im, lm, h, s: (im, lm[::-1], h, s),
    "model hash": lambda im, lm, h, s: (im, lm, "b" + h[1:], s),
    "settings.max_iter": lambda im, lm, h, s: (im, lm, h, dataclasses.replace(s, max_iter=7)),
    "settings.order": lambda im, lm, h, s: (im, lm, h, dataclasses.replace(s, order=1)),
    "settings.prior_weight": lambda im, lm, h, s: (
        im,
        lm,
        h,
        dataclasses.replace(s, prior_weight=s.prior_weight * 1.5 + 0.1),
    ),
}


@pytest.mark.parametrize("change", list(CHANGES))
def test_fit_key_changes_with_every_input(change, key_inputs):
    changed = CHANGES[change](*key_inputs)
    assert fit_key(*changed) != fit_key(*key_inputs)


SAME = {
    "copies": lambda im, lm, h, s: (im.copy(), lm.copy(), str(h), FitSettings()),
    "image as float64": lambda im, lm, h, s: (im.astype(np.float64), lm, h, s),
    "Fortran-ordered image": lambda im, lm, h, s: (np.asfortranarray(im), lm, h, s),
    "strided view": lambda im, lm, h, s: (np.repeat(im, 2, axis=1)[:, ::2], lm, h, s),
    "landmarks as a list": lambda im, lm, h, s: (im, lm.tolist(), h, s),
    "landmarks as float32 of float32 values": lambda im, lm, h, s: (
        im,
        lm.astype(np.float32),
        h,
        dataclasses.replace(s),
    ),
}


@pytest.mark.parametrize("same", list(SAME))
def test_fit_key_ignores_what_the_fit_does_not_see(same, key_inputs):
    im, lm, h, s = key_inputs
    if same.startswith("landmarks as float32"):
        lm = lm.astype(np.float32).astype(np.float64)  # exactly representable in float32
    assert fit_key(*SAME[same](im, lm, h, s)) == fit_key(im, lm, h, s)


@pytest.mark.xfail(
    strict=True,
    reason="Reliability: fit_key hashes the image's bytes but not its shape, so a (16, 12) image "
    "and the same pixels as (12, 16) or (8, 24) share a cache entry although the fit "
    "(raster, visibility) depends on the shape",
)
def test_fit_key_depends_on_the_image_shape(key_inputs):
    im, lm, h, s = key_inputs
    assert fit_key(im.reshape(8, 24), lm, h, s) != fit_key(im, lm, h, s)


# ---------------------------------------------------------------- work_items


def _table(subjects, poses, illuminations, multi=()):
    """A synthetic image table with parents/weights columns and optional multi-light rows.

    ``multi``: (seed, pose, name, parents, weights) tuples.
    """
    t = synthetic_table("pie", subjects, poses=poses, illuminations=illuminations)
    t["parents"] = pd.Series([(n,) for n in t["illumination"]], dtype=object)
    t["weights"] = pd.Series([(1.0,)] * len(t), dtype=object)
    rows = []
    for seed, pose, name, parents, weights in multi:
        base = t[(t["seed"] == seed) & (t["pose"] == pose)].iloc[0].to_dict()
        rows.append(base | {"image_id": f"pie_s{seed:03d}_{pose}_{name}", "illumination": name,
                            "kind": "multi", "parents": tuple(parents),
                            "weights": tuple(weights)})  # fmt: skip
    return pd.concat([t, pd.DataFrame(rows)], ignore_index=True) if rows else t


def test_work_items_group_by_subject_and_pose_in_a_fixed_order():
    table = _table([4, 1], ["side", "frontal"], ["f08", "f05"],
                   multi=[(1, "side", "m00", ("f02", "f08"), (0.5, 0.5))])  # fmt: skip
    shuffled = table.sample(frac=1.0, random_state=3).reset_index(drop=True)
    for t in (table, shuffled):
        items = work_items(t)
        assert [(it["seed"], it["pose"]) for it in items] == [
            (1, "frontal"), (1, "side"), (4, "frontal"), (4, "side")
        ]  # fmt: skip
        for it in items:
            assert it["rig"] == "pie"
            rows = t[(t["seed"] == it["seed"]) & (t["pose"] == it["pose"])]
            # every row of the group, in the table's order
            assert [r["image_id"] for r in it["rows"]] == list(rows["image_id"])
        # the renders an item needs: its single lights and every multi-light image's parents
        by = {(it["seed"], it["pose"]): it["singles"] for it in items}
        assert by[1, "side"] == ["f02", "f05", "f08"]
        assert by[1, "frontal"] == by[4, "side"] == ["f05", "f08"]
    assert sum(len(it["rows"]) for it in work_items(table)) == len(table) == 9


# ---------------------------------------------------------------- compute_features and the cache


@pytest.fixture(scope="module")
def tiny(small_model, tmp_path_factory):
    """Ambient, two flashes and a multi-light image of one subject, fitted twice (cold, warm)."""
    tmp = tmp_path_factory.mktemp("runner")
    model_path = small_model.save(tmp / "model.npz")
    table = _table([3], ["frontal"], ["f01", "f05", "f08"],
                   multi=[(3, "frontal", "m00", ("f05", "f08"), (0.6, 0.3))])  # fmt: skip
    cache = tmp / "cache"
    cold = compute_features(table, model_path, cache=cache)
    warm = compute_features(table, model_path, cache=cache)
    return table, model_path, cache, cold, warm


def _same_features(a, b, *, seconds=True):
    assert a.image_ids == b.image_ids
    for name in ("beta", "alpha", "delit", "raw", "converged"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.reasons == b.reasons
    if seconds:
        np.testing.assert_array_equal(a.fit_seconds, b.fit_seconds)


def test_features_are_row_aligned_with_the_table(tiny, small_model):
    table, _, _, cold, _ = tiny
    m = len(table)
    assert cold.image_ids == list(table["image_id"])
    assert cold.beta.shape[0] == cold.alpha.shape[0] == m
    assert cold.delit.shape == (m, small_model.n_vertices)
    assert cold.raw.shape[0] == m and cold.raw.dtype == np.float32
    assert cold.converged.all(), cold.reasons
    assert cold.index() == {k: i for i, k in enumerate(table["image_id"])}


def test_multi_light_image_is_ambient_plus_weighted_flashes(tiny):
    *_, cold, _ = tiny
    raw = dict(zip(cold.image_ids, cold.raw.astype(np.float64), strict=True))
    a, f05, f08 = (raw[f"pie_s003_frontal_{n}"] for n in ("f01", "f05", "f08"))
    expected = a + 0.6 * (f05 - a) + 0.3 * (f08 - a)  # ambient counted once
    np.testing.assert_allclose(raw["pie_s003_frontal_m00"], expected, atol=1e-3)
    assert np.abs(expected - (0.6 * f05 + 0.3 * f08)).max() > 1  # the ambient term matters


def test_second_run_reads_every_fit_from_the_cache(tiny):
    table, _, cache, cold, warm = tiny
    assert not cold.cached.any() and warm.cached.all()
    _same_features(cold, warm)
    entries = sorted(cache.rglob("*"))
    files = [p for p in entries if p.is_file()]
    assert len(files) == len(table)  # one entry per image, nothing else (no temp files)
    assert all(p.suffix == ".npz" and p.parent.name == p.stem[:2] for p in files)


def _truncate(p):
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _empty(p):
    p.write_bytes(b"")


def _garbage(p):
    p.write_bytes(b"not a zip file, not an npy file either" * 10)


def _missing_key(p):
    with np.load(p) as z:
        kept = {k: z[k] for k in z.files if k != "beta"}
    np.savez(p, **kept)


_CRASH = "Reliability: a damaged fit-cache entry crashes compute_features instead of being refitted"


@pytest.mark.parametrize(
    "damage",
    [
        pytest.param(_truncate, id="truncated", marks=pytest.mark.xfail(
            strict=True, reason=f"{_CRASH} (truncated .npz: zipfile.BadZipFile)")),
        pytest.param(_empty, id="empty", marks=pytest.mark.xfail(
            strict=True, reason=f"{_CRASH} (empty .npz: EOFError)")),
        pytest.param(_garbage, id="garbage"),
        pytest.param(_missing_key, id="missing-key", marks=pytest.mark.xfail(
            strict=True, reason=f"{_CRASH} (valid .npz without 'beta': KeyError)")),
    ],
)  # fmt: skip
def test_damaged_cache_entry_is_refitted(damage, tiny, tmp_path):
    table, model_path, cache, cold, _ = tiny
    copy = tmp_path / "cache"
    shutil.copytree(cache, copy)
    victim = sorted(copy.rglob("*.npz"))[1]
    damage(victim)
    try:
        again = compute_features(table, model_path, cache=copy)
    except Exception as exc:  # today's failure, reported without numpy's leaked file handle
        msg = f"{type(exc).__name__}: {exc}"
        del exc
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ResourceWarning)
            gc.collect()
        pytest.fail(f"compute_features crashed on a damaged cache entry: {msg}")
    gc.collect()  # a file handle left open by the read shows up here, in this test
    assert again.cached.sum() == len(table) - 1  # only the damaged one is refitted
    _same_features(cold, again, seconds=False)
    assert compute_features(table, model_path, cache=copy).cached.all()  # and stored again
