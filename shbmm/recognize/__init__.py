"""Face recognizers: NaN-aware nearest neighbour (neighbors) on beta, de-lit images and the
harmonic subspace (harmonic), 2-D baselines on aligned crops (align, photometric, lbp,
opencv_face, baselines), a deep baseline (deep: dlib's ResNet descriptor), metrics learned on a
world set of other identities (learned, learned_delit), and the named presets (presets; paper
Sec. 4.2)."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    [
        "align",
        "features",
        "neighbors",
        "presets",
        "learned",
        "learned_delit",
        "harmonic",
        "photometric",
        "lbp",
        "opencv_face",
        "baselines",
        "deep",
    ],
)
