"""`urtune log info`: what a session log holds, as a dict (for --json) and as text."""

from __future__ import annotations

import json
from typing import Any

from urtune.messages import CHANNELS

from .log import SessionLog

__all__ = ["summarise", "format_summary"]


def summarise(log: SessionLog) -> dict[str, Any]:
    """Duration, channels with counts, session/driver metadata, spec(s), result(s), events."""
    info = log.driver_info
    phases = [e.phase for e in log.events if e.kind == "phase"]
    aborts = [{"t": e.t, "phase": e.phase, "message": e.message} for e in log.events if e.kind == "abort"]
    return {
        "path": str(log.path),
        "complete": log.session_complete,  # an intact file whose session was not cut short
        "recovered": log.recovered,
        "session": log.session,
        "driver": info.to_dict() if info else None,
        "duration": log.duration,
        "t_first": log.t_first,
        "t_last": log.t_last,
        "cycles": len(log.states),
        "channels": {**{topic: 0 for topic in CHANNELS.values()}, **log.counts},
        "phases": phases,
        "aborts": aborts,
        "specs": log.specs,
        "results": log.results,
    }


def _short(value: Any, limit: int = 400) -> str:
    text = json.dumps(value, separators=(", ", ": "))
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _cx(z: Any) -> str:
    if isinstance(z, dict) and "re" in z and "im" in z:
        return f"{z['re']:+.5g}{z['im']:+.5g}j"
    return str(z)


def _result_lines(result: dict[str, Any]) -> list[str]:
    lines = []
    ident = result.get("identification")
    if isinstance(ident, dict):
        parts = [f"{k} {_cx(ident[k])}" for k in ("S", "dS", "P", "dP") if ident.get(k) is not None]
        lines.append(f"  identification at ω̄ = {ident.get('omega')} rad/s: " + ", ".join(parts))
    pid = result.get("pid")
    if isinstance(pid, dict):
        parts = [f"{k} {pid[k]:.5g}" for k in ("kp", "ti", "td", "alpha_deg") if isinstance(pid.get(k), (int, float))]
        lines.append("  pid: " + ", ".join(parts))
    if not lines:
        lines.append("  " + _short(result))
    return lines


def _state(log: SessionLog) -> str:
    """complete, INCOMPLETE (the file is damaged), or RECOVERED (rebuilt from a damaged file:
    intact, but the session ends where the damage began)."""
    if not log.complete:
        return "INCOMPLETE: " + log.problem
    rec = log.recovered
    if rec is None:
        return "complete"
    end = rec.get("log_time_end_s")
    return (f"RECOVERED, the session is cut short: rebuilt by `log recover` from {rec.get('source') or 'a damaged file'}"
            f" ({rec.get('problem') or 'damaged'}; {rec.get('kept_bytes', '?')} of {rec.get('source_bytes', '?')} bytes kept)"
            + (f", nothing after log time {float(end):.3f} s" if end else ""))


def format_summary(log: SessionLog) -> str:
    """A human summary of `log`, a few lines."""
    d = summarise(log)
    s, info = log.session, log.driver_info
    out = [f"{log.path}: urtune session log ({_state(log)})"]
    out.append(f"session: command {s.get('command') or '?'!s}, driver {s.get('driver') or '?'!s}, "
               f"urtune {s.get('urtune_version', '?')}, started {s.get('started_utc', '?')}")
    if info is not None:
        out.append(f"driver: {info.name} {info.model}".rstrip() + f", {info.n_joints} joints, "
                   f"period {info.period * 1e3:.4g} ms ({1 / info.period:.4g} Hz), "
                   f"capabilities {', '.join(info.capabilities) or 'none'}")
    if log.t_first is not None:
        out.append(f"duration: {log.duration:.3f} s of driver time ({log.t_first:.3f} → {log.t_last:.3f} s), "
                   f"{len(log.states)} cycles")
    else:
        out.append("duration: no joint states recorded")
    out.append("channels:")
    for topic, n in d["channels"].items():
        out.append(f"  {topic:<24} {n:>8}")
    if d["phases"]:
        out.append("phases: " + " → ".join(d["phases"]))
    for a in d["aborts"]:
        out.append(f"ABORT at t = {a['t']:.3f} s in {a['phase']}: {a['message']}")
    if log.specs:
        for spec in log.specs:
            out.append("spec: " + _short(spec))
    else:
        out.append("spec: (none recorded)")
    if log.results:
        for i, result in enumerate(log.results):
            out.append("result:" if len(log.results) == 1 else f"result {i + 1}:")
            out.extend(_result_lines(result))
    else:
        out.append("result: (none recorded)")
    return "\n".join(out)
