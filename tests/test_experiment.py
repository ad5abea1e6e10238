"""End to end on a tiny protocol: run, cache, determinism across workers, check."""

import json
import re
from pathlib import Path

import pytest

from shbmm.cli import main
from shbmm.experiment.config import load_experiment
from shbmm.reporting.gate import check_results, make_baseline
from shbmm.studies.runs import run_experiment

PROTOCOL = """
name = "tiny"
dataset = "synthetic-pie"
[subjects]
count = 3
[images]
poses = ["frontal", "side"]
illuminations = ["f01", "f05", "f08", "f11"]
[multilight]
per_subject_pose = 1
lights = [2, 3]
[gallery]
illumination = "f08"
[probes]
[cells]
rows = ["pose"]
cols = ["pose"]
"""

EXPERIMENT = """
name = "tiny"
protocol = "tiny.toml"
recognizers = {recs}
[model]
exemplars = 12
resolution = 41
[report]
bootstrap = 200
[run]
workers = 1
"""


def _write(tmp_path, recs='["beta-nn/cosine", "delit-nn/correlation", "raw-pixels/correlation"]'):
    (tmp_path / "tiny.toml").write_text(PROTOCOL)
    p = tmp_path / "exp.toml"
    p.write_text(EXPERIMENT.format(recs=recs))
    return p


def _cells(res):
    return {
        name: [
            (c["gallery"], c["probe"], c["accuracy"], c["ci95"], c["n_probes"])
            for c in rec["cells"]
        ]
        for name, rec in res["recognizers"].items()
    }


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("exp")
    exp = load_experiment(_write(tmp))
    cache = tmp / "cache"
    one = run_experiment(exp, tmp / "one", cache=cache, workers=1)
    two = run_experiment(exp, tmp / "two", cache=tmp / "cache2", workers=2)
    exp2 = load_experiment(
        _write(
            tmp,
            '["beta-nn/euclidean", "beta-nn/cosine", "delit-nn/cosine", '
            '"delit-nn-any-pose/correlation"]',
        )
    )
    again = run_experiment(exp2, tmp / "again", cache=cache, workers=1)
    return tmp, one, two, again


def test_results_follow_schema_1(runs):
    tmp, *_ = runs
    doc = json.loads((tmp / "one" / "results.json").read_text())
    assert doc["schema_version"] == 1 and doc["experiment"] == "tiny"
    for k in ("shbmm", "git", "config_sha256", "seeds", "machine"):
        assert k in doc["provenance"]
    cells = doc["recognizers"]["beta-nn/cosine"]["cells"]
    assert len(cells) == 4  # 2 gallery poses x 2 probe poses
    for c in cells:
        assert 0 <= c["ci95"][0] <= c["accuracy"] <= c["ci95"][1] <= 1
        assert set(c["gallery"]) == {"pose"} and c["n_probes"] > 0
    # de-lit NN compares same-pose images only, as in the paper
    assert all(
        c["gallery"]["pose"] == c["probe"]["pose"]
        for c in doc["recognizers"]["delit-nn/correlation"]["cells"]
    )
    for name in (
        "tiny.md",
        "tiny.csv",
        "tiny.tex",
        "per_probe.csv",
        "cmc.png",
        "per_illumination.png",
        "report.html",
    ):
        assert (tmp / "one" / name).stat().st_size > 100, name
    assert "(96.5)" in (tmp / "one" / "tiny.md").read_text()  # the paper beside ours


def test_same_numbers_with_one_and_two_workers(runs):
    _, one, two, _ = runs
    assert _cells(one) == _cells(two)


def test_changing_the_metric_refits_nothing(runs):
    _, one, _, again = runs
    assert one["provenance"]["fits_cached"] == 0
    assert again["provenance"]["fits_cached"] == again["provenance"]["images"]
    assert set(again["recognizers"]) == {
        "beta-nn/euclidean",
        "beta-nn/cosine",
        "delit-nn/cosine",
        "delit-nn-any-pose/correlation",
    }
    # de-lit NN across poses compares the vertices seen in both images
    cells = again["recognizers"]["delit-nn-any-pose/correlation"]["cells"]
    assert any(c["gallery"]["pose"] != c["probe"]["pose"] for c in cells)


