import copy
import hashlib
import re
from pathlib import Path

import numpy as np
import pytest

from shbmm.experiment.protocol import MultiLight, Protocol, load_protocol, parse_protocol
from shbmm.experiment.splitting import image_table, splits
from shbmm.scene.rigs import PIE_FRONTAL

PROTOCOLS = Path(__file__).resolve().parents[2] / "protocols"
FLASHES = [f"f{i:02d}" for i in range(2, 23)]


def _load(name: str) -> Protocol:
    return load_protocol(PROTOCOLS / f"{name}.toml")


@pytest.fixture(scope="module")
def table1():
    p = _load("pie_table1")
    return p, image_table(p)


def _base() -> dict:
    return {
        "name": "t",
        "dataset": "synthetic-pie",
        "subjects": {"count": 3},
        "images": {"poses": "all", "illuminations": ["f01", "f04", "f08", "f12", "f16"]},
        "multilight": {"per_subject_pose": 2},
        "gallery": {"illumination": "f08"},
    }


_DELETE = object()


def _with(changes: dict) -> dict:
    d = copy.deepcopy(_base())
    for dotted, value in changes.items():
        *path, last = dotted.split(".")
        node = d
        for k in path:
            node = node.setdefault(k, {})
        if value is _DELETE:
            del node[last]
        else:
            node[last] = value
    return d


def test_pie_table1_images(table1):
    p, t = table1
    assert p.name == "pie_table1" and p.rig == "pie" and p.gallery_illumination == PIE_FRONTAL
    assert len(t) == 3600 and t["image_id"].is_unique and t["subject"].nunique() == 30
    per = t.groupby(["subject", "pose"])
    assert (per.size() == 40).all() and len(per) == 90
    kinds = t.groupby(["subject", "pose"])["kind"].value_counts().unstack()
    assert (kinds["single"] == 21).all() and (kinds["ambient"] == 1).all()
    assert (kinds["multi"] == 18).all()
    multi = t[t["kind"] == "multi"]
    assert sorted(multi["illumination"].unique()) == [f"m{i:02d}" for i in range(18)]
    sizes = multi["parents"].map(len)
    assert sizes.min() == 2 and sizes.max() == 4 and set(sizes) == {2, 3, 4}
    for parents, weights in zip(multi["parents"], multi["weights"], strict=True):
        assert set(parents) <= set(FLASHES) and len(set(parents)) == len(parents)  # no ambient
        assert len(weights) == len(parents) and min(weights) > 0
        assert sum(weights) == pytest.approx(1.0, abs=1e-12)
    single = t[t["kind"] != "multi"]
    assert (single["parents"] == single["illumination"].map(lambda n: (n,))).all()
    assert (single["weights"] == single["weights"].map(lambda _: (1.0,))).all()


def test_load_records_file_hash():
    path = PROTOCOLS / "pie_table1.toml"
    p = load_protocol(path)
    assert p.path == path and p.source == str(path)
    assert p.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert p.multilight == MultiLight(18, (2, 4), (0.2, 1.0), 0)
    assert parse_protocol(_base()).sha256 == parse_protocol(_base()).sha256


def _multi(t, subject):
    m = t[(t["kind"] == "multi") & (t["subject"] == subject)]
    return m[["image_id", "parents", "weights"]].reset_index(drop=True)


def test_subjects_first_and_count_are_consecutive_seeds():
    assert parse_protocol(_with({"subjects": {"first": 100, "count": 3}})).subjects == (
        100,
        101,
        102,
    )
    assert parse_protocol(_with({"subjects": {"count": 3}})).subjects == (0, 1, 2)


def test_multilight_draws_do_not_depend_on_other_subjects_or_poses():
    few = parse_protocol(_with({"subjects": {"list": [7, 3]}}))
    many = parse_protocol(_with({"subjects": {"count": 9}}))
    frontal = parse_protocol(_with({"subjects": {"count": 9}, "images.poses": ["frontal"]}))
    a, b = _multi(image_table(few), "s003"), _multi(image_table(many), "s003")
    assert a.equals(b) and len(a) == 6
    c = _multi(image_table(frontal), "s003")
    assert c.equals(a[a["image_id"].str.contains("frontal")].reset_index(drop=True))
    other = parse_protocol(_with({"subjects": {"count": 9}, "multilight.seed": 1}))
    assert not _multi(image_table(other), "s003").equals(b)
    again = image_table(parse_protocol(_with({"subjects": {"count": 9}})))
    assert again.equals(image_table(many))


