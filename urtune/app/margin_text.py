"""How a stability margin reads on every surface (summary, report, export header, arm table).

One wording everywhere, from the margins record itself (`urtune.method.margins.Margins` as
JSON, or its `urtune.results.Margins` model): a number; a GM without a phase crossover in the
band stated as such ("no phase crossover in the measured band up to 50.3 rad/s"), beside the
certified bound's 1/max|L| when that is what the number is; an unknown as "unknown (why)".
Never "inf", "-" or "—" for a margin: those said nothing about why.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

__all__ = ["margin_value", "margin_text", "margins_line", "statement"]

#: the margin names a record carries, and how each is printed
_UNIT = {"gm": "", "pm_deg": "°", "ms": ""}


def _get(m: Any, key: str) -> Any:
    if m is None:
        return None
    if isinstance(m, Mapping):
        return m.get(key)
    return getattr(m, key, None)


def margin_value(m: Any, name: str) -> float | None:
    """The margin as a finite number, or None."""
    v = _get(m, name)
    if v is None or isinstance(v, bool):
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def statement(m: Any, name: str) -> tuple[str, str] | None:
    """('unknown', why) or ('no_crossing', what was searched) for a margin that has one."""
    unknown = _get(m, "unknown") or {}
    if name in unknown:
        return "unknown", str(unknown[name])
    none = _get(m, "no_crossing") or {}
    if name in none:
        return "no_crossing", str(none[name])
    return None


def _number(v: float, name: str, digits: int) -> str:
    if name == "pm_deg":
        return f"{v:.0f}°"
    return f"{v:.0f}" if abs(v) >= 10 ** digits else f"{v:.{digits}g}"


def margin_text(m: Any, name: str, *, digits: int = 2, short: bool = False) -> str:
    """One margin of a record, in words: '3.8', '44°', '3.8 (no phase crossover in the
    measured band up to 50.3 rad/s: 1/max|L| the survey cannot exclude above it, at 62.9
    rad/s)', '(no phase crossover in the measured band up to 119 rad/s)' — the number's place
    taken by the statement — or 'unknown (why)'.
    `short`: the number, 'none' or 'unknown' only (a table cell; `statement` gives the why)."""
    v = margin_value(m, name)
    said = statement(m, name)
    if v is not None:
        text = _number(v, name, digits)
        if short or said is None or said[0] != "no_crossing" or name != "gm":
            return text
        w_gm, w_un = _get(m, "w_gm"), _get(m, "w_unmeasured")
        if w_un is not None and w_gm is not None and abs(float(w_gm) - float(w_un)) <= 1e-9 * abs(float(w_un)):
            return (f"{text} ({said[1]}: 1/max|L| the survey cannot exclude above it, at {float(w_un):.3g} rad/s)")
        return f"{text} ({said[1]})"
    if said is None:
        return "unknown" if short else "unknown (not computed)"
    kind, why = said
    if kind == "no_crossing":
        return "none" if short else f"({why})"
    return "unknown" if short else f"unknown ({why})"


def margins_line(m: Any, *, ms_digits: int = 3) -> str:
    """'gain margin …, phase margin …, peak sensitivity Ms …' for a margins record."""
    return (f"gain margin {margin_text(m, 'gm')}, phase margin {margin_text(m, 'pm_deg')}, "
            f"peak sensitivity Ms {margin_text(m, 'ms', digits=ms_digits)}")
