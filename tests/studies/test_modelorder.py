"""The model-order sweep and ``[model] auto``: a tiny sweep (12-exemplar model, 41-column mesh,
6 held-out subjects in one pose) checked against what must hold (order 0 cannot shade a
directional light; the parameter count of the arrays; the choice recomputed from the table;
the choice blind to the test probes), and every refusal."""

from __future__ import annotations

import hashlib
import json
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from shbmm.experiment.config import load_experiment
from shbmm.studies.modelorder import (
    auto_axes,
    choose,
    load_model_sweep,
    parameters,
    resolve_auto,
    scene_pinned,
    sweep_table,
)

HELDOUT = """
name = "heldout"
dataset = "synthetic-pie"
[subjects]
first = {first}
count = 6
[images]
poses = ["frontal"]
illuminations = ["f01", "f03", "f05", "f08", "f11", "f13"]
[gallery]
illumination = "f08"
[probes]
[cells]
rows = ["pose"]
cols = ["pose"]
"""

SWEEP = """
name = "sweep"
protocol = "heldout.toml"
recognizers = ["beta-nn/cosine", "delit-nn/correlation"]
[model]
exemplars = 12
resolution = 41
[report]
bootstrap = 50
[run]
workers = 1
[sweep]
order = [0, 2]
n_beta = [3, 11]
"""

TEST = """
name = "test"
dataset = "synthetic-pie"
[subjects]
count = {count}
[images]
poses = ["frontal"]
illuminations = {lights}
[gallery]
illumination = "f08"
[probes]
[cells]
rows = ["pose"]
cols = ["pose"]
"""

EXP = """
name = "exp"
protocol = "{protocol}"
recognizers = ["beta-nn/cosine"]
[model]
auto = {{ sweep = "sweep.toml", tolerance = 0.05, recognizer = "delit-nn/correlation" }}
[report]
bootstrap = 50
[run]
workers = 1
"""


def _files(folder, *, first=50, sweep=SWEEP):
    (folder / "heldout.toml").write_text(HELDOUT.format(first=first))
    (folder / "sweep.toml").write_text(sweep)
    (folder / "test.toml").write_text(TEST.format(count=3, lights='["f01", "f05", "f08"]'))
    (folder / "other.toml").write_text(TEST.format(count=4, lights='["f08", "f11", "f13"]'))
    (folder / "exp.toml").write_text(EXP.format(protocol="test.toml"))
    (folder / "exp_other.toml").write_text(EXP.format(protocol="other.toml"))
    return folder


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """The tiny sweep's files, its table and the cache holding its fits."""
    folder = _files(tmp_path_factory.mktemp("order"))
    cache = folder / "cache"
    return folder, sweep_table(load_model_sweep(folder / "sweep.toml"), cache=cache), cache


def test_settings_vary_one_axis_around_the_base():
    from shbmm.fitting.settings import FitSettings

    with tempfile.TemporaryDirectory() as tmp:
        sweep = load_model_sweep(_files(Path(tmp)) / "sweep.toml")
    got = [
        (s.axis, s.value, s.model.get("order", 2), s.fit.order, s.fit.n_beta, s.default)
        for s in sweep.settings
    ]
    # order sets the model's basis and the fit; n_beta = the model's 11 is the full model
    assert got == [
        ("order", 0, 0, 0, None, False),
        ("order", 2, 2, 2, None, True),
        ("n_beta", 3, 2, 2, 3, False),
        ("n_beta", 11, 2, 2, None, True),
    ]
    assert sweep.settings[1].key == sweep.settings[3].key  # the base, measured once
    assert sweep.settings[2].fit == FitSettings(n_beta=3)


def test_order_zero_cannot_shade_a_directional_light(swept):
    """Order 0 is albedo times a constant: the side flashes' shading is left for beta (or the
    de-lit texture) to absorb, so on probes under directional lights every recognizer does
    worse than with the order-2 model."""
    _, table, _ = swept
    t = table[table["axis"] == "order"].set_index(["recognizer", "value"])
    for name in ("beta-nn/cosine", "delit-nn/correlation"):
        assert t.loc[(name, 0), "accuracy"] < t.loc[(name, 2), "accuracy"]
    assert (table["n_probes"] == 30).all()  # 6 subjects x 5 probes (the gallery image is not)


