"""The evaluation engine (shbmm.pipeline.engine): a protocol whose splits cannot be made is
refused before the model is built or an image fitted."""

import pytest
from conftest import tiny_protocol, write_tiny

from shbmm.experiment.config import load_experiment
from shbmm.pipeline import engine


def test_probes_that_are_only_the_gallery_are_refused_before_any_work(tmp_path, monkeypatch):
    def no_work(*args, **kwargs):
        raise AssertionError("the model was built before the splits were checked")

    monkeypatch.setattr(engine, "model_file", no_work)
    monkeypatch.setattr(engine, "compute_features", no_work)
    exp_file = write_tiny(tmp_path)
    only_gallery = 'poses = ["frontal"]\nilluminations = ["f08"]\nexclude_gallery = false\n'
    (tmp_path / "tiny.toml").write_text(
        tiny_protocol().replace("[probes]\n", f"[probes]\n{only_gallery}")
    )
    with pytest.raises(ValueError, match=r"tiny\.toml: probes\.exclude_gallery: false, and every"):
        engine.evaluate(load_experiment(exp_file), cache=tmp_path / "cache")
    assert not (tmp_path / "cache").exists()
