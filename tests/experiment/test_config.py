"""Experiment files (shbmm.experiment.config): every key checked at load, errors naming the file
and key, before any model is built, image rendered or fitted."""

import re
from pathlib import Path

import pytest
from conftest import tiny_protocol, write_tiny

from shbmm.cli import main
from shbmm.experiment.config import load_experiment
from shbmm.studies.runs import run_experiment


def test_experiment_errors_name_file_and_key(tmp_path):
    recognizers = ["beta-nn/cosine", "delit-nn/correlation", "raw-pixels/correlation"]
    p = write_tiny(tmp_path, recognizers=recognizers, paper=None)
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
    (tmp_path / "tiny.toml").write_text(tiny_protocol())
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
    ({"model": "exemplars = 1\n"}, "model.exemplars", "expected an integer from 2 to 10000, got 1"),
    (
        {"model": "resolution = 8\n"},
        "model.resolution",
        "expected an integer from 16 to 1024, got 8",
    ),
    ({"fit": "smoothness = 3\n"}, "fit.smoothness", "unknown key; allowed: 'order', 'n_beta'"),
    ({"fit": "floor = -1\n"}, "fit.floor", "expected a number >= 0, got -1"),
    ({"fit": "gauge = 1\n"}, "fit.gauge", "expected true or false, got 1 (int)"),
    (
        {"fit": "max_iter = 2.5\n"},
        "fit.max_iter",
        "expected an integer from 1 to 10000, got 2.5 (float)",
    ),
    ({"fit": "max_iter = 0\n"}, "fit.max_iter", "expected an integer from 1 to 10000, got 0"),
    (
        {"fit": "max_iter = 100000\n"},
        "fit.max_iter",
        "expected an integer from 1 to 10000, got 100000",
    ),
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
    (
        {"report": "bootstrap = 0\n"},
        "report.bootstrap",
        "expected an integer from 1 to 100000, got 0",
    ),
    ({"report": "seed = -1\n"}, "report.seed", "expected an integer >= 0, got -1"),
    (
        {"report": "cmc_rank = true\n"},
        "report.cmc_rank",
        "expected an integer from 1 to 1000, got True",
    ),
    ({"report": "colour = 1\n"}, "report.colour", "unknown key; allowed: 'paper', 'bootstrap'"),
    (
        {"run": "workers = true\n"},
        "run.workers",
        "expected an integer from 1 to 1024, got True (bool)",
    ),
    ({"run": "workers = 0\n"}, "run.workers", "expected an integer from 1 to 1024, got 0"),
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
    (tmp_path / "tiny.toml").write_text(tiny_protocol(gallery="f99"))
    proto = re.escape(str((tmp_path / "tiny.toml").resolve()))
    with pytest.raises(ValueError, match=rf"^{proto}: gallery\.illumination: unknown 'f99'"):
        load_experiment(path)


def test_a_good_file_loads_normalised(tmp_path):
    path = _experiment(
        tmp_path,
        recs='["beta-nn", "delit-nn/cosine"]',
        fit="floor = 6\nmax_iter = 100\n",
        render="gain = 2\n",
        run="workers = 3\n",
    )
    exp = load_experiment(path)
    assert exp.fit.max_iter == 100  # the cap a hard fit needs reaches the fit settings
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


@pytest.mark.parametrize("name", ["per_probe", "world"])
def test_a_name_whose_report_files_are_the_runs_own_is_refused(tmp_path, name):
    """``name = "per_probe"`` made ``per_probe.csv`` both the per-probe rows and the table of
    cells, one overwriting the other; every such name is refused when the file is read."""
    from conftest import write_tiny

    with pytest.raises(ValueError, match=rf"name: '{name}' would name report files the run"):
        load_experiment(write_tiny(tmp_path, name=name))
    assert load_experiment(write_tiny(tmp_path, name=f"{name}s")).name == f"{name}s"


# --- every number bounded at load (issue 26 §7) ----------------------------------------------
def _toml_value(v) -> str:
    """A TOML value (``inf`` and ``nan`` as TOML writes them) of a number, string, list or
    inline table."""
    import json
    import math

    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return repr(v)


