"""eval.json's schema (eval.schema.json, JSON Schema draft 2020-12; docs/eval-schema.md) and a
small validator of the part of JSON Schema it uses, so that checking needs no dependency.

The validator knows ``type`` (one or a list), ``enum``, ``required``, ``properties``,
``additionalProperties`` (a schema), ``items``, ``minItems``, ``maxItems``, ``minimum`` and
local ``$ref`` (``#/$defs/...``); annotations (``title``, ``description``, ``$schema``) are
ignored, and any other keyword is refused, so the schema cannot silently use one it does not
check. :func:`riskmarl.experiments.layout.write_eval` checks every eval.json it writes.
"""

from __future__ import annotations

import functools
import json
from importlib import resources

ANNOTATIONS = {"$schema", "title", "description", "$defs"}
KNOWN = {"type", "enum", "required", "properties", "additionalProperties", "items", "minItems", "maxItems",
         "minimum", "$ref"}
TYPES = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}


@functools.cache
def eval_schema() -> dict:
    """The schema of eval.json, shipped with the package."""
    return json.loads(resources.files(__package__).joinpath("eval.schema.json").read_text())


def _is(value, name: str) -> bool:
    if name in ("number", "integer"):  # a bool is no number here, though Python says it is an int
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        return name == "number" or float(value).is_integer()
    return isinstance(value, TYPES[name])


def errors(value, schema: dict, root: dict | None = None, where: str = "$") -> list[str]:
    """Where ``value`` breaks ``schema`` (``root``: the document its ``$ref`` point into), one
    line each; empty if it conforms."""
    root = schema if root is None else root
    unknown = set(schema) - KNOWN - ANNOTATIONS
    if unknown:
        raise ValueError(f"{where}: the validator does not know {sorted(unknown)}")
    if "$ref" in schema:
        target = root
        for part in schema["$ref"].removeprefix("#/").split("/"):
            target = target[part]
        found = errors(value, target, root, where)
        if found:
            return found
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else types
        if not any(_is(value, t) for t in types):
            return [f"{where}: {type(value).__name__} {json.dumps(value)[:40]}, not {' or '.join(types)}"]
    found = []
    if "enum" in schema and value not in schema["enum"]:
        found.append(f"{where}: {value!r} is not one of {schema['enum']}")
    if isinstance(value, dict):
        found += [f"{where}: no {k!r}" for k in schema.get("required", ()) if k not in value]
        props, extra = schema.get("properties", {}), schema.get("additionalProperties")
        for k, v in value.items():
            sub = props.get(k, extra)
            if isinstance(sub, dict):
                found += errors(v, sub, root, f"{where}.{k}")
    if isinstance(value, list):
        if len(value) < schema.get("minItems", 0):
            found.append(f"{where}: {len(value)} items, fewer than {schema['minItems']}")
        if len(value) > schema.get("maxItems", len(value)):
            found.append(f"{where}: {len(value)} items, more than {schema['maxItems']}")
        if "items" in schema:
            for i, v in enumerate(value):
                found += errors(v, schema["items"], root, f"{where}[{i}]")
    if "minimum" in schema and _is(value, "number") and value < schema["minimum"]:
        found.append(f"{where}: {value} < {schema['minimum']}")
    return found


def check_eval(summary: dict) -> None:
    """Raise ValueError, naming each place, unless ``summary`` conforms to eval.schema.json."""
    found = errors(summary, eval_schema())
    if found:
        raise ValueError("eval.json does not follow eval.schema.json:\n  " + "\n  ".join(found[:10]))
