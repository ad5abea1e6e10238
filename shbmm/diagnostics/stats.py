"""How the synthetic identities differ: anthropometry, shape and albedo spread, image distances.

These numbers say whether the scene is as hard to recognise as real faces (REFERENCE.md): within
one population a linear facial dimension varies by 3-10 % (CV), and under lighting changes two
images of one face differ more than two faces under the same light (Moses, Adini & Ullman 1994),
which is why raw-pixel matching fails across illumination.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from shbmm.model import pca
from shbmm.scene.faces import GROUPS, MEASURES, SUBJECT, make_face, measure_face
from shbmm.scene.render import RenderOptions, prepare, rig_camera, shade
from shbmm.scene.rigs import get_rig

__all__ = ["REFERENCE_MEASURES", "anthropometry", "identity_spread", "image_spread", "pca_shares"]

#: Virdi, Wertheim & Naini (2019), first adult group of their Table 9: mean, SD (mm).
REFERENCE_MEASURES = {
    "en-en": (32.2, 1.9),
    "ex-ex": (98.2, 3.5),
    "al-al": (43.2, 3.8),
    "ch-ch": (55.9, 3.3),
    "zy-zy": (133.8, 4.6),
    "go-go": (106.6, 5.9),
    "n-sn": (51.0, 1.9),
    "sn-me": (76.4, 3.6),
    "sn-sto": (25.5, 1.3),
}


def anthropometry(seeds) -> pd.DataFrame:
    """Landmark distances measured on generated faces beside the published ones.

    Returns
    -------
    pandas.DataFrame
        One row per measure: reference mean, SD and CV; ours for the group modelled on that
        sample (``group a``) and for the whole mixed population.
    """
    faces = [make_face(int(s), namespace=SUBJECT) for s in seeds]
    m = pd.DataFrame([measure_face(f) for f in faces])
    group = np.array([f.params["group"] for f in faces])
    rows = []
    for k in MEASURES:
        ref_mean, ref_sd = REFERENCE_MEASURES[k]
        a = m.loc[group == GROUPS[0][0], k]
        rows.append(
            {
                "measure": k,
                "ref_mean": ref_mean,
                "ref_sd": ref_sd,
                "ref_cv": ref_sd / ref_mean,
                "group_a_mean": a.mean(),
                "group_a_sd": a.std(),
                "group_a_cv": a.std() / a.mean(),
                "all_mean": m[k].mean(),
                "all_sd": m[k].std(),
                "all_cv": m[k].std() / m[k].mean(),
            }
        )
    return pd.DataFrame(rows).set_index("measure")


def identity_spread(seeds) -> dict[str, float]:
    """Between-identity versus within-face spread of shape and albedo (front of the face).

    ``shape_between_mm``: RMS distance of a vertex from its population mean; ``albedo_between``:
    per-vertex SD of albedo across identities, relative to mean albedo, after removing each
    face's overall skin tone (a global gain a camera cannot tell from light); ``albedo_within``:
    spatial SD of albedo within one face, same units.
    """
    faces = [make_face(int(s), namespace=SUBJECT) for s in seeds]
    front = np.abs(faces[0].mesh.phi) < 1.2
    v = np.stack([f.vertices[front] for f in faces])
    a = np.stack([f.albedo[front] for f in faces])
    a_norm = a / a.mean(1, keepdims=True)
    return {
        "shape_between_mm": float(np.sqrt(((v - v.mean(0)) ** 2).sum(-1).mean())),
        "albedo_between": float(a_norm.std(0).mean()),
        "albedo_within": float(a_norm.std(1).mean()),
        "skin_tone_cv": float(a.mean(1).std() / a.mean()),
    }


def image_spread(seeds, *, rig: str = "pie", pose: str = "frontal") -> dict[str, float]:
    """Correlation distances ``1 - r`` between raw face images (pixels of the face).

    ``between``: different identities, same illumination; ``within``: same identity, different
    illuminations. ``within > between`` means raw pixels confuse lighting with identity.
    """
    r = get_rig(rig)
    ills = [k for k in r.illuminations if r.illuminations[k].direction is not None]
    imgs, masks = [], []
    for s in seeds:
        geom = prepare(make_face(int(s), namespace=SUBJECT), rig_camera(r, pose))
        per = [shade(geom, *r.lights(pose, k), options=RenderOptions(), seed=0).image for k in ills]
        imgs.append(np.stack(per))
        masks.append(geom.raster.mask)
    common = np.logical_and.reduce(masks)
    x = np.stack(imgs)[:, :, common].astype(float)  # (subjects, lights, pixels)
    x -= x.mean(-1, keepdims=True)
    x /= np.linalg.norm(x, axis=-1, keepdims=True) + 1e-12
    ns, nl = x.shape[:2]
    between = np.einsum("ikp,jkp->kij", x, x)[:, *np.tril_indices(ns, -1)]
    within = np.einsum("ikp,imp->ikm", x, x)[:, *np.tril_indices(nl, -1)]
    return {"between": float(1 - between.mean()), "within": float(1 - within.mean())}


def pca_shares(shapes: np.ndarray, shbs: np.ndarray, k: int = 10) -> dict[str, float]:
    """Share of the exemplars' variance held by the first ``k`` shape and SHB components."""
    _, _, s_sig = pca(shapes)
    _, _, b_sig = pca(shbs)
    return {
        "shape_top_k": float((s_sig[:k] ** 2).sum() / (s_sig**2).sum()),
        "shb_top_k": float((b_sig[:k] ** 2).sum() / (b_sig**2).sum()),
        "shb_first": float(b_sig[0] ** 2 / (b_sig**2).sum()),
    }
