"""Scores kept with a run: the saved similarities give back the run's ranks and its EERs when
recomputed independently (pandas counting, scikit-learn's ROC)."""

import json

import numpy as np
import pandas as pd
import pytest
from sklearn.metrics import roc_curve

from shbmm._util.store import save_checked_npz
from shbmm.scoring.scores import (
    POLARITY,
    ScoreBlock,
    load_scores,
    save_scores,
    scores_checksum,
    scores_frame,
)


@pytest.fixture(scope="module")
def saved(tiny_run):
    run, res, _ = tiny_run
    blocks, images = load_scores(run)
    pp = pd.read_csv(run / "per_probe.csv", dtype={"split": str, "probe": str})
    return run, res, blocks, images, pp


def test_every_recognizer_and_split_is_kept_with_ids_and_conditions(saved):
    run, res, blocks, images, pp = saved
    kept = {(b.recognizer, b.split) for b in blocks}
    assert kept == set(zip(pp["recognizer"], pp["split"], strict=True))
    assert {"pose", "illumination", "kind"} <= set(images.columns)
    sha = scores_checksum(run)
    assert res["scores"] == {"file": "scores.npz", "polarity": POLARITY, "sha256": sha}
    for b in blocks:
        assert b.scores.shape == (len(b.probe_ids), len(b.gallery_ids))
        assert b.scores.dtype == np.float64


def test_ranks_recomputed_from_the_scores_equal_per_probe_csv(saved):
    """Rank = 1 + subjects other than the true one whose best score is >= the true one's best
    (ties against the probe), counted with pandas on the long table."""
    _, _, blocks, images, pp = saved
    long = scores_frame(blocks, images)
    best = long.groupby(["recognizer", "split", "probe", "gallery_subject"])["score"].max()
    best = best.reset_index()
    true = best.merge(long[["probe", "probe_subject"]].drop_duplicates(), on="probe")
    mine = true[true["gallery_subject"] == true["probe_subject"]]
    mine = mine.set_index(["recognizer", "split", "probe"])["score"].rename("true_score")
    joined = best.join(mine, on=["recognizer", "split", "probe"])
    others = joined["gallery_subject"] != joined["probe"].map(
        images.set_index("image_id")["subject"]
    )
    beats = (joined["score"] >= joined["true_score"]) & others
    rank = beats.groupby([joined["recognizer"], joined["split"], joined["probe"]]).sum() + 1
    got = pp.set_index(["recognizer", "split", "probe"])["rank"]
    assert len(got) == len(rank)
    assert (rank.reindex(got.index).to_numpy() == got.to_numpy()).all()


def test_polarity_higher_is_more_alike(saved):
    _, _, blocks, images, pp = saved
    long = scores_frame(blocks, images)
    b = long[long["recognizer"] == "beta-nn/cosine"]
    assert b.loc[b["genuine"], "score"].mean() > b.loc[~b["genuine"], "score"].mean()
    # the per-probe distance of the predicted subject is minus the probe's best score
    top = long.groupby(["recognizer", "split", "probe"])["score"].max()
    d = pp.set_index(["recognizer", "split", "probe"])["distance"]
    assert np.allclose(-top.reindex(d.index).to_numpy(), d.to_numpy())


def _independent_eer(gen, imp):
    """EER by scikit-learn's ROC: the FAR where FNR - FPR changes sign, interpolated."""
    y = np.r_[np.ones(gen.size), np.zeros(imp.size)]
    s = np.r_[gen, imp]
    s = np.where(np.isinf(s), np.nanmin(s[np.isfinite(s)]) - 1, s)  # sklearn wants finite
    fpr, tpr, _ = roc_curve(y, s, drop_intermediate=False)
    d = fpr - (1 - tpr)
    k = np.flatnonzero(d >= 0)[0]
    if d[k] == 0:
        return fpr[k]
    return fpr[k - 1] + d[k - 1] / (d[k - 1] - d[k]) * (fpr[k] - fpr[k - 1])


