import numpy as np

from shbmm.cli import main
from shbmm.figures import scene_figure
from shbmm.io import read_png
from shbmm.model import load_model


def test_model_command_builds_and_saves(tmp_path, capsys):
    out = tmp_path / "m.npz"
    assert main(["model", "--exemplars", "3", "--resolution", "21", "--out", str(out)]) == 0
    m = load_model(out)
    assert m.shb_basis.shape[1] == 2 and m.hash[:12] in capsys.readouterr().out
    assert main(["model", "--exemplars", "1", "--out", str(out)]) == 2
    assert "n_exemplars" in capsys.readouterr().err


def test_scene_figure_is_written(tmp_path):
    p = scene_figure(tmp_path / "scene.png", subjects=(0,), yale_subjects=(1,))
    img = read_png(p)
    assert img.shape[0] > 100 and img.shape[1] > 1000 and np.ptp(img) > 100
