"""The experiment runner: fit cache keys, work items, features and the fit cache."""

import dataclasses
import gc
import json
import logging
import os
import shutil
import time
from types import SimpleNamespace

import joblib
import numpy as np
import pandas as pd
import pytest
from conftest import run_cells, tiny_experiment, tiny_protocol

import shbmm.pipeline.engine as engine
import shbmm.pipeline.entries as entries
import shbmm.pipeline.featuretable as featuretable
import shbmm.pipeline.fitcache as fitcache
import shbmm.pipeline.models as models
import shbmm.pipeline.runner as runner
import shbmm.pipeline.synthetic as synthetic
from shbmm._util.store import load_checked_arrays, save_checked_arrays
from shbmm.data.synthetic import synthetic_table
from shbmm.fitting.fit import FitSettings
from shbmm.pipeline.fitcache import fit_key
from shbmm.pipeline.items import WorkItem
from shbmm.pipeline.runner import compute_features, work_items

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


def test_fit_key_depends_on_the_image_shape(key_inputs):
    im, lm, h, s = key_inputs
    assert fit_key(im.reshape(8, 24), lm, h, s) != fit_key(im, lm, h, s)


def _other_value(field: str, value):
    """A valid value of a FitSettings field other than ``value`` (the default's)."""
    if field == "order":
        return 1
    if value is None:  # n_beta, n_alpha: all components -> a count
        return 1
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 6  # max_iter 30 -> 36: what the near-profile fit of issue 27 needed
    return min(value * 1.5 + 0.1, 1.0) if field in ("shadow_ratio", "min_cos") else value + 0.5


SETTING_FIELDS = [f.name for f in dataclasses.fields(FitSettings)]


@pytest.mark.parametrize("field", SETTING_FIELDS)
def test_every_fit_setting_is_in_every_fit_key(field, small_model, key_inputs):
    """A setting that can change the fit (max_iter: a fit that stopped at 30 converges at 36)
    must change the key of a given image's, a synthetic image's and a disk image's fit, or a
    cached fit of other settings would be returned."""
    from shbmm.pipeline.disk import disk_lookup
    from shbmm.scene.render import RenderOptions

    base = FitSettings()
    other = dataclasses.replace(base, **{field: _other_value(field, getattr(base, field))})
    assert other != base
    im, lm, h, _ = key_inputs
    assert fit_key(im, lm, h, other) != fit_key(im, lm, h, base)
    code = {"render": "r", "fit": "f", "delight": "d", "features": "x"}
    recipe = fitcache.recipe(
        WorkItem(3, "frontal", "pie", (), ()),
        {"kind": "single", "illumination": "f05"},
        "f01",
        RenderOptions(),
        41,
    )
    assert fitcache.recipe_key(recipe, h, other, code) != fitcache.recipe_key(recipe, h, base, code)
    row = {
        "image_id": "a",
        "kind": "single",
        "illumination": "f05",
        "path": "/nowhere/a.png",
        "sha256": "0" * 64,
        "landmarks": np.zeros((len(small_model.mesh.landmark_names), 2)),
        "landmark_set": "shbmm",
        "height": 8,
        "width": 8,
        "gamma": 0.0,
    }
    item = WorkItem(0, "P00", "yaleb-folder", ("f05",), (row,))
    keys = [disk_lookup(item, small_model, s, None, code)[0] for s in (base, other)]
    assert keys[0] != keys[1]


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
        rows.append(
            base
            | {
                "image_id": f"pie_s{seed:03d}_{pose}_{name}",
                "illumination": name,
                "kind": "multi",
                "parents": tuple(parents),
                "weights": tuple(weights),
            }
        )
    return pd.concat([t, pd.DataFrame(rows)], ignore_index=True) if rows else t


def test_work_items_group_by_subject_and_pose_in_a_fixed_order():
    table = _table(
        [4, 1],
        ["side", "frontal"],
        ["f08", "f05"],
        multi=[(1, "side", "m00", ("f02", "f08"), (0.5, 0.5))],
    )
    shuffled = table.sample(frac=1.0, random_state=3).reset_index(drop=True)
    for t in (table, shuffled):
        items = work_items(t)
        assert [(it.seed, it.pose) for it in items] == [
            (1, "frontal"),
            (1, "side"),
            (4, "frontal"),
            (4, "side"),
        ]
        for it in items:
            assert it.rig == "pie"
            rows = t[(t["seed"] == it.seed) & (t["pose"] == it.pose)]
            # every row of the group, in the table's order
            assert [r["image_id"] for r in it.rows] == list(rows["image_id"])
        # the renders an item needs: its single lights and every multi-light image's parents
        by = {(it.seed, it.pose): it.singles for it in items}
        assert by[1, "side"] == ("f02", "f05", "f08")
        assert by[1, "frontal"] == by[4, "side"] == ("f05", "f08")
    assert sum(len(it.rows) for it in work_items(table)) == len(table) == 9


# ---------------------------------------------------------------- compute_features and the cache


