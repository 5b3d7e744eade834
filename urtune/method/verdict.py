"""The verdict on a tuned joint: is the design good enough to recommend?

Every check uses measured data only — what a real robot can give: the margins predicted
from the measured frequency picture with the PID as it will run, the KC slope mismatch,
the identification's error bound, the agreement of the sine test with the survey, and the
validation steps against the robot's own controller. The simulator's truth is reported
beside the verdict, never used by it.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["check_record", "judge", "with_checks", "beats_default", "margin_limits", "margin_check", "unknown_reason",
           "CERTIFY", "uncertain_margins"]

from urtune.calibration import (BEATS_OVERSHOOT, MARGIN_TOLERANCE, MAX_DP_BOUND, MAX_IAE_RATIO, MAX_P_BOUND,
                                MAX_SLOPE_MISMATCH_DEG, MAX_SURVEY_DISAGREEMENT, MIN_PM_ERROR, OVERSHOOT_ALLOWANCE, RESONANCE_PEAK,
                                VERDICT_MS_FACTOR)

#: Whatever the specification, a predicted gain margin must clear 1 by at least this much
#: (or by the identification's error bound on P, when larger): a limit below 1 would pass a
#: loop predicted unstable, and a GM within the error of P from 1 may be one.
MIN_GM_CLEARANCE = 0.05
#: Where floats meet a limit (0.1 + 0.2 against 0.3): equal within this relative tolerance.
FLOAT_TOLERANCE = 1e-9


def check_record(value: float | None, limit: float, passed: bool, what: str) -> dict[str, Any]:
    """One named check as the result records it (`urtune.results.Check`): the measured value
    (None unless finite), its limit, whether it passed, in words."""
    v = None if value is None or not math.isfinite(value) else float(value)
    return {"value": v, "limit": float(limit), "passed": bool(passed), "what": what}


def judge(*, spec: Any, design: dict[str, Any] | None, predicted: dict[str, Any] | None,
          bound: dict[str, float] | None, survey_disagreement: float | None,
          validation: dict[str, Any] | None, design_error: str | None = None) -> dict[str, Any]:
    """The verdict {accepted, reasons, checks} from the measured evidence."""
    checks: dict[str, dict[str, Any]] = {}
    reasons: list[str] = []
    if design is None:
        return {"accepted": False, "reasons": [f"no design: {design_error or 'KC design failed'}"], "checks": {}}
    gm_lim, pm_lim = margin_limits(spec.gm, spec.pm, None if bound is None else bound.get("P_rel"))
    if predicted is not None:
        band = predicted.get("band")
        over = f" over the measured band {band[0]:.3g}–{band[1]:.3g} rad/s" if band else " from the measured picture"
        ms_lim = VERDICT_MS_FACTOR * _circle_ms(spec.gm, spec.pm)
        checks["predicted_gm"] = margin_check(predicted, "gm", gm_lim, lambda v: _at_least(v, gm_lim),
                                              "gain margin: phase crossings" + over
                                              + (", and 1/max|L| the survey cannot exclude above it" if band else ""))
        checks["predicted_pm"] = margin_check(predicted, "pm_deg", pm_lim, lambda v: v > 0 and _at_least(v, pm_lim),
                                              "phase margin" + over + ", °")
        checks["predicted_ms"] = margin_check(predicted, "ms", ms_lim, lambda v: v <= ms_lim, "peak sensitivity" + over)
        if band:
            g = predicted.get("unmeasured_gain") or 0.0
            g_lim = 1.0 / gm_lim
            checks["unmeasured_gain"] = check_record(
                g, g_lim, g <= g_lim,
                f"largest |L| above {band[1]:.3g} rad/s up to Nyquist the survey cannot exclude (its high tones; "
                f"beyond them |P| assumed to fall as 1/ω, a hidden resonance at most ×{RESONANCE_PEAK:g})")
    mismatch = design.get("slope_mismatch_deg")
    if mismatch is not None:
        checks["slope_mismatch"] = check_record(abs(mismatch), MAX_SLOPE_MISMATCH_DEG, abs(mismatch) <= MAX_SLOPE_MISMATCH_DEG,
                                         "angle between the loop's Nyquist slope and the circle at ω̄, °")
    if bound is not None:
        checks["P_error_bound"] = check_record(bound["P_rel"], MAX_P_BOUND, bound["P_rel"] <= MAX_P_BOUND,
                                        "error bound of P(jω̄), relative")
        checks["dP_error_bound"] = check_record(bound["dP_rel"], MAX_DP_BOUND, bound["dP_rel"] <= MAX_DP_BOUND,
                                         "error bound of dP/dω, relative")
    if survey_disagreement is not None:
        checks["survey_agreement"] = check_record(survey_disagreement, MAX_SURVEY_DISAGREEMENT,
                                           survey_disagreement <= MAX_SURVEY_DISAGREEMENT,
                                           "sine test versus survey on P(jω̄), relative difference")
    if validation is not None and validation.get("pid"):
        d, p = validation["default"], validation["pid"]
        if d.get("iae") and p.get("iae") is not None:
            checks["iae_vs_default"] = check_record(p["iae"] / d["iae"], MAX_IAE_RATIO, p["iae"] <= MAX_IAE_RATIO * d["iae"],
                                             "PID step IAE over the robot's own controller's")
        if d.get("overshoot_pct") is not None and p.get("overshoot_pct") is not None:
            lim = d["overshoot_pct"] + OVERSHOOT_ALLOWANCE
            checks["overshoot_vs_default"] = check_record(p["overshoot_pct"], lim, p["overshoot_pct"] <= lim,
                                                   f"PID step overshoot, % (limit: the robot's own + {OVERSHOOT_ALLOWANCE:g} points)")
        checks["settles"] = check_record(p.get("settling_time"), spec.step_duration, p.get("settling_time") is not None,
                                  "PID step settles within the step, s")
    elif validation is not None and validation.get("skipped"):
        reasons.append(validation["skipped"])
    if predicted is not None:
        _with_uncertainty(checks, bound, survey_disagreement)
    for name, c in checks.items():
        if not c["passed"]:
            reasons.append(_reason(name, c, spec))
    accepted = not reasons
    out = {"accepted": accepted, "reasons": reasons, "checks": checks, "beats_default": beats_default(validation)}
    if validation is None and not spec.step:  # accepted on the measured data only: say so, never a plain pass
        out["not_validated"] = NOT_VALIDATED
    if predicted is None:  # no picture, no margins: unknown, never a pass
        out["not_certified"] = NOT_CERTIFIED
    return out


NOT_CERTIFIED = ("margins not certified: no survey measured the frequency picture, so the gain and phase margins are "
                 "unknown (KC placed the loop on its circle at ω̄ only); a tune with the survey on certifies them")

def uncertain_margins(verdict: dict[str, Any]) -> list[str]:
    """The predicted-margin checks of a verdict whose decision is `uncertain` (within their
    own error of the limit, pass or fail) that measuring again can settle: a PM whose error
    is only the MIN_PM_ERROR floor is left out (its picture is already as good as a repeat
    makes it: the floor is what neither measurement sees)."""
    out = []
    for k in ("predicted_gm", "predicted_pm", "predicted_ms"):
        c = verdict.get("checks", {}).get(k, {})
        if c.get("decision") != "uncertain":
            continue
        if k == "predicted_pm" and c.get("uncertainty", 0.0) <= MIN_PM_ERROR * (1 + FLOAT_TOLERANCE):
            continue
        out.append(k)
    return out


NOT_VALIDATED = ("not validated on the arm: --step 0 skipped the validation steps, so no step test compared the "
                 "PID with the robot's own controller (run 'urtune validate --pid RESULT.json' before using it)")


def margin_check(margins: dict[str, Any], name: str, limit: float, passes: Any, what: str) -> dict[str, Any]:
    """The check of one predicted margin (`name` in 'gm', 'pm_deg', 'ms'): a number is held
    to `passes`; a null one passes only as a GM without a phase crossover where it was
    searched, stated as such (`no_crossing`: "no phase crossover in the measured band up to
    X rad/s"; the certified margins add the bound above the band, which leaves the GM finite
    unless the band reaches Nyquist). Any other null is unknown: not certified, never a pass,
    with why (`unknown`)."""
    value = margins.get(name)
    if value is not None:
        out = check_record(value, limit, bool(passes(float(value))), what)
        note = (margins.get("no_crossing") or {}).get(name)
        if note:
            out["no_crossing"] = note
        return out
    none = (margins.get("no_crossing") or {}).get(name)
    why = (margins.get("unknown") or {}).get(name)
    if why is None and name == "gm" and none:
        out = check_record(None, limit, True, what)
        out["no_crossing"] = none
        return out
    if why is None:
        why = none or "not computed from the measured picture"
    out = check_record(None, limit, False, what)
    out["unknown"] = why
    return out


def margin_limits(gm: float, pm: float, p_rel: float | None = None) -> tuple[float, float]:
    """The lowest predicted GM and PM (°) a design may have: MARGIN_TOLERANCE of the
    specification, and never within the prediction's own error of instability: a GM within
    ε = max(MIN_GM_CLEARANCE, the error bound on P) of 1, a PM below asin(ε) (≈ 2.9° at 5 %)."""
    clearance = max(MIN_GM_CLEARANCE, p_rel or 0.0)
    pm_clearance = math.degrees(math.asin(min(clearance, 1.0)))  # the phase a relative error of P can turn
    return max(MARGIN_TOLERANCE * gm, 1.0 + clearance), max(MARGIN_TOLERANCE * pm, pm_clearance)


def _at_least(value: float, limit: float) -> bool:
    """value ≥ limit, equal within FLOAT_TOLERANCE (relative)."""
    return value >= limit - FLOAT_TOLERANCE * abs(limit)


def with_checks(verdict: dict[str, Any], checks: dict[str, dict[str, Any]], advice: dict[str, str]
                ) -> dict[str, Any]:
    """The verdict with further named checks (the together margins: urtune/method/
    together_verdict.py): each failed one rejects the design with its reason and advice."""
    reasons = list(verdict["reasons"]) + [_reason(name, c, None, advice) for name, c in checks.items() if not c["passed"]]
    return {**verdict, "accepted": verdict["accepted"] and all(c["passed"] for c in checks.values()),
            "reasons": reasons, "checks": {**verdict["checks"], **checks}}


def beats_default(validation: dict[str, Any] | None) -> bool | None:
    """Lower step IAE than the robot's own controller and at most BEATS_OVERSHOOT (5) points more overshoot
    (None without a validation)."""
    if not validation or not validation.get("pid"):
        return None
    d, p = validation["default"], validation["pid"]
    if d.get("iae") is None or p.get("iae") is None or d.get("overshoot_pct") is None or p.get("overshoot_pct") is None:
        return None
    return bool(p["iae"] < d["iae"] and p["overshoot_pct"] <= d["overshoot_pct"] + BEATS_OVERSHOOT)


def _circle_ms(gm: float, pm: float) -> float:
    """The sensitivity peak a loop touching the forbidden circle has: 1/(R − |Cc − 1|)."""
    from urtune.method.kc import forbidden_circle

    cc, r = forbidden_circle(gm, pm)
    gap = r - abs(cc - 1.0)
    return 1.0 / gap if gap > 0 else math.inf


_ADVICE = {
    "predicted_gm": "the loop is closer to instability than asked: try omega auto, a lower omega, or a larger --gm",
    "predicted_pm": "too little phase margin: try omega auto or a lower omega",
    "predicted_ms": "the loop amplifies disturbances too much: try a lower omega",
    "unmeasured_gain": ("the loop's gain above the measured band leaves no room for a resonance the survey "
                        "cannot see: a lower --omega (a lower Kp) or a smaller derivative filter n_filter"),
    "slope_mismatch": "no exact tangency: move omega",
    "P_error_bound": "the identification is not accurate enough: a larger --amplitude or --offset, or more periods",
    "dP_error_bound": "the slope estimate is not accurate enough: more --periods, a larger --amplitude or --offset",
    "survey_agreement": "the sine test and the survey disagree: the joint is not linear enough here (friction, pose)",
    "iae_vs_default": "the PID tracks clearly worse than the robot's own controller: keep the default controller",
    "overshoot_vs_default": "the PID overshoots far more than the robot's own controller",
    "settles": "the PID step does not settle: do not use this design",
}


def _with_uncertainty(checks: dict[str, dict[str, Any]], bound: dict[str, float] | None,
                      disagreement: float | None) -> None:
    """Each predicted margin with its own error and a decision: `clear` when the value is
    farther from its limit than that error, else `uncertain`. The picture's error at the
    crossover is taken as the larger of the sine/survey disagreement and the P bound, δ: the
    PM moves by up to asin(δ) (at least MIN_PM_ERROR°, issue 21's ±4° on the grid), GM and Ms
    by a factor (1 ± δ)."""
    delta = max(disagreement or 0.0, (bound or {}).get("P_rel", 0.0))
    errors = {"predicted_pm": max(MIN_PM_ERROR, math.degrees(math.asin(min(delta, 1.0)))),
              "predicted_gm": delta, "predicted_ms": delta}
    for name, err in errors.items():
        c = checks.get(name)
        if c is None or c["value"] is None:
            continue
        v, lim = c["value"], c["limit"]
        margin = abs(v - lim) if name == "predicted_pm" else abs(math.log(v / lim)) if v > 0 and lim > 0 else math.inf
        size = err if name == "predicted_pm" else math.log1p(err)
        c["uncertainty"] = float(err if name == "predicted_pm" else err * v)
        c["decision"] = "clear" if margin > size else "uncertain"


#: What would certify a margin the verdict could not know (after "not certified — ").
CERTIFY = {
    "gm": "a measured picture on which the loop's phase crossings can be found would certify it (a survey run again)",
    "pm_deg": "a measured band that contains the gain crossover would certify it: a lower --omega (a lower Kp) moves "
              "the crossover into the band",
    "ms": "survey tones that exclude |L| ≥ 1 above the band would certify it, or a lower --omega / a smaller n_filter",
}


def unknown_reason(name: str, c: dict[str, Any]) -> str:
    """The reason line of a check whose value is unknown: what is unknown, why, and what would
    certify it."""
    kind = {"pm": "pm_deg", "ms": "ms"}.get(name.rsplit("_", 1)[-1], "gm")
    return f"{name} unknown ({c['unknown']}; limit {c['limit']:.3g}): not certified — {CERTIFY[kind]}"


def _reason(name: str, c: dict[str, Any], spec: Any = None, advice_for: dict[str, str] | None = None) -> str:
    if c.get("unknown"):
        return unknown_reason(name, c)
    v = "-" if c["value"] is None else f"{c['value']:.3g}"
    advice = (advice_for or _ADVICE).get(name, c["what"])
    if name in ("predicted_gm", "predicted_pm", "predicted_ms") and getattr(spec, "auto_omega", False):
        advice = ("the automatic ω̄ found no frequency with more margin on the measured picture: relax --gm/--pm, "
                  "or keep the robot's own controller")
    if c.get("decision") == "uncertain":
        advice = (f"uncertain — within its own error (±{c['uncertainty']:.2g}) of the limit: measure again (a "
                  "longer sine and survey narrow it); " + advice)
    return f"{name} {v} (limit {c['limit']:.3g}): {advice}"
