"""The one design pipeline: identification → KC design → predicted margins → setpoint
weights → the verdict's inputs, from a recorded sine test (and the survey's picture).

`tune` runs it on the sine it has just measured, `analyze` on a sine read back from a log,
so the two give the same PID to the last digit when they are given the same record. Pure
numerics: nothing here knows about drivers, sessions or files.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from urtune.calibration import (
    BOUND_DRIFT, BOUND_FLOOR_DP, BOUND_FLOOR_P, BOUND_GAP_DP, BOUND_GAP_P,
    BOUND_NOISE_SIGMAS, HIGH_TONE_ACCELERATION, OMEGA_SCAN_RATIO,
    SURVEY_MAX_SCALE, SURVEY_PEAK, UNCERTAINTY_SIGMAS
)
from urtune.errors import DesignError, IdentificationError
from urtune.method.disturbance import command_deviation
from urtune.method.identify import FrequencyPoint, identify_closed_loop
from urtune.method.kc import PIDDesign, design_uncertainty, kc_design
from urtune.method.margins import Margins
from urtune.method.predict import OmegaChoice, choose_omega, choose_weights, predicted_margins, scan_band
from urtune.method.survey import FrequencyPicture, Multisine, fit_multisine, plan_multisine
from urtune.method.verdict import judge
from urtune.spec import TuneSpec


__all__ = ["SineTest", "SurveyTest", "StepLimits", "DesignOutcome", "identify_sine", "design_from_point",
           "design_pipeline", "survey_multisine", "fit_survey", "choose_test_omega", "combine_slope", "error_bound",
           "kc_options"]

#: The step size the setpoint weights are chosen for when the spec runs no validation step, rad/s.
WEIGHT_STEP = 0.05


@dataclass(frozen=True)
class SineTest:
    """One closed-loop sine test as the identification reads it: the reference w and the
    error e = w − y on the controller's grid t, the test point, and how it ran: `drift`
    (the joint travelled: P read at sample `at`, where it passed its start pose) and `late`
    (per sample, the command the robot ran minus the recorded one; 0 on time)."""

    t: np.ndarray
    w: np.ndarray
    e: np.ndarray
    omega: float
    test_gain: float
    drift: bool = False
    at: int | None = None
    late: np.ndarray | None = None


    @classmethod
    def from_loop(cls, t: Sequence[float], w: Sequence[float], y: Sequence[float], u: Sequence[float],
                  lag: Sequence[int], q: Sequence[float], q_start: float, omega: float, test_gain: float,
                  travelling: bool) -> "SineTest":
        """The test from the loop's per-cycle signals as the engine records them (reference,
        measurement and command, the command lag, the joint's position): travelling, P is read
        where the joint passes its start position `q_start`."""
        w_a = np.asarray(w)
        at = int(np.argmin(np.abs(np.asarray(q) - q_start))) if travelling else None
        return cls(np.asarray(t), w_a, w_a - np.asarray(y), omega, test_gain, drift=travelling, at=at,
                   late=command_deviation(u, lag))


@dataclass(frozen=True)
class SurveyTest:
    """The multisine survey as its fit reads it: reference w and error e on the grid t, the
    travel's steady command and measurement before it (u_dc, y_dc: the static gain; 0 at
    rest), the multisine, the test gain and the late commands (as `SineTest.late`)."""

    t: np.ndarray
    w: np.ndarray
    e: np.ndarray
    u_dc: float
    y_dc: float
    multisine: Multisine
    test_gain: float
    late: np.ndarray | None = None

    @classmethod
    def from_loop(cls, settle_u: Sequence[float], settle_y: Sequence[float], t: Sequence[float], w: Sequence[float],
                  y: Sequence[float], u: Sequence[float], lag: Sequence[int], v0: float, multisine: Multisine,
                  test_gain: float) -> "SurveyTest":
        """The survey from the loop's signals: the travel-out settle before it (its second half
        gives the steady command and measurement at v0) and the survey's own cycles."""
        half = len(settle_u) // 2
        u_dc = float(np.mean(settle_u[half:])) if v0 else 0.0
        y_dc = float(np.mean(settle_y[half:])) + v0 if v0 else 0.0
        w_a = np.asarray(w)
        return cls(np.asarray(t), w_a, w_a - np.asarray(y), u_dc, y_dc, multisine, test_gain,
                   command_deviation(u, lag))