@pytest.fixture(scope="module")
def tiny(small_model, tmp_path_factory):
    """Ambient, two flashes and a multi-light image of one subject, fitted twice (cold, warm)."""
    tmp = tmp_path_factory.mktemp("runner")
    model_path = small_model.save(tmp / "model.npz")
    table = _table(
        [3],
        ["frontal"],
        ["f01", "f05", "f08"],
        multi=[(3, "frontal", "m00", ("f05", "f08"), (0.6, 0.3))],
    )
    cache = tmp / "cache"
    cold = compute_features(table, model_path, cache=cache)
    warm = compute_features(table, model_path, cache=cache)
    return table, model_path, cache, cold, warm


def _same_features(a, b, *, seconds=True):
    assert a.image_ids == b.image_ids
    for name in ("beta", "alpha", "delit", "raw", "samples", "inliers", "anchors", "converged"):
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


def test_features_keys_are_each_images_fit_key(tiny):
    table, _, cache, cold, warm = tiny
    stems = {p.stem for p in cache.rglob("*.arrays")}
    assert len(set(cold.keys)) == len(table) and set(cold.keys) == stems
    assert warm.keys == cold.keys


def test_vertex_samples_inliers_and_anchors_are_the_fits(tiny, small_model):
    """The entry's per-vertex samples are the image at the fitted projection (NaN where not
    sampled), its inliers a subset of them, and its anchors the fitted eyes and mouth, within
    a pixel or two of the true landmarks."""
    from shbmm.data.synthetic import render_subject
    from shbmm.scene.rigs import get_rig

    *_, cold, _ = tiny
    seen = np.isfinite(cold.samples)
    assert seen.any(1).all() and not (cold.inliers & ~seen).any()
    assert (cold.inliers.sum(1) > 0.5 * seen.sum(1)).all()
    # under the ambient light nothing is in cast shadow: nearly every sample is an inlier
    amb = cold.image_ids.index("pie_s003_frontal_f01")
    r = render_subject(3, get_rig("pie"), "frontal", ["f01"], resolution=small_model.resolution)[0]
    names = small_model.mesh.landmark_names
    truth = r.landmarks[[names.index(n) for n in ("ps_r", "ps_l", "sto")]]
    assert np.abs(cold.anchors[amb] - truth).max() < 2.0, (cold.anchors[amb], truth)
    assert truth[0, 0] < truth[1, 0]  # the subject's right eye is on the image's left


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
    files = [p for p in sorted(cache.rglob("*")) if p.is_file()]
    entries = [p for p in files if p.parent.parent.name == "fits"]
    assert len(entries) == len(table)  # one entry per image, no temporary files
    assert all(p.suffix == ".arrays" and p.parent.name == p.stem[:2] for p in entries)
    assert {p.relative_to(cache).parts[0] for p in files} == {"fits", "locks"}
    assert all(p.suffix == ".lock" for p in files if p not in entries)


def test_entries_hold_ell_and_the_image_and_read_back_exactly(tiny, small_model):
    table, _, cache, cold, warm = tiny
    assert cold.ell.shape == (len(table), 9) and np.isfinite(cold.ell).all()
    np.testing.assert_array_equal(cold.ell, warm.ell)
    path = sorted(cache.rglob("*.arrays"))[0]
    arrays = load_checked_arrays(path)
    assert set(arrays) == {
        "beta",
        "alpha",
        "ell",
        "delit",
        "image",
        "samples",
        "inliers",
        "anchors",
        "converged",
        "reason",
        "seconds",
        "meta",
    }
    assert arrays["image"].shape == (128, 128) and arrays["ell"].dtype == np.float64
    assert json.loads(str(arrays["meta"])) == {"format": fitcache.ENTRY_FORMAT, "key": path.stem}


@pytest.mark.slow
def test_a_warm_run_renders_and_fits_nothing(tiny, monkeypatch):
    table, model_path, cache, cold, _ = tiny

    def never(*args, **kwargs):
        raise AssertionError("a warm run must not render or fit")

    monkeypatch.setattr(synthetic, "render_subject", never)
    monkeypatch.setattr(entries, "fit_images", never)
    monkeypatch.setattr(joblib, "Parallel", never)  # nor start a worker process
    done = []
    warm = compute_features(table, model_path, cache=cache, workers=2, progress=done.append)
    assert warm.cached.all() and done == [len(table)]
    _same_features(cold, warm)


def test_skipped_arrays_are_neither_read_nor_kept(tiny, monkeypatch, tmp_path):
    from shbmm._util import store as store_mod

    table, model_path, cache, cold, _ = tiny
    reads = []
    real = store_mod.load_checked_arrays
    monkeypatch.setattr(
        store_mod,
        "load_checked_arrays",
        lambda path, skip=(): reads.append(skip) or real(path, skip),
    )
    skip = frozenset({"samples", "inliers", "image"})
    warm = compute_features(table, model_path, cache=cache, skip=skip)
    assert reads and all(r == skip for r in reads) and warm.cached.all()
    assert warm.samples is None and warm.inliers is None and warm.raw is None
    for name in ("beta", "alpha", "ell", "delit", "anchors", "converged"):
        np.testing.assert_array_equal(getattr(warm, name), getattr(cold, name), err_msg=name)
    fresh = compute_features(table, model_path, cache=tmp_path / "c", skip=skip)  # computed
    assert not fresh.cached.any() and fresh.samples is None and fresh.raw is None
    np.testing.assert_array_equal(fresh.beta, cold.beta)


