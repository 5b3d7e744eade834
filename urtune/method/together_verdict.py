"""The verdict's together checks: from the measured matrix only (never the sim's truth).

Each tuned joint is held to the same limits together as alone — its GM, PM and Ms with every
other tuned PID closed (`together.loop_at_a_time` over the measured band) — and the whole set
must be stable (the generalized Nyquist count, `together.set_stability`). A joint whose
together margins fail is rejected (exit 3) with the reason, even when it passes alone; a set
that is not stable, or whose stability the band cannot decide, rejects every joint in it.
"""

from __future__ import annotations

import math
from typing import Any

from urtune.method.together import TogetherMargins
from urtune.calibration import MARGIN_TOLERANCE, VERDICT_MS_FACTOR
from urtune.method.verdict import _circle_ms, check_record, judge, with_checks

__all__ = ["together_checks", "judge_together", "judge_joint", "TOGETHER_ADVICE", "POINT_CHECKS"]

TOGETHER_ADVICE = {
    "together_gm": "with the other tuned PIDs running this loop is closer to instability than asked: the joints "
                   "are coupled near crossover; tune fewer joints together, or relax --gm",
    "together_pm": "with the other tuned PIDs running this loop has too little phase margin: the joints are "
                   "coupled near crossover; tune fewer joints together, or a lower omega",
    "together_ms": "with the other tuned PIDs running this loop amplifies disturbances too much",
    "set_stable": "the tuned PIDs together are not stable (or the measured band cannot show that they are): "
                  "do not run them together",
}


def _value(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def together_checks(margins: TogetherMargins, joint: int, spec: Any) -> dict[str, dict[str, Any]]:
    """The together checks of one joint (0-based index) from the set's margins: GM and PM
    against MARGIN_TOLERANCE × the specification, Ms against VERDICT_MS_FACTOR × the circle's
    (the alone checks' limits), and the set's stability. A margin the band does not certify (NaN: the
    gain crossover may lie outside it) fails."""
    _, m = margins.for_joint(joint)
    gm_lim, pm_lim = MARGIN_TOLERANCE * spec.gm, MARGIN_TOLERANCE * spec.pm
    ms_lim = VERDICT_MS_FACTOR * _circle_ms(spec.gm, spec.pm)
    band = f"{margins.band[0]:.3g}–{margins.band[1]:.3g} rad/s"
    checks = {
        "together_gm": check_record(_value(m.gm), gm_lim, _passes_min(m.gm, gm_lim),
                             f"gain margin with the other tuned PIDs closed, over the measured band {band}"),
        "together_pm": check_record(_value(m.pm_deg), pm_lim, _passes_min(m.pm_deg, pm_lim),
                             f"phase margin with the other tuned PIDs closed, °, over the measured band {band}"
                             + ("; not certified: the gain crossover may lie outside the band"
                                if math.isnan(m.pm_deg) else "")),
        "together_ms": check_record(_value(m.ms), ms_lim, math.isfinite(m.ms) and m.ms <= ms_lim,
                             f"peak sensitivity with the other tuned PIDs closed, over the measured band {band}"),
    }
    for key, x in (("together_gm", m.gm), ("together_pm", m.pm_deg), ("together_ms", m.ms)):
        checks[key].update(_statement(key, x, band))
    st = margins.stability
    checks["set_stable"] = check_record(None if st.unstable_poles is None else float(st.unstable_poles), 0.0,
                                 st.stable is True, f"closed-loop poles of the whole set outside the unit circle "
                                 f"(generalized Nyquist over {band}): {st.reason}")
    return checks


def _statement(key: str, x: float, band: str) -> dict[str, str]:
    """What a null value of a together check means, said beside it (as `verdict.margin_check`
    says it for the alone margins): a GM without a phase crossover or a PM without a gain
    crossover in the band (∞, a pass) is `no_crossing`; a margin the band does not certify
    (NaN) and an infinite Ms (both fail) are `unknown`."""
    if key == "together_gm" and math.isinf(x):
        return {"no_crossing": f"no phase crossover in the measured band {band}"}
    if key == "together_pm" and math.isinf(x):  # |L| < 1 over the band: a pass (`_passes_min`), said as such
        return {"no_crossing": f"no gain crossover in the measured band {band}"}
    if math.isnan(x) or math.isinf(x):
        return {"unknown": f"not certified: its crossover may lie outside the measured band {band}"}
    return {}


def _passes_min(x: float, limit: float) -> bool:
    """x ≥ limit, ∞ (no crossing in the band) passing as the alone checks pass it, NaN failing."""
    return not math.isnan(x) and x >= limit


def judge_together(verdict: dict[str, Any], margins: TogetherMargins, joint: int, spec: Any) -> dict[str, Any]:
    """A joint's single-joint verdict with its together checks added."""
    return with_checks(verdict, together_checks(margins, joint, spec), TOGETHER_ADVICE)


#: The checks of the sine test's point and of the alone KC design at it: a joint redesigned at
#: its effective plant no longer runs a design that rests on them.
POINT_CHECKS = ("slope_mismatch", "P_error_bound", "dP_error_bound")


def judge_joint(spec: Any, *, joint: int, design: dict[str, Any] | None, predicted: dict[str, Any] | None,
                bound: dict[str, float] | None, survey_disagreement: float | None, step: dict[str, Any] | None,
                margins: TogetherMargins, design_error: str | None = None, redesigned: float | None = None
                ) -> dict[str, Any]:
    """A tuned joint's verdict in an arm tune: the single-joint checks (`verdict.judge`) with
    the margins `predicted` for the PID it runs together (alone, the others moving: a slowed
    design is judged as it runs, not as KC first made it) and its together step as the
    validation (the steps it will see: every tuned PID running), then the together checks.

    `redesigned` (the ω̄ of its KC design at its effective plant, None: the alone design kept
    or slowed): the PID no longer rests on the sine test's point, so POINT_CHECKS are left out —
    it rests on the matrix, which the together checks judge and the survey's agreement with the
    sine test at ω̄ (kept) checks against an independent measurement."""
    validation = None
    if step is not None:
        validation = {"step": step.get("step"), "default": step.get("default") or {}, "pid": step.get("pid")}
        if step.get("skipped"):
            validation["skipped"] = step["skipped"]
    if redesigned is not None and design is not None:
        design = {k: v for k, v in design.items() if k != "slope_mismatch_deg"}
    alone = judge(spec=spec, design=design, predicted=predicted, bound=None if redesigned is not None else bound,
                  survey_disagreement=survey_disagreement, validation=validation, design_error=design_error)
    return judge_together(alone, margins, joint, spec)