def test_eer_recomputed_from_saved_scores_by_an_independent_method(saved):
    run, _, blocks, images, _ = saved
    res = json.loads((run / "results.json").read_text())
    long = scores_frame(blocks, images)  # tidy: the conditions are its own columns, no join
    n = 0
    for name, rec in res["recognizers"].items():
        for cell in rec["cells"]:
            sel = long[
                (long["recognizer"] == name)
                & (long["gallery_pose"] == cell["gallery"]["pose"])
                & (long["probe_pose"] == cell["probe"]["pose"])
            ]
            gen = sel.loc[sel["genuine"], "score"].to_numpy()
            imp = sel.loc[~sel["genuine"], "score"].to_numpy()
            v = cell["verification"]
            assert (v["n_genuine"], v["n_impostor"]) == (gen.size, imp.size)
            assert v["eer"] == pytest.approx(_independent_eer(gen, imp), abs=1e-12)
            # and TAR at FAR 0.1 by counting over the score values as thresholds
            t = np.unique(np.r_[gen, imp, np.inf])
            best = max((gen >= x).mean() for x in t if (imp >= x).mean() <= 0.1)
            assert v["tar_at_far"]["0.1"] == pytest.approx(best)
            n += 1
    assert n == sum(len(r["cells"]) for r in res["recognizers"].values())


def test_verification_added_one_recognizer_at_a_time_is_that_of_the_run(saved):
    """add_verification on the kept scores, blocks in reverse order, gives every cell the
    verification the run wrote (and none to a recognizer without blocks)."""
    from shbmm.scoring.scores import add_verification

    run, _, blocks, images, pp = saved
    res = json.loads((run / "results.json").read_text())
    bare = json.loads(json.dumps(res))
    for rec in bare["recognizers"].values():
        for cell in rec["cells"]:
            cell.pop("verification")
    name = next(iter(bare["recognizers"]))
    keys = ["gallery_pose", "probe_pose"]
    add_verification(bare, blocks[::-1], images, pp, keys)
    assert bare["recognizers"] == res["recognizers"]
    for cell in bare["recognizers"][name]["cells"]:
        cell.pop("verification")
    add_verification(bare, [b for b in blocks if b.recognizer != name], images, pp, keys)
    assert not any("verification" in c for c in bare["recognizers"][name]["cells"])


def test_results_with_verification_follow_the_schema(tiny_run):
    jsonschema = pytest.importorskip("jsonschema")
    from shbmm.experiment.schema import results_schema

    doc = json.loads((tiny_run[0] / "results.json").read_text())
    jsonschema.validate(doc, results_schema())
    bad = json.loads(json.dumps(doc))
    cell = bad["recognizers"]["beta-nn/cosine"]["cells"][0]
    cell["verification"]["eer"] = 1.5
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, results_schema())


def test_nan_distances_become_minus_infinity():
    b = ScoreBlock.from_distances("r/x", "s", ["p"], ["g1", "g2"], [[0.5, np.nan]])
    assert b.scores.tolist() == [[-0.5, -np.inf]]


def test_a_round_trip_keeps_every_number(tmp_path):
    table = pd.DataFrame(
        {
            "image_id": ["a", "b", "c"],
            "subject": ["s0", "s1", "s0"],
            "pose": ["frontal"] * 3,
            "subset": [1, 2, 3],
        }
    )
    rng = np.random.default_rng(0)
    blocks = [
        ScoreBlock.from_distances(
            "beta-nn/cosine", "pose=frontal", ["c"], ["a", "b"], rng.normal(size=(1, 2))
        )
    ]
    save_scores(tmp_path / "scores.npz", blocks, table)
    back, images = load_scores(tmp_path / "scores.npz")
    assert back[0].scores.tolist() == blocks[0].scores.tolist()
    assert back[0].probe_ids.tolist() == ["c"] and back[0].gallery_ids.tolist() == ["a", "b"]
    assert images.set_index("image_id")["subset"].to_dict() == {"a": 1, "b": 2, "c": 3}