def test_parameters_count_the_arrays_the_fit_uses(swept):
    from shbmm.model import cached_model

    _, table, cache = swept
    model = cached_model(cache, n_exemplars=12, resolution=41)
    for k in (3, 11):
        # every array of the model, the SH basis cut to k columns
        used = (
            model.mean_shape.size
            + model.shape_basis.size
            + model.shape_sigma.size
            + model.mean_shb.size
            + model.shb_basis[:, :k].size
            + k
        )
        row = table[(table["axis"] == "n_beta") & (table["value"] == k)].iloc[0]
        assert row["parameters"] == used
    order0 = cached_model(cache, n_exemplars=12, resolution=41, order=0)
    full = order0.mean_shape.size + order0.shape_basis.size + 11 + order0.mean_shb.size
    full += order0.shb_basis.size + 11
    assert table[(table["axis"] == "order") & (table["value"] == 0)]["parameters"].iloc[0] == full
    assert order0.mean_shb.shape[1] == 1 and model.mean_shb.shape[1] == 9


def _recomputed(table, recognizer, tol):
    """The smallest setting within ``tol`` of the best, from the table's rows by hand."""
    rows = {}
    for _, r in table[table["recognizer"] == recognizer].iterrows():
        rows[r["setting"]] = (r["parameters"], r["accuracy"])
    best = max(a for _, a in rows.values())
    return min((p, -a, s) for s, (p, a) in rows.items() if a >= best - tol - 1e-12)[2]


@pytest.mark.parametrize("tol", [0.0, 0.05, 0.2, 1.0])
def test_the_choice_is_the_smallest_within_tolerance(swept, tol):
    _, table, _ = swept
    for name in ("beta-nn/cosine", "delit-nn/correlation"):
        c = choose(table, recognizer=name, tolerance=tol)
        assert c["setting"] == _recomputed(table, name, tol)
        best = table[table["recognizer"] == name]["accuracy"].max()
        assert c["margin"] == pytest.approx(best - c["accuracy"]) and c["margin"] <= tol + 1e-12
    # at tolerance 1 anything goes: the fewest parameters overall (order 0)
    if tol == 1.0:
        assert c["setting"].startswith("order 0")


def test_a_second_sweep_fits_nothing(swept):
    from shbmm.experiment.splitting import image_table
    from shbmm.model import cached_model_path
    from shbmm.pipeline.runner import compute_features

    folder, _, cache = swept
    sweep = load_model_sweep(folder / "sweep.toml")
    table = image_table(sweep.experiment.protocol)
    for s in sweep.settings:
        path = cached_model_path(cache, **s.model)
        feats = compute_features(table, path, settings=s.fit, cache=cache)
        assert feats.cached.all()


def test_auto_chooses_on_held_out_subjects_and_says_so(swept, tmp_path):
    import jsonschema

    from shbmm.experiment.schema import results_schema
    from shbmm.studies.runs import run_experiment

    folder, table, cache = swept
    res = run_experiment(load_experiment(folder / "exp.toml"), tmp_path / "run", cache=cache)
    choice = res["provenance"]["model_choice"]
    want = choose(table, recognizer="delit-nn/correlation", tolerance=0.05)
    assert {k: choice[k] for k in want} == json.loads(json.dumps(want))
    assert choice["held_out_subjects"] == list(range(50, 56))
    assert choice["margin"] <= 0.05
    jsonschema.validate(res, results_schema())
    md = (tmp_path / "run" / "exp.md").read_text()
    assert "Model chosen by `[model] auto`" in md and choice["setting"] in md
    # the run used the chosen model: its hash is the chosen setting's model
    from shbmm.model import model_provenance

    sweep = load_model_sweep(folder / "sweep.toml")
    s = next(s for s in sweep.settings if (s.axis, s.value) == (choice["axis"], choice["value"]))
    blob = json.dumps(model_provenance(**s.model), sort_keys=True).encode()
    assert res["provenance"]["model_sha256"] == hashlib.sha256(blob).hexdigest()


