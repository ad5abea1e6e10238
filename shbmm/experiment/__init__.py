"""Experiment configuration: parse and validate, nothing else.

Protocol files (protocol) and where their images come from (sources), image tables and
gallery/probe splits (splitting), experiment files with the model-order sweep files that
``[model] auto`` names (config), the experiments that ship with the package, by name
(shipped), and the results.json schema (schema). Nothing here renders,
fits or scores.
"""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    [
        "protocol",
        "sources",
        "splitting",
        "config",
        "shipped",
        "schema",
    ],
)
