"""The results.json contract (schema 1) as a JSON Schema shipped with the package.

The schema (draft 2020-12) is the file ``results.schema.json`` beside this module; it states every
field of the ``results.json`` that :func:`shbmm.pipeline.runner.run_experiment` writes, its
type, range and unit. Validating needs the third-party ``jsonschema`` package, which shbmm does not
depend on at run time (it is in the ``test`` extra)::

    import json, jsonschema
    from shbmm.experiment.schema import results_schema
    jsonschema.validate(json.load(open("results.json")), results_schema())
"""

from __future__ import annotations

import json
from importlib.resources import files

__all__ = ["RESULTS_SCHEMA_PATH", "results_schema"]

#: The schema file inside the installed package (a :class:`importlib.resources.abc.Traversable`).
RESULTS_SCHEMA_PATH = files("shbmm.experiment").joinpath("results.schema.json")


def results_schema() -> dict:
    """The JSON Schema of results.json, schema 1.

    Returns
    -------
    dict
        The parsed schema (a new dict on every call, so callers may modify it).

    See Also
    --------
    shbmm.reporting.gate.check_results : the regression gate that reads the same files.

    Examples
    --------
    >>> schema = results_schema()
    >>> schema["properties"]["schema_version"]["const"]
    1
    """
    return json.loads(RESULTS_SCHEMA_PATH.read_text(encoding="utf-8"))
