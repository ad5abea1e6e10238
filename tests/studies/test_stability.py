"""Stress sweeps: tiny sweeps (a 12-exemplar model) end to end, checked against the truth of
their own tables; every bad sweep file fails with one line naming the key."""

import numpy as np
import pandas as pd
import pytest

from shbmm.cli import main
from shbmm.scene.rigs import get_rig
from shbmm.studies.stability import load_sweep, load_sweeps, summarise_point

PIE = """
name = "tinypie"
dataset = "synthetic-pie"
[subjects]
count = 3
[images]
poses = ["frontal"]
illuminations = ["f05", "f08", "f11"]
[gallery]
illumination = "f08"
"""

YALE = """
name = "tinyyale"
dataset = "synthetic-yaleb"
[subjects]
count = 3
[images]
illuminations = ["A+000E+00", "A+010E+00", "A+035E+15", "A-050E+00", "A+070E+00", "A-110E+15"]
[gallery]
illumination = "A+000E+00"
"""

HEAD = """
name = "{name}"
protocol = "../protocols/{protocol}.toml"
recognizers = ["beta-nn/cosine", "raw-pixels/correlation"]
[model]
exemplars = 12
resolution = 41
[report]
bootstrap = 50
[run]
workers = 1
"""

NOISE = (
    HEAD.format(name="noise", protocol="tinypie")
    + """
[sweep]
axis = "Sensor noise"
severity = "read-noise SD"
values = [0, 150]
[sweep.set]
"render.read_noise" = [0, 150]
"render.shot_noise" = [0, 0]
"""
)

ANGLE = (
    HEAD.format(name="angle", protocol="tinyyale")
    + """
[sweep]
axis = "Light angle"
severity = "degrees"
by = "light_angle"
edges = [0, 20, 60, 130]
"""
)


def _folder(tmp, sweeps: dict):
    (tmp / "protocols").mkdir(parents=True, exist_ok=True)
    (tmp / "protocols" / "tinypie.toml").write_text(PIE)
    (tmp / "protocols" / "tinyyale.toml").write_text(YALE)
    (tmp / "sweeps").mkdir(exist_ok=True)
    for name, text in sweeps.items():
        (tmp / "sweeps" / f"{name}.toml").write_text(text)
    return tmp / "sweeps"


@pytest.fixture(scope="module")
def tiny_stability(tmp_path_factory):
    """``shbmm stability`` run on a folder of two tiny sweeps: (out folder, points)."""
    tmp = tmp_path_factory.mktemp("stability")
    folder = _folder(tmp, {"noise": NOISE, "angle": ANGLE})
    out = tmp / "out"
    assert (
        main(["stability", str(folder), "--out", str(out), "--cache", str(tmp / "cache"), "-q"])
        == 0
    )
    return out, pd.read_csv(out / "points.csv")


def test_one_command_writes_a_figure_per_axis_and_the_summary(tiny_stability):
    out, points = tiny_stability
    for name in ("noise", "angle"):
        assert (out / f"{name}.png").stat().st_size > 1000 and (out / f"{name}.svg").is_file()
    summary = pd.read_csv(out / "summary.csv")
    assert set(summary["axis"]) == {"Sensor noise", "Light angle"}
    assert len(summary) == 4 and set(summary["recognizer"]) == set(points["recognizer"])
    assert "shbmm stability" in (out / "summary.md").read_text()


def test_heavy_noise_is_not_more_accurate_than_none(tiny_stability):
    points = tiny_stability[1]
    noise = points[points["sweep"] == "noise"].set_index(["recognizer", "severity"])
    for rec in ("beta-nn/cosine", "raw-pixels/correlation"):
        assert noise.loc[(rec, 150.0), "accuracy"] <= noise.loc[(rec, 0.0), "accuracy"]
        assert (noise.loc[rec, "n_probes"] == 3 * 2).all()  # 3 subjects x 2 probe flashes
    ok = noise.loc["raw-pixels/correlation"]
    assert ok.loc[150.0, "accuracy"] < ok.loc[0.0, "accuracy"]
    lo, hi = noise["ci_low"].to_numpy(), noise["ci_high"].to_numpy()
    assert np.all((lo <= noise["accuracy"].to_numpy()) & (noise["accuracy"].to_numpy() <= hi))
    assert noise["converged"].between(0, 1).all()


def test_light_angle_bins_hold_the_probes_of_their_angles(tiny_stability):
    angle = tiny_stability[1].query("sweep == 'angle' and recognizer == 'beta-nn/cosine'")
    rig = get_rig("yaleb")
    probes = ["A+010E+00", "A+035E+15", "A-050E+00", "A+070E+00", "A-110E+15"]
    angles = np.array([rig.illuminations[n].angle for n in probes])
    bins = np.digitize(angles, [0, 20, 60, 130]) - 1
    for b in range(3):
        row = angle[angle["point"] == b]
        assert int(row["n_probes"].iloc[0]) == 3 * (bins == b).sum()
        assert row["severity"].iloc[0] == pytest.approx(angles[bins == b].mean())


def test_summarise_point_pools_probes_and_counts_converged_images():
    per_probe = pd.DataFrame(
        {
            "recognizer": ["a"] * 4 + ["b"] * 4,
            "probe": ["p1", "p2", "p3", "p4"] * 2,
            "subject": ["s1", "s1", "s2", "s2"] * 2,
            "correct": [True, False, True, True, False, False, True, False],
        }
    )
    converged = pd.Series([True, True, False, True, False], index=["p1", "p2", "p3", "p4", "g"])
    out = {r["recognizer"]: r for r in summarise_point(per_probe, converged, ["a", "b", "c"])}
    assert out["a"]["accuracy"] == 0.75 and out["b"]["accuracy"] == 0.25
    assert out["a"]["converged"] == out["b"]["converged"] == 0.75  # 3 of the 4 probe images
    assert out["c"]["n_probes"] == 0 and np.isnan(out["c"]["accuracy"])
    assert out["a"]["ci_low"] <= 0.75 <= out["a"]["ci_high"]