def test_splits_frontal_flash(table1):
    p, t = table1
    ss = splits(p, t)
    assert [s.gallery_conditions for s in ss] == [
        {"pose": q, "illumination": "f08"} for q in ("frontal", "side", "profile")
    ]
    assert len({s.name for s in ss}) == 3 and [s.group for s in ss] == [
        "pose=frontal",
        "pose=side",
        "pose=profile",
    ]
    for s in ss:
        g = s.gallery
        assert len(g) == 30 and g["subject"].is_unique
        assert (g["illumination"] == "f08").all() and g["pose"].nunique() == 1
        assert not set(g["image_id"]) & set(s.probes["image_id"])
        assert set(s.probes["pose"]) == {"frontal", "side", "profile"}
        assert set(s.probes["kind"]) == {"single", "ambient", "multi"}
        n = s.probes.groupby("pose").size()
        assert n[s.row["pose"]] == 30 * 39 and n.sum() == 3600 - 30
        assert t.loc[g.index, "image_id"].equals(g["image_id"])  # rows of the table


def test_splits_each_flash():
    p = _load("pie_table1_each")
    ss = splits(p, image_table(p))
    assert len(ss) == 3 * 21  # the 21 flashes; the ambient-only f01 is never a gallery
    groups = {}
    for s in ss:
        groups.setdefault(s.group, []).append(s.gallery_conditions["illumination"])
        assert len(s.gallery) == 30 and not set(s.gallery["image_id"]) & set(s.probes["image_id"])
    assert groups == {f"pose={q}": FLASHES for q in ("frontal", "side", "profile")}


def test_splits_random_gallery_is_seeded():
    def galleries(seed, k=3):
        p = parse_protocol(
            _with({"gallery": {"illumination": "random", "images_per_subject": k, "seed": seed}})
        )
        return [s.gallery["image_id"].tolist() for s in splits(p, image_table(p))]

    a = galleries(0)
    assert a == galleries(0) and a != galleries(1)
    p = parse_protocol(_with({"gallery": {"illumination": "random", "images_per_subject": 3}}))
    for s in splits(p, image_table(p)):
        assert (s.gallery.groupby("subject").size() == 3).all()
        assert set(s.gallery["kind"]) == {"single"} and s.gallery["image_id"].is_unique
        assert s.gallery_conditions["illumination"] == "random"


def test_rows_and_exclusion_options():
    p = parse_protocol(_with({"cells.rows": [], "probes.exclude_gallery": False}))
    t = image_table(p)
    (s,) = splits(p, t)
    assert s.gallery_conditions["pose"] == "frontal+side+profile" and s.group == "all"
    assert len(s.gallery) == 9 and len(s.probes) == len(t)
    p = parse_protocol(
        _with(
            {"probes.illuminations": {"kinds": ["multi"]}, "cells.rows": ["pose", "illumination"]}
        )
    )
    ss = splits(p, image_table(p))
    assert all(set(s.probes["kind"]) == {"multi"} for s in ss)
    assert ss[0].row == {"pose": "frontal", "illumination": "f08"}


def test_yaleb_subsets():
    p = _load("yaleb_subsets")
    t = image_table(p)
    assert len(p.subjects) == 10 and "ambient" not in set(t["illumination"])
    per_subject = t[t["subject"] == "s000"].groupby("subset").size()
    assert per_subject.to_dict() == {1: 7, 2: 12, 3: 12, 4: 14, 5: 19}
    (s,) = splits(p, t)
    assert p.cells_cols == ("subset",) and (s.gallery["illumination"] == "A+000E+00").all()
    assert s.probes.groupby("subset").size().to_dict() == {1: 60, 2: 120, 3: 120, 4: 140, 5: 190}


def test_quick():
    p = _load("quick")
    t = image_table(p)
    assert len(t) == 4 * 3 * (5 + 3)
    assert [len(s.gallery) for s in splits(p, t)] == [4, 4, 4]