def survey_multisine(spec: TuneSpec, ts: float, gain: float | None = None) -> Multisine:
    """The survey's multisine for the spec (its peak scaled down with a smaller amplitude);
    run at a test gain below the spec's (`gain`, after the survey's watchdog tripped), the
    reference is scaled up by as much, at most SURVEY_MAX_SCALE, so the command C·w — what the
    limits hold and what lifts the tones above the noise — stays near what was planned (the
    cap: a resonant joint moves |T|·w, and |T| peaks where the watchdog tripped)."""
    lowered = min(spec.test_gain / gain, SURVEY_MAX_SCALE) if gain is not None and 0 < gain < spec.test_gain else 1.0
    # raised for the noise (`urtune.method.noise_plan`): the high tones' command acceleration stays as planned
    high = spec.test_gain / gain if gain is not None and gain > spec.test_gain else 1.0
    scale = min(spec.amplitude / 0.1, 1.0) * lowered
    return plan_multisine(ts, SURVEY_PEAK * scale, periods=spec.survey_periods,
                          high_acceleration=HIGH_TONE_ACCELERATION * scale * high)


def fit_survey(survey: SurveyTest) -> FrequencyPicture:
    """The measured frequency picture from the survey (late commands modelled out)."""
    return fit_multisine(survey.t, survey.w, survey.e, survey.u_dc, survey.y_dc, survey.multisine, survey.test_gain,
                         disturbance=survey.late)


def choose_test_omega(spec: TuneSpec, picture: FrequencyPicture, ts: float) -> OmegaChoice:
    """The automatic test frequency: the KC design (as it will run) scanned over the picture."""
    kwargs = kc_options(spec)
    period = ts if spec.discrete_design else None
    return choose_omega(picture, lambda P, dP, w: kc_design(P, dP, w, period=period, **kwargs), ts, spec.n_filter,
                        spec.gm, spec.pm, spec.step_duration, omega_min=spec.auto_omega_min(),
                        screen=(lambda P, dP, w: kc_design(P, dP, w, **kwargs)) if period else None)


@dataclass(frozen=True)
class StepLimits:
    """The limits the validation steps run under (the engine's), which the setpoint weights'
    step simulations apply: velocity rad/s, acceleration rad/s²."""

    velocity: float
    acceleration: float


@dataclass(frozen=True)
class DesignOutcome:
    """What the pipeline found: the identified point, the KC design (or why there is none),
    its spread under the identification's noise, the predicted margins and setpoint weights
    (with a survey), the error bound and survey disagreement the verdict checks, and the
    result's `pid` section (None without a design)."""

    point: FrequencyPoint
    design: PIDDesign | None
    error: str | None = None
    spread: dict[str, Any] = field(default_factory=dict)
    margins: Margins | None = None
    bound: dict[str, float] = field(default_factory=dict)
    disagreement: float | None = None
    pid: dict[str, Any] | None = None

    @property
    def predicted(self) -> dict[str, Any] | None:
        """The predicted margins in the result's form (None without a survey)."""
        return self.margins.to_dict() if self.margins is not None else None

    @property
    def b(self) -> float:
        return float(self.pid["b"]) if self.pid is not None else 1.0

    @property
    def c(self) -> float:
        return float(self.pid["c"]) if self.pid is not None else 0.0

    def identification(self) -> dict[str, Any]:
        """The result's `identification` section: the point, its error bound and the bound's terms."""
        ident = self.point.to_dict()
        ident["error_bound"] = {"P_rel": self.bound["P_rel"], "dP_rel": self.bound["dP_rel"]}
        ident["error_bound_terms"] = self.bound
        return ident

    def verdict(self, spec: TuneSpec, validation: dict[str, Any] | None = None) -> dict[str, Any]:
        """The verdict on this outcome given the validation's steps (None: before them)."""
        return judge(spec=spec, design=self.pid, predicted=self.predicted, bound=self.bound,
                     survey_disagreement=self.disagreement, validation=validation, design_error=self.error)

    def margins_ok(self, spec: TuneSpec) -> bool:
        """Whether the predicted margins pass the verdict's checks (True when none were predicted)."""
        checks = self.verdict(spec)["checks"]
        return all(checks[k]["passed"] for k in ("predicted_gm", "predicted_pm") if k in checks)


