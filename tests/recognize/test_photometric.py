"""Photometric normalisations: Tan-Triggs against an independent recomputation of Bob's chain
and its analytic properties, histogram equalisation, the weighted-Gaussian self-quotient image
against a brute-force definition and its edge-preserving property."""

import numpy as np
import pytest
from scipy import ndimage

from shbmm._util.validation import ConfigError
from shbmm.recognize import histeq, self_quotient, tan_triggs, weighted_gaussian


def _image(seed=0, shape=(24, 20)):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return 40 + 120 * np.exp(-((xx - 8.0) ** 2 + (yy - 10.0) ** 2) / 60) + rng.uniform(0, 30, shape)


def _tan_triggs_by_hand(img, gamma=0.2, s0=1.0, s1=2.0, size=5, tau=10.0, alpha=0.1):
    """Bob's compute_tan_triggs written out: normalised 5-tap Gaussians, reflect-101 border."""
    t = np.arange(size) - size // 2

    def blur(x, s):
        g = np.exp(-(t**2) / (2 * s**2))
        g /= g.sum()
        return ndimage.correlate(x, np.outer(g, g), mode="mirror")  # mirror = reflect-101

    x = img**gamma
    d = blur(x, s0) - blur(x, s1)
    d = d / np.mean(np.abs(d) ** alpha) ** (1 / alpha)
    d = d / np.mean(np.minimum(tau, np.abs(d)) ** alpha) ** (1 / alpha)
    return tau * np.tanh(d / tau)


@pytest.mark.parametrize("kw", [{}, {"gamma": 1.0, "sigma1": 3.0, "size": 7, "threshold": 2.0}])
def test_tan_triggs_is_bobs_chain(kw):
    img = _image()
    ref = {"gamma": 0.2, "s0": 1.0, "s1": 2.0, "size": 5, "tau": 10.0, "alpha": 0.1}
    ref.update(
        {
            "gamma": kw.get("gamma", 0.2),
            "s1": kw.get("sigma1", 2.0),
            "size": kw.get("size", 5),
            "tau": kw.get("threshold", 10.0),
        }
    )
    np.testing.assert_allclose(tan_triggs(img, **kw), _tan_triggs_by_hand(img, **ref), atol=1e-9)


def test_tan_triggs_defaults_are_bob_bio_faces():
    import inspect

    sig = inspect.signature(tan_triggs).parameters
    got = {k: sig[k].default for k in ("gamma", "sigma0", "sigma1", "size", "threshold", "alpha")}
    assert got == {
        "gamma": 0.2,
        "sigma0": 1.0,
        "sigma1": 2.0,
        "size": 5,
        "threshold": 10.0,
        "alpha": 0.1,
    }


def test_tan_triggs_analytic_properties():
    img = _image(1)
    out = tan_triggs(img)
    # a global gain k scales I^gamma by k^gamma; the contrast equalisation divides it out
    for gamma in (1.0, 0.2):
        np.testing.assert_allclose(
            tan_triggs(7.5 * img, gamma=gamma), tan_triggs(img, gamma=gamma), atol=1e-9
        )
    spiky = img.copy()
    spiky[5, 5] = 1e6  # an extreme outlier is compressed to the threshold (tanh), no further
    for tau in (10.0, 0.5):
        out_tau = tan_triggs(spiky, threshold=tau)
        assert np.abs(out_tau).max() <= tau and out_tau[5, 5] > 0.99 * tau
    assert np.abs(out).max() < 10
    # DoG sign (inner minus outer): a bright dot on a flat field is positive at its centre
    dot = np.full((15, 15), 50.0)
    dot[7, 7] = 200
    d = tan_triggs(dot)
    assert d[7, 7] > 0 and d[7, 7] == d.max()
    assert np.array_equal(tan_triggs(np.full((9, 9), 80.0)), np.zeros((9, 9)))  # constant: zeros
    stack = np.stack([img, 2 * img + 1])
    np.testing.assert_allclose(tan_triggs(stack)[1], tan_triggs(stack[1]))  # stacks image-wise


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"size": 4}, "size: expected an odd kernel side, got 4"),
        ({"gamma": 0}, "gamma:"),
        ({"image": -np.ones((5, 5))}, "image: contains negative grey levels"),
        ({"image": np.full((5, 5), np.nan)}, "image: contains NaN"),
        ({"image": np.ones(5)}, "image: expected an (H, W) image or an (m, H, W) stack"),
    ],
)
def test_bad_input_is_one_line(kw, message):
    img = kw.pop("image", np.ones((6, 6)))
    with pytest.raises(ConfigError) as info:
        tan_triggs(img, **kw)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_histeq_is_monotone_and_spans_the_range():
    img = _image(2)
    out = histeq(img)
    assert out.shape == img.shape and out.min() == 0 and out.max() == 255
    u8 = np.clip(np.rint(img), 0, 255)
    order = np.argsort(u8.ravel(), kind="stable")
    assert (np.diff(out.ravel()[order]) >= 0).all()  # order preserving
    # equalised: the cumulative histogram is close to a straight line
    cdf = np.searchsorted(np.sort(out.ravel()), np.arange(256), side="right") / out.size
    assert np.abs(cdf - np.arange(256) / 255).max() < 0.1


def _weighted_by_hand(img, sigma, r):
    pad = np.pad(img, r, mode="symmetric")
    t = np.arange(-r, r + 1)
    g = np.exp(-(t[:, None] ** 2 + t[None, :] ** 2) / (2 * sigma**2))
    out = np.empty_like(img)
    for i in range(img.shape[0]):  # the definition, pixel by pixel
        for j in range(img.shape[1]):
            w = pad[i : i + 2 * r + 1, j : j + 2 * r + 1]
            above = w >= w.mean()
            keep = above if above.sum() >= w.size / 2 else ~above
            out[i, j] = (g * keep * w).sum() / (g * keep).sum()
    return out


def test_weighted_gaussian_is_the_definition():
    img = _image(3, (11, 9))
    for sigma, r in ((1.0, 2), (2.0, 4)):
        np.testing.assert_allclose(
            weighted_gaussian(img, sigma=sigma, radius=r),
            _weighted_by_hand(img, sigma, r),
            rtol=1e-12,
        )
    ref = np.mean(
        [
            np.log1p(img) - np.log1p(_weighted_by_hand(img, s, int(np.ceil(2 * s))))
            for s in (1.0, 1.5, 2.0)
        ],
        axis=0,
    )
    np.testing.assert_allclose(self_quotient(img), ref, rtol=1e-10)


def test_self_quotient_does_not_cross_edges():
    step = np.full((16, 16), 10.0)
    step[:, 8:] = 200.0
    # each window's majority is its centre's side: the weighted smoothing keeps the edge
    assert np.abs(self_quotient(step)).max() < 1e-12
    plain = np.log1p(step) - np.log1p(ndimage.gaussian_filter(step, 2.0, mode="mirror"))
    assert np.abs(plain).max() > 0.3  # plain I / (G * I) makes a halo at the edge
    assert np.abs(self_quotient(np.full((8, 8), 3.0))).max() < 1e-12
    with pytest.raises(ConfigError, match="sigmas: expected at least one scale"):
        self_quotient(step, sigmas=())
