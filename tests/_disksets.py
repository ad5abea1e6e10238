"""Small data sets on disk laid out as the real ones, from synthetic renders (test helper)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from shbmm.data.synthetic import landmark_columns, render_subject, true_ibug_points, write_archive
from shbmm.geometry.mesh import face_mesh
from shbmm.scene.rigs import get_rig

RES = 41  # the small model's mesh: renders share its vertices
#: Two lights of each Yale subset and the gallery light.
YALE_LIGHTS = [
    "A+000E+00",
    "A+005E+10",
    "A-010E+00",
    "A+000E+20",
    "A-025E+00",
    "A+000E-35",
    "A-050E+00",
    "A+060E+20",
    "A-070E+00",
    "A+085E+20",
    "A-095E+00",
]
PIE_LIGHTS = ["f01", "f05", "f08", "f11", "f14"]


def renders(subject: int, rig: str, pose: str, lights):
    """Renders of one subject and pose, and its own and 68-point landmarks."""
    rs = render_subject(subject, get_rig(rig), pose, list(lights), resolution=RES)
    return rs, rs[0].landmarks, true_ibug_points(rs[0].geometry)


def write_pgm(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.clip(np.rint(image), 0, 255).astype(np.uint8))


def write_pts(path: Path, points: np.ndarray) -> None:
    body = "\n".join(
        "nan nan" if not np.isfinite(p).all() else f"{float(p[0])!r} {float(p[1])!r}"
        for p in points
    )
    path.write_text(f"version: 1\nn_points: {len(points)}\n{{\n{body}\n}}\n")


def own_columns(lm: np.ndarray) -> dict:
    names = face_mesh(RES).landmark_names
    return dict(zip(landmark_columns(names), lm.ravel(), strict=True))


def cropped_yale(root: Path, subjects=(0, 1, 2), *, corrupt="yaleB02_P00A-050E+00.pgm"):
    """A CroppedYale folder (yaleBss/yaleBss_P00A..E...pgm, the ambient image), landmarks in a
    CSV per subject and pose (own set, exact), one file corrupt (truncated)."""
    rows = []
    for s in subjects:
        name = f"yaleB{s + 1:02d}"
        rs, lm, _ = renders(s, "yaleb", "frontal", ["ambient", *YALE_LIGHTS])
        for ill, r in zip(["ambient", *YALE_LIGHTS], rs, strict=True):
            stem = f"{name}_P00_Ambient" if ill == "ambient" else f"{name}_P00{ill}"
            write_pgm(root / name / f"{stem}.pgm", r.image)
        rows.append({"subject": name, "pose": "P00"} | own_columns(lm))
        (root / name / f"{name}_P00.info").write_text("not an image\n")
    bad = root / corrupt.split("_")[0] / corrupt
    bad.write_bytes(bad.read_bytes()[:200])  # a truncated PGM: header, part of the pixels
    pd.DataFrame(rows).to_csv(root / "landmarks.csv", index=False)
    return root


def pie_folder(root: Path, subjects=(0, 1, 2), *, corrupt="04002_05_08.png"):
    """A PIE-style folder <subject>_<camera>_<flash>.png with a 68-point .pts beside each image;
    one file corrupt (garbage)."""
    for s in subjects:
        for pose, cam in (("frontal", "27"), ("side", "05")):
            rs, _, ib = renders(s, "pie", pose, PIE_LIGHTS)
            for ill, r in zip(PIE_LIGHTS, rs, strict=True):
                stem = f"{4000 + s:05d}_{cam}_{ill[1:]}"
                write_pgm(root / f"{stem}.png", r.image)
                write_pts(root / f"{stem}.pts", ib)
    (root / corrupt).write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 20)
    return root


def manifest(root: Path, subjects=(0, 1, 2), *, corrupt="img/s001_side_f11.png"):
    """Images anywhere, one manifest.csv with own landmark columns; one listed file missing
    and one corrupt."""
    rows = []
    for s in subjects:
        for pose in ("frontal", "side"):
            rs, lm, _ = renders(s, "pie", pose, PIE_LIGHTS)
            for ill, r in zip(PIE_LIGHTS, rs, strict=True):
                rel = f"img/s{s:03d}_{pose}_{ill}.png"
                write_pgm(root / rel, r.image)
                kind = "ambient" if ill == "f01" else "single"
                rows.append(
                    {
                        "path": rel,
                        "subject": f"person{s}",
                        "pose": pose,
                        "illumination": ill,
                        "kind": kind,
                    }
                    | own_columns(lm)
                )
    (root / corrupt).write_bytes(b"")
    pd.DataFrame(rows).to_csv(root / "manifest.csv", index=False)
    return root / "manifest.csv"


def cropped_yale_archive(root: Path, subjects=(0, 1, 2), lights=YALE_LIGHTS):
    """A CroppedYale folder as the archive ships it, no landmarks (write_archive: 192 x 168
    PGMs, the ambient image), one image marked .bad (circulated copies mark corrupt images so)
    and the archive's clutter (an .info file per subject, a text file)."""
    write_archive(root, "croppedyale", subjects, illuminations=["ambient", *lights], resolution=RES)
    for s in subjects:
        (root / f"yaleB{s + 1:02d}" / f"yaleB{s + 1:02d}_P00.info").write_text("yaleB_P00.pgm\n")
    bad = root / "yaleB01" / f"yaleB01_P00{lights[1]}.pgm"
    bad.rename(bad.with_name(bad.name + ".bad"))
    (root / "README.txt").write_text("The Extended Yale Face Database B, cropped.\n")
    return root


def pie_archive(root: Path, subjects=(0, 1, 2), lights=PIE_LIGHTS):
    """A CMU-PIE-named folder, no landmarks (write_archive: <subject>_<camera>_<flash>.jpg,
    cameras 27, 05, 22), one file truncated."""
    write_archive(root, "pie", subjects, illuminations=list(lights), resolution=RES)
    bad = root / f"{4001:05d}_27_{lights[2][1:]}.jpg"
    bad.write_bytes(bad.read_bytes()[:300])
    return root
