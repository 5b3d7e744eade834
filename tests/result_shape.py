"""The shape of a TuneResult JSON: every key path with the JSON types seen there."""

from __future__ import annotations

from typing import Any

#: open-ended dicts whose keys are not part of the result's shape
OPEN = ("driver.extra", "events[].data", "timing.driver", "envelope.phases")


def _kind(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "boolean"
    if isinstance(v, int):
        return "integer"
    if isinstance(v, float):
        return "number"
    if isinstance(v, str):
        return "string"
    if isinstance(v, list):
        return "array"
    return "object"


def shape(value: Any, path: str = "", out: dict[str, set[str]] | None = None) -> dict[str, set[str]]:
    """{key path: JSON types}; list items merged under 'path[]' (scalars as one entry)."""
    out = {} if out is None else out
    if path:
        out.setdefault(path, set()).add(_kind(value))
    if path in OPEN:
        return out
    if isinstance(value, dict):
        for k, v in value.items():
            shape(v, f"{path}.{k}" if path else str(k), out)
    elif isinstance(value, list):
        for v in value:
            if isinstance(v, (dict, list)):
                shape(v, path + "[]", out)
            else:
                out.setdefault(path + "[]", set()).add(_kind(v))
    return out
