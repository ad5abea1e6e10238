"""Gallery/probe splits (shbmm.experiment.splitting): a protocol whose probes are only the
gallery images is refused, one line naming the key."""

import copy

import pytest

from shbmm.experiment.protocol import parse_protocol
from shbmm.experiment.splitting import image_table, splits

BASE = {
    "name": "t",
    "dataset": "synthetic-pie",
    "subjects": {"count": 2},
    "images": {"poses": ["frontal", "side"], "illuminations": ["f05", "f08"]},
    "gallery": {"illumination": "f08"},
    "probes": {"illuminations": ["f08"], "exclude_gallery": False},
    "cells": {"rows": ["pose"], "cols": ["pose"]},
}


def _protocol(**probes):
    doc = copy.deepcopy(BASE)
    doc["probes"].update(probes)
    return parse_protocol(doc, source="t.toml")


def test_probes_that_are_only_the_gallery_are_refused():
    """``exclude_gallery = false`` with probes = the gallery images: every probe matched itself
    and the run reported 100 % without a word."""
    p = _protocol(poses=["frontal"])
    with pytest.raises(ValueError) as info:
        splits(p, image_table(p))
    assert str(info.value) == (
        "t.toml: probes.exclude_gallery: false, and every probe of the gallery "
        "pose=frontal,illumination=f08 is one of its gallery images: each would match itself, "
        "100 % by construction; probe with other images"
    )


def test_probes_that_are_partly_the_gallery_are_kept():
    """The paper's way of counting (the gallery image a probe too) stays possible: the results
    count those probes (shbmm.scoring.summary.gallery_probes)."""
    p = _protocol()  # the side f08 images probe the frontal gallery, and the other way
    frontal, side = splits(p, image_table(p))
    for s in (frontal, side):
        own = s.probes["image_id"].isin(s.gallery["image_id"])
        assert own.sum() == 2 and (~own).sum() == 2
    p = _protocol(illuminations=["f05", "f08"], exclude_gallery=True)
    for s in splits(p, image_table(p)):
        assert not s.probes["image_id"].isin(s.gallery["image_id"]).any()