BAD = [
    ({"colour": 1}, "colour", "allowed: 'name'"),
    ({"gallery.foo": 1}, "gallery.foo", "allowed: 'poses', 'illumination'"),
    ({"name": _DELETE}, "name", "missing"),
    ({"name": "a b"}, "name", "letters"),
    ({"description": 3}, "description", "string"),
    ({"dataset": "pie"}, "dataset", "allowed: 'synthetic-pie', 'synthetic-yaleb'"),
    ({"subjects": {"count": 1}}, "subjects.count", "expected an integer from 2 to 10000, got 1"),
    (
        {"subjects": {"count": True}},
        "subjects.count",
        "expected an integer from 2 to 10000, got True (bool)",
    ),
    ({"subjects": {"count": 2, "list": [0, 1]}}, "subjects", "exactly one"),
    ({"subjects": {"list": [4]}}, "subjects.list", "at least 2"),
    ({"subjects": {"list": [1, 1]}}, "subjects.list[1]", "duplicate of subjects.list[0]"),
    ({"subjects": {"list": [1, -2]}}, "subjects.list[1]", "expected an integer >= 0, got -2"),
    ({"subjects": 3}, "subjects", "table"),
    ({"subjects": {"list": "0, 1"}}, "subjects.list", "expected a list of at least 2 items"),
    ({"subjects": {"list": [0, True]}}, "subjects.list[1]", "got True (bool)"),
    ({"subjects": {"first": 5}}, "subjects", "first only with count"),
    ({"subjects": {"first": 5, "list": [0, 1]}}, "subjects", "first only with count"),
    ({"subjects": {"first": -1, "count": 3}}, "subjects.first", "expected an integer from 0 to"),
    ({"name": ".."}, "name", "expected a name, not '..'"),
    ({"probes.exclude_gallery": 1}, "probes.exclude_gallery", "got 1 (int)"),
    ({"cells": []}, "cells", "expected a table, got [] (list)"),
    ({"images.poses": ["frontal", "up"]}, "images.poses", "allowed: 'frontal', 'side'"),
    ({"images.poses": "frontal"}, "images.poses", '"all" or a list'),
    ({"images.poses": []}, "images.poses", '"all" or a list'),
    ({"images.poses": ["side", "side"]}, "images.poses", "duplicate"),
    ({"images.illuminations": ["f01", "f23"]}, "images.illuminations", "'f22'"),
    ({"images.illuminations": ["f01", "m00"]}, "images.illuminations", "allowed: 'f01'"),
    ({"images.illuminations": {"subsets": [1]}}, "images.illuminations.subsets", "(none)"),
    ({"images.illuminations": {"colour": [1]}}, "images.illuminations.colour", "'kinds'"),
    ({"images.illuminations": {"kinds": ["multi"]}}, "images.illuminations.kinds", "'ambient'"),
    ({"images.illuminations": ["f01"]}, "images.illuminations", "ambient image and a flash"),
    ({"images.illuminations": FLASHES}, "images.illuminations", "allowed: 'f01'"),
    ({"multilight.per_subject_pose": _DELETE}, "multilight.per_subject_pose", "missing"),
    (
        {"multilight.per_subject_pose": 0},
        "multilight.per_subject_pose",
        "integer from 1 to 1000, got 0",
    ),
    ({"multilight.lights": [2, 5]}, "multilight.lights", "high <= 4"),
    ({"multilight.lights": [2]}, "multilight.lights", "[low, high]"),
    ({"multilight.lights": [2.0, 3]}, "multilight.lights", "ints"),
    ({"multilight.weights": [0, 1]}, "multilight.weights", "1e-06 <= low <= high <= 1e+06"),
    ({"multilight.weights": [1e300, 1.7e308]}, "multilight.weights", "<= high <= 1e+06"),
    ({"multilight.weights": [1e-320, 1.0]}, "multilight.weights", "1e-06 <= low"),
    ({"multilight.weights": ["a", 1]}, "multilight.weights", "floats"),
    ({"multilight.seed": -1}, "multilight.seed", "expected an integer >= 0, got -1"),
    ({"multilight.n": 1}, "multilight.n", "'per_subject_pose'"),
    ({"gallery": "f08"}, "gallery", "table"),
    ({"gallery.illumination": _DELETE}, "gallery.illumination", "missing"),
    ({"gallery.illumination": "f02"}, "gallery.illumination", "'each', 'random', 'f01', 'f04'"),
    ({"gallery.illumination": "m00"}, "gallery.illumination", "'f12'"),
    ({"gallery.images_per_subject": 2}, "gallery.images_per_subject", "expected 1 unless"),
    (
        {"gallery.illumination": "random", "gallery.images_per_subject": 5},
        "gallery.images_per_subject",
        "expected an integer from 1 to 4, got 5",
    ),
    ({"gallery.poses": ["up"]}, "gallery.poses", "'profile'"),
    ({"images.poses": ["side"], "gallery.poses": ["frontal"]}, "gallery.poses", "'side'"),
    ({"gallery.seed": "x"}, "gallery.seed", "integer"),
    (
        {"images.illuminations": ["f01"], "multilight": _DELETE, "gallery.illumination": "each"},
        "gallery.illumination",
        "needs flashes",
    ),
    ({"probes.exclude_gallery": "yes"}, "probes.exclude_gallery", "true or false"),
    ({"probes.illuminations": ["m02"]}, "probes.illuminations", "'m01'"),
    ({"probes.illuminations": {"kinds": ["flash"]}}, "probes.illuminations.kinds", "'multi'"),
    ({"probes.poses": ["up"]}, "probes.poses", "'frontal'"),
    ({"cells.rows": ["subset"]}, "cells.rows", "allowed: 'pose', 'illumination'"),
    ({"cells.cols": ["pose", "pose"]}, "cells.cols", "duplicate"),
    ({"cells.cols": "pose"}, "cells.cols", "a list"),
    ({"cells.cols": ["azimuth"]}, "cells.cols", "'kind', 'subset'"),
    (
        {"gallery.illumination": "random", "cells.rows": ["illumination"]},
        "cells.rows",
        "random gallery",
    ),
]