def kc_options(spec: TuneSpec) -> dict[str, Any]:
    """The spec's KC settings as `kc_design` keywords (the spec's defaults are tune's)."""
    return dict(gm=spec.gm, pm_deg=spec.pm, third_condition=spec.third_condition, ti_ratio=spec.ti_ratio,
                ti=spec.ti, td=spec.td, n_filter=spec.n_filter)


def identify_sine(sine: SineTest, picture: FrequencyPicture | None) -> FrequencyPoint:
    """P and dP/dω at ω̄ from the sine (late commands modelled out), the slope combined with
    the survey's when there is one. Raises IdentificationError when late commands spoiled
    the transient and no survey gives a second slope."""
    fp = identify_closed_loop(sine.t, sine.w, sine.e, sine.omega, sine.test_gain, drift=sine.drift, at=sine.at,
                              disturbance=sine.late)
    if picture is not None:
        return combine_slope(fp, picture)
    if fp.slope_disturbed:
        raise IdentificationError(
            f"{fp.disturbed} cycles of the sine's transient ran a late command (the client paused, so the robot "
            "kept an older one): dP/dω from the transient would be wrong, and with the survey off there is no "
            "second slope measurement; rerun on a less loaded host, or with the survey on")
    return fp


def design_from_point(spec: TuneSpec, fp: FrequencyPoint, ts: float, picture: FrequencyPicture | None,
                      limits: StepLimits) -> DesignOutcome:
    """The KC design for the spec (the discrete PID as it runs, when asked), its spread,
    and with a survey the predicted margins and setpoint weights; the error bound always.
    A design the spec cannot meet is an outcome with `error`, not an exception."""
    bound, disagreement = error_bound(fp, picture, _pose_drift(fp))
    kwargs = kc_options(spec)
    try:
        design = kc_design(fp.P, fp.dP, fp.omega, period=ts if spec.discrete_design else None, **kwargs)
        # the PID's spread from the error bounds (bias and disagreement, not only the noise):
        # each bound, meant to cover ≥ 90 %, taken as UNCERTAINTY_SIGMAS standard errors
        se_P = max(fp.se_P, bound["P_rel"] * abs(fp.P) / UNCERTAINTY_SIGMAS)
        se_dP = max(fp.se_dP, bound["dP_rel"] * abs(fp.dP) / UNCERTAINTY_SIGMAS)
        spread = design_uncertainty(fp.P, fp.dP, fp.omega, se_P, se_dP, **kwargs)
        if spec.auto_omega and picture is not None:
            spread = _with_omega_spread(spread, spec, picture, fp.omega, ts, kwargs)
    except DesignError as exc:
        return DesignOutcome(fp, None, str(exc), bound=bound, disagreement=disagreement)
    margins = weights = None
    if picture is not None:
        margins = predicted_margins(picture, design.kp, design.ti, design.td, ts, spec.n_filter)
        if spec.b is None:
            weights = choose_weights(picture, design.kp, design.ti, design.td, ts, spec.n_filter, spec.step_duration,
                                     spec.step or WEIGHT_STEP, limits.velocity, limits.acceleration)
    pid = _pid_section(spec, design, spread, margins, weights)
    return DesignOutcome(fp, design, None, spread, margins, bound, disagreement, pid)


