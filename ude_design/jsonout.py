"""Every JSON document the tool prints or writes: one schema tag, one encoding.

A document is a JSON object whose first key is ``"schema"``, the string
``"ude-design/<name>/<version>"`` (``name`` is the verb that prints it or the file it
is written to: ``design``, ``summary``, ``manifest``, ...; ``version`` grows by one
with each change a reader would notice). Its JSON Schema is
``docs/schemas/<name>.schema.json`` (``docs/schemas/README.md``), and
``tests/test_schemas.py`` validates real outputs against it.

One encoding of values, whoever writes them:

- a complex number (an eigenvalue, a pole, a zero) is the pair ``[re, im]``, also when
  its imaginary part is zero;
- a NumPy scalar or array is the Python number or (nested) list it holds;
- a tuple is a list; a non-finite float is refused (``allow_nan=False``).

:func:`document` tags and encodes a body, :func:`dumps` also serialises it; every
writer of the package calls one of them, so that a new key added by a stage is
encoded the same way without further work.
"""

from __future__ import annotations

import json
from numbers import Complex, Integral, Real
from typing import Any, Mapping

__all__ = ["SCHEMAS", "PREFIX", "schema_id", "encode", "document", "dumps"]

PREFIX = "ude-design"

#: The version of each document (``docs/schemas/<name>.schema.json``).
SCHEMAS: dict[str, int] = {
    "analyze": 1,        # ude-design analyze --json
    "design": 1,         # ude-design design --json, run's design.json
    "generate": 1,       # ude-design generate --json
    "manifest": 1,       # a C library's manifest.json
    "verify": 1,         # ude-design verify --json
    "verification": 1,   # run's verification.json
    "metrics": 1,        # run's and report's metrics.json
    "summary": 1,        # run's summary.json
    "compare": 1,        # ude-design compare --json, compare.json
    "target": 1,         # ude-design target --json
    "robustness": 1,     # ude-design robustness --json (the campaign's summary)
    "robustness-results": 1,  # robustness.json (summary, linear boundary, sample records)
    "campaign": 1,       # the campaign's checkpoint/campaign.json
    "chunk": 1,          # the campaign's checkpoint/chunk-NNNNN.json
    "output-folder": 1,  # the .ude-design-files.json of every output folder
    "cache-record": 1,   # the record beside each object of the build cache
    "benchmark": 1,      # a benchmarks/*.py result
    "tune": 1,           # ude-design tune --json
}


def schema_id(name: str) -> str:
    """``"ude-design/<name>/<version>"`` of a document named in :data:`SCHEMAS`."""
    return f"{PREFIX}/{name}/{SCHEMAS[name]}"


def encode(value: Any) -> Any:
    """``value`` in the package's JSON encoding (module docstring): complex numbers as
    ``[re, im]``, NumPy values as Python ones, tuples as lists, mapping keys as strings."""
    if value is None or isinstance(value, (str, bool)):
        return value
    if isinstance(value, Mapping):
        return {str(k): encode(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [encode(v) for v in value]
    if isinstance(value, Integral):
        return int(value)
    if isinstance(value, Real):
        return float(value)
    if isinstance(value, Complex):
        z = complex(value)
        return [z.real, z.imag]
    tolist = getattr(value, "tolist", None)     # a NumPy array (or scalar of another kind)
    if callable(tolist):
        return encode(tolist())
    raise TypeError(f"cannot write a {type(value).__name__} to JSON")


def document(name: str, body: Mapping | None = None, **items: Any) -> dict:
    """The document ``name``: ``{"schema": schema_id(name), **body, **items}``, encoded."""
    out: dict = {"schema": schema_id(name)}
    for k, v in {**(body or {}), **items}.items():
        if k != "schema":
            out[str(k)] = encode(v)
    return out


def dumps(name: str, body: Mapping | None = None, *, indent: int | None = 2,
          sort_keys: bool = False, separators: tuple[str, str] | None = None) -> str:
    """:func:`document` as JSON text with a final newline (no NaN or infinity)."""
    return json.dumps(document(name, body), indent=indent, sort_keys=sort_keys,
                      separators=separators, allow_nan=False) + "\n"
