"""``shbmm landmarks | landmarks-report``: faces and their landmarks found in a folder's images
(dlib), and the detector's accuracy against the synthetic truth."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from shbmm._util.validation import fail

__all__ = ["add_commands"]


def add_commands(sub) -> None:
    """Register this part's sub-commands on an argparse sub-parser set."""
    lm = sub.add_parser(
        "landmarks",
        help="find the face and its 68 (or 5) landmarks in every image of a folder (dlib)",
        description="Find the face and its landmarks in every image under FOLDER with dlib "
        "(pip install 'shbmm[detect]') and write one CSV row per file: its path, the box, the "
        "detector's score and x0..x67, y0..y67 (or x0..x4, y0..y4), which [data] landmarks "
        "reads; a file without a face has an empty row and the reason. Where a .pts file lies "
        "beside an image, the mean error against it is printed (pixels and share of the "
        "inter-ocular distance).",
    )
    lm.add_argument("folder", help="folder of images (searched at any depth)")
    lm.add_argument("--out", required=True, help="CSV file to write")
    lm.add_argument("--detector", choices=("hog", "mmod"), default="hog", help="dlib's detector")
    lm.add_argument(
        "--upsample", type=int, choices=range(4), default=1, help="times the image is doubled"
    )
    lm.add_argument("--points", type=int, choices=(68, 5), default=68, help="landmark layout")
    lm.add_argument(
        "--pts-origin",
        type=float,
        default=1.0,
        help="the .pts files' first pixel centre (1: 300-W and menpo's, counted from 1)",
    )
    lm.add_argument(
        "--cache",
        help="keep detections here (default $SHBMM_CACHE, else $XDG_CACHE_HOME/shbmm, "
        "else ~/.cache/shbmm)",
    )
    lm.set_defaults(func=_cmd_landmarks)

    lr = sub.add_parser(
        "landmarks-report",
        help="the landmark detector against the synthetic truth, by pose and light",
        description="Render subjects of a synthetic rig under all its poses and lights, detect "
        "the face and its 68 landmarks (dlib) and print, by pose and light subset: the share "
        "found, the error as a share of the inter-ocular distance (median, 90th percentile; "
        "of the faces found) and of a pose's pooled median landmarks, pixels and ms an image.",
    )
    lr.add_argument("--rig", choices=("yaleb", "pie"), default="yaleb", help="synthetic rig")
    lr.add_argument("--subjects", type=int, default=3, help="subjects 0 .. N-1")
    lr.add_argument("--side", type=int, default=128, help="square image size, pixels")
    lr.add_argument("--detector", choices=("hog", "mmod"), default="hog", help="dlib's detector")
    lr.add_argument(
        "--upsample", type=int, choices=range(4), default=1, help="times the image is doubled"
    )
    lr.add_argument("--out", help="also write the per-image rows to this CSV file")
    lr.set_defaults(func=_cmd_landmarks_report)


def _cmd_landmarks_report(args) -> int:
    from shbmm._util.io import atomic_write, check_output
    from shbmm._util.validation import check_int
    from shbmm.data.detect import Detector, require_dlib
    from shbmm.reporting.tables import markdown_table
    from shbmm.studies.detection import detection_accuracy, detection_summary

    check_int(None, "--subjects", args.subjects, low=1, high=1000)
    check_int(None, "--side", args.side, low=64, high=2048)
    out = check_output(args.out, folder=False) if args.out else None
    require_dlib(None, "landmarks-report")
    det = Detector(args.detector, args.upsample)
    rows = detection_accuracy(args.rig, subjects=range(args.subjects), detector=det, side=args.side)
    by = ("pose", "subset") if args.rig == "yaleb" else ("pose",)
    print(f"{det.describe()} on {args.rig} renders, {args.side} x {args.side} px")
    print(markdown_table(detection_summary(rows, by), index=False))
    if out is not None:
        atomic_write(out, rows.to_csv(index=False))
        print(f"wrote {out}")
    return 0


def _cmd_landmarks(args) -> int:
    import numpy as np

    from shbmm._util.io import atomic_write, check_output
    from shbmm._util.provenance import cache_root
    from shbmm.data.detect import Detector, detect_files, image_files, require_dlib
    from shbmm.data.detect import landmark_error as error
    from shbmm.data.ibug import read_pts

    folder = Path(args.folder)
    if not folder.is_dir():
        fail(None, args.folder, "no such folder")
    out = check_output(args.out, folder=False)
    files = image_files(folder)
    if not files:
        fail(None, args.folder, f"no image files ({', '.join(('.png', '.pgm', '.jpg'))}, ...)")
    require_dlib(None, "landmarks")
    det = Detector(args.detector, args.upsample, args.points)
    t = time.perf_counter()
    table = detect_files(files, folder, det, cache=cache_root(args.cache))
    seconds = time.perf_counter() - t
    atomic_write(out, table.to_csv(index=False))
    found = table["found"].to_numpy(bool)
    print(
        f"{len(table)} images, {found.sum()} faces found, {(~found).sum()} not, "
        f"{1e3 * seconds / len(table):.0f} ms an image ({det.describe()}); wrote {out}"
    )
    for r in table.loc[~found, ["path", "reason"]].itertuples(index=False):
        print(f"{r.path}: {r.reason}", file=sys.stderr)
    errors = []
    for f, row in zip(files, table.itertuples(index=False), strict=True):
        pts = f.with_suffix(".pts")
        if row.found and args.points == 68 and pts.is_file():
            xy = np.array([[getattr(row, f"x{i}"), getattr(row, f"y{i}")] for i in range(68)])
            try:
                truth = read_pts(pts, origin=args.pts_origin)
            except ValueError as exc:  # another layout (menpo's tongue.pts): not a face's
                print(f"{pts.name}: not compared ({exc})", file=sys.stderr)
                continue
            px, share = error(xy, truth)
            cu, cv = np.nanmean(truth, axis=0)  # the annotated face's centre: in the found box?
            same = bool(row.left <= cu <= row.right and row.top <= cv <= row.bottom)
            errors.append(
                {
                    "image": row.path,
                    "faces": int(row.faces),
                    "annotated_face": same,
                    "error_px": px,
                    "error_iod": share,
                }
            )
    if errors:
        import pandas as pd

        from shbmm.reporting.tables import markdown_table

        frame = pd.DataFrame(errors)
        print(f"against the {len(errors)} .pts files beside the images (the largest face each):")
        print(markdown_table(frame, index=False))
        same = frame[frame["annotated_face"]]
        print(
            f"{len(same)} of {len(frame)} found the annotated face; on those, mean error "
            f"{same['error_px'].mean():.2f} px, {same['error_iod'].mean():.3f} of the "
            "inter-ocular distance"
        )
    return 0
