"""Similarity scores kept with a run (``<out>/scores.npz``) and the verification metrics of its
cells.

Polarity
--------
Scores are **similarities: higher is more alike**. shbmm's recognizers compute distances, and a
score is ``-distance``; a pair with no distance (too few shared features, a zero vector under
cosine) is ``-inf``, the score no threshold accepts. Ranking by score with ties against the
probe gives exactly the ranks of per_probe.csv (:mod:`shbmm.scoring.metrics`).

File layout
-----------
A checked ``.npz`` (:func:`shbmm._util.store.save_checked_npz`, no pickle), not deflated
(deflating slows a rerun more than the room it saves is worth):

================================= ==========================================================
``polarity``                      the sentence above, as a string
``image_id, subject``             (m,) str: every image scored in the run
``cond_<name>``                   (m,) the images' conditions (pose, illumination, kind, …)
``conditions``                    (c,) str: the condition names, in order
``block_recognizer, block_split`` (b,) str: recognizer and split of each block
``b<k>_scores``                   (p, g) float64: block k, row = probe, column = gallery image
``b<k>_probe, b<k>_gallery``      (p,), (g,) int32: rows of ``image_id``
================================= ==========================================================

One block is one recognizer on one split (gallery and its probes; a same-pose recognizer keeps
only the probes of the gallery's pose). :func:`load_scores` reads it back; :func:`scores_frame`
gives one row per (block, probe, gallery image).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pandas as pd

from shbmm._util.io import release, scratch_array
from shbmm._util.store import CHECKSUM_KEY, load_checked_npz, save_checked_npz
from shbmm._util.validation import fail
from shbmm.scoring.verification import verification_summary

__all__ = [
    "POLARITY",
    "SCORES_FILE",
    "SCORES_IN_MEMORY",
    "ScoreBlock",
    "ScoreBlocks",
    "add_verification",
    "cell_scores",
    "condition_columns",
    "keep_scores",
    "load_scores",
    "save_scores",
    "scores_checksum",
    "scores_frame",
]

#: File name of the scores inside a run folder.
SCORES_FILE = "scores.npz"
#: The polarity statement stored with the scores and in results.json.
POLARITY = "similarity: higher is more alike; score = -distance; -inf = no comparable features"
_CONDITIONS = ("pose", "illumination", "kind", "subset")
#: Bytes of kept scores a run holds in memory; beyond, :class:`ScoreBlocks` maps them to files.
SCORES_IN_MEMORY = 256 << 20


@dataclasses.dataclass(frozen=True)
class ScoreBlock:
    """One recognizer's similarities on one split.

    Attributes
    ----------
    recognizer, split : str
        ``"<preset>/<metric>"`` and the split's name.
    probe_ids, gallery_ids : (p,), (g,) ndarray of str
    scores : (p, g) float64 ndarray
        ``-distance``; ``-inf`` where the distance is NaN.
    """

    recognizer: str
    split: str
    probe_ids: np.ndarray
    gallery_ids: np.ndarray
    scores: np.ndarray

    @classmethod
    def from_distances(cls, recognizer, split, probe_ids, gallery_ids, distances) -> ScoreBlock:
        """The block of a (p, g) distance matrix (NaN becomes -inf)."""
        d = np.asarray(distances, dtype=np.float64)
        scores = np.where(np.isnan(d), -np.inf, -d)
        return cls(
            str(recognizer),
            str(split),
            np.asarray(probe_ids, dtype=str),
            np.asarray(gallery_ids, dtype=str),
            scores,
        )


class ScoreBlocks:
    """A run's score blocks as its recognizers compute them (``append``), in order.

    Once they total more than ``limit`` bytes, every block's scores are moved to a
    :func:`~shbmm._util.io.scratch_array` memory map in ``folder`` and its pages given back;
    the readers here (:func:`add_verification`, :func:`save_scores`) give them back again after
    each block, so the scores held in memory stay at about one block however many are kept.
    """

    def __init__(self, folder: str | os.PathLike, limit: int = SCORES_IN_MEMORY):
        self.folder, self.limit = Path(folder), int(limit)
        self.blocks: list[ScoreBlock] = []
        self.nbytes = 0
        self.mapped = False

    def append(self, block: ScoreBlock) -> None:
        self.nbytes += block.scores.nbytes
        if not self.mapped and self.nbytes > self.limit:  # from now on, every block in a file
            self.mapped = True
            self.blocks = [self._mapped(b) for b in self.blocks]
        self.blocks.append(self._mapped(block) if self.mapped else block)

    def _mapped(self, block: ScoreBlock) -> ScoreBlock:
        scores = scratch_array(block.scores.shape, block.scores.dtype, self.folder)
        scores[...] = block.scores
        release(scores)
        return dataclasses.replace(block, scores=scores)

    def __iter__(self):
        return iter(self.blocks)

    def __len__(self) -> int:
        return len(self.blocks)

    def __getitem__(self, i):
        return self.blocks[i]


def save_scores(path: str | os.PathLike, blocks: list[ScoreBlock], table: pd.DataFrame) -> Path:
    """Write score blocks with the ids, subjects and conditions of their images.

    Parameters
    ----------
    path : path-like
        Usually ``<out>/scores.npz``.
    blocks : list of ScoreBlock
    table : pandas.DataFrame
        The image table (``image_id``, ``subject``, the condition columns; ``file`` kept when
        there, for images on disk).
    """
    ids = [np.concatenate([b.probe_ids, b.gallery_ids]) for b in blocks]
    used = pd.unique(np.concatenate(ids)) if ids else np.array([], str)
    rows = table.set_index("image_id").loc[used]
    conds = [c for c in _CONDITIONS if c in rows.columns]
    row_of = pd.Series(np.arange(len(used), dtype=np.int32), index=used)
    arrays = {
        "polarity": np.array(POLARITY),
        "image_id": np.asarray(used, dtype=str),
        "subject": rows["subject"].to_numpy().astype(str),
        "conditions": np.array(conds, dtype=str),
        "block_recognizer": np.array([b.recognizer for b in blocks], dtype=str),
        "block_split": np.array([b.split for b in blocks], dtype=str),
    }
    for c in conds:
        col = rows[c].to_numpy()
        arrays[f"cond_{c}"] = col.astype(str) if col.dtype == object else col
    if "file" in rows.columns:  # images on disk: their files, relative to the data folder
        arrays["file"] = rows["file"].astype(str).str.replace("\\", "/").to_numpy().astype(str)
    for k, b in enumerate(blocks):
        arrays[f"b{k}_scores"] = b.scores
        arrays[f"b{k}_probe"] = row_of.loc[b.probe_ids].to_numpy()
        arrays[f"b{k}_gallery"] = row_of.loc[b.gallery_ids].to_numpy()
    return save_checked_npz(path, arrays)


def load_scores(path: str | os.PathLike) -> tuple[list[ScoreBlock], pd.DataFrame]:
    """Read a scores file.

    Parameters
    ----------
    path : path-like
        A ``scores.npz``, or the run folder holding one.

    Returns
    -------
    blocks : list of ScoreBlock
    images : pandas.DataFrame
        One row per image: ``image_id``, ``subject``, the condition columns and, for images
        read from disk, ``file`` (relative to the data folder, ``/``-separated).

    Raises
    ------
    ConfigError
        ``<path>: <file>: ...`` when the file is missing, damaged or not a scores file.
    """
    path = Path(path)
    path = path / SCORES_FILE if path.is_dir() else path
    z = load_checked_npz(path)
    if "polarity" not in z or str(z["polarity"]) != POLARITY:
        fail(path, "polarity", "not a shbmm scores file (no polarity statement)")
    images = pd.DataFrame(
        {
            "image_id": z["image_id"],
            "subject": z["subject"],
            **{c: z[f"cond_{c}"] for c in z["conditions"]},
            **({"file": z["file"]} if "file" in z else {}),
        }
    )
    ids = z["image_id"]
    blocks = [
        ScoreBlock(
            str(r), str(s), ids[z[f"b{k}_probe"]], ids[z[f"b{k}_gallery"]], z[f"b{k}_scores"]
        )
        for k, (r, s) in enumerate(zip(z["block_recognizer"], z["block_split"], strict=True))
    ]
    return blocks, images


def scores_checksum(path: str | os.PathLike) -> str | None:
    """The content checksum a scores file carries (:func:`~shbmm._util.store.save_checked_npz`'s
    SHA-256 of its arrays), read without reading the scores; None for a file without one.

    :func:`keep_scores` records it in results.json (``scores.sha256``), so a results.json and
    a scores file can be told to belong to one run; :func:`load_scores` verifies it against
    the arrays.

    Parameters
    ----------
    path : path-like
        A ``scores.npz``, or the run folder holding one.

    Returns
    -------
    str or None
        64 hexadecimal digits.

    Raises
    ------
    ConfigError
        ``<path>: <file>: not a readable .npz archive (...)``.
    """
    path = Path(path)
    path = path / SCORES_FILE if path.is_dir() else path
    try:
        with np.load(path, allow_pickle=False) as z:
            return str(z[CHECKSUM_KEY]) if CHECKSUM_KEY in z.files else None
    except Exception as exc:  # BadZipFile, OSError, a .npy (no members), ...
        fail(path, "<file>", f"not a readable .npz archive ({type(exc).__name__}: {exc})")


def condition_columns(images: pd.DataFrame) -> list[str]:
    """The condition columns of :func:`load_scores`' image table (not the id, the subject or a
    disk image's file)."""
    return [c for c in images.columns if c not in ("image_id", "subject", "file")]