def test_the_choice_cannot_see_the_test_probes(swept):
    """Two experiments whose test protocols have other subjects and other probes choose the
    same model with the same margin: only the sweep's held-out subjects are read."""
    folder, _, cache = swept
    a_exp, a = resolve_auto(load_experiment(folder / "exp.toml"), cache=cache)
    b_exp, b = resolve_auto(load_experiment(folder / "exp_other.toml"), cache=cache)
    assert a == b and a_exp.model == b_exp.model and a_exp.fit == b_exp.fit
    assert a_exp.protocol.subjects != b_exp.protocol.subjects
    assert not set(a["held_out_subjects"]) & set(a_exp.protocol.subjects)


# --- refusals: one line naming the file and key ----------------------------------------
@pytest.mark.parametrize(
    "change, message",
    [
        (
            ("[sweep]\norder = [0, 2]\nn_beta = [3, 11]\n", ""),
            "sweep.toml: sweep: expected at least",
        ),
        (
            ("n_beta = [3, 11]", "n_beta = [3, 12]"),
            "sweep.toml: sweep.n_beta[1]: expected at most the model's n_shb 11, got 12",
        ),
        (("n_beta = [3, 11]", "n_beta = [3, 3]"), "sweep.toml: sweep.n_beta[1]: duplicate"),
        (("n_beta = [3, 11]", "n_beta = []"), "sweep.toml: sweep.n_beta:"),
        (("n_beta = [3, 11]", "n_beta = [3, 1.5]"), "sweep.toml: sweep.n_beta[1]: expected an int"),
        (("n_beta = [3, 11]", "mesh = [41]"), "sweep.toml: sweep.mesh: unknown key"),
        (("order = [0, 2]", "order = [0, 3]"), "sweep.toml: sweep.order[1]:"),
        (("resolution = 41", "resolution = 41\nauto = 1"), "sweep.toml: model.auto:"),
        (("resolution = 41", 'resolution = 41\nbfm = "x.mat"'), "sweep.toml: model.bfm: a sweep"),
        (("[report]", "[fit]\nn_beta = 11\n[report]"), None),
    ],
)
def test_bad_sweep_files_are_refused(tmp_path, change, message):
    old, new = change
    _files(tmp_path, sweep=SWEEP.replace(old, new))
    if message is None:  # n_beta = the model's 11 is the base: measured once with n_beta = 11
        sweep = load_model_sweep(tmp_path / "sweep.toml")
        assert [s.default for s in sweep.settings] == [False, True, False, True]
        return
    with pytest.raises(ValueError) as err:
        load_model_sweep(tmp_path / "sweep.toml")
    assert message in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("auto = {{", "order = 2\nauto = {{", "exp.toml: model.order: set by model.auto"),
        (
            'recognizer = "delit-nn/correlation" }}',
            'recognizer = "delit-nn", x = 1 }}',
            "exp.toml: model.auto.x: unknown key; allowed: 'sweep', 'tolerance', 'recognizer'",
        ),
        (
            'sweep = "sweep.toml"',
            'sweep = "nope.toml"',
            "exp.toml: model.auto.sweep: no sweep file",
        ),
        ("tolerance = 0.05", "tolerance = 2", "exp.toml: model.auto.tolerance: expected a number"),
        (
            'recognizer = "delit-nn/correlation"',
            'recognizer = "raw-pixels/correlation"',
            "exp.toml: model.auto.recognizer: 'raw-pixels/correlation' is not a recognizer of",
        ),
        (
            'recognizer = "delit-nn/correlation"',
            'recognizer = "nope"',
            "exp.toml: model.auto.recognizer: unknown recognizer",
        ),
        ("[report]", "[fit]\nn_beta = 3\n[report]", "exp.toml: fit.n_beta: set by model.auto"),
        ("[report]", "[fit]\nnoise_share = 0.5\n[report]", "exp.toml: fit: differs from the [fit]"),
        ("[report]", "[render]\nnoise = false\n[report]", "exp.toml: render: differs from"),
        (
            '[model]\nauto = {{ sweep = "sweep.toml", tolerance = 0.05, recognizer = '
            '"delit-nn/correlation" }}',
            'model = "auto"',
            "exp.toml: model: expected a table",
        ),
        (
            '[model]\nauto = {{ sweep = "sweep.toml", tolerance = 0.05, recognizer = '
            '"delit-nn/correlation" }}',
            "model = 5",
            "exp.toml: model: expected a table",
        ),
    ],
)
def test_bad_auto_keys_are_refused(tmp_path, old, new, message):
    _files(tmp_path)
    (tmp_path / "exp.toml").write_text(EXP.replace(old, new).format(protocol="test.toml"))
    with pytest.raises(ValueError) as err:
        load_experiment(tmp_path / "exp.toml")
    assert message in str(err.value) and "\n" not in str(err.value)


