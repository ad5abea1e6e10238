"""Export a finished run to the file formats of Idiap's bob.bio.base and bob.measure
(``shbmm export bob RUN --out DIR``).

Layout written under ``DIR``
----------------------------
``<experiment>/<cell>/dev/for_enrolling.csv``, ``…/for_probing.csv``
    One protocol of bob.bio.base's ``CSVDatabase`` per cell (``dataset_protocols_path =
    DIR/<experiment>``, ``protocol = <cell>``): the cell's gallery images (enrolled) and its
    probes, one row per image with ``key, subject_id, template_id`` and the condition columns
    (``pose, illumination, kind, subset``); for images read from disk also ``path``, the
    file relative to the run's data folder (results.json's ``provenance.data.path``, or the
    manifest's folder), extension included: a Bob pipeline reads the same images with
    ``original_directory`` = that folder and ``original_extension = ""``, and its scores can be
    compared with these (:func:`export_bob` returns the folder as ``original_directory``).
    Every image is its own template (``template_id =
    key = image_id``): the harness compares images, and a subject's score is its best image's.
``<experiment>/<cell>/norm/train_world.csv``
    For a run with a world set (its ``world.csv``): the world images the learned recognizers
    learned on, in the same columns, as bob.bio.base's ``train_world`` group; never gallery or
    probe.
``scores/<recognizer>/<cell>.csv``
    bob.bio.base's CSV score format (the columns of its ``CSVScoreWriter``): one row per
    (probe, gallery image) with ``probe_template_id, probe_subject_id, bio_ref_template_id,
    bio_ref_subject_id``, the condition columns of both (``probe_pose, …, bio_ref_pose, …``),
    ``probe_key`` (the column bob.bio.base's CMC loader takes as the probe's label) and
    ``score``.
``scores/<recognizer>/<cell>.txt``
    The four-column text format (``bob.bio.base.score.load.four_column``): ``claimed_id
    real_id test_label score`` = ``bio_ref_subject_id probe_subject_id probe_key score``,
    separated by single spaces.

``<recognizer>`` is ``"<preset>/<metric>"`` as in results.json, so it is two folders. The cell
name is the cell's gallery values, ``-to-``, its probe values (``frontal-to-side``; a number is
prefixed with its condition, ``all-to-subset3``; no values is ``all``). A cell whose gallery
rotates (``illumination = "each"``) gets one protocol and one score file per gallery choice,
``<cell>@<illumination>``.

Scores are similarities (higher is more alike, :data:`shbmm.scoring.scores.POLARITY`), as bob
expects; an incomparable pair is ``-inf``. Ranking each probe's scores with ties against the
probe (bob.measure's ``recognition_rate`` counts negatives ``>=`` the best positive) gives the
rank-1 rate of results.json.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pandas as pd

from shbmm._util.io import atomic_write, check_output
from shbmm._util.validation import check_name, fail
from shbmm.scoring.scores import SCORES_FILE, condition_columns, load_scores, scores_checksum

__all__ = ["cell_name", "export_bob"]


def _part(key: str, value) -> str:
    text = f"{key}{value}" if isinstance(value, int | float) else str(value)
    return re.sub(r"[^A-Za-z0-9_.+-]", "_", text)


def cell_name(gallery: dict, probe: dict) -> str:
    """File-name-safe name of a cell (module docstring): ``frontal-to-side``.

    Parameters
    ----------
    gallery, probe : dict
        A results.json cell's ``gallery`` and ``probe`` conditions.

    Examples
    --------
    >>> cell_name({"pose": "frontal"}, {"pose": "side"})
    'frontal-to-side'
    >>> cell_name({}, {"subset": 3})
    'all-to-subset3'
    """
    g = "_".join(_part(k, v) for k, v in gallery.items()) or "all"
    p = "_".join(_part(k, v) for k, v in probe.items()) or "all"
    return "all" if (g, p) == ("all", "all") else f"{g}-to-{p}"


def _split_conditions(name: str) -> dict:
    """``'pose=frontal,illumination=f08'`` -> ``{'pose': 'frontal', 'illumination': 'f08'}``."""
    return dict(part.split("=", 1) for part in name.split(",") if "=" in part)


def _read_run(run: Path) -> dict:
    path = run / "results.json"
    if not path.is_file():
        fail(run, "results.json", "not found (RUN must be a finished `shbmm run` output folder)")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        fail(path, "<file>", f"not valid JSON ({exc})")
    if not isinstance(doc, dict) or not isinstance(doc.get("recognizers"), dict):
        fail(path, "recognizers", "missing: not a shbmm results document")
    if not (run / SCORES_FILE).is_file():
        fail(
            run,
            SCORES_FILE,
            "not found (the run was written before scores were kept: run `shbmm run` again)",
        )
    return doc


def _read_world(run: Path, conds: list[str]) -> pd.DataFrame | None:
    """The run's world images (``world.csv``, indexed by image id), None without a world set."""
    path = run / "world.csv"
    if not path.is_file():
        return None
    try:
        world = pd.read_csv(path, dtype=str)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        fail(path, "<file>", f"not a readable CSV ({type(exc).__name__}: {exc})")
    missing = sorted({"image_id", "subject", *conds} - set(world.columns))
    if missing:
        fail(
            path, "<file>", f"expected the columns image_id, subject and {conds}; missing {missing}"
        )
    return world.set_index("image_id")