def test_only_the_missing_images_are_rendered(tiny, tmp_path, monkeypatch):
    table, model_path, cache, cold, _ = tiny
    copy = tmp_path / "cache"
    shutil.copytree(cache, copy)
    keys = _keys(table, model_path)
    m00 = list(table["image_id"]).index("pie_s003_frontal_m00")
    (copy / "fits" / keys[m00][:2] / f"{keys[m00]}.arrays").unlink()
    rendered = []
    real = synthetic.render_subject

    def spy(seed, rig, pose, names, **kwargs):
        rendered.append(list(names))
        return real(seed, rig, pose, names, **kwargs)

    monkeypatch.setattr(synthetic, "render_subject", spy)
    again = compute_features(table, model_path, cache=copy)
    assert rendered == [["f01", "f05", "f08"]]  # the multi-light image's parents and ambient
    assert again.cached.tolist() == [i != m00 for i in range(len(table))]
    _same_features(cold, again, seconds=False)


def _keys(table, model_path, settings=None, options=None):
    """The recipe keys of the table's rows, as the runner computes them."""
    from shbmm.model import load_model
    from shbmm.scene.render import RenderOptions

    model = load_model(model_path)
    settings, options = settings or FitSettings(), options or RenderOptions()
    code = fitcache.code_versions()
    by_id = {}
    for it in work_items(table):
        for r in it.rows:
            recipe = fitcache.recipe(it, r, "f01", options, model.resolution)
            by_id[r["image_id"]] = fitcache.recipe_key(recipe, model.hash, settings, code)
    return [by_id[i] for i in table["image_id"]]


# ---------------------------------------------------------------- keys: recipe and code


def test_recipe_keys_change_with_every_part_of_the_recipe():
    from shbmm.scene.render import RenderOptions

    item = WorkItem(3, "frontal", "pie", (), ())
    single = {"kind": "single", "illumination": "f05"}
    multi = {"kind": "multi", "parents": ("f05", "f08"), "weights": (0.6, 0.4)}
    code = {"render": "r", "fit": "f", "delight": "d", "features": "x"}

    def key(it=item, row=single, opts=None, res=41, h="a" * 64, s=None, c=code):
        recipe = fitcache.recipe(it, row, "f01", opts or RenderOptions(), res)
        return fitcache.recipe_key(recipe, h, s or FitSettings(), c)

    base = key()
    assert key() == base and len(base) == 64
    variants = [
        key(it=dataclasses.replace(item, seed=4)),
        key(it=dataclasses.replace(item, pose="side")),
        key(it=dataclasses.replace(item, rig="yaleb")),
        key(row=single | {"illumination": "f08"}),
        key(opts=RenderOptions(cast_shadows=False)),
        key(opts=RenderOptions(gain=1.5)),
        key(res=42),
        key(h="b" * 64),
        key(s=FitSettings(max_iter=7)),
        key(row=multi),
        key(row=multi | {"weights": (0.6, 0.4000001)}),
        key(row=multi | {"parents": ("f05", "f09")}),
        *(key(c=code | {stage: "changed"}) for stage in code),
    ]
    assert len({base, *variants}) == len(variants) + 1


def test_fit_key_includes_the_code_version(key_inputs):
    code = fitcache.code_versions()
    assert fit_key(*key_inputs) == fit_key(*key_inputs, code=code)
    for stage in ("fit", "delight", "features"):
        assert fit_key(*key_inputs, code=code | {stage: "x"}) != fit_key(*key_inputs)


def test_code_stages_cover_the_modules_that_make_an_entry():
    from shbmm._util.provenance import source_files

    names = {
        stage: {
            p.relative_to(p.parents[1]).as_posix() if p.parent.name != "shbmm" else p.name
            for p in source_files(*mods)
        }
        for stage, mods in fitcache.CODE.items()
    }
    assert {
        "scene/render.py",
        "scene/faces.py",
        "scene/rigs.py",
        "geometry/raster.py",
        "geometry/occlusion.py",
        "data/synthetic.py",
        "data/multilight.py",
        "_util/rng.py",
    } <= names["render"]
    assert {
        "fitting/fit.py",
        "fitting/solver.py",
        "fitting/batch.py",
        "fitting/pose.py",
        "fitting/sampling.py",
        "model.py",
        "geometry/sh.py",
    } <= names["fit"]
    assert "fitting/lighting.py" in names["delight"]
    assert {"pipeline/entries.py", "fitting/anchors.py"} <= names["features"]
    every = set().union(*names.values())
    assert not {n for n in every if n.startswith(("recognize/", "diagnostics/", "cli/"))}
    versions = fitcache.code_versions()
    assert set(versions) == {"render", "fit", "delight", "features"}
    assert len(set(versions.values())) == 4


