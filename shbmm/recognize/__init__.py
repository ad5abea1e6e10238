"""Face recognizers: NaN-aware nearest neighbour on beta, de-lit images and baselines (paper Sec.
4.2), and metrics learned on a world set of other identities."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__, ["align", "features", "neighbors", "learned", "learned_delit", "photometric", "lbp",
     "opencv_face", "baselines"]
)