def test_a_sweep_on_test_subjects_is_refused(tmp_path):
    _files(tmp_path, first=2)  # held-out 2..7 overlaps the test subjects 0..2
    with pytest.raises(
        ValueError,
        match=r"exp\.toml: model\.auto\.sweep: 1 subjects \(e\.g\. "
        r"\[2\]\) of .*heldout\.toml are test subjects of .*test\.toml",
    ):
        load_experiment(tmp_path / "exp.toml")


def test_a_sweep_without_an_axis_auto_chooses_from_is_refused(tmp_path):
    _files(tmp_path, sweep=SWEEP.replace("order = [0, 2]\nn_beta = [3, 11]", "resolution = [41]"))
    with pytest.raises(
        ValueError,
        match=r"exp\.toml: model\.auto\.sweep: .*sweep\.toml sweeps "
        r"none of the axes auto chooses from; allowed: 'order', 'n_beta'",
    ):
        load_experiment(tmp_path / "exp.toml")


def test_sweep_error_names_the_sweep_file(tmp_path):
    _files(tmp_path, sweep=SWEEP.replace("n_beta = [3, 11]", "n_beta = [0]"))
    with pytest.raises(ValueError, match=r"sweep\.toml: sweep\.n_beta\[0\]: expected an integer"):
        load_experiment(tmp_path / "exp.toml")


def test_choose_refuses_what_the_table_lacks(swept):
    _, table, _ = swept
    with pytest.raises(ValueError, match="recognizer: 'raw-pixels/correlation' is not in the sw"):
        choose(table, recognizer="raw-pixels/correlation", tolerance=0.01)
    with pytest.raises(ValueError, match=r"tolerance: expected a number from 0 to 1, got -0\.1"):
        choose(table, recognizer="beta-nn/cosine", tolerance=-0.1)
    assert np.isfinite(table["fit_ms_per_image"]).all()


def test_parameters_of_a_truncated_fit():
    from types import SimpleNamespace

    from shbmm.fitting.settings import FitSettings

    model = SimpleNamespace(
        n_vertices=10, shb_basis=np.zeros((90, 7)), shape_basis=np.zeros((30, 5))
    )
    # 3n(1 + ka) + ka + T n (1 + kb) + kb
    assert parameters(model, FitSettings()) == 30 * 6 + 5 + 90 * 8 + 7
    assert parameters(model, FitSettings(order=1, n_beta=2, n_alpha=0)) == 30 + 40 * 3 + 2