def design_pipeline(spec: TuneSpec, sine: SineTest, ts: float, picture: FrequencyPicture | None,
                    limits: StepLimits) -> DesignOutcome:
    """The whole pipeline on one sine test: `identify_sine`, then `design_from_point`."""
    return design_from_point(spec, identify_sine(sine, picture), ts, picture, limits)


def _with_omega_spread(spread: dict[str, Any], spec: TuneSpec, picture: FrequencyPicture, omega: float, ts: float,
                       kwargs: dict[str, Any]) -> dict[str, Any]:
    """The spread with the automatic ω̄'s own share: run to run the choice moves by a scan
    step on a noisy picture (issue 21: 26.9–36.6 rad/s over six seeds), and the PID with it.
    The largest relative change of Kp, Ti, Td between the picture's KC design (ideal PID) at
    ω̄ and at ω̄ one scan step either side, taken as one more standard deviation and combined
    with the bounds' (root sum of squares); both parts are kept (`*_rel_std_omega`)."""
    wmin, wmax = scan_band(picture.band, spec.auto_omega_min(), ts)
    if not (wmax > wmin and spread.get("kp_rel_std") is not None):
        return spread
    step = OMEGA_SCAN_RATIO

    def gains(w: float) -> tuple[float, float, float] | None:
        P, dP = picture.response(w)
        try:
            d = kc_design(complex(P), complex(dP), float(w), **kwargs)
        except DesignError:
            return None
        return (d.kp, d.ti, d.td) if d.kp > 0 and d.ti > 0 and d.td >= 0 else None

    centre = gains(omega)
    sides = [g for g in (gains(omega / step), gains(omega * step)) if g is not None]
    if centre is None or not sides:
        return spread
    out = dict(spread)
    for i, name in enumerate(("kp", "ti", "td")):
        moved = max(abs(g[i] - centre[i]) / abs(centre[i]) for g in sides) if centre[i] else 0.0
        out[f"{name}_rel_std_omega"] = float(moved)
        out[f"{name}_rel_std"] = float(math.hypot(spread[f"{name}_rel_std"], moved))
    return out


def _pid_section(spec: TuneSpec, design: PIDDesign, spread: dict[str, Any], margins: Margins | None,
                 weights: dict[str, Any] | None) -> dict[str, Any]:
    """The design with its setpoint weights: the spec's b and c when given, else the
    weights the step simulations chose, else (no survey to simulate on) b = 1."""
    b = spec.b
    weight: dict[str, Any] = {"b": spec.b, "c": spec.c, "reason": "given"}
    if weights is not None:
        weight = weights
        b = weight["b"]
    if b is None:
        b, weight = 1.0, {"b": 1.0, "c": spec.c, "reason": "no survey: no prediction to choose b from"}
    c = weight["c"] if spec.b is None and "predicted" in weight else spec.c
    return {**design.to_dict(), "b": b, "c": c, "setpoint_weight": weight, "uncertainty": spread,
            "predicted": margins.to_dict() if margins is not None else None}


def _pose_drift(fp: FrequencyPoint) -> float:
    """How far S moved between the sine's start (where the slope is measured) and where P is
    reported (relative; 0 at rest)."""
    S0 = complex(fp.S_start) if fp.S_start is not None else complex(fp.S or 0j)
    return abs(complex(fp.S or 0j) - S0) / abs(S0) if S0 else 0.0


