"""report.json's schema (``report.schema.json`` beside this module, JSON
Schema draft 2020-12) and its check.

Every report the builder makes (:mod:`.build`) is checked before it is
written, so a key that one path forgets (batch reports without
``per_light``, once) fails the run that made it instead of a reader later.
The schema fixes the keys of docs/design.md §7 and the ones this project
adds; it allows extra keys, as the contract does.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

__all__ = ["SCHEMA_PATH", "schema", "check_report", "ReportSchemaError"]

#: the schema file (shipped with the package)
SCHEMA_PATH = Path(__file__).with_name("report.schema.json")


class ReportSchemaError(RuntimeError):
    """A report does not match the schema: a bug of localillum, not bad input."""


@cache
def schema() -> dict:
    return json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))


def check_report(report: dict) -> None:
    """Raise :class:`ReportSchemaError` naming the first mismatch (its JSON
    path and the schema's reason)."""
    import jsonschema

    data = json.loads(json.dumps(report, default=_plain))
    validator = jsonschema.Draft202012Validator(schema())
    error = jsonschema.exceptions.best_match(validator.iter_errors(data))
    if error is not None:
        where = "/".join(str(p) for p in error.absolute_path) or "(top level)"
        raise ReportSchemaError(
            f"report.json does not match its schema at {where}: {error.message}"
        )


def _plain(x):
    import numpy as np

    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(type(x).__name__)
