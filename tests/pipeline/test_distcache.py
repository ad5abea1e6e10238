"""The distance cache (shbmm.pipeline.distcache): keys that see every input, entries read
back exactly, damaged ones recomputed, and a rerun that changes one recognizer computes only
that recognizer's distances."""

import logging

import numpy as np
import pytest

from shbmm.pipeline.distcache import cached_distances, distance_key

PROBES, GALLERY = ["a" * 64, "b" * 64, "c" * 64], ["d" * 64, "e" * 64]


@pytest.mark.slow
def test_the_key_sees_recognizer_params_and_the_images_in_order():
    base = distance_key("beta-nn/cosine", {}, PROBES, GALLERY)
    assert len(base) == 64 and base == distance_key("beta-nn/cosine", {}, PROBES, GALLERY)
    others = [
        distance_key("beta-nn/euclidean", {}, PROBES, GALLERY),
        distance_key("beta-nn/cosine", {"scale": [1.0]}, PROBES, GALLERY),
        distance_key("beta-nn/cosine", {}, PROBES[::-1], GALLERY),
        distance_key("beta-nn/cosine", {}, PROBES[:2], GALLERY),
        distance_key("beta-nn/cosine", {}, PROBES, GALLERY[::-1]),
        distance_key("beta-nn/cosine", {}, PROBES + GALLERY[:1], GALLERY[1:]),
    ]
    assert len({base, *others}) == 7


def test_computed_once_then_read_back_exactly(tmp_path):
    calls = []
    dist = np.array([[0.5, np.nan], [1.0, 2.0], [0.0, 3.25]])

    def compute():
        calls.append(1)
        return dist

    key = distance_key("x/y", {}, PROBES, GALLERY)
    first = cached_distances(compute, key, (3, 2), tmp_path)
    again = cached_distances(compute, key, (3, 2), tmp_path)
    assert len(calls) == 1 and first[2] is False and again[2] is True
    np.testing.assert_array_equal(again[0], dist)  # NaN where NaN
    assert again[1] == first[1] >= 0  # the time of the computation, kept
    assert cached_distances(compute, key, (3, 2), None)[2] is False and len(calls) == 2
    assert not (tmp_path / "distances").exists() or len(list(tmp_path.rglob("*.arrays"))) == 1


@pytest.mark.parametrize("damage", ["flip", "shape"])
def test_a_damaged_entry_is_reported_removed_and_recomputed(damage, tmp_path, caplog):
    dist = np.arange(6.0).reshape(3, 2)
    key = distance_key("x/y", {}, PROBES, GALLERY)
    cached_distances(lambda: dist, key, (3, 2), tmp_path)
    (path,) = tmp_path.rglob("*.arrays")
    shape = (3, 2)
    if damage == "flip":
        data = bytearray(path.read_bytes())
        data[-64] ^= 0x10  # in the distances
        path.write_bytes(bytes(data))
    else:  # a whole, checked entry, but not of these probes and gallery
        shape = (2, 3)
    with caplog.at_level(logging.WARNING, logger="shbmm.cache"):
        got, _, cached = cached_distances(lambda: dist.reshape(shape), key, shape, tmp_path)
    assert not cached and got.shape == shape
    (line,) = [r.getMessage() for r in caplog.records]
    assert str(path) in line and line.endswith("removed and recomputed")
    assert ("crc32" if damage == "flip" else "dist: expected shape (2, 3)") in line
    assert cached_distances(lambda: 1 / 0, key, shape, tmp_path)[2]  # stored again, good
