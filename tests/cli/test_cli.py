from pathlib import Path

import numpy as np
import pytest

from shbmm._util.io import read_png
from shbmm.cli import main
from shbmm.model import load_model


def test_model_command_builds_and_saves(tmp_path, capsys):
    out = tmp_path / "m.npz"
    assert main(["model", "--exemplars", "3", "--resolution", "21", "--out", str(out)]) == 0
    m = load_model(out)
    assert m.shb_basis.shape[1] == 2 and m.hash[:12] in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_:
        main(["model", "--exemplars", "1", "--out", str(out)])
    assert exit_.value.code == 2
    assert "argument --exemplars: expected an integer >= 2, got 1" in capsys.readouterr().err


def test_fit_and_relight_commands(tmp_path, default_model, capsys):
    from shbmm.data.synthetic import write_synthetic

    data = tmp_path / "data"
    write_synthetic(data, "pie", [3], poses=["frontal"], illuminations=["f05", "f08"])
    mpath = default_model.save(tmp_path / "m.npz")
    img = str(data / "s003" / "pie_s003_frontal_f05.png")
    man = str(data / "manifest.csv")
    assert (
        main(
            ["fit", img, "--landmarks", man, "--model", str(mpath), "--out", str(tmp_path / "fit")]
        )
        == 0
    )
    with np.load(tmp_path / "fit" / "fit.npz") as z:
        for k in (
            "alpha",
            "beta",
            "ell",
            "scale",
            "rotation",
            "translation",
            "converged",
            "residual_rms",
        ):
            assert k in z.files, k
        assert bool(z["converged"]) and z["ell"].shape == (9,)
        # the fitted light is the rig's f05 flash (camera frame = room frame when frontal)
        from shbmm.scene.rigs import get_rig

        d = get_rig("pie").lights("frontal", "f05")[0][0]
        assert np.degrees(np.arccos(np.clip(z["light_direction"] @ d, -1, 1))) < 4.0
        assert z["cast_shadow_mask"].shape == (128, 128) and z["cast_shadow_mask"].dtype == bool
        assert 0 < z["rotation_sd"] < 2.0
    assert "light az" in capsys.readouterr().out
    for name in ("overview", "shadows", "delit"):
        assert (tmp_path / "fit" / f"{name}.png").is_file(), name
    target = str(data / "s003" / "pie_s003_frontal_f08.png")
    assert (
        main(
            [
                "relight",
                img,
                target,
                "--landmarks",
                man,
                "--model",
                str(mpath),
                "--out",
                str(tmp_path / "rl"),
            ]
        )
        == 0
    )
    for name in ("delit_eq9", "delit_eq13", "relit_eq12", "relit_eq14", "relight"):
        assert read_png(tmp_path / "rl" / f"{name}.png").max() > 50, name
    capsys.readouterr()
    assert (
        main(
            [
                "fit",
                img,
                "--landmarks",
                str(tmp_path / "none.csv"),
                "--model",
                str(mpath),
                "--out",
                str(tmp_path / "x"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none.csv: landmark file not found" in err[0]


def test_bench_fit_reports_stages_and_flops(default_model):
    from shbmm.diagnostics.bench import bench_fit

    res = bench_fit(1, model=default_model)
    assert res["gemm_gflops"] > 0 and "cores" in res["machine"]
    for case in ("frontal", "profile"):
        row = res[case]
        assert row["total_s"] >= row["solve_s"] > 0 and row["shadows_s"] > 0
        assert row["in_batch_s"] > 0
        assert row["samples"] > 1000 and 1 <= row["iterations"] <= 30
        assert row["solve_gflop"] > 0.1
        assert 0 < row["solve_share_of_gemm_rate"] < 1.5


def test_solve_flops_counts_the_five_products_by_hand():
    from shbmm.diagnostics.bench import solve_flops

    v, t, k = 100, 9, 10  # b (2vtk) + A (2tvk) + AᵀA (2vk²) + QᵀA (2tvk) + QR (6vt²) + 4k³
    per = 2 * 100 * 9 * 10 * 3 + 2 * 100 * 10 * 10 + 6 * 100 * 81 + 4 * 1000
    assert solve_flops(v, t, k, 3) == 3 * per


def test_fit_report_kinds_are_exclusive(capsys):
    with pytest.raises(SystemExit) as e:
        main(["fit-report", "--effects", "--band-limited"])
    assert e.value.code == 2 and "not allowed with" in capsys.readouterr().err


def test_fit_command_on_a_black_image_says_why_and_keeps_the_fit(tmp_path, default_model, capsys):
    from shbmm._util.io import write_png
    from shbmm.data.synthetic import write_synthetic

    data = tmp_path / "data"
    write_synthetic(data, "pie", [3], poses=["frontal"], illuminations=["f08"])
    img = data / "s003" / "pie_s003_frontal_f08.png"
    write_png(img, np.zeros((128, 128)))  # same file, so the manifest row still applies
    mpath = default_model.save(tmp_path / "m.npz")
    out = tmp_path / "fit"
    args = ["fit", str(img), "--landmarks", str(data / "manifest.csv"), "--model", str(mpath)]
    assert main([*args, "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "not fitted (image too dark" in err and err.count("\n") == 1
    with np.load(out / "fit.npz") as z:
        assert not bool(z["converged"]) and "too dark" in str(z["reason"])
    assert not (out / "overview.png").exists()
    target = str(data / "s003" / "pie_s003_frontal_f08.png")
    rl = ["relight", str(img), target, "--landmarks", str(data / "manifest.csv")]
    assert main([*rl, "--model", str(mpath), "--out", str(tmp_path / "rl")]) == 1
    assert "not fitted (image too dark" in capsys.readouterr().err


def test_bench_raster_and_pose_commands(capsys, default_model, tmp_path):
    assert main(["bench", "raster", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    assert "| rasterize |" in out and "8100 vertices" in out and "cores" in out
    mpath = default_model.save(tmp_path / "m.npz")
    assert main(["bench", "pose", "--repeats", "1", "--model", str(mpath), "--noise", "1"]) == 0
    out = capsys.readouterr().out
    assert "| frontal |" in out and "| profile |" in out and "True" in out


def test_bench_pose_fits_the_true_landmarks(default_model):
    from shbmm.diagnostics.bench import bench_pose

    res = bench_pose(1, model=default_model)
    for pose in ("frontal", "profile"):
        assert res[pose]["converged"] and res[pose]["seconds"] > 0
        assert res[pose]["rotation_error"] < 3.0  # README: pose from landmarks, 0.3-2.8°
    assert res["profile"]["landmarks"] < res["frontal"]["landmarks"]  # the far side is hidden


BAD_ARGS = [
    (["synth", "--subjects", "0", "--out", "x"], "--subjects", "expected an integer >= 1, got 0"),
    (["bench", "--repeats", "-1"], "--repeats", "expected an integer >= 1, got -1"),
    (["bench", "--model-repeats", "0"], "--model-repeats", "expected an integer >= 1, got 0"),
    (["run", "e.toml", "--workers", "0"], "--workers", "expected an integer >= 1, got 0"),
    (["run", "e.toml", "--workers", "two"], "--workers", "expected an integer >= 1, got 'two'"),
    (["model", "--exemplars", "1"], "--exemplars", "expected an integer >= 2, got 1"),
    (["model", "--resolution", "8"], "--resolution", "expected an integer >= 16, got 8"),
    (["model", "--n-shb", "0"], "--n-shb", "expected an integer >= 1, got 0"),
    (
        ["check", "r.json", "--baseline", "b.json", "--alpha", "2"],
        "--alpha",
        "expected a number in (0, 1), got 2.0",
    ),
    (
        ["check", "r.json", "--baseline", "b.json", "--alpha", "nan"],
        "--alpha",
        "expected a number in (0, 1), got nan",
    ),
    (["stats", "--subjects", "1"], "--subjects", "expected an integer >= 2, got 1"),
    (["fit-report", "--noise", "-1"], "--noise", "expected a number >= 0, got -1.0"),
    (["shadow-report", "--subjects", "0"], "--subjects", "expected an integer >= 1, got 0"),
    (["delight-variance", "--subject", "-1"], "--subject", "expected an integer >= 0, got -1"),
    (
        ["fit", "i.png", "--landmarks", "l.csv", "--out", "o", "--gamma", "0"],
        "--gamma",
        "expected a number > 0, got 0.0",
    ),
]


@pytest.mark.parametrize(
    ("argv", "option", "problem"), BAD_ARGS, ids=[" ".join(a[:1] + a[-2:]) for a, _, _ in BAD_ARGS]
)
def test_bad_numeric_arguments_exit_2_naming_the_option(argv, option, problem, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last == f"shbmm {argv[0]}: error: argument {option}: {problem}"


@pytest.mark.slow
def test_python_dash_m_runs_the_command():
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "shbmm.cli", "synth", "--subjects", "0", "--out", "x"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2
    assert (
        out.stderr == "shbmm synth: error: argument --subjects: expected an integer >= 1, got 0\n"
    )


def test_an_output_path_that_is_a_file_is_one_line(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("")
    args = ["synth", "--subjects", "1", "--poses", "frontal", "--illuminations", "f08"]
    assert main([*args, "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("shbmm synth: error:") and "afile" in err


# --- bad input checked before any work: one line, exit 2, no traceback ----------------------


def _one_error_line(capsys, command: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert err[0].startswith(f"shbmm {command}: error: ")
    return err[0].removeprefix(f"shbmm {command}: error: ")


def _up_front_cases(tmp: Path):
    """(argv, the start of the error) for outputs, images and workers refused before work."""
    taken = tmp / "taken"
    taken.write_text("x")
    absurd = tmp / "absurd.png"  # a header claiming 100000 x 100000 pixels
    absurd.write_bytes(
        b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x01\x86\xa0\x00\x01\x86\xa0\x08\x00\x00\x00"
        b"\x00\x00\x00\x00\x00"
    )
    missing_model = ["--model", str(tmp / "no-model.npz")]  # older code stops here, fast
    fit = ["fit", "i.png", "--landmarks", "l.csv", *missing_model]
    return [
        ([*fit, "--out", str(taken)], f"--out: {taken} is an existing file, not a folder"),
        ([*fit, "--out", str(taken / "sub")], f"--out: {taken / 'sub'} cannot be created"),
        ([*fit, "--out", "/proc/shbmm-x"], "--out: /proc/shbmm-x is not writable"),
        (
            ["fit", str(absurd), "--landmarks", "l.csv", *missing_model, "--out", str(tmp / "o")],
            f"{absurd}: image of 100000 x 100000 pixels (by its header), more than the 4096",
        ),
        (
            [
                "relight",
                "a.png",
                "b.png",
                "--landmarks",
                "l.csv",
                *missing_model,
                "--out",
                str(taken),
            ],
            f"--out: {taken} is an existing file",
        ),
        (["synth", "--subjects", "1", "--out", str(taken)], f"--out: {taken} is an existing"),
        (["model", "--exemplars", "2", "--out", str(tmp)], f"--out: {tmp} is an existing folder"),
        (["figure", "scene", "--out", str(taken / "f.png")], f"--out: {taken / 'f.png'} cannot"),
        (["run", "eval/quick.toml", "--out", str(taken)], f"--out: {taken} is an existing file"),
        (
            ["run", "eval/quick.toml", "--out", str(tmp / "r"), "--cache", str(taken)],
            f"--cache: {taken} is an existing file",
        ),
        (
            ["run", "eval/quick.toml", "--out", str(tmp / "r"), "--workers", "4096"],
            "--workers: 4096 is more than the",
        ),
        (
            ["check", "r.json", "--baseline", str(tmp), "--update"],
            f"--baseline: {tmp} is an existing folder, not a file",
        ),
    ]


UP_FRONT = [
    "fit out=file",
    "fit out under a file",
    "fit out unwritable",
    "fit absurd image",
    "relight out=file",
    "synth out=file",
    "model out=folder",
    "figure out under a file",
    "run out=file",
    "run cache=file",
    "run workers",
    "check baseline=folder",
]


@pytest.mark.parametrize("case", range(len(UP_FRONT)), ids=UP_FRONT)
def test_bad_outputs_images_and_workers_fail_before_any_work(tmp_path, capsys, monkeypatch, case):
    import shbmm.studies.runs

    def no_work(*args, **kwargs):
        raise AssertionError("the work started before the arguments were checked")

    monkeypatch.chdir(Path(__file__).parents[2])  # eval/quick.toml
    monkeypatch.setattr(shbmm.studies.runs, "run_experiment", no_work)
    argv, start = _up_front_cases(tmp_path)[case]
    assert main(argv) == 2
    assert _one_error_line(capsys, argv[0]).startswith(start)


def test_workers_beyond_the_cores_need_force_and_the_files_value_warns(
    tmp_path, capsys, monkeypatch
):
    import shbmm.cli._common as common
    import shbmm.studies.runs

    calls = []

    def fake_run(exp, out, *, cache=None, workers=None, progress=None):
        calls.append(workers)
        raise ValueError("stopped after the checks")

    monkeypatch.chdir(Path(__file__).parents[2])
    monkeypatch.setattr(shbmm.studies.runs, "run_experiment", fake_run)
    monkeypatch.setattr(common, "cores", lambda: 1)
    args = ["run", "eval/quick.toml", "--out", str(tmp_path / "r"), "--cache", str(tmp_path)]
    assert main([*args, "--workers", "3"]) == 2 and not calls
    assert "--workers: 3 is more than the 1 cores" in capsys.readouterr().err
    assert main([*args, "--workers", "3", "--force"]) == 2 and calls == [3]
    capsys.readouterr()
    assert main(args) == 2 and calls == [3, None]  # the file says workers = 2: a warning
    err = capsys.readouterr().err.splitlines()
    assert err[0] == (
        "shbmm run: warning: eval/quick.toml: run.workers = 2 is more than the 1 "
        "cores here; running 2 processes (--workers N overrides)"
    )


@pytest.fixture(scope="module")
def synth_data(tmp_path_factory, default_model):
    """Two images of subject 3 with their manifest, and the default model saved."""
    from shbmm.data.synthetic import write_synthetic

    tmp = tmp_path_factory.mktemp("synth")
    write_synthetic(tmp / "data", "pie", [3], poses=["frontal", "side"], illuminations=["f08"])
    return tmp / "data", default_model.save(tmp / "m.npz")


def test_bad_landmark_files_fail_before_the_fit(tmp_path, synth_data, capsys):
    import pandas as pd

    data, mpath = synth_data
    img = str(data / "s003" / "pie_s003_frontal_f08.png")
    man = pd.read_csv(data / "manifest.csv")
    man[man.image_id == "pie_s003_side_f08"].to_csv(tmp_path / "other.csv", index=False)
    (tmp_path / "twice.csv").write_text("name,u,v\nprn,60,70\nex_r,30,40\nprn,0,0\n")
    out = tmp_path / "o"
    for lm, start in (
        ("other.csv", "other.csv: row 2: is another image (path 's003/pie_s003_side_f08.png'"),
        ("twice.csv", "twice.csv: row 4: landmark 'prn' given twice (first in row 2)"),
    ):
        argv = ["fit", img, "--landmarks", str(tmp_path / lm), "--model", str(mpath)]
        assert main([*argv, "--out", str(out)]) == 2  # before: fitted (yaw +31°; last row won)
        assert _one_error_line(capsys, "fit").startswith(str(tmp_path / start))
        assert not out.exists()


def test_landmarks_off_the_image_are_not_fitted(tmp_path, synth_data, capsys):
    import pandas as pd

    data, mpath = synth_data
    img = str(data / "s003" / "pie_s003_frontal_f08.png")
    man = pd.read_csv(data / "manifest.csv")
    row = man[man.image_id == "pie_s003_frontal_f08"].copy()
    for c in row.columns:
        if c.startswith("lm_") and c.endswith("_u"):
            row[c] += 500.0
    row.to_csv(tmp_path / "off.csv", index=False)
    out = tmp_path / "o"
    argv = ["fit", img, "--landmarks", str(tmp_path / "off.csv"), "--model", str(mpath)]
    assert main([*argv, "--out", str(out)]) == 1  # before: exit 0, NaN residual, images
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "not fitted (landmarks: 49 of 49 usable landmarks lie outside" in err[0]
    assert sorted(p.name for p in out.iterdir()) == ["fit.npz"]


@pytest.mark.slow
def test_version_and_python_dash_m_shbmm(capsys):
    import subprocess
    import sys

    from shbmm import __version__

    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out == f"shbmm {__version__}\n"
    out = subprocess.run(
        [sys.executable, "-m", "shbmm", "--version"], capture_output=True, text=True
    )
    assert out.returncode == 0 and out.stdout == f"shbmm {__version__}\n"


def _commands():
    import argparse

    from shbmm.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


def test_every_command_has_a_description_and_every_flag_a_help():
    for name, cmd in _commands().items():
        assert cmd.description and len(cmd.description) > 15, name
        for action in cmd._actions:
            assert action.help, f"shbmm {name}: {action.option_strings or action.dest} has no help"


def test_help_shows_the_defaults(capsys):
    with pytest.raises(SystemExit):
        main(["model", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "exemplar faces in the PCA (default: 100)" in text
    assert "SH order (default: 2)" in text
    assert "(default: None)" not in text and "(default: False)" not in text
    # every option with a value other than None / False names its default
    for name, cmd in _commands().items():
        for a in cmd._actions:
            if (
                a.option_strings
                and a.default not in (None, False, "==SUPPRESS==")
                and a.dest != "help"
            ):
                assert "default" in cmd.formatter_class("x")._get_help_string(a), (name, a.dest)


def test_progress_is_a_log_line_when_stderr_is_not_a_terminal(
    tiny_run, tmp_path, capsys, monkeypatch
):
    from conftest import write_tiny

    from shbmm.cli._common import Progress

    monkeypatch.setattr(Progress, "INTERVAL", 0.0)  # a line at every report
    exp = write_tiny(tmp_path)
    args = ["run", str(exp), "--out", str(tmp_path / "r"), "--cache", str(tiny_run[2])]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "images: 30/30 " in err and "eta" in err and "\r" not in err
    assert main([*args, "--quiet"]) == 0 and capsys.readouterr().err == ""
    from shbmm.cli import build_parser  # before or after the command, the same switch

    assert build_parser().parse_args(["-q", "run", "x.toml"]).quiet
    assert build_parser().parse_args(["run", "x.toml", "-v"]).verbose


def test_quiet_and_verbose_exclude_each_other(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["-q", "-v", "run", "x.toml"])
    assert exit_.value.code == 2 and "not allowed with argument" in capsys.readouterr().err


def test_the_printed_check_table_has_as_many_cells_as_headers(tiny_run, tmp_path, capsys):
    import re

    from shbmm.reporting.gate import make_baseline

    res = tiny_run[0] / "results.json"
    base = make_baseline(res, tmp_path / "base.json")
    assert main(["check", str(res), "--baseline", str(base)]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("|")]
    cells = [re.split(r"(?<!\\)\|", ln.strip()[1:-1]) for ln in lines]
    assert {len(c) for c in cells} == {8}, lines[:3]
    assert [c.strip() for c in cells[0][:3]] == ["recognizer", "cell", "baseline"]
    n_cells = sum(len(r["cells"]) for r in tiny_run[1]["recognizers"].values())
    assert len(lines) == 2 + n_cells
    assert {c[0].strip() for c in cells[2:]} == set(tiny_run[1]["recognizers"])


@pytest.mark.slow
def test_fit_and_relight_exit_3_when_a_fit_did_not_converge(tmp_path, default_model, capsys):
    """A fit that stops short of convergence is written, said on stderr, and is a non-zero exit
    (a script that trusts exit 0 must not take it for a good fit)."""
    import dataclasses

    import shbmm.cli._images as images
    from shbmm.data.synthetic import write_synthetic

    data = tmp_path / "data"
    write_synthetic(data, "pie", [3], poses=["frontal"], illuminations=["f05", "f08"])
    mpath = str(default_model.save(tmp_path / "m.npz"))
    img = str(data / "s003" / "pie_s003_frontal_f05.png")
    other = str(data / "s003" / "pie_s003_frontal_f08.png")
    man = str(data / "manifest.csv")
    real = images._fit

    def short(*args):
        return dataclasses.replace(real(*args), converged=False, reason="max_iter reached")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(images, "_fit", short)
        fit_argv = ["fit", img, "--landmarks", man, "--model", mpath, "--out", str(tmp_path / "f")]
        assert main(fit_argv) == images.NOT_CONVERGED == 3
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"{img}: the fit did not converge (max_iter reached)"]
        assert (tmp_path / "f" / "fit.npz").is_file()  # the work is kept
        argv = ["relight", img, other, "--landmarks", man, "--model", mpath]
        assert main([*argv, "--out", str(tmp_path / "r")]) == 3
        assert len(capsys.readouterr().err.strip().splitlines()) == 2
        assert (tmp_path / "r" / "relight.png").is_file()


def _one_image(tmp_path, model):
    """A synthetic PIE image (and a second light), its manifest and ``model`` saved."""
    from shbmm.data.synthetic import write_synthetic

    data = tmp_path / "data"
    write_synthetic(data, "pie", [3], poses=["frontal"], illuminations=["f05", "f08"])
    folder = data / "s003"
    return (
        str(folder / "pie_s003_frontal_f05.png"),
        str(folder / "pie_s003_frontal_f08.png"),
        str(data / "manifest.csv"),
        str(model.save(tmp_path / "m.npz")),
    )


def test_fit_max_iter_reaches_the_solver(tmp_path, small_model, capsys):
    """``--max-iter 1`` is the fit's cap: the fit stops after one iteration, unconverged, says
    so on stderr and exits 3 with its files written (issue 27: users could not raise the cap)."""
    img, _, man, mpath = _one_image(tmp_path, small_model)
    argv = ["fit", img, "--landmarks", man, "--model", mpath, "--out", str(tmp_path / "f")]
    assert main([*argv, "--max-iter", "1"]) == 3
    out, err = capsys.readouterr()
    assert err.strip().splitlines() == [
        f"{img}: the fit did not converge (no convergence in 1 iterations)"
    ]
    assert "converged=False (no convergence in 1 iterations)" in out and " 1 iterations;" in out
    with np.load(tmp_path / "f" / "fit.npz") as z:
        assert int(z["iterations"]) == 1 and not bool(z["converged"])


def test_fit_and_relight_pass_max_iter_to_every_fit(tmp_path, small_model, monkeypatch, capsys):
    """The parsed ``--max-iter`` (default FitSettings' 30) is the settings of each fit made."""
    from types import SimpleNamespace

    import shbmm.cli._images as images
    from shbmm.fitting.settings import FitSettings

    img, other, man, mpath = _one_image(tmp_path, small_model)
    seen = []

    def record(img, lms, model, settings=None):  # no fit: an unposed stand-in, exit 1
        seen.append(settings)
        return SimpleNamespace(posed=False, reason="stub", arrays=dict)

    monkeypatch.setattr(images, "_fit", record)
    common = ["--landmarks", man, "--model", mpath, "--out", str(tmp_path / "o")]
    assert main(["fit", img, *common, "--max-iter", "100"]) == 1
    assert main(["relight", img, other, *common, "--max-iter", "36"]) == 1
    assert main(["relight", img, other, *common]) == 1
    assert [s.max_iter for s in seen] == [100, 36, 36, 30, 30]
    assert all(s == FitSettings(max_iter=s.max_iter) for s in seen)  # nothing else changed
    capsys.readouterr()


@pytest.mark.parametrize("command", ["fit", "relight"])
@pytest.mark.parametrize(
    ("value", "problem"),
    [
        ("0", "expected an integer from 1 to 10000, got 0"),
        ("10001", "expected an integer from 1 to 10000, got 10001"),
        ("2.5", "expected an integer from 1 to 10000, got '2.5'"),
        ("many", "expected an integer from 1 to 10000, got 'many'"),
    ],
)
def test_bad_max_iter_is_one_line_before_any_work(command, value, problem, tmp_path, capsys):
    images = ["i.png"] if command == "fit" else ["i.png", "t.png"]  # neither exists: not read
    argv = [command, *images, "--landmarks", "l.csv", "--out", str(tmp_path / "o")]
    with pytest.raises(SystemExit) as info:
        main([*argv, "--max-iter", value])
    assert info.value.code == 2 and not (tmp_path / "o").exists()
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last == f"shbmm {command}: error: argument --max-iter: {problem}"


#: results.json ``skipped`` of a disk run: two fits that did not converge (features kept), three
#: files left out (two without landmarks, one unreadable) and the subject one of them cost.
SKIPPED = [
    {"image": "yaleB01/a.pgm", "reason": "landmarks: no landmark file a.pts", "stage": "read"},
    {"image": "yaleB01/b.pgm", "reason": "read: truncated file", "stage": "read"},
    {"image": "yaleB02/c.pgm", "reason": "landmarks: no row for this image", "stage": "read"},
    {"image": "yaleB02/P00/A+000E+00", "reason": "gallery: no readable image", "stage": "gallery"},
    {"image": "yaleB03_P00A+010E+00", "reason": "no convergence in 30 iterations"},
    {"image": "yaleB03_P00A-010E+00", "reason": "pose: yaw 95 outside the plausible range"},
]


@pytest.mark.parametrize(
    ("skipped", "line"),
    [
        ([], "0 not converged, 0 skipped"),
        (SKIPPED[4:], "2 not converged, 0 skipped"),
        (SKIPPED[:1], "0 not converged, 1 skipped (reasons: 1 landmarks)"),
        (
            SKIPPED,
            "2 not converged, 3 skipped (reasons: 2 landmarks, 1 read), "
            "1 left out of a split (no gallery image)",
        ),
    ],
)
def test_skipped_summary_counts_fits_and_files_apart(skipped, line):
    from shbmm.cli._runs import skipped_summary

    assert skipped_summary(skipped) == line


def test_run_summary_line_counts_skipped_files_apart_from_fits(tmp_path, monkeypatch, capsys):
    """Issue 27: ``shbmm run`` said "5 not converged" for 2 fits and 3 files it never fitted."""
    from conftest import write_tiny

    import shbmm.studies.runs as runs

    def fake_run(exp, out, **kwargs):  # the run's results.json document, no run
        out.mkdir(parents=True, exist_ok=True)
        (out / f"{exp.name}.md").write_text("| table |\n")
        return {"provenance": {"images": 28, "fits_cached": 4}, "skipped": SKIPPED}

    monkeypatch.setattr(runs, "run_experiment", fake_run)
    out = tmp_path / "out"
    assert (
        main(["run", str(write_tiny(tmp_path)), "--out", str(out), "--cache", str(tmp_path)]) == 0
    )
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith(
        "tiny: 28 images (4 fits from the cache), 2 not converged, 3 skipped (reasons: "
        "2 landmarks, 1 read), 1 left out of a split (no gallery image), "
    ), first
    assert "5 not converged" not in first


@pytest.mark.slow
def test_reports_regenerate_records_the_code_and_check_finds_other_code(tmp_path, monkeypatch):
    """``shbmm reports regenerate`` runs a listed report's command and records the package's
    code version; ``shbmm reports check`` passes it, and refuses one made by other code."""
    import json

    from shbmm.cli._reports import check_reports, load_manifest, regenerate

    monkeypatch.chdir(tmp_path)
    manifest = tmp_path / "reports" / "reports.toml"
    manifest.parent.mkdir()
    manifest.write_text(
        '[[report]]\nname = "s"\ncommand = "synth --rig pie --subjects 1 --poses frontal '
        '--illuminations f01 --out reports/s"\n'
    )
    assert list(load_manifest(manifest)) == ["s"]
    with pytest.raises(ValueError, match="names: no report 'nope'"):
        regenerate(["nope"], manifest)
    assert check_reports(["s"], manifest) == [f"s: not in {manifest.parent / 'provenance.json'}"]
    assert regenerate(["s"], manifest) == 0
    assert (tmp_path / "reports" / "s" / "manifest.csv").is_file()
    record = json.loads((manifest.parent / "provenance.json").read_text())
    assert record["s"]["command"].startswith("shbmm synth") and record["s"]["seconds"] >= 0
    assert check_reports(["s"], manifest) == []
    record["s"]["package_sha256"] = "0" * 64
    (manifest.parent / "provenance.json").write_text(json.dumps(record))
    (problem,) = check_reports(["s"], manifest)
    assert "by code 000000000000" in problem and "shbmm reports regenerate s" in problem
    assert main(["reports", "check", "s", "--manifest", str(manifest)]) == 1


# --- shbmm landmarks ---------------------------------------------------------------------------


@pytest.mark.slow
def test_landmarks_writes_a_csv_the_data_reader_takes_and_scores_pts_files(tmp_path, capsys):
    """Two renders (one lit from behind: no face) and a 300-W style .pts (counted from 1)
    beside the front-lit one: the CSV has one row each, the error is printed."""
    pytest.importorskip("dlib")
    import _disksets as D
    import pandas as pd

    rs, _, truth = D.renders(0, "yaleb", "frontal", ["A+000E+00", "A-110E+65"])
    D.write_pgm(tmp_path / "Y" / "yaleB01" / "yaleB01_P00A+000E+00.pgm", rs[0].image)
    D.write_pgm(tmp_path / "Y" / "yaleB01" / "yaleB01_P00A-110E+65.pgm", rs[1].image)
    D.write_pts(tmp_path / "Y" / "yaleB01" / "yaleB01_P00A+000E+00.pts", truth + 1.0)
    out = tmp_path / "lm.csv"
    argv = ["landmarks", str(tmp_path / "Y"), "--out", str(out), "--cache", str(tmp_path / "c")]
    assert main(argv) == 0
    said = capsys.readouterr()
    assert said.out.startswith("2 images, 1 faces found, 1 not,")
    assert "against the 1 .pts files beside the images" in said.out
    assert "1 of 1 found the annotated face; on those, mean error" in said.out
    share = float(said.out.split(" px, ")[1].split()[0])
    assert share < 0.15  # of the inter-ocular distance
    assert "yaleB01_P00A-110E+65.pgm: no face found by dlib hog detector" in said.err
    table = pd.read_csv(out)
    assert table["found"].tolist() == [True, False] and {"x67", "y67", "score"} <= set(table)
    from shbmm.data.disk import DataSource, disk_table

    rows, skipped = disk_table(DataSource("yaleb-folder", tmp_path / "Y", str(out)))
    assert len(rows) == 1 and "no face found" in skipped[0]["reason"]


def test_landmarks_refuses_a_folder_without_images_in_one_line(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["landmarks", str(tmp_path / "empty"), "--out", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no image files" in err[0]
    assert not (tmp_path / "x.csv").exists()


@pytest.mark.slow
def test_fit_takes_detected_landmarks_and_refuses_an_image_without_a_face(tmp_path, capsys):
    pytest.importorskip("dlib")
    import _disksets as D

    from shbmm.model import build_model

    model = tmp_path / "m.npz"
    build_model(n_exemplars=6, resolution=41).save(model)
    rs, _, _ = D.renders(0, "yaleb", "frontal", ["A+000E+00", "A-110E+65"])
    D.write_pgm(tmp_path / "lit.pgm", rs[0].image)
    D.write_pgm(tmp_path / "dark.pgm", rs[1].image)
    argv = ["fit", str(tmp_path / "lit.pgm"), "--landmarks", "detect", "--model", str(model)]
    assert main([*argv, "--out", str(tmp_path / "a")]) in (0, 3)
    assert (tmp_path / "a" / "fit.npz").is_file() and "yaw" in capsys.readouterr().out
    argv[1] = str(tmp_path / "dark.pgm")
    assert main([*argv, "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "dark.pgm: no face found by dlib hog detector" in err[0]
    assert not (tmp_path / "b" / "fit.npz").exists()


def _descendants(pid: int) -> list[int]:
    """Living (not zombie) descendants of ``pid``, from ``/proc`` (no psutil needed)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():  # self, thread-self, meminfo, ...
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError, ValueError):
            continue
        if fields[0] != "Z":
            children.setdefault(int(fields[1]), []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="lists processes in /proc")
def test_ctrl_c_during_a_run_exits_130_with_one_line_and_no_worker_left(tmp_path):
    """Ctrl-C (SIGINT to the process group, as a terminal sends it) while the workers run:
    was a joblib traceback and workers left behind; now exit 130, ``shbmm: interrupted``."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from conftest import write_tiny

    exp = write_tiny(tmp_path, workers=2)
    out, cache = str(tmp_path / "run"), str(tmp_path / "cache")
    proc = subprocess.Popen(
        [sys.executable, "-m", "shbmm", "-q", "run", str(exp), "--out", out, "--cache", cache],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, to signal as a terminal does
    )
    try:
        deadline = time.monotonic() + 120
        while len(_descendants(proc.pid)) < 3 and time.monotonic() < deadline:
            time.sleep(0.02)  # the two joblib workers and a resource tracker, as they start
        workers = _descendants(proc.pid)
        assert len(workers) >= 2 and proc.poll() is None, "the workers never started"
        os.killpg(proc.pid, signal.SIGINT)  # a worker may be mid-import: it printed a traceback
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:  # the whole group: a worker holding the pipes ends too
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate(timeout=30)  # no pipe left open for a later test's collection
    assert proc.returncode == 130, err
    assert err == "shbmm: interrupted\n"
    deadline = time.monotonic() + 15  # loky's resource tracker ends when its pipe closes
    while any(map(_alive, workers)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in workers if _alive(p)]
    assert not (tmp_path / "run" / "results.json").exists()


def test_relight_needs_the_targets_own_landmarks(tmp_path, small_model, monkeypatch, capsys):
    """Issue 26 §4: ``--landmarks`` of INPUT alone was used for TARGET too (a wrong pose and
    light, exit 0). Now a one-image file needs ``--target-landmarks`` (one line, exit 2, no
    fit); a manifest gives TARGET its own row."""
    from types import SimpleNamespace

    import pandas as pd

    import shbmm.cli._images as images

    img, other, man, mpath = _one_image(tmp_path, small_model)
    seen = []

    def record(img, lms, model, settings=None):  # no fit: an unposed stand-in, exit 1
        seen.append(np.array(lms))
        return SimpleNamespace(posed=False, reason="stub", arrays=dict)

    monkeypatch.setattr(images, "_fit", record)
    names = small_model.mesh.landmark_names
    table = pd.read_csv(man)
    row = table[table["path"].str.endswith(Path(img).name)].iloc[0]
    single = tmp_path / "one.csv"  # name,u,v of INPUT only
    pd.DataFrame(
        {
            "name": names,
            "u": [row[f"lm_{n}_u"] for n in names],
            "v": [row[f"lm_{n}_v"] for n in names],
        }
    ).to_csv(single, index=False)
    pts = tmp_path / "one.pts"
    pts.write_text("version: 1\nn_points: 68\n{\n" + "10 10\n" * 68 + "}\n")
    for lm in (single, pts):
        argv = ["relight", img, other, "--landmarks", str(lm), "--model", mpath]
        assert main([*argv, "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(
            "shbmm relight: error: --target-landmarks: required: "
        ), err
    assert seen == []  # refused before any fit
    # a manifest: TARGET's own row (moved by 1 px here), not INPUT's
    moved = table.copy()
    hit = moved["path"].str.endswith(Path(other).name)
    for n in names:
        moved.loc[hit, f"lm_{n}_u"] += 1.0
    moved.to_csv(man, index=False)
    common = ["--landmarks", man, "--model", mpath, "--out", str(tmp_path / "o")]
    assert main(["relight", img, other, *common]) == 1
    np.testing.assert_allclose(seen[1][:, 0], seen[0][:, 0] + 1.0)
    # --target-landmarks is taken as given
    assert main(["relight", img, other, *common, "--target-landmarks", str(single)]) == 1
    np.testing.assert_allclose(seen[3], seen[2])
    capsys.readouterr()


@pytest.mark.parametrize("where", ["before", "after", None])
def test_run_quiet_prints_nothing_on_stdout(tmp_path, monkeypatch, capsys, where):
    """Issue 28 §6: ``shbmm -q run`` still printed the tables (they are in the files)."""
    from conftest import write_tiny

    import shbmm.studies.runs as runs

    def fake_run(exp, out, **kwargs):  # the run's results.json document, no run
        out.mkdir(parents=True, exist_ok=True)
        (out / f"{exp.name}.md").write_text("| table |\n")
        return {"provenance": {"images": 28, "fits_cached": 4}, "skipped": []}

    monkeypatch.setattr(runs, "run_experiment", fake_run)
    args = [
        "run",
        str(write_tiny(tmp_path)),
        "--out",
        str(tmp_path / "o"),
        "--cache",
        str(tmp_path),
    ]
    argv = {"before": ["-q", *args], "after": [*args, "-q"], None: args}[where]
    assert main(argv) == 0
    out = capsys.readouterr().out
    if where is None:  # without -q as before: the summary line, then the table
        assert out.splitlines()[0].startswith("tiny: 28 images") and "| table |" in out
        assert "tiny_cells.csv" in out.splitlines()[0]
    else:
        assert out == ""


def _help(argv, capsys) -> str:
    with pytest.raises(SystemExit) as info:
        main([*argv, "--help"])
    assert info.value.code == 0
    return " ".join(capsys.readouterr().out.split())


def test_check_help_lists_every_exit_status_of_the_gate(capsys):
    from shbmm.cli._runs import CHECK_STATUS
    from shbmm.reporting.gate import EXIT

    assert {k: code for k, (code, _) in CHECK_STATUS.items()} == EXIT  # none left out
    text = _help(["check"], capsys)
    epilog = text[text.index("exit status:") :]
    for name, (code, what) in CHECK_STATUS.items():
        assert f"{code} {what}" in epilog, name
    assert "; 7 another experiment file or model" in epilog


def test_run_help_lists_its_exit_statuses(capsys):
    text = _help(["run"], capsys)
    epilog = text[text.index("exit status:") :]
    for code in (0, 1, 2, 130):
        assert f" {code} " in f" {epilog} ", code
    assert "-q nothing on stdout" in epilog


def test_every_cache_option_names_the_xdg_rule():
    """Every ``--cache`` help says what :func:`shbmm._util.provenance.cache_root` does."""
    from shbmm.cli import build_parser

    seen = 0
    for name, cmd in build_parser()._subparsers._group_actions[0].choices.items():
        for a in cmd._actions:
            if "--cache" in a.option_strings:
                seen += 1
                assert "$SHBMM_CACHE, else $XDG_CACHE_HOME/shbmm, else ~/.cache/shbmm" in (
                    " ".join(a.help.split())
                ), name
    assert seen >= 7


def test_check_quiet_prints_the_verdict_line_alone(tiny_run, tmp_path, capsys):
    """Issue 28 §6: ``shbmm -q check`` printed its whole table too."""
    results = str(tiny_run[0] / "results.json")
    baseline = str(tmp_path / "b.json")
    assert main(["check", results, "--baseline", baseline, "--update"]) == 0
    capsys.readouterr()
    for argv in (["-q", "check", results], ["check", results, "-q"]):
        assert main([*argv, "--baseline", baseline]) == 0
        out = capsys.readouterr().out.splitlines()
        assert len(out) == 1 and out[0].startswith("OK: none of ")
    assert main(["check", results, "--baseline", baseline]) == 0
    assert len(capsys.readouterr().out.splitlines()) > 3  # without -q: the table too