def _frame(ids, images: pd.DataFrame, conds: list[str]) -> pd.DataFrame:
    rows = images.loc[ids]
    files = {"path": rows["file"].to_numpy()} if "file" in rows.columns else {}
    return pd.DataFrame(
        {
            "key": ids,
            **files,
            "subject_id": rows["subject"].to_numpy(),
            "template_id": ids,
            **{c: rows[c].to_numpy() for c in conds},
        }
    )


def _score_table(block, rows: np.ndarray, images: pd.DataFrame, conds: list[str]) -> pd.DataFrame:
    """Bob's CSV score rows of the probes ``rows`` of a block: every probe x gallery image."""
    probes, gallery = block.probe_ids[rows], block.gallery_ids
    p, g = len(probes), len(gallery)
    pi, gi = images.loc[np.repeat(probes, g)], images.loc[np.tile(gallery, p)]
    return pd.DataFrame(
        {
            "probe_template_id": pi.index.to_numpy(),
            "probe_subject_id": pi["subject"].to_numpy(),
            "bio_ref_template_id": gi.index.to_numpy(),
            "bio_ref_subject_id": gi["subject"].to_numpy(),
            **{f"probe_{c}": pi[c].to_numpy() for c in conds},
            **{f"bio_ref_{c}": gi[c].to_numpy() for c in conds},
            "probe_key": pi.index.to_numpy(),
            "score": block.scores[rows].ravel(),
        }
    )


def _rank1(block, rows: np.ndarray, subjects: pd.Series) -> int:
    """Probes ``rows`` of a block right at rank 1 by bob.measure's rule (module docstring):
    no impostor score ``>=`` the best genuine one."""
    scores = block.scores[rows]
    same = (
        subjects.loc[block.probe_ids[rows]].to_numpy()[:, None]
        == subjects.loc[block.gallery_ids].to_numpy()[None, :]
    )
    best = np.where(same, scores, -np.inf).max(axis=1, initial=-np.inf)
    beaten = np.any(~same & (scores >= best[:, None]), axis=1)
    return int(np.sum(same.any(axis=1) & ~beaten))


def _plan(run: Path, doc: dict, blocks, images: pd.DataFrame, world) -> list:
    """Every score file to write, ``(recognizer, name parts, cell, file name, block, rows)``,
    after checking that results.json, scores.npz and world.csv are one run's.

    The checks, each failing with one line naming the file that does not match results.json:
    the checksum results.json records of its scores (``scores.sha256``, current runs); the
    recognizers; per cell, its probe count and its rank-1 rate recomputed from the scores by
    bob.measure's rule (files of runs that kept no checksum are still told apart); the world
    set's image count (``provenance.world.images``). Two cells whose file names would be
    equal are refused too: no file of the export overwrites another.
    """
    res_path, scores_path = run / "results.json", run / SCORES_FILE
    other = "the two files are of different runs (copy both from one run, or run it again)"
    kept = doc.get("scores")
    want = kept.get("sha256") if isinstance(kept, dict) else None
    have = scores_checksum(scores_path)
    if want is not None and have != want:
        fail(
            scores_path,
            "sha256",
            f"its checksum {str(have)[:12]}… is not the {str(want)[:12]}… that {res_path} "
            f"records: {other}",
        )
    if not doc["recognizers"]:
        fail(res_path, "recognizers", "empty: the run has no result to export")
    names = set(doc["recognizers"])
    scored = set(b.recognizer for b in blocks)
    if scored != names:
        fail(
            scores_path,
            "block_recognizer",
            f"scores the recognizers {sorted(scored)}, {res_path} has {sorted(names)}: {other}",
        )
    prov = doc.get("provenance")
    of_world = prov.get("world") if isinstance(prov, dict) else None
    learned_on = of_world.get("images") if isinstance(of_world, dict) else None
    if world is not None and learned_on != len(world):
        said = "no world set" if learned_on is None else f"a world set of {learned_on} images"
        fail(
            run / "world.csv",
            "<file>",
            f"lists {len(world)} world images; {res_path} records {said}",
        )
    subjects = images["subject"].astype(str)
    plan, taken = [], {}
    for rec_name, rec in doc["recognizers"].items():
        parts = [check_name(res_path, "recognizers", p) for p in rec_name.split("/")]
        mine = [b for b in blocks if b.recognizer == rec_name]
        for cell in rec["cells"]:
            g_keys, p_keys = list(cell["gallery"]), list(cell["probe"])
            want_g = [str(v) for v in cell["gallery"].values()]
            want_p = [str(v) for v in cell["probe"].values()]
            hits = []
            for b in mine:
                split = _split_conditions(b.split)
                if [split.get(k) for k in g_keys] != want_g:
                    continue
                probe_rows = images.loc[b.probe_ids]
                rows = np.ones(len(b.probe_ids), bool)
                for k, v in zip(p_keys, want_p, strict=True):
                    rows &= probe_rows[k].astype(str).to_numpy() == v
                if rows.any():
                    hits.append((b, rows, split))
            base = cell_name(cell["gallery"], cell["probe"])
            n = sum(int(rows.sum()) for _, rows, _ in hits)
            right = sum(_rank1(b, rows, subjects) for b, rows, _ in hits)
            acc = right / n if n else float("nan")
            if n != cell["n_probes"] or not np.isclose(acc, cell["accuracy"], rtol=0, atol=1e-9):
                fail(
                    scores_path,
                    f"recognizers.{rec_name}",
                    f"cell {base}: {n} probes, rank-1 {acc:.4f} from these scores; "
                    f"{cell['n_probes']} probes, {cell['accuracy']:.4f} in {res_path}: {other}",
                )
            for b, rows, split in hits:
                name = base if len(hits) == 1 else f"{base}@{split.get('illumination', b.split)}"
                name = re.sub(r"[^A-Za-z0-9_.@+-]", "_", name)
                if (rec_name, name) in taken:  # file names made safe: never one for two
                    fail(
                        res_path,
                        f"recognizers.{rec_name}.cells",
                        f"the scores of splits {taken[rec_name, name]!r} and {b.split!r} "
                        f"would both be written as {name}",
                    )
                taken[rec_name, name] = b.split
                plan.append((rec_name, parts, cell, name, b, rows))
    if not plan:  # recognizers without cells: never "wrote 0 files" into a folder not made
        fail(res_path, "recognizers", "no cell: the run has no result to export")
    return plan