@pytest.mark.slow
def test_code_version_follows_imports_to_any_depth(tmp_path):
    from shbmm._util.provenance import PACKAGE_ROOT, code_version

    root = tmp_path / "shbmm"
    shutil.copytree(PACKAGE_ROOT, root, ignore=shutil.ignore_patterns("__pycache__"))
    fit = ("shbmm.fitting.fit",)
    before = code_version(*fit, root=root)
    assert before == code_version(*fit)  # the copy is the same code
    (root / "diagnostics" / "bench.py").write_text("# not used by a fit\n", encoding="utf-8")
    assert code_version(*fit, root=root) == before
    solver = root / "fitting" / "solver.py"  # imported by fit.py
    text = solver.read_text(encoding="utf-8")
    assert '    """The paper\'s alternation for β and ℓ' in text
    edited = "# a comment\n" + text.replace(  # a comment, a docstring, the layout
        '    """The paper\'s alternation for β and ℓ', '    """Another docstring.\n\n    '
    ).replace(
        "    s = settings or FitSettings()\n", "    s = (settings\n         or FitSettings())\n"
    )
    solver.write_text(edited, encoding="utf-8")
    code_version.cache_clear()
    assert code_version(*fit, root=root) == before  # the same code
    solver.write_text(text + "\nX = 1\n", encoding="utf-8")
    code_version.cache_clear()
    assert code_version(*fit, root=root) != before
    one = ("shbmm.pipeline.entries:fill_entries",)
    v = code_version(*one, root=root)
    path = root / "pipeline" / "entries.py"
    text = path.read_text(encoding="utf-8")
    path.write_text(
        text.replace("def fit_entries(", "def fit_entries(  # other code\n") + "\nY = 2\n", "utf-8"
    )
    code_version.cache_clear()
    assert code_version(*one, root=root) == v  # only that function's code counts
    path.write_text(
        text.replace(
            '    """The cache entries (without ``meta``) of fitted images',
            '    """Another docstring',
        ),
        "utf-8",
    )
    code_version.cache_clear()
    assert code_version(*one, root=root) == v  # not its docstring
    changed = text.replace('"fit: non-finite beta, alpha or ell"', '"fit: not finite"')
    assert changed != text
    path.write_text(changed, "utf-8")
    code_version.cache_clear()
    assert code_version(*one, root=root) != v


def test_a_new_code_version_refits_every_entry(tiny, tmp_path, monkeypatch):
    table, model_path, cache, cold, _ = tiny
    cache = shutil.copytree(cache, tmp_path / "cache")
    real = fitcache.code_versions()
    monkeypatch.setattr(fitcache, "code_versions", lambda: real | {"fit": "0" * 64})
    again = compute_features(table, model_path, cache=cache)
    assert not again.cached.any()
    _same_features(cold, again, seconds=False)
    assert compute_features(table, model_path, cache=cache).cached.all()
    monkeypatch.undo()
    assert compute_features(table, model_path, cache=cache).cached.all()  # the old entries


# ---------------------------------------------------------------- damaged entries


def _truncate(p):
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _empty(p):
    p.write_bytes(b"")


def _garbage(p):
    p.write_bytes(b"not a zip file, not an npy file either" * 10)


def _flip(position):
    def damage(p):
        data = bytearray(p.read_bytes())
        data[int(position * (len(data) - 1))] ^= 0xFF
        p.write_bytes(bytes(data))

    return damage


def _resave(change):
    """Rewrite an entry with a valid checksum after ``change(arrays)``: only the content checks
    can see what is wrong."""

    def damage(p):
        arrays = load_checked_arrays(p)
        change(arrays)
        p.unlink()
        save_checked_arrays(p, arrays)

    return damage


def _npz_copy(p):  # the same arrays, as a valid .npz (the layout of ENTRY_FORMAT 2)
    arrays = load_checked_arrays(p)
    with open(p, "wb") as fh:
        np.savez(fh, **arrays)


