"""The arm's part of the tune summary: each tuned joint's margins together next to alone,
the whole set's stability, the together validation, and (sim) the truth's together margins,
from the arm section of a result as JSON: its `together` (urtune.results.TogetherMargins),
`validation` (TogetherValidation), `together_truth` (TogetherTruth) and `robot_time`."""

from __future__ import annotations

import math
from typing import Any, Mapping

from urtune.app.margin_text import margin_text, statement

__all__ = ["format_arm", "together_margin_lines", "together_step_lines"]


def _deg(x: Any) -> str:
    return "-" if x is None else f"{x:.0f}°"


def _gm(x: Any) -> str:
    return "-" if x is None else f"{x:.2g}"


def _ms(x: Any) -> str:
    return "-" if x is None else f"{x:.2f}"


def _margins(m: Mapping[str, Any] | None, certified: bool = True) -> str:
    """One view's margins in a table cell: a number, 'none' (no crossing where searched: the
    lines under the table say where) or 'unknown' (they say why) — never a bare ∞ or '-'."""
    if not m:
        return "-"
    pm = (_deg(m["pm_deg"]) if m.get("pm_deg") is not None else margin_text(m, "pm_deg", short=True)) if certified \
        else "not certified"
    gm = _gm(m["gm"]) if m.get("gm") is not None else margin_text(m, "gm", short=True)
    ms = _ms(m["ms"]) if m.get("ms") is not None else margin_text(m, "ms", short=True)
    return f"PM {pm:>4}  GM {gm:>4}  Ms {ms}"


def _said(rows: Any, keys: tuple[str, ...]) -> list[str]:
    """The statements behind the table's 'none' and 'unknown' cells, each once."""
    out: dict[str, None] = {}
    for row in rows or []:
        for key in keys:
            m = row.get(key) or {}
            for name, label in (("gm", "GM"), ("pm_deg", "PM"), ("ms", "Ms")):
                if m.get(name) is None and (said := statement(m, name)) is not None:
                    out[f"  {label} {'none' if said[0] == 'no_crossing' else 'unknown'}: {said[1]}"] = None
    return list(out)


def together_margin_lines(together: Mapping[str, Any], names: Mapping[int, str] | None = None) -> list[str]:
    """Per joint: alone (held, the others moving) and together, with the redesign's factor."""
    names = names or {}
    lo, hi = together.get("band") or (math.nan, math.nan)
    lines = [f"together margins (every other tuned PID running), from the measured matrix over {lo:.3g}–{hi:.3g} rad/s:",
             f"  {'joint':<12} {'alone, others held':<30} {'alone, others moving':<30} {'together':<30} slowed"]
    for row in together.get("joints") or []:
        j = int(row["joint"])
        name = f"{j} {names.get(j, '')}".strip()
        scale = row.get("scale", 1.0)
        lines.append(f"  {name:<12} {_margins(row.get('held')):<30} {_margins(row.get('alone')):<30} "
                     f"{_margins(row.get('together'), bool(row.get('certified', True))):<30} "
                     + ("-" if scale == 1.0 else f"×{scale:g}")
                     + ("" if row.get("together_pm_se") is None else f"   (together PM ±{row['together_pm_se']:.1f}° 1σ)"))
        before = row.get("before")
        if scale != 1.0 and before:
            lines.append(f"  {'':<12} the alone design together would have: {_margins(before)}")
    lines += _said(together.get("joints"), ("held", "alone", "together", "before"))
    st = together.get("stability") or {}
    word = {True: "stable", False: "NOT stable", None: "stability not decided"}[st.get("stable")]
    lines.append(f"  the whole set: {word} ({st.get('reason', '')})")
    disk = together.get("disk")
    if disk and disk.get("alpha") is not None:
        lines.append(f"  simultaneous disk margin α = {disk['alpha']:.2f}: every loop's gain within ×{_gm(disk.get('gm'))} "
                     f"or phase within ±{_deg(disk.get('pm_deg'))} at once")
    for note in together.get("notes") or []:
        lines.append(f"  note: {note}")
    return lines


def together_step_lines(validation: Mapping[str, Any], names: Mapping[int, str] | None = None) -> list[str]:
    """Per joint: the together step with every tuned PID running against the robot's own."""
    names = names or {}
    if validation.get("skipped"):
        return [f"together validation: {validation['skipped']}"]
    step = validation.get("step", 0.0)
    lines = [f"together validation: a {step:g} rad/s step on each joint in turn, the others holding their reference "
             "(robot's own controller on every joint vs every tuned PID running)",
             f"  {'joint':<12} {'IAE own → PID':<24} {'overshoot own → PID':<22} {'cross-talk own → PID':<22} beats"]
    for row in validation.get("joints") or []:
        j = int(row["joint"])
        d, p = row.get("default") or {}, row.get("pid") or {}
        ratio = (p["iae"] / d["iae"]) if d.get("iae") and p.get("iae") is not None else None

        def pct(x: Any) -> str:
            return "-" if x is None else f"{x:.1f} %"

        def xt(x: Any) -> str:
            return "-" if x is None else f"{x:.2f}"

        iae = "-" if ratio is None else f"{d['iae']:.2g} → {p['iae']:.2g} (×{ratio:.2f})"
        beats = {True: "yes", False: "no", None: "-"}[row.get("beats_default")]
        name = f"{j} {names.get(j, '')}".strip()
        lines.append(f"  {name:<12} {iae:<24} {pct(d.get('overshoot_pct')) + ' → ' + pct(p.get('overshoot_pct')):<22} "
                     f"{xt(d.get('crosstalk')) + ' → ' + xt(p.get('crosstalk')):<22} {beats}")
    n = len(validation.get("joints") or [])
    lines.append(f"  {validation.get('beats_default', 0)} of {n} joints beat the robot's own controller together")
    return lines


def _truth_lines(truth: Mapping[str, Any]) -> list[str]:
    lines = ["true together margins (the driver's own model, every joint's friction out; the verdict never uses them):"]
    for row in truth.get("joints") or []:
        lines.append(f"  joint {row['joint']}: alone {_margins(row.get('alone'))}   together {_margins(row.get('together'))}")
    lines += _said(truth.get("joints"), ("alone", "together"))
    st = truth.get("stability") or {}
    lines.append(f"  the true set: {'stable' if st.get('stable') else 'NOT stable' if st.get('stable') is False else '-'}")
    return lines


def format_arm(arm: Mapping[str, Any], names: Mapping[int, str] | None = None) -> str:
    """The arm section as text (after the per-joint summaries)."""
    lines: list[str] = []
    if arm.get("together"):
        lines += together_margin_lines(arm["together"], names)
    if arm.get("validation"):
        lines += together_step_lines(arm["validation"], names)
    if arm.get("together_truth"):
        lines += _truth_lines(arm["together_truth"])
    rt = arm.get("robot_time")
    if rt:
        lines.append(f"robot time of the arm tune: {rt['total']:.1f} s (every cycle the driver ran, counted once)")
    return "\n".join(lines) + ("\n" if lines else "")
