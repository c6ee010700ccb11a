"""Foxglove Studio's (and Lichtblick's) rules for a JSON schema, as its parser applies them.

A transcription of what ``parseJsonSchema.ts`` (FoxgloveWebSocketPlayer; the same function
reads ``jsonschema`` channels of MCAP files) accepts, so a test can check every schema the
recorder writes without a browser: the root and every nested object need ``"type": "object"``
with ``properties``; each property needs one ``type`` among boolean, string (no
``contentEncoding`` but base64), number, integer, object, array; an array's ``items`` is one
schema whose ``type`` is boolean, string (no ``contentEncoding``), number, integer or object.
Anything else (``"null"``, a list of types, ``anyOf``, ``enum`` without ``type``, a
``prefixItems`` tuple with ``items: false``) makes Foxglove refuse the whole channel.
"""

from __future__ import annotations

from typing import Any

__all__ = ["foxglove_problems"]


def foxglove_problems(schema: Any, where: str = "$") -> list[str]:
    """Every place where Foxglove's parser would throw (empty: Foxglove reads the schema)."""
    if not isinstance(schema, dict) or schema.get("type") != "object":
        return [f"{where}: expected \"type\": \"object\""]
    properties = schema.get("properties")
    if not isinstance(properties, dict):
        return [f"{where}: an object needs \"properties\""]
    problems: list[str] = []
    for name, field in properties.items():
        at = f"{where}.{name}"
        kind = field.get("type") if isinstance(field, dict) else None
        if kind == "string":
            if field.get("contentEncoding") not in (None, "base64"):
                problems.append(f"{at}: unsupported contentEncoding")
        elif kind in ("boolean", "number", "integer"):
            pass
        elif kind == "object":
            problems += foxglove_problems(field, at)
        elif kind == "array":
            items = field.get("items")
            item_kind = items.get("type") if isinstance(items, dict) else None
            if item_kind == "string" and items.get("contentEncoding") is not None:
                problems.append(f"{at}[]: unsupported contentEncoding for an array item")
            elif item_kind == "object":
                problems += foxglove_problems(items, f"{at}[]")
            elif item_kind not in ("boolean", "string", "number", "integer"):
                problems.append(f"{at}: unsupported array item type {item_kind!r}")
        else:
            problems.append(f"{at}: unsupported field type {kind!r}")
    return problems