DAMAGE = {
    "truncated": (_truncate, "<file>: not a readable array file"),
    "empty": (_empty, "<file>: not a readable array file (ValueError: no shbmm array-file"),
    "garbage": (_garbage, "<file>: not a readable array file"),
    "flipped-byte": (_flip(0.5), ""),
    "npz": (_npz_copy, "<file>: not a readable array file (ValueError: no shbmm array-file"),
    "nan-beta": (
        _resave(lambda a: a["beta"].__setitem__(0, np.nan)),
        "beta: contains NaN or infinite values",
    ),
    "inf-delit": (
        _resave(lambda a: a["delit"].__setitem__(0, np.inf)),
        "delit: contains infinite values",
    ),
    "missing-key": (_resave(lambda a: a.pop("beta")), "<file>: expected the keys"),
    "short-beta": (
        _resave(lambda a: a.__setitem__("beta", a["beta"][:3])),
        "beta: expected shape (11,), got (3,)",
    ),
    "float64-delit": (
        _resave(lambda a: a.__setitem__("delit", a["delit"].astype(float))),
        "delit: expected dtype float32, got float64",
    ),
    "small-image": (
        _resave(lambda a: a.__setitem__("image", a["image"][:64])),
        "image: expected shape (128, 128), got (64, 128)",
    ),
    "negative-time": (
        _resave(lambda a: a.__setitem__("seconds", np.float64(-1))),
        "seconds: expected a time >= 0",
    ),
    "other-key": (
        _resave(lambda a: a.__setitem__("meta", np.array('{"format": 3, "key": "0"}'))),
        f"meta: expected format {fitcache.ENTRY_FORMAT} and this file's key",
    ),
    "inf-anchor": (
        _resave(lambda a: a["anchors"].__setitem__((0, 0), np.inf)),
        "anchors: contains infinite values",
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("damage", list(DAMAGE))
def test_damaged_cache_entry_is_reported_once_removed_and_refitted(damage, tiny, tmp_path, caplog):
    table, model_path, cache, cold, _ = tiny
    copy = tmp_path / "cache"
    shutil.copytree(cache, copy)
    key = _keys(table, model_path)[1]
    victim = copy / "fits" / key[:2] / f"{key}.arrays"
    harm, message = DAMAGE[damage]
    harm(victim)
    with caplog.at_level(logging.WARNING, logger="shbmm.cache"):
        again = compute_features(table, model_path, cache=copy)
    gc.collect()  # a file handle left open by the read would show up here, in this test
    assert again.cached.sum() == len(table) - 1  # only the damaged one is refitted
    _same_features(cold, again, seconds=False)
    assert len(again.repaired) == 1 and str(victim) in again.repaired[0]
    assert message in again.repaired[0]
    lines = [r.getMessage() for r in caplog.records if r.name == "shbmm.cache"]
    assert len(lines) == 1 and "\n" not in lines[0]
    assert lines[0] == f"shbmm: cache: {again.repaired[0]}; removed and refitted"
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="shbmm.cache"):
        third = compute_features(table, model_path, cache=copy)  # stored again, good
    assert third.cached.all() and not third.repaired and not caplog.records
    load_checked_arrays(victim)


@pytest.mark.slow
@pytest.mark.parametrize("position", [0.0, 0.02, 0.2, 0.4, 0.6, 0.8, 0.97, 0.99, 1.0])
def test_any_flipped_byte_is_caught_or_harmless(position, tiny, tmp_path):
    table, model_path, cache, cold, _ = tiny
    copy = tmp_path / "cache"
    shutil.copytree(cache, copy)
    for victim in sorted(copy.rglob("*.arrays")):
        _flip(position)(victim)
    again = compute_features(table, model_path, cache=copy)
    gc.collect()
    _same_features(cold, again, seconds=False)  # refitted, or read from a byte no data uses
    assert len(again.repaired) == (~again.cached).sum()


def test_old_temporary_files_are_removed_young_ones_kept(tiny, tmp_path):
    table, model_path, cache, _, _ = tiny
    copy = tmp_path / "cache"
    shutil.copytree(cache, copy)
    shard = sorted(copy.rglob("*.arrays"))[0].parent
    old, young = shard / ".x.npz.k1l2.tmp", shard / ".y.npz.m3n4.tmp"
    for p in (old, young):
        p.write_bytes(b"half an entry")
    hours_ago = time.time() - 2 * 3600
    os.utime(old, (hours_ago, hours_ago))
    compute_features(table, model_path, cache=copy)
    assert not old.exists() and young.exists()


def test_without_a_cache_nothing_is_read_or_written(tiny, tmp_path, monkeypatch):
    table, model_path, _, cold, _ = tiny
    monkeypatch.chdir(tmp_path)
    fresh = compute_features(table, model_path, cache=None)
    assert not fresh.cached.any() and not list(tmp_path.iterdir())
    _same_features(cold, fresh, seconds=False)


# ---------------------------------------------------------------- whole runs: output, kill, races

#: The tiny protocol and experiment (conftest) under their own name, three recognizers.
RUN_PROTOCOL = tiny_protocol(name="tinyrun")
RUN_RECOGNIZERS = ["beta-nn/cosine", "delit-nn/correlation", "raw-pixels/correlation"]

_MAIN = "import sys; from shbmm.cli import main; sys.exit(main(sys.argv[1:]))"


def _run_files(folder, workers=1):
    (folder / "tinyrun.toml").write_text(RUN_PROTOCOL)
    path = folder / "exp.toml"
    path.write_text(
        tiny_experiment(
            name="tinyrun",
            protocol="tinyrun.toml",
            recognizers=RUN_RECOGNIZERS,
            paper=None,
            workers=workers,
        )
    )
    return path


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """A tiny experiment (30 images) run once from an empty cache, in this process."""
    from shbmm.experiment.config import load_experiment
    from shbmm.studies.runs import run_experiment

    tmp = tmp_path_factory.mktemp("runs")
    exp_path = _run_files(tmp)
    cache = tmp / "cache"
    res = run_experiment(load_experiment(exp_path), tmp / "out", cache=cache)
    return exp_path, cache, res


def _cache_with_model(reference, folder):
    """An empty fit cache holding the reference's model (so a run goes straight to the fits)."""
    shutil.copytree(reference[1] / "models", folder / "models")
    return folder


def _cli_run(exp_path, out, cache, workers=None):
    import subprocess
    import sys
    from pathlib import Path

    root = str(Path(runner.__file__).resolve().parents[2])
    env = os.environ | {"PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    args = ["run", str(exp_path), "--out", str(out), "--cache", str(cache)]
    args += ["--workers", str(workers)] if workers else []
    return subprocess.Popen(
        [sys.executable, "-c", _MAIN, *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def test_run_reports_repairs_in_provenance_and_gives_the_same_cells(reference, tmp_path, caplog):
    from shbmm.experiment.config import load_experiment
    from shbmm.studies.runs import run_experiment

    exp_path, cache, ref = reference
    copy = tmp_path / "cache"
    shutil.copytree(cache, copy)
    model_file = next((copy / "models").glob("*.npz"))
    _truncate(model_file)
    _flip(0.5)(sorted((copy / "fits").rglob("*.arrays"))[3])
    with caplog.at_level(logging.WARNING, logger="shbmm.cache"):
        res = run_experiment(load_experiment(exp_path), tmp_path / "out", cache=copy)
    assert res["provenance"]["cache_repaired"] == 2 == len(caplog.records)
    assert res["provenance"]["fits_cached"] == res["provenance"]["images"] - 1
    assert run_cells(res) == run_cells(ref)
    assert set(res["provenance"]["code_sha256"]) == {"render", "fit", "delight", "features"}
    assert ref["provenance"]["cache_repaired"] == 0


def test_results_json_is_written_last_and_an_old_one_removed_first(
    reference, tmp_path, monkeypatch
):
    import shbmm.reporting.report as report
    from shbmm.experiment.config import load_experiment
    from shbmm.studies.runs import run_experiment

    exp_path, cache, ref = reference
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.json").write_text('{"from": "an earlier run"}')

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(report, "write_tables", broken)
    with pytest.raises(OSError, match="disk full"):
        run_experiment(load_experiment(exp_path), out, cache=cache)
    assert not (out / "results.json").exists()  # the folder does not look finished
    monkeypatch.undo()
    res = run_experiment(load_experiment(exp_path), out, cache=cache)
    files = sorted(out.iterdir(), key=lambda p: p.stat().st_mtime_ns)
    assert files[-1].name == "results.json" and run_cells(res) == run_cells(ref)
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.parametrize("which", ["out", "out-below-a-file", "cache"])
def test_out_or_cache_that_is_a_file_fails_before_any_work(which, tmp_path, monkeypatch, capsys):
    from shbmm.cli import main

    def never(*args, **kwargs):
        raise AssertionError("nothing may be built, rendered or fitted")

    for module, name in (
        (models, "cached_model_path"),
        (synthetic, "render_subject"),
        (entries, "fit_images"),
        (engine, "image_table"),
    ):
        monkeypatch.setattr(module, name, never)
    exp_path = _run_files(tmp_path)
    a_file = tmp_path / "taken.txt"
    a_file.write_text("keep me")
    out, cache = tmp_path / "out", tmp_path / "cache"
    if which == "out":
        out = a_file
    elif which == "out-below-a-file":
        out = a_file / "sub"
    else:
        cache = a_file
    key = "--cache" if which == "cache" else "--out"
    assert main(["run", str(exp_path), "--out", str(out), "--cache", str(cache)]) == 2
    err = capsys.readouterr().err
    why = "cannot be created" if which == "out-below-a-file" else "is an existing file"
    assert err.startswith(f"shbmm run: error: {key}: {out if key == '--out' else cache} {why}")
    assert err.count("\n") == 1
    assert a_file.read_text() == "keep me" and not (tmp_path / "out").exists()


def test_kill_9_during_fitting_then_resume_gives_the_same_numbers(reference, tmp_path):
    import signal

    from shbmm.experiment.config import load_experiment
    from shbmm.studies.runs import run_experiment

    exp_path, _, ref = reference
    n = ref["provenance"]["images"]
    cache = _cache_with_model(reference, tmp_path / "cache")
    out = tmp_path / "out"
    proc = _cli_run(exp_path, out, cache)
    deadline = time.monotonic() + 120
    while not list((cache / "fits").rglob("*.arrays")):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    entries = sorted((cache / "fits").rglob("*.arrays"))
    assert 0 < len(entries) < n, "killed too late to test a resume"
    assert not (out / "results.json").exists()
    for e in entries:  # every entry there is whole: atomic writes
        load_checked_arrays(e)
    res = run_experiment(load_experiment(exp_path), out, cache=cache)
    assert res["provenance"]["fits_cached"] == len(entries)
    assert res["provenance"]["cache_repaired"] == 0
    assert run_cells(res) == run_cells(ref)
    leftovers = [p for p in (*cache.rglob("*"), *out.rglob("*")) if p.name.endswith(".tmp")]
    assert leftovers == []  # a killed writer's temporary file went when its entry was written


@pytest.mark.slow
def test_two_concurrent_runs_on_one_cache_compute_each_fit_once(reference, tmp_path):
    exp_path, _, ref = reference
    n = ref["provenance"]["images"]
    cache = _cache_with_model(reference, tmp_path / "cache")
    procs = [_cli_run(exp_path, tmp_path / f"out{k}", cache, workers=2) for k in (0, 1)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err.decode()
    docs = [json.loads((tmp_path / f"out{k}" / "results.json").read_text()) for k in (0, 1)]
    assert run_cells(docs[0]) == run_cells(docs[1]) == run_cells(ref)
    fitted = [n - d["provenance"]["fits_cached"] for d in docs]
    assert sum(fitted) == n, fitted  # the lock: no fit was computed by both runs
    assert len(list((cache / "fits").rglob("*.arrays"))) == n


def test_a_rerun_with_one_recognizer_changed_computes_only_its_distances(
    reference, tmp_path, monkeypatch
):
    from shbmm.experiment.config import load_experiment
    from shbmm.pipeline import recognition as results
    from shbmm.studies.runs import run_experiment

    exp_path, cache, ref = reference
    copy = tmp_path / "cache"
    shutil.copytree(cache, copy)
    before = set((copy / "distances").rglob("*.arrays"))
    assert len(before) == 3  # one entry per recognizer (its distances over all splits)
    changed = tmp_path / "exp.toml"
    (tmp_path / "tinyrun.toml").write_text(RUN_PROTOCOL)
    changed.write_text(exp_path.read_text().replace('"beta-nn/cosine"', '"beta-nn/euclidean"'))
    calls = []
    real = results.cached_distances

    def spy(compute, key, shape, cache):
        out = real(compute, key, shape, cache)
        calls.append(out[2])  # read from the cache?
        return out

    monkeypatch.setattr(results, "cached_distances", spy)
    res = run_experiment(load_experiment(changed), tmp_path / "out", cache=copy)
    assert sorted(calls) == [False, True, True]  # the changed recognizer's distances only
    assert len(set((copy / "distances").rglob("*.arrays")) - before) == 1
    assert res["provenance"]["fits_cached"] == res["provenance"]["images"]
    for name in ("delit-nn/correlation", "raw-pixels/correlation"):
        assert run_cells({"recognizers": {name: res["recognizers"][name]}}) == run_cells(
            {"recognizers": {name: ref["recognizers"][name]}}
        )
    fresh = run_experiment(load_experiment(changed), tmp_path / "fresh", cache=tmp_path / "c2")
    assert run_cells(fresh) == run_cells(res)  # the cache changes no number


def test_distances_of_other_fits_are_not_read_from_the_cache(reference, tmp_path, monkeypatch):
    """Other images (here: rendered without sensor noise) of the same table in the same cache
    get their own distances: the distance key holds every image's fit key."""
    from shbmm.experiment.config import load_experiment
    from shbmm.pipeline import recognition as results
    from shbmm.studies.runs import run_experiment

    exp_path, cache, _ = reference
    copy = tmp_path / "cache"
    shutil.copytree(cache, copy)
    (tmp_path / "tinyrun.toml").write_text(RUN_PROTOCOL)
    other = tmp_path / "exp.toml"
    other.write_text(exp_path.read_text() + "[render]\nnoise = false\n")
    calls = []
    real = results.cached_distances

    def spy(compute, key, shape, cache):
        out = real(compute, key, shape, cache)
        calls.append(out[2])
        return out

    monkeypatch.setattr(results, "cached_distances", spy)
    res = run_experiment(load_experiment(other), tmp_path / "out", cache=copy)
    assert calls == [False, False, False] and res["provenance"]["fits_cached"] == 0


def test_every_run_keeps_its_stage_times_and_bench_run_prints_them(reference, tmp_path, capsys):
    from shbmm.cli import main

    exp_path, cache, ref = reference
    stages = ref["provenance"]["stages"]
    assert list(stages["wall_s"]) == [
        "model",
        "cache reads",
        "render",
        "fit",
        "de-light",
        "store",
        "features",
        "distances",
        "metrics",
        "report",
    ]
    assert stages["counts"]["fit"] == ref["provenance"]["images"] == stages["counts"]["store"]
    parallel = sum(stages["wall_s"][k] for k in ("render", "fit", "de-light", "store"))
    assert parallel == pytest.approx(stages["parallel_wall_s"])
    timed = sum(stages["wall_s"].values())
    assert timed <= ref["provenance"]["seconds"]["total"] + 1e-6
    copy = tmp_path / "cache"
    shutil.copytree(cache, copy)
    assert main(["bench", "run", str(exp_path), "--cache", str(copy), "--repeats", "2"]) == 0
    out = capsys.readouterr().out
    assert "tinyrun: 3 subjects, 30 images" in out and "median of 2 run(s)" in out
    lines = [ln for ln in out.splitlines() if ln.startswith("| ")]
    assert lines[0].startswith("| stage | seconds | share |")
    rows = {ln.split(" | ")[0][2:]: ln for ln in lines[2:]}
    assert "entries/s" in rows["cache reads"] and "100 %" in rows["total"]
    assert "render" not in rows  # warm: nothing rendered or fitted
    assert main(["bench", "run", str(exp_path), "--cache", str(copy), "--subjects", "4"]) == 0
    assert "tinyrun: 4 subjects, 40 images" in capsys.readouterr().out
    assert main(["bench", "run"]) == 2
    assert capsys.readouterr().err.strip() == (
        "shbmm bench: error: bench run: expected an EXPERIMENT file (e.g. eval/table1.toml)"
    )


def test_memory_mapped_features_and_probe_chunks_give_the_same_numbers(tiny, monkeypatch):
    from shbmm.pipeline import recognition as results

    table, model_path, cache, cold, _ = tiny
    monkeypatch.setattr(featuretable, "MEMMAP_BYTES", 0)  # every run's matrices as maps
    mapped = compute_features(table, model_path, cache=cache)
    assert isinstance(mapped.delit, np.memmap) and isinstance(mapped.raw, np.memmap)
    assert not isinstance(mapped.beta, np.memmap)
    _same_features(cold, mapped)
    x = mapped.delit
    gallery = np.arange(0, len(x), 3)
    monkeypatch.setattr(results, "PROBE_CHUNK", 4)  # many chunks, a short last one
    subj = pd.Series(np.arange(len(x)) % 5, index=mapped.image_ids)
    ids = mapped.image_ids
    jobs = [
        (
            SimpleNamespace(gallery=pd.DataFrame({"image_id": [ids[g] for g in gallery]})),
            pd.DataFrame({"image_id": ids}),
        )
    ]
    shared = results._shared_distances(
        "delit-nn/correlation", "correlation", {}, x, jobs, mapped.index(), subj, ([], None)
    )
    from shbmm.recognize.features import pairwise_distances

    whole = pairwise_distances(np.asarray(x), np.asarray(x)[gallery], metric="correlation")
    np.testing.assert_allclose(shared.dist, whole, rtol=0, atol=1e-6)
    assert np.isnan(shared.dist).sum() == np.isnan(whole).sum()


def test_probe_chunks_of_wide_features_are_bounded_in_bytes(tiny, monkeypatch):
    """A chunk holds at most PROBE_CHUNK_BYTES of probe features (the NaN-aware metrics'
    temporaries are a few chunk-sized arrays), or as many rows as the gallery has; the
    distances depend on it only by the rounding of float32 products."""
    from shbmm.pipeline import recognition as results
    from shbmm.recognize.neighbors import NearestNeighborRecognizer

    cold = tiny[3]
    x, ids = cold.raw, cold.image_ids
    gallery = np.arange(0, len(x), 4)
    subj = pd.Series(np.arange(len(x)) % 5, index=ids)
    jobs = [
        (
            SimpleNamespace(gallery=pd.DataFrame({"image_id": [ids[g] for g in gallery]})),
            pd.DataFrame({"image_id": ids}),
        )
    ]
    sizes, real = [], NearestNeighborRecognizer.decision_distances
    monkeypatch.setattr(
        NearestNeighborRecognizer,
        "decision_distances",
        lambda self, X: sizes.append(len(X)) or real(self, X),
    )
    run = lambda: (  # noqa: E731
        results._shared_distances(
            "raw-pixels/correlation",
            "correlation",
            {},
            x,
            jobs,
            cold.index(),
            subj,
            ([], None),
        ).dist
    )
    whole = run()
    assert sizes == [len(x)]  # a few rows: one chunk
    sizes.clear()
    monkeypatch.setattr(results, "PROBE_CHUNK_BYTES", 3 * x.shape[1] * x.itemsize + 1)
    np.testing.assert_allclose(run(), whole, rtol=0, atol=1e-5)  # float32 products' rounding
    assert sizes == [3] * (len(x) // 3) + ([len(x) % 3] if len(x) % 3 else [])
    sizes.clear()
    assert len(x) > 3  # every image in the gallery: more rows than the bytes allow, and so
    jobs[0][0].gallery = pd.DataFrame({"image_id": list(ids)})  # one chunk of them all
    run()
    assert sizes == [len(x)]


@pytest.mark.parametrize("workers", [1, 2])
def test_the_figure_worker_starts_with_the_run_only_beside_other_workers(
    tiny_run, tmp_path, monkeypatch, workers
):
    from conftest import write_tiny

    from shbmm.experiment.config import load_experiment
    from shbmm.reporting import report
    from shbmm.studies.runs import run_experiment

    calls, real = [], report.write_tables
    monkeypatch.setattr(report, "start_figure_worker", lambda: calls.append("start"))
    monkeypatch.setattr(
        report, "write_tables", lambda *a, **kw: calls.append(kw["workers"]) or real(*a, **kw)
    )
    exp = load_experiment(write_tiny(tmp_path))
    run_experiment(exp, tmp_path / "run", cache=tiny_run[2], workers=workers)
    # started before the run's work; one process asked for: the figures drawn in it alone
    assert calls == (["start", None] if workers > 1 else [1])
