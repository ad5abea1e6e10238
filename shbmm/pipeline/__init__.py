"""The engine: :func:`evaluate` an experiment (engine).

An experiment's images are rendered or read, fitted (cached, in parallel, on Dask), featurised,
learned on and recognised. Work items (items) go to one backend per image source (synthetic,
disk, oracle), which fill fit-cache entries (entries, fitcache) for the runner (runner); the
model (models), the feature table (featuretable), the world set's learning (world), the
distances and per-probe rows (recognition, distcache), feature rows dearer than a fit
(featcache), Dask (cluster) and stage timing (stages) serve it.
"""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    [
        "cluster",
        "stages",
        "items",
        "entries",
        "featuretable",
        "fitcache",
        "distcache",
        "featcache",
        "models",
        "synthetic",
        "disk",
        "oracle",
        "runner",
        "world",
        "recognition",
        "engine",
    ],
)