def test_metrics_are_compared_with_the_papers_euclidean_by_mcnemar(runs):
    tmp, _, _, again = runs
    cells = again["recognizers"]["beta-nn/cosine"]["cells"]
    assert all(c["mcnemar"]["reference"] == "beta-nn/euclidean" for c in cells)
    assert all(0 <= c["mcnemar"]["p_value"] <= 1 for c in cells)
    assert "mcnemar" not in again["recognizers"]["beta-nn/euclidean"]["cells"][0]
    assert "McNemar" in (tmp / "again" / "tiny.md").read_text()


def test_check_passes_on_itself_and_fails_on_a_drop(runs, capsys):
    tmp, *_ = runs
    res = tmp / "one" / "results.json"
    base = make_baseline(res, tmp / "base.json")
    ok, table = check_results(res, base)
    assert ok and (table["status"] == "ok").all()
    doc = json.loads(base.read_text())
    cell = doc["recognizers"]["beta-nn/cosine"]["cells"][0]
    cell["accuracy"], cell["ci95_wilson"] = 1.0, [0.99, 1.0]  # a bound no imperfect run meets...
    doc["recognizers"]["beta-nn/cosine"]["cells"][0] = cell
    worse = tmp / "worse.json"
    worse.write_text(json.dumps(doc))
    measured = json.loads(res.read_text())["recognizers"]["beta-nn/cosine"]["cells"][0]
    if measured["accuracy"] < 1.0:  # ...unless it is perfect already
        assert main(["check", str(res), "--baseline", str(worse)]) == 1
        assert "FAIL" in capsys.readouterr().out
    doc["recognizers"]["raw-pixels/correlation"]["cells"].append(
        {"gallery": {"pose": "up"}, "probe": {"pose": "down"}, "accuracy": 0.5, "ci95": [0.4, 0.6]}
    )
    missing = tmp / "missing.json"
    missing.write_text(json.dumps(doc))
    ok, table = check_results(res, missing)
    assert not ok and "MISSING" in set(table["status"])


def test_experiment_errors_name_file_and_key(tmp_path):
    p = _write(tmp_path)
    bad = {
        "colour = 1\n": "colour: unknown key",
        "[run]\nworkers = 0\n": "run.workers",
        "[fit]\nsmoothness = 3\n": "fit.smoothness: unknown key",
    }
    base = p.read_text().replace("[run]\nworkers = 1\n", "")
    for extra, msg in bad.items():
        q = tmp_path / "bad.toml"
        q.write_text(extra + base if not extra.startswith("[") else base + extra)
        with pytest.raises(ValueError, match=msg):
            load_experiment(q)
    q = tmp_path / "rec.toml"
    q.write_text(base.replace("beta-nn/cosine", "gabor-nn/cosine"))
    with pytest.raises(ValueError, match=r"rec\.toml: recognizers\[0\]: unknown recognizer"):
        load_experiment(q)
    with pytest.raises(ValueError, match=r"nope\.toml: <file>: file not found$"):
        load_experiment(tmp_path / "nope.toml")


# --- load_experiment checks everything it names, before anything is built or rendered -------
def _experiment(
    tmp_path, *, top="", recs='["beta-nn/cosine", "delit-nn/correlation"]', **tables
) -> Path:
    """An experiment file on the tiny protocol; ``tables``: section -> TOML lines (a key given
    replaces the default's)."""
    (tmp_path / "tiny.toml").write_text(PROTOCOL)
    sections = {"model": "exemplars = 12\nresolution = 41\n", "report": "bootstrap = 200\n"}
    for k, v in tables.items():
        given = {line.split("=")[0].strip() for line in v.splitlines()}
        keep = [x for x in sections.get(k, "").splitlines() if x.split("=")[0].strip() not in given]
        sections[k] = "".join(f"{x}\n" for x in keep) + v
    head = {"name": '"tiny"', "protocol": '"tiny.toml"', "recognizers": recs}
    for line in top.splitlines():
        head.pop(line.split("=")[0].strip(), None)
    text = "".join(f"{k} = {v}\n" for k, v in head.items()) + f"{top}\n"
    text += "".join(f"[{k}]\n{v}\n" for k, v in sections.items())
    path = tmp_path / "exp.toml"
    path.write_text(text)
    return path