def test_model_order_command_writes_the_table(swept, tmp_path, capsys):
    from shbmm.cli import main

    folder, table, cache = swept
    out = tmp_path / "mo"
    assert (
        main(
            [
                "model-order",
                str(folder / "sweep.toml"),
                "--out",
                str(out),
                "--cache",
                str(cache),
                "-q",
            ]
        )
        == 0
    )
    assert "model-order: 3 settings" in capsys.readouterr().out
    back = pd.read_csv(out / "model_order.csv")
    assert list(back["accuracy"]) == pytest.approx(list(table["accuracy"]))
    assert (out / "model_order_accuracy.png").is_file() and (out / "model_order_time.svg").is_file()
    bad = tmp_path / "bad.toml"
    bad.write_text(SWEEP.replace("n_beta = [3, 11]", "n_beta = [3, 12]"))
    (tmp_path / "heldout.toml").write_text(HELDOUT.format(first=50))
    assert main(["model-order", str(bad), "--out", str(out), "--cache", str(cache)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"shbmm model-order: error: {bad}: sweep.n_beta[1]: expected at most the "
        "model's n_shb 11, got 12"
    ]


# --- the scene's axes: the image size, and the mesh pinned ---------------------------------
PINNED = SWEEP.replace("[report]", "[render]\nmesh = 41\n[report]").replace(
    "order = [0, 2]\nn_beta = [3, 11]", "resolution = [25, 41]\nimage = [32, 128]"
)


@pytest.fixture(scope="module")
def pinned(tmp_path_factory):
    """A sweep of the model's mesh on one scene mesh (41) and of the image side (32, 128)."""
    folder = _files(tmp_path_factory.mktemp("pinned"), sweep=PINNED)
    (folder / "exp.toml").write_text(
        EXP.replace("[report]", "[render]\nmesh = 41\n[report]").format(protocol="test.toml")
    )
    sweep = load_model_sweep(folder / "sweep.toml")
    return folder, sweep, sweep_table(sweep, cache=folder / "cache"), folder / "cache"


def test_the_image_axis_sets_the_render_and_its_own_size_is_the_base(pinned):
    _, sweep, table, _ = pinned
    got = [
        (s.axis, s.value, s.model.get("resolution"), s.render.mesh, s.render.image_size, s.default)
        for s in sweep.settings
    ]
    assert got == [
        ("resolution", 25, 25, 41, None, False),
        ("resolution", 41, 41, 41, None, True),
        ("image", 32, 41, 41, 32, False),
        ("image", 128, 41, 41, None, True),
    ]
    assert table["setting"].nunique() == 3  # the base once
    rows = table.drop_duplicates(["axis", "value"]).set_index(["axis", "value"])
    assert rows.loc[("image", 32), "setting"].endswith("mesh 41, image 32")
    assert list(rows["image_size"]) == [128, 128, 32, 128]
    assert (table["scene_mesh"] == 41).all() and scene_pinned(table)
    assert (table["converged"] > 0.9).all() and (table["n_probes"] == 30).all()


def test_the_image_axis_fits_the_smaller_images(pinned):
    from shbmm.experiment.splitting import image_table
    from shbmm.model import cached_model_path
    from shbmm.pipeline.runner import compute_features

    _, sweep, _, cache = pinned
    s = next(s for s in sweep.settings if s.axis == "image" and s.value == 32)
    table = image_table(sweep.experiment.protocol)
    feats = compute_features(
        table, cached_model_path(cache, **s.model), settings=s.fit, options=s.render, cache=cache
    )
    assert feats.cached.all() and feats.raw.shape == (len(table), 32 * 32)


def test_with_the_scene_pinned_auto_chooses_the_mesh_never_the_image(pinned):
    """The 25-column model on the 41-column scene competes (the same faces); the image side
    never does, even made the smallest and most accurate setting."""
    folder, _, table, cache = pinned
    assert auto_axes(True) == ("order", "n_beta", "n_alpha", "resolution")
    assert auto_axes(False) == ("order", "n_beta", "n_alpha")
    anything = choose(table, recognizer="beta-nn/cosine", tolerance=1.0)
    assert (anything["axis"], anything["value"]) == ("resolution", 25)
    image = table["axis"] == "image"
    rigged = table.assign(
        accuracy=np.where(image, 1.0, table["accuracy"]),
        parameters=np.where(image, 1, table["parameters"]),
    )
    c = choose(rigged, recognizer="beta-nn/cosine", tolerance=0.0)
    assert c["axis"] == "resolution" and c["best"]["accuracy"] < 1.0
    # unpinned (scene meshes differ), the mesh axis is out, and this sweep has no other
    unpinned = table.assign(scene_mesh=np.where(table["axis"] == "resolution", table["value"], 41))
    assert not scene_pinned(unpinned)
    with pytest.raises(
        ValueError,
        match=r"axes: the sweep has no setting of \['order', "
        r"'n_beta', 'n_alpha'\]; allowed: 'resolution', 'image'",
    ):
        choose(unpinned, recognizer="beta-nn/cosine", tolerance=1.0)
    exp, choice = resolve_auto(load_experiment(folder / "exp.toml"), cache=cache)
    want = choose(table, recognizer="delit-nn/correlation", tolerance=0.05)
    assert (choice["axis"], choice["value"]) == (want["axis"], want["value"])
    assert exp.render.mesh == 41 and exp.model.get("resolution", 113) == (
        want["value"] if want["axis"] == "resolution" else 41
    )


def test_an_auto_experiment_must_render_the_sweeps_scene(pinned, tmp_path):
    folder, *_ = pinned
    (tmp_path / "sweep.toml").write_text((folder / "sweep.toml").read_text())
    for name in ("heldout.toml", "test.toml"):
        (tmp_path / name).write_text((folder / name).read_text())
    (tmp_path / "exp.toml").write_text(EXP.format(protocol="test.toml"))  # no [render] mesh
    with pytest.raises(ValueError, match=r"exp\.toml: render: differs from the \[render\] of"):
        load_experiment(tmp_path / "exp.toml")
    only_mesh = PINNED.replace("image = [32, 128]", "")
    (tmp_path / "sweep.toml").write_text(only_mesh)  # pinned: the mesh axis alone will do
    (tmp_path / "exp.toml").write_text(
        EXP.replace("[report]", "[render]\nmesh = 41\n[report]").format(protocol="test.toml")
    )
    assert load_experiment(tmp_path / "exp.toml").auto is not None
    (tmp_path / "sweep.toml").write_text(only_mesh.replace("resolution = [25, 41]", "image = [32]"))
    with pytest.raises(
        ValueError,
        match=r"sweeps none of the axes auto chooses from; allowed: "
        r"'order', 'n_beta', 'n_alpha', 'resolution'",
    ):
        load_experiment(tmp_path / "exp.toml")


@pytest.mark.parametrize(
    "old, new, message",
    [
        (
            "image = [32, 128]",
            "image = [8]",
            "sweep.toml: sweep.image[0]: expected an integer from 16 to 1024 or None, got 8",
        ),
        (
            "mesh = 41",
            "mesh = 4",
            "sweep.toml: render.mesh: expected an integer from 16 to 1024 or None",
        ),
    ],
)
def test_bad_scene_axes_are_refused(tmp_path, old, new, message):
    _files(tmp_path, sweep=PINNED.replace(old, new))
    with pytest.raises(ValueError) as err:
        load_model_sweep(tmp_path / "sweep.toml")
    assert message in str(err.value) and "\n" not in str(err.value)


def test_the_exemplars_axis_builds_each_model_with_every_component_it_allows(tmp_path):
    """Issue 29 §4: the sweep answered from above: more exemplars, and β and α up to what
    each model allows (exemplars - 1), labelled with the count; never chosen by auto."""
    from shbmm.experiment.config import auto_axes

    sweep_text = SWEEP.replace("order = [0, 2]\nn_beta = [3, 11]", "exemplars = [8, 12, 16]")
    folder = _files(tmp_path, sweep=sweep_text)
    sweep = load_model_sweep(folder / "sweep.toml")
    got = [
        (s.axis, s.value, s.model.get("n_exemplars"), s.fit.n_beta, s.default)
        for s in sweep.settings
    ]
    assert got == [
        ("exemplars", 8, 8, None, False),
        ("exemplars", 12, 12, None, True),
        ("exemplars", 16, 16, None, False),
    ]
    table = sweep_table(sweep, cache=folder / "cache")
    rows = table.drop_duplicates("value").set_index("value")
    assert rows.loc[16, "setting"] == "order 2, beta 15, alpha 15, exemplars 16, mesh 41"
    assert rows.loc[8, "parameters"] < rows.loc[12, "parameters"] < rows.loc[16, "parameters"]
    assert "exemplars" not in auto_axes(True)
