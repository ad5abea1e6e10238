"""Reports of finished runs.

Tables (tables), the HTML report and its figures (report, figures), the speed-accuracy chart
(speed), Lee et al. 2005's layout (lee2005), the regression gate (gate), the export to
bob.bio.base (bob) and runs as DataFrames (frames).
"""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__, ["tables", "figures", "speed", "lee2005", "report", "gate", "bob", "frames"]
)