BAD_EXPERIMENTS = [
    # (changes, dotted key, rest of the message after "exp.toml: <key>: ")
    ({"top": "colour = 1"}, "colour", "unknown key; allowed: 'name', 'description'"),
    ({"top": 'name = "a/b"'}, "name", "expected a name of letters, digits, '_', '-' or '.'"),
    ({"top": 'name = ".."'}, "name", "expected a name, not '..'"),
    ({"top": "description = 3"}, "description", "expected a string, got 3 (int)"),
    ({"top": "run = 3"}, "run", "expected a table, got 3 (int)"),
    ({"top": "fit = [1]"}, "fit", "expected a table, got [1] (list)"),
    ({"recs": "[]"}, "recognizers", "expected a non-empty list, got [] (list)"),
    ({"recs": '"beta-nn"'}, "recognizers", "expected a non-empty list, got 'beta-nn' (str)"),
    ({"recs": "[3]"}, "recognizers[0]", "expected a string '<recognizer>' or"),
    (
        {"recs": '["beta-nn", "beta-nn/bogus"]'},
        "recognizers[1]",
        "unknown metric 'bogus' in 'beta-nn/bogus'; allowed: 'euclidean', 'cosine', 'correlation'",
    ),
    (
        {"recs": '["beta-nn", "gabor"]'},
        "recognizers[1]",
        "unknown recognizer 'gabor'; allowed: 'beta-alpha-nn', 'beta-lda-nn', 'beta-nn'",
    ),
    (
        {"recs": '["beta-nn/cosine", "beta-nn"]'},
        "recognizers[1]",
        "duplicate of recognizers[0], 'beta-nn/cosine'",
    ),
    ({"model": "colour = 1\n"}, "model.colour", "unknown key; allowed: 'exemplars', 'resolution'"),
    ({"model": "order = 3\n"}, "model.order", "unknown value 3; allowed: 0, 1, 2"),
    ({"model": "n_shb = 20\n"}, "model.n_shb", "expected an integer from 1 to 11 or None, got 20"),
    ({"model": "n_shape = true\n"}, "model.n_shape", "expected an integer from 1 to 11 or None"),
    ({"model": "exemplars = 1\n"}, "model.exemplars", "expected an integer >= 2, got 1"),
    ({"model": "resolution = 8\n"}, "model.resolution", "expected an integer >= 16, got 8"),
    ({"fit": "smoothness = 3\n"}, "fit.smoothness", "unknown key; allowed: 'order', 'n_beta'"),
    ({"fit": "floor = -1\n"}, "fit.floor", "expected a number >= 0, got -1"),
    ({"fit": "gauge = 1\n"}, "fit.gauge", "expected true or false, got 1 (int)"),
    ({"fit": "max_iter = 2.5\n"}, "fit.max_iter", "expected an integer >= 1, got 2.5 (float)"),
    ({"fit": "shadow_ratio = 2\n"}, "fit.shadow_ratio", "expected a number from 0 to 1, got 2"),
    ({"fit": "noise_share = nan\n"}, "fit.noise_share", "expected a number > 0, got nan"),
    (
        {"fit": "saturation_level = 0.5\n"},
        "fit.saturation_level",
        "expected more than dark_level=1.0, got 0.5",
    ),
    ({"fit": "n_beta = 12\n"}, "fit.n_beta", "expected at most the model's n_shb 11, got 12"),
    ({"fit": "n_alpha = 12\n"}, "fit.n_alpha", "expected at most the model's n_shape 11, got 12"),
    (
        {"fit": "order = 2\n", "model": "order = 1\n"},
        "fit.order",
        "expected at most the model's SH order 1, got 2",
    ),
    ({"render": "blur = 1\n"}, "render.blur", "unknown key; allowed: 'cast_shadows'"),
    ({"render": "gamma = 0\n"}, "render.gamma", "expected a number > 0 or None, got 0"),
    ({"render": 'noise = "yes"\n'}, "render.noise", "expected true or false, got 'yes' (str)"),
    ({"render": "read_noise = -1\n"}, "render.read_noise", "expected a number >= 0, got -1"),
    (
        {"report": 'paper = "table2"\n'},
        "report.paper",
        "unknown value 'table2'; allowed: 'table1', 'lee2005', 'none'",
    ),
    ({"report": "bootstrap = 0\n"}, "report.bootstrap", "expected an integer >= 1, got 0"),
    ({"report": "seed = -1\n"}, "report.seed", "expected an integer >= 0, got -1"),
    ({"report": "cmc_rank = true\n"}, "report.cmc_rank", "expected an integer >= 1, got True"),
    ({"report": "colour = 1\n"}, "report.colour", "unknown key; allowed: 'paper', 'bootstrap'"),
    ({"run": "workers = true\n"}, "run.workers", "expected an integer >= 1, got True (bool)"),
    ({"run": "workers = 0\n"}, "run.workers", "expected an integer >= 1, got 0"),
    ({"run": "cores = 2\n"}, "run.cores", "unknown key; allowed: 'workers'"),
]