def scores_frame(blocks: list[ScoreBlock], images: pd.DataFrame) -> pd.DataFrame:
    """All scores as one long table.

    Returns
    -------
    pandas.DataFrame
        One row per (block, probe, gallery image), tidy: ``recognizer, split, probe,
        probe_subject, probe_<condition>..., gallery, gallery_subject, gallery_<condition>...,
        genuine, score`` (similarity, higher is more alike), so one cell's scores are a filter
        on the condition columns, no join.
    """
    table = images.set_index("image_id")
    subj = table["subject"]
    conds = condition_columns(images)
    parts = []
    for b in blocks:
        p, g = b.scores.shape
        probe = np.repeat(b.probe_ids, g)
        gallery = np.tile(b.gallery_ids, p)
        ps, gs = subj.loc[probe].to_numpy(), subj.loc[gallery].to_numpy()
        parts.append(
            pd.DataFrame(
                {
                    "recognizer": b.recognizer,
                    "split": b.split,
                    "probe": probe,
                    "probe_subject": ps,
                    **{f"probe_{c}": table[c].loc[probe].to_numpy() for c in conds},
                    "gallery": gallery,
                    "gallery_subject": gs,
                    **{f"gallery_{c}": table[c].loc[gallery].to_numpy() for c in conds},
                    "genuine": ps == gs,
                    "score": b.scores.ravel(),
                }
            )
        )
    cols = [
        "recognizer",
        "split",
        "probe",
        "probe_subject",
        *[f"probe_{c}" for c in conds],
        "gallery",
        "gallery_subject",
        *[f"gallery_{c}" for c in conds],
        "genuine",
        "score",
    ]
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=cols)


