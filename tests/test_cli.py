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
    (["check", "r.json", "--baseline", "b.json", "--alpha", "2"], "--alpha",
     "expected a number in (0, 1), got 2.0"),
    (["check", "r.json", "--baseline", "b.json", "--alpha", "nan"], "--alpha",
     "expected a number in (0, 1), got nan"),
    (["stats", "--subjects", "1"], "--subjects", "expected an integer >= 2, got 1"),
    (["fit-report", "--noise", "-1"], "--noise", "expected a number >= 0, got -1.0"),
    (["shadow-report", "--subjects", "0"], "--subjects", "expected an integer >= 1, got 0"),
    (["delight-variance", "--subject", "-1"], "--subject", "expected an integer >= 0, got -1"),
    (["fit", "i.png", "--landmarks", "l.csv", "--out", "o", "--gamma", "0"], "--gamma",
     "expected a number > 0, got 0.0"),
]  # fmt: skip


@pytest.mark.parametrize(("argv", "option", "problem"), BAD_ARGS,
                         ids=[" ".join(a[:1] + a[-2:]) for a, _, _ in BAD_ARGS])  # fmt: skip
def test_bad_numeric_arguments_exit_2_naming_the_option(argv, option, problem, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last == f"shbmm {argv[0]}: error: argument {option}: {problem}"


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