@pytest.mark.parametrize(
    ("changes", "key", "message"),
    BAD_EXPERIMENTS,
    ids=[f"{b[1]}-{i}" for i, b in enumerate(BAD_EXPERIMENTS)],
)
def test_every_experiment_key_is_checked_at_load(tmp_path, changes, key, message):
    path = _experiment(tmp_path, **changes)
    with pytest.raises(ValueError) as info:
        load_experiment(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: {key}: {message}") and "\n" not in msg, msg


def test_sections_must_be_tables_and_required_keys_present(tmp_path):
    path = _experiment(tmp_path)
    text = path.read_text()
    for old, new, expected in [
        ('name = "tiny"\n', "", "name: missing required key"),
        ('protocol = "tiny.toml"\n', "", "protocol: missing required key"),
        ("recognizers = ", "colours = ", "colours: unknown key"),
        ('protocol = "tiny.toml"', "protocol = 3", "protocol: expected a path to a protocol file"),
        ('protocol = "tiny.toml"', 'protocol = "gone.toml"', "protocol: no protocol file '"),
        ('name = "tiny"', 'name = "tiny', "<file>: not valid TOML"),
    ]:
        bad = tmp_path / "bad.toml"
        bad.write_text(text.replace(old, new, 1))
        with pytest.raises(ValueError, match=f"^{re.escape(str(bad))}: {re.escape(expected)}"):
            load_experiment(bad)


def test_a_bad_protocol_fails_at_experiment_load_naming_the_protocol_file(tmp_path):
    path = _experiment(tmp_path)
    (tmp_path / "tiny.toml").write_text(
        PROTOCOL.replace('illumination = "f08"', 'illumination = "f99"')
    )
    proto = re.escape(str((tmp_path / "tiny.toml").resolve()))
    with pytest.raises(ValueError, match=rf"^{proto}: gallery\.illumination: unknown 'f99'"):
        load_experiment(path)


def test_a_good_file_loads_normalised(tmp_path):
    path = _experiment(
        tmp_path,
        recs='["beta-nn", "delit-nn/cosine"]',
        fit="floor = 6\n",
        render="gain = 2\n",
        run="workers = 3\n",
    )
    exp = load_experiment(path)
    assert exp.recognizers == ("beta-nn/cosine", "delit-nn/cosine")
    assert exp.fit.floor == 6.0 and type(exp.fit.floor) is float and exp.render.gain == 2.0
    assert exp.model == {"n_exemplars": 12, "resolution": 41} and exp.workers == 3
    assert exp.report == {"paper": "table1", "bootstrap": 200, "seed": 0, "cmc_rank": 10}
    assert exp.protocol.name == "tiny" and exp.protocol.path == (tmp_path / "tiny.toml").resolve()


def test_a_bad_experiment_stops_the_run_before_any_model_render_or_fit(
    tmp_path, monkeypatch, capsys
):
    import shbmm.fitting.fit as fit
    import shbmm.model as model
    import shbmm.pipeline.entries as entries
    import shbmm.pipeline.models as models
    import shbmm.pipeline.synthetic as synthetic

    def never(*args, **kwargs):
        raise AssertionError("nothing may be built, rendered or fitted for a bad experiment")

    for mod, name in [
        (model, "build_model"),
        (models, "cached_model_path"),
        (synthetic, "render_subject"),
        (entries, "fit_images"),
        (fit, "fit_image"),
        (fit, "fit_images"),
    ]:
        monkeypatch.setattr(mod, name, never)
    path = _experiment(tmp_path, recs='["beta-nn/cosine", "beta-nn/bogus"]')
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--cache", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"shbmm run: error: {path}: recognizers[1]: unknown metric 'bogus'")
    assert not (tmp_path / "out").exists()
    good = load_experiment(_experiment(tmp_path))
    with pytest.raises(ValueError, match=r"^workers: expected an integer >= 1 or None, got 0$"):
        run_experiment(good, tmp_path / "out", cache=tmp_path, workers=0)
