"""The one error form: ``<source>: <dotted.key>: <problem>; allowed: ...`` (or ``<name>: ...``)."""

import argparse
import dataclasses
import pickle
from functools import partial

import numpy as np
import pytest

from shbmm._util.validation import (
    ConfigError,
    arg_type,
    check_bool,
    check_choice,
    check_fields,
    check_float,
    check_int,
    check_list,
    check_name,
    check_str,
    check_table,
    fail,
    load_toml,
)


def test_the_message_names_source_key_problem_and_allowed():
    with pytest.raises(ConfigError) as info:
        fail("p.toml", "gallery.illumination", "unknown 'x'", ["each", "random", 3])
    err = info.value
    assert isinstance(err, ValueError)
    assert str(err) == "p.toml: gallery.illumination: unknown 'x'; allowed: 'each', 'random', 3"
    assert (err.source, err.key, err.problem) == ("p.toml", "gallery.illumination", "unknown 'x'")
    with pytest.raises(ValueError, match=r"^n_components: expected an integer, got 0$"):
        fail(None, "n_components", "expected an integer, got 0")
    with pytest.raises(ValueError, match=r"^k: no\?; allowed: \(none\)$"):
        fail(None, "k", "no?", [])
    with pytest.raises(ValueError, match=r"^k: two lines$"):
        fail(None, "k", "two\nlines")


def test_errors_survive_pickling_from_a_worker():
    err = ConfigError("p.toml", "a.b", "bad", ["x"])
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is ConfigError and str(back) == str(err) == "p.toml: a.b: bad; allowed: 'x'"
    assert (back.source, back.key, back.problem, back.allowed) == ("p.toml", "a.b", "bad", "'x'")


def test_within_re_raises_an_argument_error_as_the_files():
    err = ConfigError(None, "n_exemplars", "expected an integer >= 2, got 1")
    moved = err.within("e.toml", "model", rename={"n_exemplars": "exemplars"})
    assert str(moved) == "e.toml: model.exemplars: expected an integer >= 2, got 1"
    assert str(err.within("e.toml")) == "e.toml: n_exemplars: expected an integer >= 2, got 1"


@pytest.mark.parametrize(
    ("kwargs", "value", "message"),
    [
        ({}, True, "k: expected an integer, got True (bool)"),
        ({}, 1.0, "k: expected an integer, got 1.0 (float)"),
        ({}, "3", "k: expected an integer, got '3' (str)"),
        ({"low": 1}, 0, "k: expected an integer >= 1, got 0"),
        ({"high": 3}, 4, "k: expected an integer <= 3, got 4"),
        ({"low": 1, "high": 99}, 0, "k: expected an integer from 1 to 99, got 0"),
        ({"low": 1, "none": True}, 0, "k: expected an integer >= 1 or None, got 0"),
        ({}, None, "k: expected an integer, got None (NoneType)"),
    ],
)
def test_check_int_rejects(kwargs, value, message):
    with pytest.raises(ValueError) as info:
        check_int(None, "k", value, **kwargs)
    assert str(info.value) == message


def test_check_int_accepts_and_normalises():
    assert check_int(None, "k", np.int64(3), low=1) == 3
    assert type(check_int(None, "k", np.int64(3))) is int
    assert check_int(None, "k", None, none=True) is None
    assert check_int("f.toml", "a.b", 5, low=5, high=5) == 5


@pytest.mark.parametrize(
    ("kwargs", "value", "message"),
    [
        ({}, True, "k: expected a finite number, got True (bool)"),
        ({}, "1", "k: expected a finite number, got '1' (str)"),
        ({}, float("nan"), "k: expected a finite number, got nan"),
        ({}, float("inf"), "k: expected a finite number, got inf"),
        ({"low": 0}, -1, "k: expected a number >= 0, got -1"),
        ({"low": 0, "low_open": True}, 0.0, "k: expected a number > 0, got 0.0"),
        (
            {"low": 0, "high": 1, "low_open": True, "high_open": True},
            1,
            "k: expected a number in (0, 1), got 1",
        ),
        ({"low": -1, "high": 1}, 2.0, "k: expected a number from -1 to 1, got 2.0"),
        ({"low": 0, "none": True}, -1, "k: expected a number >= 0 or None, got -1"),
    ],
)
def test_check_float_rejects(kwargs, value, message):
    with pytest.raises(ValueError) as info:
        check_float(None, "k", value, **kwargs)
    assert str(info.value) == message


def test_check_float_accepts_and_normalises():
    assert check_float(None, "k", 2) == 2.0 and type(check_float(None, "k", 2)) is float
    assert check_float(None, "k", np.float32(0.5), low=0, high=1) == 0.5
    assert check_float(None, "k", None, none=True) is None
    assert check_float(None, "k", 0, low=0) == 0.0