_SEP = "\x1f"  # joins a cell's values into one key (no condition value holds it)


def _cell_key(values) -> str:
    return _SEP.join(map(str, values))


def _cell_keys(per_probe: pd.DataFrame, keys: list[str]) -> pd.Series:
    """The cell of each per-probe row (:func:`_cell_key` of its values), indexed by
    (recognizer, split, probe)."""
    parts = [per_probe[k].astype(str) for k in keys]
    key = parts[0].str.cat(parts[1:], sep=_SEP) if parts else pd.Series("", index=per_probe.index)
    index = pd.MultiIndex.from_frame(per_probe[["recognizer", "split", "probe"]].astype(str))
    return pd.Series(key.to_numpy(), index=index)


def cell_scores(blocks, images, per_probe, keys) -> dict:
    """Genuine and impostor scores of every cell.

    Parameters
    ----------
    blocks : list of ScoreBlock
    images : pandas.DataFrame
        ``image_id`` and ``subject`` (the image table, or :func:`load_scores`'s).
    per_probe : pandas.DataFrame
        The run's per-probe rows; they say which cell each probe of a split counts in.
    keys : list of str
        Its cell columns (``gallery_<c>`` then ``probe_<c>``).

    Returns
    -------
    dict
        ``(recognizer, cell key) -> [(split, genuine, impostor), ...]``, the cell key its values
        as strings joined by ``\\x1f``; every pair of a probe of the cell with every gallery
        image of its split, genuine when their subjects are equal.
    """
    return _cell_scores(blocks, _subjects(images), _cell_keys(per_probe, keys))