def test_the_checksum_follows_the_scores_and_results_json_records_it(saved, tmp_path):
    """results.json names the scores it was summarised with (``scores.sha256``): another run's
    scores.npz beside it can be told apart (shbmm.reporting.bob refuses it)."""
    run, res, blocks, images, _ = saved
    assert res["scores"]["sha256"] == scores_checksum(run / "scores.npz") == scores_checksum(run)
    save_scores(tmp_path / "same.npz", blocks, images)
    assert scores_checksum(tmp_path / "same.npz") == res["scores"]["sha256"]  # content, not bytes
    changed = [
        ScoreBlock(b.recognizer, b.split, b.probe_ids, b.gallery_ids, b.scores + 1) for b in blocks
    ]
    save_scores(tmp_path / "other.npz", changed, images)
    assert scores_checksum(tmp_path / "other.npz") != res["scores"]["sha256"]
    np.savez(tmp_path / "plain.npz", x=np.zeros(2))
    assert scores_checksum(tmp_path / "plain.npz") is None
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"bad\.npz: <file>: not a readable \.npz archive"):
        scores_checksum(tmp_path / "bad.npz")


def test_a_damaged_or_foreign_file_is_one_line_naming_it(tmp_path):
    bad = tmp_path / "scores.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"scores\.npz: <file>: not a readable \.npz archive"):
        load_scores(bad)
    other = tmp_path / "other.npz"
    save_checked_npz(other, {"x": np.zeros(2)})
    with pytest.raises(ValueError, match=r"other\.npz: polarity: not a shbmm scores file"):
        load_scores(other)


def test_blocks_past_the_limit_go_to_files_and_give_the_same_file_and_verification(
    saved, tmp_path, monkeypatch
):
    """ScoreBlocks maps every block to a scratch file once they pass its limit (the earlier
    ones too); the verification and scores.npz from the mapped blocks are those of the blocks
    in memory, and each mapped block's pages are given back after it is read."""
    import shbmm.scoring.scores as S

    run, res, blocks, images, pp = saved
    keys = ["gallery_pose", "probe_pose"]
    kept = S.ScoreBlocks(tmp_path / "scratch", limit=blocks[0].scores.nbytes + 1)
    kept.append(blocks[0])
    assert not kept.mapped and kept[0].scores is blocks[0].scores
    for b in blocks[1:]:
        kept.append(b)
    assert kept.mapped and len(kept) == len(blocks)
    assert all(isinstance(b.scores, np.memmap) for b in kept)
    assert all(np.array_equal(a.scores, b.scores) for a, b in zip(kept, blocks, strict=True))
    assert not list((tmp_path / "scratch").iterdir())  # nameless files: gone with the arrays
    released = []
    monkeypatch.setattr(S, "release", lambda a: released.append(a))
    bare = json.loads((run / "results.json").read_text())
    for rec in bare["recognizers"].values():
        for cell in rec["cells"]:
            cell.pop("verification")
    S.add_verification(bare, kept, images, pp, keys)
    assert bare["recognizers"] == res["recognizers"]
    assert [id(a) for a in released] == [id(b.scores) for b in kept]
    S.save_scores(tmp_path / "mapped.npz", kept, images)
    S.save_scores(tmp_path / "memory.npz", blocks, images)
    assert (tmp_path / "mapped.npz").read_bytes() == (tmp_path / "memory.npz").read_bytes()


def test_a_checked_npz_is_numpys_layout_and_gives_mapped_pages_back(tmp_path, monkeypatch):
    """save_checked_npz writes what numpy.savez writes (byte for byte) and releases each array
    after hashing it and after writing it."""
    import shbmm._util.io as io
    import shbmm._util.store as store

    arrays = {"a": np.arange(6.0).reshape(2, 3), "b": np.array(["x", "yz"]), "c": np.int64(3)}
    store.save_checked_npz(tmp_path / "ours.npz", arrays)
    digest = np.array(store.array_sha256(arrays))
    np.savez(tmp_path / "numpy.npz", **arrays, sha256=digest)
    assert (tmp_path / "ours.npz").read_bytes() == (tmp_path / "numpy.npz").read_bytes()
    store.save_checked_npz(tmp_path / "small.npz", arrays, compress=True)
    back = store.load_checked_npz(tmp_path / "small.npz")
    assert all(np.array_equal(back[k], v) for k, v in arrays.items())
    released = []
    monkeypatch.setattr(io, "release", lambda a: released.append(a.shape))
    monkeypatch.setattr(store, "release", lambda a: released.append(a.shape))
    store.save_checked_npz(tmp_path / "again.npz", arrays)
    assert len(released) == 3 + 4 and released.count((2, 3)) == 2  # hashed; written + sha256