def _dump(doc: dict) -> str:
    """A TOML file of a document of top-level values and tables."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines += [f"[{k}]", *(f"{kk} = {_toml_value(vv)}" for kk, vv in v.items())]
    return "\n".join(lines) + "\n"


def _full_documents() -> tuple[dict, dict]:
    """An experiment and a protocol that set every numeric key of the grammar to a good value:
    every numeric field of ``FitSettings`` and ``RenderOptions`` (found from the dataclasses,
    so a new field is walked too), and each of the files' own."""
    import dataclasses

    from shbmm.fitting.settings import FitSettings
    from shbmm.scene.render import RenderOptions

    given = {"n_beta": 5, "n_alpha": 5, "gamma": 2.2, "image_size": 64, "mesh": 41}

    def numeric(cls) -> dict:
        out = {}
        for f in dataclasses.fields(cls):
            kind = str(f.type).replace(" | None", "")
            if kind in ("int", "float"):
                out[f.name] = given.get(f.name, f.default)
        return out

    exp = {
        "name": "walk",
        "protocol": "walk.toml",
        "recognizers": ["beta-nn/cosine"],
        "model": {"exemplars": 12, "resolution": 41, "order": 2, "n_shape": 8, "n_shb": 8},
        "fit": numeric(FitSettings),
        "render": numeric(RenderOptions),
        "report": {"bootstrap": 200, "seed": 0, "cmc_rank": 5},
        "run": {"workers": 1},
    }
    proto = {
        "name": "walk",
        "dataset": "synthetic-pie",
        "subjects": {"count": 3, "first": 0},
        "images": {"poses": ["frontal"], "illuminations": ["f01", "f05", "f08", "f11"]},
        "multilight": {"per_subject_pose": 1, "lights": [2, 3], "weights": [0.2, 1.0], "seed": 0},
        "gallery": {"illumination": "f08", "images_per_subject": 1, "seed": 0},
        "world": {"subjects": {"first": 100, "count": 3}, "multilight": 1},
    }
    return exp, proto


def _numeric_leaves(doc: dict, prefix: str = ""):
    """``(dotted key, path)`` of every number in ``doc`` (list items and inline tables too)."""
    for k, v in doc.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            yield from _numeric_leaves(v, key)
        elif isinstance(v, list):
            for i, x in enumerate(v):
                if isinstance(x, int | float) and not isinstance(x, bool):
                    yield key, (*key.split("."), i)
        elif isinstance(v, int | float) and not isinstance(v, bool):
            yield key, tuple(key.split("."))


def _set(doc: dict, path: tuple, value) -> None:
    for step in path[:-1]:
        doc = doc[step]
    doc[path[-1]] = value


_EXP, _PROTO = _full_documents()
_WALK = [("exp", k, p) for k, p in _numeric_leaves(_EXP)] + [
    ("protocol", k, p) for k, p in _numeric_leaves(_PROTO)
]
#: Beyond every bound: a huge integer (a count, the 10**9 of the issue and more), a huge
#: number, and the infinities and NaN TOML can write.
_HUGE = (10**12, 1e300, float("inf"), float("-inf"), float("nan"))


def test_the_full_documents_load(tmp_path):
    (tmp_path / "walk.toml").write_text(_dump(_PROTO))
    (tmp_path / "exp.toml").write_text(_dump(_EXP))
    exp = load_experiment(tmp_path / "exp.toml")
    assert exp.protocol.world is not None and exp.render.mesh == 41
    assert len(_WALK) > 40  # fit, render, model, report, run, subjects, multilight, world, ...


@pytest.mark.parametrize("value", _HUGE, ids=["1e12", "1e300", "inf", "-inf", "nan"])
def test_every_numeric_key_refuses_huge_and_non_finite_values_at_load(tmp_path, value):
    """Each number of the experiment and protocol grammar, set beyond all reason, is one line
    naming its file and key when the file is read: nothing overflows, runs out of memory or
    fails after the fits."""
    import copy

    accepted = []
    for which, key, path in _WALK:
        exp, proto = copy.deepcopy(_EXP), copy.deepcopy(_PROTO)
        _set(exp if which == "exp" else proto, path, value)
        (tmp_path / "walk.toml").write_text(_dump(proto))
        (tmp_path / "exp.toml").write_text(_dump(exp))
        file = tmp_path / ("exp.toml" if which == "exp" else "walk.toml")
        try:
            load_experiment(tmp_path / "exp.toml")
        except ValueError as exc:
            msg = str(exc)
            assert msg.startswith(f"{file}: {key}") and "\n" not in msg, (key, msg)
        else:
            accepted.append(key)
    assert not accepted, f"accepted {value!r} for {accepted}"