def test_protocol_keys_make_each_points_protocol(tmp_path):
    text = NOISE.replace(
        '"render.read_noise" = [0, 150]\n"render.shot_noise" = [0, 0]',
        '"protocol.subjects.count" = [2, 3]\n"render.gain" = [1, 1.5]',
    )
    sw = load_sweep(_folder(tmp_path, {"noise": text}) / "noise.toml")
    (_, a), (_, b) = sw.points
    assert a.protocol.subjects == (0, 1) and b.protocol.subjects == (0, 1, 2)
    assert (a.render.gain, b.render.gain) == (1.0, 1.5)
    assert a.protocol.path == sw.base.protocol.path
    assert sw.base.protocol.subjects == (0, 1, 2)  # the file's own, unchanged


BAD = [
    ("", "", "sweep: missing required table"),
    (
        "values = [0, 150]",
        "values = [0, 150, 200]",
        "sweep.set.render.read_noise: expected a list of 3 values",
    ),
    ("values = [0, 150]", "values = [0, 0]", "sweep.values: expected strictly increasing"),
    (
        '"render.read_noise" = [0, 150]',
        '"render.read_noise" = [0, -1]',
        "sweep.set.render.read_noise[1]: expected a number >= 0, got -1",
    ),
    ('"render.read_noise"', '"render.reed_noise"', "sweep.set.render.reed_noise: unknown field"),
    ('"render.read_noise"', '"scene.read_noise"', "sweep.set.scene.read_noise: unknown key"),
    (
        '"render.read_noise" = [0, 150]',
        '"protocol.subjects.count" = [3, 1]',
        "sweep.set.protocol.subjects.count[1]: expected an integer from 2 to 10000, got 1",
    ),
    ('severity = "read-noise SD"', 'severity = "sd"\nstrength = 2', "sweep.strength: unknown key"),
    (
        'axis = "Sensor noise"',
        'axis = "Sensor noise"\nby = "light_angle"',
        "sweep: expected exactly one of set",
    ),
    (
        "values = [0, 150]",
        'values = [0, 150]\nscale = "log"',
        "sweep.scale: a log axis needs severities > 0",
    ),
    (
        '[sweep.set]\n"render.read_noise" = [0, 150]\n"render.shot_noise" = [0, 0]',
        "set = 5",
        "sweep.set: expected a table, got 5 (int)",
    ),
]


@pytest.mark.parametrize(("old", "new", "message"), BAD, ids=[m.split(":")[0] for *_, m in BAD])
def test_a_bad_sweep_file_fails_with_one_line_naming_the_key(tmp_path, capsys, old, new, message):
    text = NOISE.replace(old, new) if old else NOISE.split("[sweep]")[0]
    folder = _folder(tmp_path, {"noise": text})
    with pytest.raises(ValueError) as info:
        load_sweeps(folder)
    assert str(info.value).startswith(f"{folder / 'noise.toml'}: {message}")
    assert main(["stability", str(folder), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
    assert not (tmp_path / "out").exists()


def _error(fn, *args, **kwargs) -> str:
    with pytest.raises(ValueError) as info:
        fn(*args, **kwargs)
    return str(info.value)


def test_bad_binned_sweeps_and_folders(tmp_path):
    folder = _folder(
        tmp_path, {"angle": ANGLE.replace("edges = [0, 20, 60, 130]", "edges = [0, 60, 20]")}
    )
    assert "angle.toml: sweep.edges: expected increasing edges" in _error(load_sweeps, folder)
    (folder / "angle.toml").write_text(ANGLE.replace('"light_angle"', '"elevation"'))
    assert _error(load_sweeps, folder).endswith(
        "angle.toml: sweep.by: unknown value 'elevation'; allowed: 'light_angle', 'yaw_difference'"
    )
    (folder / "angle.toml").write_text(ANGLE)
    assert _error(load_sweeps, folder, ["noise"], key="--only").startswith("--only[0]: ")
    (tmp_path / "empty").mkdir()
    assert _error(load_sweeps, tmp_path / "empty").endswith(
        "empty: <folder>: holds no sweep file (*.toml)"
    )
    assert "nowhere: <folder>: not a folder" in _error(load_sweeps, tmp_path / "nowhere")


@pytest.mark.parametrize("other", ["noise", "Noise"])
def test_two_sweeps_of_one_name_are_refused_before_any_work(tmp_path, capsys, other):
    """Two files with ``name = "noise"`` (or names equal but for case: one figure file on a
    file system that ignores case) merged into one summary row and one figure."""
    twin = NOISE.replace('name = "noise"', f'name = "{other}"').replace("[0, 150]", "[0, 50]")
    folder = _folder(tmp_path, {"a_noise": NOISE, "b_noise": twin})
    message = _error(load_sweeps, folder)
    assert message.startswith(f"{folder / 'b_noise.toml'}: name: '{other}' ")
    assert str(folder / "a_noise.toml") in message and "\n" not in message
    assert _error(load_sweeps, folder, ["noise"], key="--only") == message  # --only too
    out = tmp_path / "out"
    cache = tmp_path / "cache"
    assert main(["stability", str(folder), "--out", str(out), "--cache", str(cache)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "a_noise.toml" in err and "b_noise.toml" in err
    assert not out.exists() and not cache.exists()  # nothing rendered, fitted or written
