"""JSON from outside, parsed within bounds: size, nesting depth, number length.

Python's `json` recurses once per nesting level (100 000 levels raise RecursionError) and
turns a 5 000-digit integer into an int that later overflows a float conversion (or
refuses to print). Every payload a bridge or a remote driver receives, and every JSON
file a command reads (a spec, a pid file, a saved result to export), goes through
`loads` first: too large, too deep, a too-long number, NaN/Infinity or not JSON at all
raise the caller's error type (a `ValueError`), never anything else. The zenoh wire's
own bounds per kind of message are in `urtune_wire.bounded`.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

import numpy as np

__all__ = ["Limits", "loads", "loads_object", "depth", "SAVED_RESULT"]

_CHUNK = 1 << 22
_STRING = re.compile(rb'"(?:[^"\\]++|\\.)*+"', re.S)


class Limits:
    """Bounds of one kind of payload."""

    __slots__ = ("max_bytes", "max_depth", "max_digits")

    def __init__(self, max_bytes: int, max_depth: int = 16, max_digits: int = 40) -> None:
        self.max_bytes, self.max_depth, self.max_digits = max_bytes, max_depth, max_digits


#: a JSON file a command reads that may be a saved result (`tune --json` of a fleet with
#: full records: hundreds of MB at most); results nest about 8 levels deep
SAVED_RESULT = Limits(256 * 1024 * 1024, 64)


def depth(raw: bytes) -> int:
    """Maximum nesting depth of arrays/objects in JSON text (strings skipped), cheaply."""
    if raw.count(b"[") + raw.count(b"{") <= 1:
        return 1 if (b"[" in raw or b"{" in raw) else 0
    text = _STRING.sub(b'""', raw) if b'"' in raw else raw
    a = np.frombuffer(text, dtype=np.uint8)
    level, deepest = 0, 0
    for start in range(0, a.size, _CHUNK):  # in chunks: a saved result of 100 MB needs no GB of temporaries
        c = a[start:start + _CHUNK]
        step = ((c == 0x5B) | (c == 0x7B)).astype(np.int32) - ((c == 0x5D) | (c == 0x7D)).astype(np.int32)
        run = np.cumsum(step) + level
        deepest = max(deepest, int(run.max(initial=level)))
        level = int(run[-1]) if run.size else level
    return deepest


def loads(raw: bytes | bytearray | memoryview | None, what: str, limits: Limits, error: type[Exception] = ValueError,
          *, constants: bool = False) -> Any:
    """Parse JSON within `limits`; anything else raises `error` naming `what`. `constants`
    lets NaN and ±Infinity through as floats (for an input whose schema then refuses them
    naming the field), and so does a literal too large for a float (`1e999`, as infinity)."""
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
            raise ValueError(f"an integer of {len(s)} digits, at most {digits} allowed")
        return int(s)

    def parse_float(s: str) -> float:
        if len(s) > 2 * digits:
            raise ValueError(f"a number of {len(s)} characters, at most {2 * digits} allowed")
        f = float(s)
        if not math.isfinite(f) and not constants:
            raise ValueError(f"{s[:40]} is out of range (not a finite number)")
        return f

    def parse_constant(s: str) -> Any:
        if constants:
            return float(s)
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
