"""A small JSON Schema validator for the subset docs/schemas/ uses (no dependency).

Keywords: ``type`` (a name or a list of names), ``const``, ``enum``, ``properties``,
``required``, ``additionalProperties`` (false or a schema), ``items``, ``minItems``,
``maxItems``, ``minimum``, ``pattern``, ``anyOf``, ``$ref`` to ``#/$defs/<name>``.
Any other keyword is refused, so that a schema cannot silently rely on one this
validator ignores. ``tests/test_schemas.py`` also checks the schemas with the
``jsonschema`` package when it happens to be installed.
"""
from __future__ import annotations

import re

KEYWORDS = {"$schema", "$id", "title", "description", "$defs", "type", "const", "enum",
            "properties", "required", "additionalProperties", "items", "minItems", "maxItems",
            "minimum", "pattern", "anyOf", "$ref"}

_TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
}


def errors(value, schema: dict, root: dict | None = None, where: str = "$") -> list[str]:
    """Every way ``value`` breaks ``schema`` (empty: valid), each naming its JSON path."""
    root = schema if root is None else root
    unknown = set(schema) - KEYWORDS
    if unknown:
        raise ValueError(f"{where}: the schema uses {sorted(unknown)}, outside the checked subset")
    out: list[str] = []
    if "$ref" in schema:
        ref = schema["$ref"]
        if not ref.startswith("#/$defs/"):
            raise ValueError(f"{where}: only #/$defs/ references are supported, not {ref}")
        out += errors(value, root["$defs"][ref[len("#/$defs/"):]], root, where)
    if "type" in schema:
        kinds = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        if not any(_TYPES[k](value) for k in kinds):
            return out + [f"{where}: {type(value).__name__} {value!r:.60} is not {'/'.join(kinds)}"]
    if "const" in schema and value != schema["const"]:
        out.append(f"{where}: {value!r:.60} is not {schema['const']!r}")
    if "enum" in schema and value not in schema["enum"]:
        out.append(f"{where}: {value!r:.60} is not one of {schema['enum']}")
    if "anyOf" in schema:
        if all(errors(value, s, root, where) for s in schema["anyOf"]):
            out.append(f"{where}: {value!r:.60} matches none of anyOf")
    if "minimum" in schema and _TYPES["number"](value) and value < schema["minimum"]:
        out.append(f"{where}: {value} < {schema['minimum']}")
    if "pattern" in schema and isinstance(value, str) and not re.search(schema["pattern"], value):
        out.append(f"{where}: {value!r:.60} does not match {schema['pattern']}")
    if isinstance(value, dict):
        props = schema.get("properties", {})
        for key in schema.get("required", []):
            if key not in value:
                out.append(f"{where}: no {key!r}")
        for key, v in value.items():
            if key in props:
                out += errors(v, props[key], root, f"{where}.{key}")
            elif schema.get("additionalProperties", True) is False:
                out.append(f"{where}: unexpected key {key!r}")
            elif isinstance(schema.get("additionalProperties"), dict):
                out += errors(v, schema["additionalProperties"], root, f"{where}.{key}")
    if isinstance(value, list):
        if "minItems" in schema and len(value) < schema["minItems"]:
            out.append(f"{where}: {len(value)} items, fewer than {schema['minItems']}")
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            out.append(f"{where}: {len(value)} items, more than {schema['maxItems']}")
        if "items" in schema:
            for i, v in enumerate(value):
                out += errors(v, schema["items"], root, f"{where}[{i}]")
    return out