def combine_slope(fp: FrequencyPoint, picture: FrequencyPicture) -> FrequencyPoint:
    """dP/dω from both measurements: the sine's transient (paper §3.2, sampled form) and the
    survey's slope at ω̄, weighted by their inverse variances — two independent estimates,
    the transient's noisy when its tail is long, the survey's limited by its tone spacing.
    When they disagree beyond 3 combined standard errors one of them is wrong beyond its
    noise and averaging would land between a right and a wrong value: the one with the
    smaller standard error is kept (on the grid and the seeds family the one farther off had
    the larger error in 4 of 5 such cases; docs/method.md §6); when the transient ran late
    commands (`slope_disturbed`) the survey's is the only one."""
    dPs = complex(picture.response(fp.omega)[1])
    se_s = picture.slope_se(fp.omega)
    se_t = fp.se_dP
    if fp.slope_disturbed:  # late commands inside the transient sum: only the survey's slope is left
        return dataclasses.replace(fp, dP=dPs, se_dP=se_s, dP_survey=dPs, se_dP_survey=se_s,
                                   slope_method=fp.slope_method + "+survey only (late commands in the transient)")
    if not (se_s > 0 and se_t > 0):
        return dataclasses.replace(fp, dP_transient=fp.dP, se_dP_transient=se_t, dP_survey=dPs, se_dP_survey=se_s,
                                   slope_method=fp.slope_method + "+transient only")
    if abs(dPs - fp.dP) > 3 * math.hypot(se_s, se_t):
        if se_s < se_t:
            return dataclasses.replace(fp, dP=dPs, se_dP=se_s, dP_transient=fp.dP, se_dP_transient=se_t, dP_survey=dPs,
                                       se_dP_survey=se_s, slope_method=fp.slope_method + "+survey only (disagree)")
        return dataclasses.replace(fp, dP_transient=fp.dP, se_dP_transient=se_t, dP_survey=dPs, se_dP_survey=se_s,
                                   slope_method=fp.slope_method + "+transient only")
    wt, ws = 1 / se_t**2, 1 / se_s**2
    dP = (wt * fp.dP + ws * dPs) / (wt + ws)
    return dataclasses.replace(fp, dP=dP, se_dP=1 / math.sqrt(wt + ws), dP_transient=fp.dP, se_dP_transient=se_t,
                               dP_survey=dPs, se_dP_survey=se_s, slope_method=fp.slope_method + "+survey")


def error_bound(fp: FrequencyPoint, picture: FrequencyPicture | None, pose_drift: float = 0.0
                ) -> tuple[dict[str, float], float | None]:
    """Relative bounds on P and dP/dω meant to cover bias and noise (≥ 90 %): a noise term
    (2.5 standard errors), the whole disagreement between the two independent measurements
    of the point (the sine test and the survey) — the bound reaches the other estimate, so
    whichever of the two is right, it is covered: |x − x_other|/|x_other|, for dP/dω the
    larger over the transient's and the survey's slope when they were combined — twice the
    change of S between the sine's start (where the slope is measured) and where P is reported
    (the start pose), and a floor for what none of them sees (the coefficients are
    urtune.calibration's BOUND_*). Also returns the disagreement on P, relative to the sine's
    (None without a survey)."""
    P, dP = complex(fp.P), complex(fp.dP)
    noise_P = BOUND_NOISE_SIGMAS * fp.se_P / abs(P)
    noise_dP = BOUND_NOISE_SIGMAS * fp.se_dP / abs(dP)
    gap_P = gap_dP = 0.0
    disagreement = None
    if picture is not None:
        Ps, dPs = (complex(x) for x in picture.response(fp.omega))
        gap_P = abs(Ps - P) / abs(Ps)
        others = [dPs] + ([complex(fp.dP_transient)] if fp.dP_transient is not None else [])
        gap_dP = max(abs(dP - o) / abs(o) for o in others if o != 0) if any(o != 0 for o in others) else 0.0
        disagreement = abs(Ps - P) / abs(P)
    return ({"P_rel": float(noise_P + BOUND_GAP_P * gap_P + BOUND_FLOOR_P),
             "dP_rel": float(noise_dP + BOUND_GAP_DP * gap_dP + BOUND_DRIFT * pose_drift + BOUND_FLOOR_DP),
             "noise_P_rel": float(noise_P), "noise_dP_rel": float(noise_dP), "pose_drift_rel": float(pose_drift),
             "survey_gap_P_rel": float(gap_P), "survey_gap_dP_rel": float(gap_dP)}, disagreement)
