"""Diagnostics: checks against the synthetic truth (truth), scene statistics (stats), benchmarks
(bench), two checkouts' runs side by side (compare) and figures."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__, ["bench", "compare", "figures", "stats", "truth"]
)
