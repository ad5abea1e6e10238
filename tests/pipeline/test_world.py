"""World sets: parsed, refused when they overlap the test, learned on alone, run end to end."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from conftest import tiny_experiment, tiny_protocol

from shbmm.cli import main
from shbmm.experiment.config import load_experiment
from shbmm.experiment.protocol import load_protocol, parse_protocol
from shbmm.experiment.splitting import image_table, splits, world_table
from shbmm.pipeline.runner import Features
from shbmm.pipeline.world import fit_world, select_features, state_arrays
from shbmm.scene.faces import make_face
from shbmm.studies.runs import run_experiment

ROOT = Path(__file__).resolve().parents[2]


def _proto(world=None, **extra):
    doc = {
        "name": "w",
        "dataset": "synthetic-pie",
        "subjects": {"count": 3},
        "images": {"poses": ["frontal", "side"], "illuminations": ["f01", "f05", "f08", "f11"]},
        "multilight": {"per_subject_pose": 1, "lights": [2, 3]},
        "gallery": {"illumination": "f08"},
    }
    if world is not None:
        doc["world"] = world
    return doc | extra


def test_world_defaults_to_the_test_layout():
    p = parse_protocol(_proto({"subjects": {"first": 100, "count": 4}}))
    w = p.world
    assert w.subjects == (100, 101, 102, 103)
    assert w.poses == p.images_poses and w.illuminations == p.images_illuminations
    assert w.multilight.per_subject_pose == 1 and w.multilight.lights == (2, 3)
    small = parse_protocol(
        _proto(
            {
                "subjects": {"list": [7, 9]},
                "poses": ["side"],
                "illuminations": ["f05", "f11"],
                "multilight": 0,
            }
        )
    )
    assert small.world.subjects == (7, 9) and small.world.multilight is None
    assert parse_protocol(_proto()).world is None


@pytest.mark.parametrize(
    ("world", "message"),
    [
        (
            {"subjects": {"first": 2, "count": 4}},
            "w: world.subjects: 1 seeds (2) are also test subjects; a world set must be other "
            "identities",
        ),
        ({"subjects": {"list": [0, 1, 50]}}, "2 seeds (0, 1) are also test subjects"),
        ({"subjects": {"count": 5}}, "3 seeds (0, 1, 2) are also test subjects"),
        ({}, "world.subjects: missing required key"),
        ({"subjects": {"first": 10}}, "expected {first = .., count = ..} or {list = [..]}"),
        ({"subjects": {"list": [10, 11], "count": 2}}, "expected list or first/count"),
        ({"subjects": {"first": 10, "count": 1}}, "world.subjects.count: expected an integer"),
        ({"subjects": {"first": 10, "count": 2}, "poses": ["top"]}, "world.poses: unknown"),
        ({"subjects": {"first": 10, "count": 2}, "size": 3}, "world.size: unknown key"),
        (
            {"subjects": {"first": 10, "count": 2}, "illuminations": ["f05"]},
            "world.multilight: multi-light images",
        ),
        ({"subjects": {"first": 10, "count": 2}, "multilight": -1}, "world.multilight: expected"),
    ],
)
def test_bad_world_is_one_line(world, message):
    with pytest.raises(ValueError) as info:
        parse_protocol(_proto(world), source="w")
    assert message in str(info.value) and "\n" not in str(info.value)


def test_the_shipped_worlds_are_other_people_than_the_test_subjects():
    for name in ("pie_table1.toml", "yaleb_subsets.toml"):
        p = load_protocol(ROOT / "protocols" / name)
        assert p.world is not None and not set(p.world.subjects) & set(p.subjects)
        test, world = image_table(p), world_table(p)
        assert not set(test["subject"]) & set(world["subject"])
        assert not set(test["image_id"]) & set(world["image_id"])
        if name.startswith("pie"):  # the test set's layout: 3 poses x 40 illuminations
            assert len(world) == 80 * 3 * 40 and len(test) == 30 * 3 * 40
    # a different seed is a different face (the generator is seeded by (namespace, seed))
    a, b = make_face(0, resolution=21), make_face(1000, resolution=21)
    assert np.abs(a.vertices - b.vertices).max() > 1 and not np.allclose(a.albedo, b.albedo)


def _fake_features(table, rng):
    m, n = len(table), 40
    ident = {s: rng.normal(size=(12 + n,)) for s in table["subject"].unique()}
    base = np.stack([ident[s] for s in table["subject"]]) + 0.3 * rng.normal(size=(m, 12 + n))
    delit = base[:, 12:].astype(np.float32)
    delit[rng.random(delit.shape) < 0.1] = np.nan
    return Features(
        image_ids=list(table["image_id"]),
        beta=base[:, :12].astype(np.float32),
        alpha=np.zeros((m, 2), np.float32),
        delit=delit,
        raw=np.zeros((m, 4), np.float32),
        converged=np.ones(m, bool),
        reasons=[""] * m,
        fit_seconds=np.ones(m),
        cached=np.zeros(m, bool),
        ell=np.zeros((m, 9)),
    )


NAMES = (
    "beta-wccn-nn/cosine",
    "beta-lda-nn/cosine",
    "delit-weighted-nn/correlation",
    "delit-wccn-nn/cosine",
)


def test_learned_state_depends_only_on_the_world_set():
    p = parse_protocol(_proto({"subjects": {"first": 100, "count": 6}}, subjects={"count": 5}))
    test, world = image_table(p), world_table(p)
    rng = np.random.default_rng(0)
    both = pd.concat([test, world], ignore_index=True)
    feats = _fake_features(both, rng)
    model = SimpleNamespace(shb_sigma=np.ones(12))
    ref = {k: state_arrays(r) for k, r in fit_world(NAMES, world, feats, model).items()}
    assert set(ref) == {
        (NAMES[0], None),
        (NAMES[1], None),
        (NAMES[2], "frontal"),
        (NAMES[2], "side"),
        (NAMES[3], "frontal"),
        (NAMES[3], "side"),
    }
    # permute the test rows, drop two test subjects, change the rest of the test features
    keep = test[~test["subject"].isin(["s000", "s003"])].sample(frac=1, random_state=1)
    other = select_features(feats, list(keep["image_id"]) + list(world["image_id"]))
    other.beta[: len(keep)] = rng.normal(size=(len(keep), 12))
    other.delit[: len(keep)] = rng.normal(size=(len(keep), 40))
    got = {k: state_arrays(r) for k, r in fit_world(NAMES, world, other, model).items()}
    assert got.keys() == ref.keys()
    for k in ref:
        assert ref[k].keys() == got[k].keys() and ref[k]
        for a in ref[k]:
            np.testing.assert_array_equal(ref[k][a], got[k][a], err_msg=f"{k} {a}")
    # ... while another world does change it
    world2 = world[world["seed"] != 100]
    changed = fit_world(NAMES, world2, feats, model)
    assert not np.array_equal(
        state_arrays(changed[NAMES[0], None])["components_"], ref[NAMES[0], None]["components_"]
    )


def test_world_images_are_never_gallery_or_probe():
    p = parse_protocol(_proto({"subjects": {"first": 100, "count": 4}}))
    both = pd.concat([image_table(p), world_table(p)], ignore_index=True)
    world_ids = set(world_table(p)["image_id"])
    for sp in splits(p, both):
        assert not set(sp.gallery["image_id"]) & world_ids
        assert not set(sp.probes["image_id"]) & world_ids


def test_fit_world_refuses_a_missing_world_or_pose():
    p = parse_protocol(_proto({"subjects": {"first": 100, "count": 4}, "poses": ["side"]}))
    world = world_table(p)
    feats = _fake_features(world, np.random.default_rng(1))
    model = SimpleNamespace(shb_sigma=np.ones(12))
    with pytest.raises(ValueError, match="learn on a world set; the protocol has none"):
        fit_world(NAMES, None, feats, model)
    with pytest.raises(ValueError, match="the world has no image of 'frontal'"):
        fit_world(NAMES[2:], world, feats, model, poses=["frontal"])
    with pytest.raises(ValueError, match="image_ids: 1 images have no features"):
        select_features(feats, ["nope"])
    assert fit_world(["beta-nn/cosine"], None, feats, model) == {}


#: The tiny scene (conftest) with a fifth flash and no combined lights, and its world set.
PROTOCOL = (
    tiny_protocol(
        name="tinyw",
        illuminations=["f01", "f05", "f08", "f11", "f16"],
        multilight=None,
        probes=None,
    )
    + "{world}\n"
)

ALL = ["beta-nn/cosine", "delit-nn/correlation", *NAMES]


def _files(tmp_path, world="[world]\nsubjects = { first = 1000, count = 5 }", recs=ALL):
    (tmp_path / "p.toml").write_text(PROTOCOL.format(world=world))
    experiment = tiny_experiment(
        name="tinyw", protocol="p.toml", recognizers=recs, paper=None, bootstrap=50, run=None
    )
    (tmp_path / "e.toml").write_text(experiment)
    return tmp_path / "e.toml"


@pytest.mark.parametrize(
    ("world", "message"),
    [
        ("", "e.toml: recognizers[2]: 'beta-wccn-nn/cosine' learns on a world set; the protocol"),
        (
            "[world]\nsubjects = { first = 1000, count = 5 }\nposes = ['side']",
            "recognizers[4]: 'delit-weighted-nn/correlation' learns per gallery pose; the [world]",
        ),
    ],
)
def test_an_experiment_refuses_learned_recognizers_without_their_world(tmp_path, world, message):
    with pytest.raises(ValueError, match=None) as info:
        load_experiment(_files(tmp_path, world))
    assert message in str(info.value)
    assert main(["run", str(tmp_path / "e.toml"), "--out", str(tmp_path / "o")]) == 2


@pytest.mark.slow
def test_end_to_end_run_and_world_size(tmp_path, capsys):
    exp = load_experiment(_files(tmp_path))
    res = run_experiment(exp, tmp_path / "out", cache=tmp_path / "cache", workers=1)
    prov = res["provenance"]
    assert prov["world"]["subjects"] == list(range(1000, 1005))
    assert prov["images"] == 3 * 2 * 5 + 5 * 2 * 5 and prov["world"]["images"] == 50
    assert set(prov["world"]["shrinkage"]) == {
        NAMES[0],
        NAMES[1],
        f"{NAMES[3]}@frontal",
        f"{NAMES[3]}@side",
    }
    assert all(not s["image"].split("_")[1].startswith("s1") for s in res["skipped"])
    per_probe = pd.read_csv(tmp_path / "out" / "per_probe.csv")
    assert set(per_probe["subject"]) == {"s000", "s001", "s002"}
    assert set(per_probe["predicted"]) <= {"s000", "s001", "s002"}
    recs = res["recognizers"]
    assert set(recs) == set(ALL)
    refs = ["beta-nn/cosine", "beta-nn/cosine", "delit-nn/correlation", "delit-nn/correlation"]
    for name, ref in zip(NAMES, refs, strict=True):
        cells = recs[name]["cells"]
        assert cells and all(c["mcnemar"]["reference"] == ref for c in cells)
        ours = per_probe[per_probe["recognizer"] == name]
        assert len(ours) == sum(c["n_probes"] for c in cells)
    assert len(recs[NAMES[2]]["cells"]) == len(recs[NAMES[3]]["cells"]) == 2  # same pose only
    world = pd.read_csv(tmp_path / "out" / "world.csv")
    assert len(world) == 50 and set(world["subject"]).isdisjoint(per_probe["subject"])
    from shbmm.reporting.bob import export_bob

    info = export_bob(tmp_path / "out", tmp_path / "bob")
    for folder in info["protocols"].values():  # Bob's train_world group: the world, only it
        tw = pd.read_csv(folder / "norm" / "train_world.csv")
        assert list(tw.columns[:3]) == ["key", "subject_id", "template_id"]
        assert set(tw["key"]) == set(world["image_id"])
        enrolled = pd.read_csv(folder / "dev" / "for_enrolling.csv")
        probed = pd.read_csv(folder / "dev" / "for_probing.csv")
        assert set(tw["key"]).isdisjoint({*enrolled["key"], *probed["key"]})
        assert set(tw["subject_id"]).isdisjoint({*enrolled["subject_id"], *probed["subject_id"]})
    md = (tmp_path / "out" / "tinyw.md").read_text()
    assert "beta-wccn-nn/cosine" in md and "unlearned" in md
    # the world-size curve: the same fits (all cached now), smaller worlds of the same people
    rc = main(
        [
            "world-size",
            str(tmp_path / "e.toml"),
            "--sizes",
            "4",
            "5",
            "--out",
            str(tmp_path / "ws"),
            "--cache",
            str(tmp_path / "cache"),
        ]
    )
    assert rc == 0
    curve = pd.read_csv(tmp_path / "ws" / "world_size.csv")
    assert set(curve["world_size"]) == {0, 4, 5}
    at5 = curve[curve["world_size"] == 5].set_index(["recognizer", "gallery_pose", "probe_pose"])
    for c in recs[NAMES[0]]["cells"]:  # size 5 is the whole world: the run's own numbers
        key = (NAMES[0], c["gallery"]["pose"], c["probe"]["pose"])
        assert at5.loc[key, "accuracy"] == pytest.approx(c["accuracy"])
    assert (tmp_path / "ws" / "world_size.png").stat().st_size > 1000
    assert "Regenerate with `shbmm world-size" in (tmp_path / "ws" / "world_size.md").read_text()
    capsys.readouterr()
    assert (
        main(
            [
                "world-size",
                str(tmp_path / "e.toml"),
                "--sizes",
                "9",
                "--out",
                str(tmp_path / "ws2"),
                "--cache",
                str(tmp_path / "cache"),
            ]
        )
        == 2
    )
    assert "sizes[0]: expected an integer from 4 to 5, got 9" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:  # argparse: usage error
        main(["world-size", str(tmp_path / "e.toml"), "--sizes", "3"])
    assert info.value.code == 2
    assert "argument --sizes: expected an integer >= 4, got 3" in capsys.readouterr().err
