"""The gate of `validate`, as `tune` has one: before a given PID moves the arm, its margins
are predicted on a picture of this joint at this pose — the saved result's own picture when
the joint, the pose and the driver match, else one measured now by a survey with the test
controller — and, on a real robot, a PID from another joint, from a rejected result, designed
for another sample period, or whose predicted margins fail, does not run (unless forced, with
the risk stated). On a simulation it runs, and says so.

`PidSource` says where a PID came from; `source_mismatch` what does not match the run;
`result_picture` the saved picture when it may be used; `margin_checks` the predicted margins
against the limits the verdict holds a tune's design to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from urtune.method.predict import predicted_margins
from urtune.method.survey import FrequencyPicture
from urtune.method.verdict import margin_check, margin_limits

__all__ = ["PidSource", "source_mismatch", "result_picture", "margin_checks", "POSE_TOLERANCE", "GateRefused"]

#: The saved result's picture stands for this pose when every joint is within this of the
#: saved start pose, rad (a survey's picture changes with the pose: gravity and inertia).
POSE_TOLERANCE = 0.01


class GateRefused(Exception):
    """The gate refused the PID on a real robot (before it moved the arm)."""


@dataclass(frozen=True)
class PidSource:
    """A PID to validate and what is known of where it came from (a saved result, or bare gains)."""

    gains: dict[str, float]  # kp, ti, td, b, c
    path: str = ""
    joint: int | None = None  # the paper's 1-based number it was tuned for
    joint_name: str = ""
    pose: tuple[float, ...] | None = None  # the saved start pose, rad
    driver: str = ""
    period: float | None = None  # the sample period it was designed for, s
    accepted: bool | None = None  # its verdict (None: no verdict)
    reasons: tuple[str, ...] = ()
    picture: dict[str, Any] | None = field(default=None, repr=False)  # the saved survey picture
    gm: float | None = None  # the margins it was designed for
    pm: float | None = None

    @classmethod
    def from_saved(cls, saved: Any, gains: dict[str, float], path: str = "") -> "PidSource":
        """From a saved TuneResult dict (or bare gains: nothing else is known)."""
        if not isinstance(saved, dict) or "pid" not in saved:
            return cls(gains=dict(gains), path=path)
        drv = saved.get("driver") if isinstance(saved.get("driver"), dict) else {}
        verdict = saved.get("verdict") if isinstance(saved.get("verdict"), dict) else None
        survey = saved.get("survey") if isinstance(saved.get("survey"), dict) else {}
        pid = saved.get("pid") if isinstance(saved.get("pid"), dict) else {}
        spec = saved.get("spec") if isinstance(saved.get("spec"), dict) else {}
        if saved.get("aborted"):  # a partial record: its PID was never judged to the end
            verdict = {"accepted": False, "reasons": [f"the run was aborted: {saved['aborted']}"]}
        pose = saved.get("start_pose")
        ok_pose = isinstance(pose, list) and pose and all(_finite(v) for v in pose)
        return cls(
            gains=dict(gains), path=path,
            joint=_joint_of(saved),
            joint_name=str(saved.get("joint_name") or ""),
            pose=tuple(float(v) for v in pose) if ok_pose else None,
            driver=str(drv.get("name") or ""),
            period=float(pid["period"]) if _finite(pid.get("period")) else (
                float(drv["period"]) if _finite(drv.get("period")) else None),
            accepted=None if verdict is None else bool(verdict.get("accepted")),
            reasons=tuple(str(r) for r in (verdict or {}).get("reasons") or ()),
            picture=survey.get("picture") if isinstance(survey.get("picture"), dict) else None,
            gm=float(spec["gm"]) if _finite(spec.get("gm")) else None,
            pm=float(spec["pm"]) if _finite(spec.get("pm")) else None,
        )

    @classmethod
    def from_export(cls, entry: dict[str, Any], gains: dict[str, float], path: str = "") -> "PidSource":
        """From one joint of an `urtune export --format json` file: its joint, period and
        verdict are known; its pose, driver, picture and margins are not (the gate surveys)."""
        accepted = entry.get("accepted")
        return cls(
            gains=dict(gains), path=path,
            joint=int(entry["joint"]),
            joint_name=str(entry.get("joint_name") or ""),
            period=float(entry["period_s"]) if _finite(entry.get("period_s")) else None,
            accepted=accepted if isinstance(accepted, bool) else None,
            reasons=tuple(str(r) for r in entry.get("reasons") or ()),
        )

    @property
    def known(self) -> bool:
        """A saved result (or a partial record of one), not bare gains."""
        return self.joint is not None or self.accepted is not None

    def describe(self) -> str:
        """Gains and source in one line (the confirmation shows it)."""
        g = self.gains
        gains = f"Kp {g['kp']:.4g}, Ti {g['ti']:.4g} s, Td {g['td']:.4g} s, b {g.get('b', 1.0):g}, c {g.get('c', 0.0):g}"
        if not self.known:
            return f"PID {gains} from {self.path or 'bare gains'} (bare gains: no joint, pose, driver or verdict)"
        verdict = {True: "ACCEPTED", False: "REJECTED", None: "no verdict"}[self.accepted]
        pose = ("pose " + ",".join(f"{math.degrees(q):.1f}" for q in self.pose) + "°") if self.pose else "pose unknown"
        return (f"PID {gains} from {self.path or 'a saved result'}: tuned for joint {self.joint or '?'}"
                f"{f' ({self.joint_name})' if self.joint_name else ''} at {pose} on driver {self.driver or '?'}, "
                f"verdict {verdict}")


def source_mismatch(source: PidSource, joint: int, driver: str, period: float) -> list[str]:
    """What about the PID's source does not fit this run (1-based joint): another joint, a
    rejected result, another sample period. Empty for bare gains on their own (the survey
    gates them)."""
    out: list[str] = []
    if source.joint is not None and source.joint != joint:
        out.append(f"the PID was tuned for joint {source.joint}, not joint {joint}: its margins on this joint are unknown")
    if source.accepted is False:
        why = f" ({source.reasons[0]})" if source.reasons else ""
        out.append(f"the result it comes from was REJECTED by its own verdict{why}")
    if source.period is not None and abs(source.period - period) > 1e-9 * period:
        out.append(f"the PID was designed for Ts = {source.period * 1e3:.4g} ms, this driver runs at {period * 1e3:.4g} ms")
    return out


def result_picture(source: PidSource, joint: int, driver: str, q0: Sequence[float]) -> tuple[FrequencyPicture | None, str]:
    """The saved result's own picture, if it was measured on this joint, at this pose
    (within POSE_TOLERANCE on every joint), with this driver; else None and why not."""
    if source.picture is None:
        return None, "no saved frequency picture" if source.known else "bare gains"
    if source.joint != joint:
        return None, f"the saved picture is of joint {source.joint}"
    if source.driver != driver:
        return None, f"the saved picture was measured with driver {source.driver!r}, this is {driver!r}"
    if source.pose is None or len(source.pose) != len(q0):
        return None, "the saved pose is unknown"
    far = max(abs(a - b) for a, b in zip(source.pose, q0))
    if far > POSE_TOLERANCE:
        return None, f"the arm is {far:.3g} rad from the saved pose (> {POSE_TOLERANCE:g})"
    try:
        p = source.picture
        P = np.asarray(p["P_re"], float) + 1j * np.asarray(p["P_im"], float)
        pic = FrequencyPicture(np.asarray(p["omega"], float), P, np.asarray(p["se_P"], float), float(p["dc_gain"]))
        if pic.omega.size < 2 or not np.all(np.isfinite(P)) or pic.omega.size != P.size:
            raise ValueError("too few tones")
    except (KeyError, TypeError, ValueError) as exc:
        return None, f"the saved picture cannot be read ({exc})"
    return pic, "the saved result's own picture (same joint, pose and driver)"


def margin_checks(picture: FrequencyPicture, gains: dict[str, float], ts: float, n_filter: float, gm: float,
                  pm: float) -> tuple[dict[str, Any], list[str]]:
    """The PID's predicted margins on the picture, and what fails against the limits a
    tune's design is held to (empty: they pass)."""
    m = predicted_margins(picture, gains["kp"], gains["ti"], gains["td"], ts, n_filter).to_dict()
    gm_lim, pm_lim = margin_limits(gm, pm)
    fails = []
    g = margin_check(m, "gm", gm_lim, lambda v: v >= gm_lim, "gain margin")
    p = margin_check(m, "pm_deg", pm_lim, lambda v: v > 0 and v >= pm_lim, "phase margin")
    for c, what, unit in ((g, "gain margin", ""), (p, "phase margin", "°")):
        if c["passed"]:
            continue
        if c.get("unknown"):
            fails.append(f"predicted {what} unknown ({c['unknown']}): not certified")
        else:
            v = c["value"]
            fails.append(f"predicted {what} {v:.3g}{unit} < {c['limit']:.3g}{unit}"
                         + (" (predicted unstable)" if v <= (1 if unit == "" else 0) else ""))
    return m, fails


def _joint_of(saved: dict[str, Any]) -> int | None:
    """The joint a saved result was tuned for (a partial record: its spec's)."""
    j = saved.get("joint")
    if isinstance(j, int) and not isinstance(j, bool):
        return j
    spec = saved.get("spec") if isinstance(saved.get("spec"), dict) else {}
    try:
        from urtune.inputs import joint_index

        return joint_index(spec["joint"]) + 1 if "joint" in spec else None
    except Exception:
        return None


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
