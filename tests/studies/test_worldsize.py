"""The world-size curve: saturation point, files, refusals (the end-to-end run is in
test_world.py)."""

import pandas as pd
import pytest

from shbmm.experiment.config import load_experiment
from shbmm.studies.worldsize import saturation, world_size_curve, write_world_size


def _curve(means: dict) -> pd.DataFrame:
    """Two cells per recognizer with the given mean accuracy per world size (±0.01)."""
    rows = []
    for name, by_size in means.items():
        for k, acc in by_size.items():
            for g, d in (("frontal", -0.01), ("side", 0.01)):
                rows.append(
                    {
                        "recognizer": name,
                        "world_size": k,
                        "gallery_pose": g,
                        "probe_pose": g,
                        "accuracy": acc + d,
                        "n_probes": 10,
                        "shrinkage": 0.1 if k else float("nan"),
                    }
                )
    return pd.DataFrame(rows)


CURVE = _curve(
    {
        "beta-nn/cosine": {0: 0.90},
        "beta-wccn-nn/cosine": {5: 0.90, 10: 0.95, 20: 0.97, 40: 0.974, 80: 0.976},
        "delit-nn/correlation": {0: 0.88},
        "delit-weighted-nn/correlation": {5: 0.93, 10: 0.92, 20: 0.96, 40: 0.99, 80: 0.98},
    }
)


def test_saturation_is_where_no_larger_world_gains_more_than_the_tolerance():
    sat = saturation(CURVE)
    # 20 -> 80 gains 0.6 points (> 0.5): 40 is the first from which at most 0.2 is gained;
    # a later drop (0.99 -> 0.98) does not move it
    assert sat == {"beta-wccn-nn/cosine": 40, "delit-weighted-nn/correlation": 40}
    assert saturation(CURVE, tol=0.01)["beta-wccn-nn/cosine"] == 20
    assert saturation(CURVE, tol=0.0)["beta-wccn-nn/cosine"] == 80
    with pytest.raises(ValueError, match="tol: expected a number >= 0"):
        saturation(CURVE, tol=-1)


def test_write_world_size_writes_the_means_the_figure_and_the_command(tmp_path):
    paths = write_world_size(CURVE, tmp_path / "ws", command="shbmm world-size x.toml")
    md = paths["md"].read_text()
    assert (
        "| beta-wccn-nn/cosine | 90.00 (beta-nn/cosine) | 90.00 | 95.00 | 97.00 | 97.40 | "
        "97.60 | 40 |"
    ) in md
    assert "| delit-weighted-nn/correlation | 88.00 (delit-nn/correlation) | 93.00 |" in md
    assert "Regenerate with `shbmm world-size x.toml`" in md
    assert paths["png"].read_bytes()[:4] == b"\x89PNG"
    assert pd.read_csv(paths["csv"]).shape == CURVE.shape


PROTOCOL = """
name = "p"
dataset = "synthetic-pie"
[subjects]
count = 3
[images]
poses = ["frontal"]
illuminations = ["f08", "f11"]
[gallery]
illumination = "f08"
{extra}
"""


@pytest.mark.parametrize(
    ("extra", "recs", "sizes", "message"),
    [
        ("", '["beta-nn"]', [5], "has no [world] to vary"),
        (
            "[world]\nsubjects = { first = 10, count = 6 }",
            '["beta-nn"]',
            [5],
            "recognizers: no learned recognizer to vary the world of",
        ),
        (
            "[world]\nsubjects = { first = 10, count = 6 }",
            '["beta-wccn-nn"]',
            [8],
            "sizes[0]: expected an integer from 4 to 6, got 8",
        ),
        (
            "[world]\nsubjects = { first = 10, count = 6 }",
            '["beta-wccn-nn"]',
            [5, 5],
            "sizes[1]: duplicate of sizes[0]",
        ),
        (
            "[world]\nsubjects = { first = 10, count = 6 }\n[cells]\ncols = []",
            '["beta-wccn-nn"]',
            [5],
            "needs cells by gallery pose and probe pose",
        ),
    ],
)
def test_world_size_curve_refuses_what_it_cannot_vary(tmp_path, extra, recs, sizes, message):
    (tmp_path / "p.toml").write_text(PROTOCOL.format(extra=extra))
    (tmp_path / "e.toml").write_text(f'name = "e"\nprotocol = "p.toml"\nrecognizers = {recs}\n')
    with pytest.raises(ValueError) as info:
        world_size_curve(load_experiment(tmp_path / "e.toml"), sizes, cache=tmp_path / "c")
    assert message in str(info.value) and "\n" not in str(info.value)