def _subjects(images: pd.DataFrame) -> pd.Series:
    return images.drop_duplicates("image_id").set_index("image_id")["subject"].astype(str)


def _cell_scores(blocks, subj: pd.Series, cell_of: pd.Series) -> dict:
    """:func:`cell_scores` given the images' subjects and the per-probe rows' cell keys."""
    out: dict = {}
    for b in blocks:
        idx = pd.MultiIndex.from_arrays(
            [[b.recognizer] * len(b.probe_ids), [b.split] * len(b.probe_ids), b.probe_ids]
        )
        cells = cell_of.reindex(idx).to_numpy()
        same = subj.loc[b.probe_ids].to_numpy()[:, None] == subj.loc[b.gallery_ids].to_numpy()
        for key in pd.unique(cells[pd.notna(cells)]):
            rows = cells == key
            s, m = b.scores[rows], same[rows]
            out.setdefault((b.recognizer, key), []).append((b.split, s[m], s[~m]))
        release(b.scores)  # a mapped block's pages (ScoreBlocks): one block at a time
    return out


def add_verification(results: dict, blocks, images, per_probe, keys) -> dict:
    """Add ``verification`` (:func:`~shbmm.scoring.verification.verification_summary`) to
    every cell of a results document with both genuine and impostor scores, and the top-level
    ``scores`` entry (file name and polarity); returns ``results``.

    One recognizer at a time: only its cells' genuine and impostor copies are held (all
    recognizers' copies together are as large as the scores themselves)."""
    subj, cell_of = _subjects(images), _cell_keys(per_probe, keys)
    for name, rec in results["recognizers"].items():
        by_cell = _cell_scores([b for b in blocks if b.recognizer == name], subj, cell_of)
        for cell in rec["cells"]:
            key = _cell_key([*cell["gallery"].values(), *cell["probe"].values()])
            parts = by_cell.pop((name, key), [])
            gen = np.concatenate([g for _, g, _ in parts]) if parts else np.array([])
            imp = np.concatenate([i for _, _, i in parts]) if parts else np.array([])
            del parts
            if gen.size and imp.size:
                cell["verification"] = verification_summary(gen, imp)
        del by_cell
    results["scores"] = {"file": SCORES_FILE, "polarity": POLARITY}
    return results


def keep_scores(results: dict, blocks, table, per_probe, protocol, out) -> Path:
    """Write ``<out>/scores.npz`` and add the cells' verification metrics to ``results``
    (:func:`add_verification`, cells by the protocol's ``cells_rows`` / ``cells_cols``) and
    the file's checksum (``results["scores"]["sha256"]``, :func:`scores_checksum`): what
    ties the results to these scores."""
    keys = [f"gallery_{c}" for c in protocol.cells_rows]
    keys += [f"probe_{c}" for c in protocol.cells_cols]
    add_verification(results, blocks, table, per_probe, keys)
    path = save_scores(Path(out) / SCORES_FILE, blocks, table)
    results["scores"]["sha256"] = scores_checksum(path)
    return path