@pytest.mark.parametrize(
    ("exp", "proto", "key", "message"),
    [
        ({"report": {"bootstrap": 1e11}}, {}, "report.bootstrap", "got 100000000000.0 (float)"),
        ({"report": {"bootstrap": 10**11}}, {}, "report.bootstrap", "from 1 to 100000"),
        ({}, {"subjects": {"count": 10**9}}, "subjects.count", "from 2 to 10000, got"),
        ({}, {"subjects": {"list": list(range(10_001))}}, "subjects.list", "10000 items"),
        (
            {},
            {"world": {"subjects": {"first": 100, "count": 10**9}}},
            "world.subjects.count",
            "from 2 to 10000",
        ),
        ({}, {"subjects": {"first": 2**31 - 2, "count": 3}}, "subjects.first", "to 2147483645"),
        ({}, {"multilight": {"per_subject_pose": 10**9}}, "multilight.per_subject_pose", "1000"),
        ({"model": {"exemplars": 5000, "resolution": 113}}, {}, "model.exemplars", "exceed"),
    ],
)
def test_the_reported_sizes_are_refused_at_load(tmp_path, exp, proto, key, message):
    """Issue 26 §7: ``bootstrap = 1e11`` (a MemoryError after every fit), ``count = 10**9``
    (a MemoryError while reading the protocol), and their kin, each one line at load."""
    e, p = {**_EXP}, {**_PROTO}
    for doc, changes in ((e, exp), (p, proto)):
        for table, values in changes.items():
            doc[table] = {**doc[table], **values}
            if table == "subjects" and "list" in values:
                doc[table] = values
    (tmp_path / "walk.toml").write_text(_dump(p))
    (tmp_path / "exp.toml").write_text(_dump(e))
    with pytest.raises(ValueError) as info:
        load_experiment(tmp_path / "exp.toml")
    msg = str(info.value)
    assert f": {key}: " in msg and message in msg and "\n" not in msg, msg


def test_bootstrap_draws_are_bounded_by_resamples_times_subjects(tmp_path):
    e = {**_EXP, "report": {**_EXP["report"], "bootstrap": 100_000}}
    p = {**_PROTO, "subjects": {"count": 2000, "first": 5000}}
    (tmp_path / "walk.toml").write_text(_dump(p))
    (tmp_path / "exp.toml").write_text(_dump(e))
    with pytest.raises(ValueError, match=r"report\.bootstrap: 100000 resamples of 2000 subjects"):
        load_experiment(tmp_path / "exp.toml")


def test_cells_with_neither_rows_nor_cols_are_refused_at_load(tmp_path):
    """``rows = []`` and ``cols = []`` together left the results no cell; the run failed with
    ``No group keys passed!`` after every fit."""
    p = {**_PROTO, "cells": {"rows": [], "cols": []}}
    (tmp_path / "walk.toml").write_text(_dump(p))
    (tmp_path / "exp.toml").write_text(_dump(_EXP))
    with pytest.raises(ValueError, match=r"walk\.toml: cells: rows and cols are both empty"):
        load_experiment(tmp_path / "exp.toml")
    for one in ({"rows": []}, {"cols": []}, {}):  # one of them empty, or both left out: fine
        (tmp_path / "walk.toml").write_text(_dump({**_PROTO, "cells": one}))
        load_experiment(tmp_path / "exp.toml")


def test_a_deep_baseline_without_dlib_is_refused_when_the_file_is_read(tmp_path, monkeypatch):
    """Issue 27: a missing dlib was said at the recognition step, after every fit."""
    import sys

    from conftest import write_tiny

    from shbmm.experiment.config import load_experiment

    path = write_tiny(tmp_path, recognizers=["beta-nn/cosine", "dlib-resnet/euclidean"])
    monkeypatch.setitem(sys.modules, "dlib", None)  # import dlib raises ImportError
    with pytest.raises(ValueError, match=r"exp\.toml: recognizers\[1\]: 'dlib-resnet/euclidean'"):
        load_experiment(path)
