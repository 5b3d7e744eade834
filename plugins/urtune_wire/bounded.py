"""JSON from the network, parsed within bounds: payload size, nesting depth, number length.

Python's `json` recurses once per nesting level (100 000 levels raise RecursionError) and
turns a 400-digit integer into an int that later overflows a float conversion. Every
payload a bridge or a remote driver receives goes through `loads` first: too large, too
deep, a too-long number, NaN/Infinity or not JSON at all raise the caller's error type
(a `ValueError`), never anything else.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

import numpy as np

__all__ = ["Limits", "loads", "loads_object", "depth", "COMMAND", "QUERY", "REPLY", "RESULT"]

_STRING = re.compile(rb'"(?:[^"\\]++|\\.)*+"', re.S)


class Limits:
    """Bounds of one kind of payload."""

    __slots__ = ("max_bytes", "max_depth", "max_digits")

    def __init__(self, max_bytes: int, max_depth: int = 16, max_digits: int = 40) -> None:
        self.max_bytes, self.max_depth, self.max_digits = max_bytes, max_depth, max_digits


#: commands and attachments (a JointCommand is ~200 bytes)
COMMAND = Limits(16 * 1024, 8)
#: query payloads: lease requests, truth requests, tune requests (a TuneSpec is ~1 KB)
QUERY = Limits(256 * 1024, 16)
#: replies and publications a client receives (states, status, errors, events)
REPLY = Limits(4 * 1024 * 1024, 32)
#: a whole TuneResult (records of every phase: a few MB at 500 Hz)
RESULT = Limits(256 * 1024 * 1024, 32)


def depth(raw: bytes) -> int:
    """Maximum nesting depth of arrays/objects in JSON text (strings skipped), cheaply."""
    if raw.count(b"[") + raw.count(b"{") <= 1:
        return 1 if (b"[" in raw or b"{" in raw) else 0
    text = _STRING.sub(b'""', raw) if b'"' in raw else raw
    a = np.frombuffer(text, dtype=np.uint8)
    step = ((a == 0x5B) | (a == 0x7B)).astype(np.int32) - ((a == 0x5D) | (a == 0x7D)).astype(np.int32)
    return int(np.cumsum(step).max(initial=0))


def loads(raw: bytes | bytearray | memoryview | None, what: str, limits: Limits, error: type[Exception] = ValueError) -> Any:
    """Parse JSON within `limits`; anything else raises `error` naming `what`."""
    if raw is None or len(raw) == 0:
        raise error(f"{what}: empty")
    raw = bytes(raw)
    if len(raw) > limits.max_bytes:
        raise error(f"{what}: {len(raw)} bytes, more than the {limits.max_bytes} allowed")
    # cheap test first: fewer brackets than the bound cannot nest deeper than it
    if raw.count(b"[") + raw.count(b"{") > limits.max_depth and depth(raw) > limits.max_depth:
        raise error(f"{what}: nested deeper than {limits.max_depth} levels")
    digits = limits.max_digits

    def parse_int(s: str) -> int:
        if len(s) > digits:
            raise ValueError(f"integer of {len(s)} digits")
        return int(s)

    def parse_float(s: str) -> float:
        if len(s) > 2 * digits:
            raise ValueError(f"number of {len(s)} characters")
        f = float(s)
        if not math.isfinite(f):
            raise ValueError(f"{s} is out of range")
        return f

    def parse_constant(s: str) -> Any:
        raise ValueError(f"{s} is not allowed")

    try:
        return json.loads(raw, parse_int=parse_int, parse_float=parse_float, parse_constant=parse_constant)
    except (ValueError, UnicodeDecodeError, RecursionError, TypeError) as exc:
        raise error(f"{what}: not valid JSON ({str(exc)[:200]})") from None


def loads_object(raw: bytes | bytearray | memoryview | None, what: str, limits: Limits, error: type[Exception] = ValueError) -> dict[str, Any]:
    """`loads`, and the result must be a JSON object."""
    d = loads(raw, what, limits, error)
    if not isinstance(d, dict):
        raise error(f"{what}: expected a JSON object")
    return d