def export_bob(run: str | os.PathLike, out: str | os.PathLike) -> dict:
    """Write a run's splits and scores in bob.bio.base's formats (module docstring).

    Everything is read and checked before the first file is written: results.json,
    scores.npz and world.csv must be one run's (the checksum results.json records of its
    scores; the recognizers; each cell's probe count and its rank-1 rate recomputed from the
    scores, so that files of runs written before the checksum are told apart too; the world
    set's size), no two score files may share a name, and the export is never empty.

    Parameters
    ----------
    run : path-like
        A ``shbmm run`` output folder (results.json and scores.npz).
    out : path-like
        Output folder (created; existing files of the same names are replaced).

    Returns
    -------
    dict
        ``protocols``: cell name -> its protocol folder; ``scores``: (recognizer, cell name) ->
        (csv path, txt path); ``accuracy``: (recognizer, cell name) -> the results.json
        accuracy of the cell the file belongs to.

    Raises
    ------
    ConfigError
        ``<run>: results.json: not found ...``, ``<run>: scores.npz: not found ...``, or a
        damaged scores file; ``<run>/scores.npz: ...: ... the two files are of different
        runs`` when results.json and the scores do not belong together (their checksum,
        recognizers, a cell's probes or rank-1 rate), ``<run>/world.csv: ...`` for a world
        file of another run; ``--out: ...`` for an output that cannot be written.
    """
    run, out = Path(run), check_output(out)
    doc = _read_run(run)
    experiment = check_name(run / "results.json", "experiment", doc.get("experiment"))
    blocks, images = load_scores(run / SCORES_FILE)
    conds = condition_columns(images)
    images = images.set_index("image_id")
    world = _read_world(run, conds)
    plan = _plan(run, doc, blocks, images, world)  # nothing is written before this passes
    data = doc.get("provenance", {}).get("data") or {}
    root = Path(data["path"]) if "path" in data else None
    if root is not None and data.get("kind") == "manifest":
        root = root.parent  # a manifest's files are relative to its folder
    result = {"protocols": {}, "scores": {}, "accuracy": {}, "original_directory": root}
    for rec_name, parts, cell, name, b, rows in plan:
        if name not in result["protocols"]:
            dev = out / experiment / name / "dev"
            atomic_write(
                dev / "for_enrolling.csv",
                _frame(b.gallery_ids, images, conds).to_csv(index=False),
            )
            atomic_write(
                dev / "for_probing.csv",
                _frame(b.probe_ids[rows], images, conds).to_csv(index=False),
            )
            if world is not None:
                atomic_write(
                    dev.parent / "norm" / "train_world.csv",
                    _frame(list(world.index), world, conds).to_csv(index=False),
                )
            result["protocols"][name] = dev.parent
        table = _score_table(b, rows, images, conds)
        folder = out.joinpath("scores", *parts)
        four = table[["bio_ref_subject_id", "probe_subject_id", "probe_key", "score"]]
        csv = atomic_write(folder / f"{name}.csv", table.to_csv(index=False))
        txt = atomic_write(folder / f"{name}.txt", four.to_csv(sep=" ", header=False, index=False))
        result["scores"][rec_name, name] = (csv, txt)
        result["accuracy"][rec_name, name] = cell["accuracy"]
    return result