def test_check_bool_str_name_choice():
    assert check_bool(None, "k", np.bool_(True)) is True
    with pytest.raises(ValueError, match=r"^f: k: expected true or false, got 1 \(int\)$"):
        check_bool("f", "k", 1)
    with pytest.raises(ValueError, match=r"^k: expected a string, got 3 \(int\)$"):
        check_str(None, "k", 3)
    assert check_name(None, "name", "table1_each-v2.0") == "table1_each-v2.0"
    for bad in ("a b", "../x", "a/b", "", 3):
        with pytest.raises(ValueError, match=r"^name: expected a name of letters, digits"):
            check_name(None, "name", bad)
    with pytest.raises(ValueError, match=r"^name: expected a name, not '\.\.'$"):
        check_name(None, "name", "..")
    assert check_choice(None, "k", 2, (0, 1, 2)) == 2
    with pytest.raises(ValueError, match=r"^k: unknown value True; allowed: 0, 1, 2$"):
        check_choice(None, "k", True, (0, 1, 2))
    with pytest.raises(ValueError, match=r"^k: unknown value \['a'\]; allowed: 'a', 'b'$"):
        check_choice(None, "k", ["a"], {"a": 1, "b": 2})
    with pytest.raises(ValueError, match=r"^k: unknown value array"):
        check_choice(None, "k", np.array([0, 1]), (0, 1, 2))


def test_check_list_names_the_item():
    item = partial(check_int, low=0)
    assert check_list(None, "seeds", [1, 2], item=item, min_len=2) == [1, 2]
    with pytest.raises(ValueError, match=r"^f: seeds\[1\]: expected an integer >= 0, got -2$"):
        check_list("f", "seeds", [1, -2], item=item)
    with pytest.raises(ValueError, match=r"^seeds\[2\]: duplicate of seeds\[0\], 1$"):
        check_list(None, "seeds", [1, 2, 1], unique=True)
    with pytest.raises(ValueError, match=r"^seeds: expected a non-empty list, got \[\] \(list\)$"):
        check_list(None, "seeds", [], min_len=1)
    with pytest.raises(ValueError, match=r"^seeds: expected a list of at least 2 items, got 3"):
        check_list(None, "seeds", 3, min_len=2)
    with pytest.raises(ValueError, match=r"^seeds: expected a list \(1 items at most\)"):
        check_list(None, "seeds", [1, 2], max_len=1)


def test_check_table_names_the_dotted_key_and_the_allowed_keys():
    assert check_table("f", "run", {"workers": 1}, ["workers"]) == {"workers": 1}
    with pytest.raises(ValueError, match=r"^f: run\.colour: unknown key; allowed: 'workers'$"):
        check_table("f", "run", {"colour": 1}, ["workers"])
    with pytest.raises(ValueError, match=r"^f: colour: unknown key; allowed: 'name'$"):
        check_table("f", "", {"colour": 1}, ["name"])
    with pytest.raises(ValueError, match=r"^f: name: missing required key$"):
        check_table("f", "", {}, ["name"], required=["name"])
    with pytest.raises(ValueError, match=r"^f: run: expected a table, got 3 \(int\)$"):
        check_table("f", "run", 3, ["workers"])
    with pytest.raises(ValueError, match=r"^f: <top level>: expected a table"):
        check_table("f", "", [], ["name"])


def test_check_fields_checks_and_stores_normalised():
    @dataclasses.dataclass(frozen=True)
    class Settings:
        level: float = 1
        count: int = 2

        def __post_init__(self):
            check_fields(
                self, {"level": partial(check_float, low=0), "count": partial(check_int, low=1)}
            )

    s = Settings()
    assert type(s.level) is float and s.level == 1.0 and s.count == 2
    with pytest.raises(ValueError, match=r"^count: expected an integer >= 1, got True \(bool\)$"):
        Settings(count=True)
    with pytest.raises(ValueError, match=r"^level: expected a number >= 0, got -1$"):
        Settings(level=-1)


def test_load_toml_errors_name_the_file(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text('a = 1\n[b]\nc = "d"\n')
    data, raw = load_toml(p)
    assert data == {"a": 1, "b": {"c": "d"}} and raw == p.read_bytes()
    with pytest.raises(ValueError, match=r"nope\.toml: <file>: file not found$"):
        load_toml(tmp_path / "nope.toml")
    with pytest.raises(ValueError, match=r"x\.toml: <file>: not valid TOML: "):
        p.write_text('a = "\n')
        load_toml(p)
    with pytest.raises(ValueError, match=r"x\.toml: <file>: not UTF-8 text"):
        p.write_bytes(b'a = "\xff"\n')
        load_toml(p)
    with pytest.raises(ValueError, match=r": <file>: cannot be read"):
        load_toml(tmp_path)


def test_arg_type_for_argparse():
    count = arg_type(int, check_int, low=1)
    assert count("3") == 3
    for text, problem in [
        ("0", "expected an integer >= 1, got 0"),
        ("x", "expected an integer >= 1, got 'x'"),
        ("1.5", "expected an integer >= 1, got '1.5'"),
    ]:
        with pytest.raises(argparse.ArgumentTypeError) as info:
            count(text)
        assert str(info.value) == problem
    share = arg_type(float, check_float, low=0, high=1, low_open=True, high_open=True)
    assert share("0.05") == 0.05
    with pytest.raises(argparse.ArgumentTypeError, match=r"^expected a number in \(0, 1\)"):
        share("nan")


def test_a_name_too_long_for_a_file_name_is_refused_before_any_work(tmp_path):
    """A 300-character experiment name became report files the file system refuses, after every
    fit; it is refused when the experiment is read."""
    from conftest import write_tiny

    from shbmm._util.validation import MAX_NAME, check_name
    from shbmm.experiment.config import load_experiment

    assert check_name(None, "name", "a" * MAX_NAME) == "a" * MAX_NAME
    path = write_tiny(tmp_path, name="a" * 300)
    with pytest.raises(ValueError, match=f"name: expected a name of at most {MAX_NAME} characters"):
        load_experiment(path)
