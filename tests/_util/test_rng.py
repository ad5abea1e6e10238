"""Named seeding: a draw depends on its names only."""

import hashlib

import numpy as np
import pytest

from shbmm._util.rng import identity_rngs, image_seed, named_rng


def draw_figure(rng, n=8):
    return rng.random(n)


def test_same_names_give_the_same_stream():
    np.testing.assert_array_equal(
        draw_figure(named_rng("gallery", 0, 3)), draw_figure(named_rng("gallery", 0, 3))
    )


def test_the_order_of_other_draws_does_not_matter():
    first_a = draw_figure(named_rng("a", 1))
    draw_figure(named_rng("b", 2), 1000)
    np.random.default_rng(0).random(50)
    b = named_rng("b", 2)
    a = named_rng("a", 1)
    draw_figure(b, 1000)
    np.testing.assert_array_equal(draw_figure(a), first_a)


@pytest.mark.parametrize(
    "other",
    [("gallery", 0, 4), ("gallery", 1, 3), ("Gallery", 0, 3), ("gallery", 0), ("gallery", 0, 3, 0)],
)
def test_different_names_give_different_streams(other):
    a, b = draw_figure(named_rng("gallery", 0, 3)), draw_figure(named_rng(*other))
    assert not np.allclose(a, b)


def test_names_are_joined_with_a_slash_and_hashed_as_documented():
    key = hashlib.sha256(b"gallery/0/3/side").digest()[:16]
    expected = np.random.default_rng(np.frombuffer(key, dtype=np.uint32))
    np.testing.assert_array_equal(
        draw_figure(named_rng("gallery", 0, 3, "side")), draw_figure(expected)
    )
    # ints and their strings are the same name
    np.testing.assert_array_equal(
        draw_figure(named_rng("gallery", "0", 3)), draw_figure(named_rng("gallery", 0, 3))
    )


def test_a_name_with_the_separator_is_refused():
    # ("gallery", "3/side") would otherwise be the generator of ("gallery", 3, "side")
    with pytest.raises(ValueError, match=r"names\[1\]: expected a name without '/', got '3/side'"):
        named_rng("gallery", "3/side")


def test_named_rng_needs_a_name():
    with pytest.raises(ValueError, match="names"):
        named_rng()


def test_image_seed_is_the_named_generator_of_the_image():
    np.testing.assert_array_equal(
        draw_figure(image_seed(5, "side", "f04", 2)), draw_figure(named_rng(5, "side", "f04", 2))
    )
    np.testing.assert_array_equal(
        draw_figure(image_seed(5, "side", "f04")), draw_figure(named_rng(5, "side", "f04", 0))
    )
    assert not np.allclose(
        draw_figure(image_seed(5, "side", "f04")), draw_figure(image_seed(5, "side", "f05"))
    )


@pytest.mark.parametrize(("namespace", "seed", "n"), [(0, 0, 1), (1, 7, 3), (2, 123456, 5)])
def test_identity_rngs_are_the_spawned_seed_sequence_streams(namespace, seed, n):
    got = identity_rngs(namespace, seed, n)
    children = np.random.SeedSequence([namespace, seed]).spawn(n)
    assert len(got) == n
    for g, child in zip(got, children, strict=True):
        np.testing.assert_array_equal(draw_figure(g), draw_figure(np.random.default_rng(child)))
    if n > 1:  # independent streams, not copies
        assert not np.allclose(
            draw_figure(identity_rngs(namespace, seed, n)[0]), draw_figure(got[1])
        )


def test_identity_rngs_depend_only_on_namespace_and_seed():
    a = [draw_figure(g) for g in identity_rngs(1, 7, 3)]
    draw_figure(named_rng("something", "else"), 100)
    b = [draw_figure(g) for g in identity_rngs(np.int64(1), 7.0, 3)]  # numpy and float ints alike
    np.testing.assert_array_equal(a, b)
    # the first children do not depend on how many are spawned
    np.testing.assert_array_equal(draw_figure(identity_rngs(1, 7, 5)[0]), a[0])
    assert not np.allclose(draw_figure(identity_rngs(0, 7, 1)[0]), a[0])  # namespace matters