@pytest.mark.parametrize(("changes", "key", "allowed"), BAD, ids=[b[1] for b in BAD])
def test_bad_input_is_one_line_naming_source_and_key(changes, key, allowed):
    with pytest.raises(ValueError) as info:
        parse_protocol(_with(changes), source="bad.toml")
    msg = str(info.value)
    assert msg.startswith(f"bad.toml: {key}: ") and "\n" not in msg
    assert allowed in msg


def test_bad_yaleb_subsets():
    d = _with(
        {
            "dataset": "synthetic-yaleb",
            "images": {"illuminations": {"subsets": [1, 6]}},
            "multilight": _DELETE,
            "gallery.illumination": "A+000E+00",
        }
    )
    with pytest.raises(ValueError, match=r"^y: images\.illuminations\.subsets: .*1, 2, 3, 4, 5$"):
        parse_protocol(d, source="y")
    d["images"]["illuminations"] = {"subsets": [1], "kinds": ["ambient"]}
    with pytest.raises(ValueError, match=r"^y: images\.illuminations: .*selects no illum"):
        parse_protocol(d, source="y")


def test_bad_file(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text('name = "x"\ndataset = "synthetic-pie"\n[subjects]\ncount = 2\n[gallery]\n')
    with pytest.raises(
        ValueError, match=rf"^{re.escape(str(path))}: gallery\.illumination: missing.*'each'"
    ):
        load_protocol(path)
    path.write_text('name = "x\n')
    with pytest.raises(ValueError, match=rf"^{re.escape(str(path))}: <file>: not valid TOML"):
        load_protocol(path)
    path.write_bytes(b'name = "\xff"\n')
    with pytest.raises(ValueError, match=rf"^{re.escape(str(path))}: <file>: not UTF-8"):
        load_protocol(path)
    gone = tmp_path / "gone.toml"
    with pytest.raises(ValueError, match=rf"^{re.escape(str(gone))}: <file>: file not found$"):
        load_protocol(gone)


def test_splits_check_the_table():
    p = parse_protocol(_base(), source="s.toml")
    t = image_table(p)
    with pytest.raises(ValueError, match=r"^s\.toml: gallery: the table has no image of s001"):
        splits(p, t[~((t["subject"] == "s001") & (t["illumination"] == "f08"))])
    with pytest.raises(ValueError, match=r"^s\.toml: table: missing columns \['pose'\]"):
        splits(p, t.drop(columns="pose"))
    p = parse_protocol(_with({"probes.illuminations": ["f08"], "probes.poses": ["frontal"]}))
    with pytest.raises(ValueError, match="no probe images left for the gallery pose=frontal"):
        splits(p, image_table(p))


def test_names_resolve_to_rig_order():
    a = parse_protocol(_with({"images.illuminations": ["f12", "f16", "f01", "f08", "f04"]}))
    b = parse_protocol(_base())
    assert a.images_illuminations == b.images_illuminations == ("f01", "f04", "f08", "f12", "f16")
    assert image_table(a).equals(image_table(b))
    assert np.all(image_table(a)["kind"].isin(["single", "ambient", "multi"]))
