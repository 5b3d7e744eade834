"""The result schema: typed models of everything a tune returns, so its JSON Schema documents it.

Light on purpose (pydantic and the standard library only, nothing from the engine): the
message schema (`urtune.messages.result_json_schema`), a bridge or a report can load it
without numpy or scipy. The JSON shape is the engine's: a key the engine leaves out of a
section (an optional one, e.g. `validation.skipped`) stays out of `model_dump()`, while a
key it sets to null stays null. Every section allows extra keys, so a result written by a
newer urtune reads back unchanged. `slim_result` drops or decimates the per-cycle records.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, SerializerFunctionWrapHandler, model_serializer

__all__ = [
    "TuneResult", "ValidateResult", "ValidatedPid", "Complex", "SpecRecord", "LimitsRecord", "DriverRecord", "JointLimitsRecord", "Baseline",
    "Diagnostics", "ErrorBound", "ErrorBoundTerms", "Identification", "Margins", "StepMetrics",
    "SetpointWeight", "PredictedSteps", "Uncertainty", "PidResult", "Check", "Verdict", "Multisine",
    "Picture", "Survey", "Candidate", "OmegaChoice", "Remeasure", "RemeasureAttempt", "Validation", "Truth", "Trace", "SineTrace",
    "Records", "Event", "PhaseTiming", "Timing", "slim_result", "SlimLevel", "SUMMARY_POINTS",
    "ArmSection", "ArmMatrixRecord", "RobotTime", "PhaseTime", "ArmSines",
    "SetStability", "DiskMargin", "TogetherJoint", "TogetherMargins", "TogetherStepMetrics", "TogetherStep",
    "TogetherValidation", "TogetherTruthJoint", "TogetherTruth",
]

SlimLevel = Literal["none", "summary", "full"]
#: The most points per trace `slim_result(..., "summary")` keeps (enough to draw each plot).
SUMMARY_POINTS = 500


class Section(BaseModel):
    """Base of every result section: extra keys kept, and the `OPTIONAL` keys the engine
    did not set left out of the dump (so the JSON keeps the engine's exact shape)."""

    model_config = ConfigDict(extra="allow", validate_by_name=True, validate_by_alias=True, serialize_by_alias=True)

    #: fields that are absent from the JSON unless set (by the engine or by the input)
    OPTIONAL: ClassVar[frozenset[str]] = frozenset()

    @model_serializer(mode="wrap")
    def _omit_unset(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        data = handler(self)
        if isinstance(data, dict):
            for name in self.OPTIONAL - self.model_fields_set:
                data.pop(name, None)
                alias = type(self).model_fields[name].alias
                if alias:
                    data.pop(alias, None)
        return dict(data)


def _opt(description: str, default: Any = None) -> Any:
    """An optional field (absent from the JSON unless set)."""
    return Field(default, description=description)


class Complex(Section):
    """A complex number as JSON: {"re", "im"}."""

    re: float = Field(description="real part")
    im: float = Field(description="imaginary part")

    @property
    def value(self) -> complex:
        """The number itself."""
        return complex(self.re, self.im)


# -- the inputs: spec and driver ------------------------------------------------------------

class LimitsRecord(Section):
    """The safety envelope the spec declared (the TuneSpec's limits, as run)."""

    max_velocity: float = Field(description="peak joint velocity, rad/s")
    max_acceleration: float = Field(description="peak commanded joint acceleration, rad/s²")
    max_excursion: float = Field(description="max position change from the start pose, rad")
    max_effort: float | None = Field(description="max |joint torque|, N·m (None: the driver's limit)")


class SpecRecord(Section):
    """The TuneSpec the tune ran with (its JSON dump: the same fields)."""

    joint: int | str = Field(description="joint under test: UR name or the paper's 1-based number")
    omega: float | Literal["auto"] = Field(description="test frequency ω̄, rad/s, or 'auto' (chosen per joint from the frequency survey)")
    amplitude: float = Field(description="largest reference sine amplitude A, rad/s (lowered so the joint never reverses)")
    periods: int | None = Field(description="sine periods in the test (default: about sine_seconds)")
    sine_seconds: float = Field(description="sine test length when periods is not given, s (at least 6 periods)")
    offset: float | None = Field(description="velocity the joint travels at during the tests, rad/s (0: the paper's test at rest; default "
                                             "0.04, 0 on a driver whose plant is linear)")
    reverse_settle: float = Field(description="settling after the travel reverses, before the sine, s (longer on a real robot while the "
                                              "test frequency is chosen)")
    survey: bool = Field(description="run the multisine frequency survey (needed for omega='auto' and the predicted margins)")
    survey_periods: int = Field(3, description="base periods (0.5 s each) the survey fits after its lead-in: more lift its tones above "
                                               "a noisy joint's noise, at the offset's travel per period")
    b: float | None = Field(description="PID setpoint weight on the proportional term (default: chosen by the tuner)")
    c: float = Field(description="PID setpoint weight on the derivative term")
    test_gain: float = Field(description="P gain C of the test controller")
    gm: float = Field(description="required gain margin (×)")
    pm: float = Field(description="required phase margin, degrees")
    third_condition: str = Field(description="PID third condition")
    ti_ratio: float = Field(description="Ti = ti_ratio·Td when third_condition='ti_ratio' (8: a damped loop that beats the robot's own "
                                        "controller; 4 is the paper's classic rule)")
    ti: float | None = Field(description="Ti, s, when third_condition='fixed_ti'")
    td: float | None = Field(description="Td, s, when third_condition='fixed_td'")
    n_filter: float = Field(description="derivative filter N (Td/N time constant)")
    discrete_design: bool = Field(description="design with the discrete PID as it runs (false: the ideal PID); no fallback: a discrete "
                                              "design that fails is no design")
    pre_roll: float = Field(description="rest before the test (baseline, noise), s")
    post_roll: float = Field(description="rest after the test, s")
    design_hold: float = Field(description="arm held still while identifying and designing, s")
    step: float = Field(description="validation velocity step, rad/s (0: no validation)")
    step_duration: float = Field(description="duration of each validation step, s")
    return_to_start: bool = Field(description="move back to the start pose at the end")
    limits: LimitsRecord = Field(description="the safety envelope the user declared")


class JointLimitsRecord(Section):
    """Per-joint hard limits the driver declared (urtune.messages.JointLimits), SI units."""

    velocity: list[float] = Field(description="per joint, rad/s")
    acceleration: list[float] = Field(description="per joint, rad/s²")
    effort: list[float] = Field(description="per joint, N·m")
    position_lower: list[float] = Field(description="per joint, rad")
    position_upper: list[float] = Field(description="per joint, rad")


class DriverRecord(Section):
    """What the driver was (urtune.messages.DriverInfo)."""

    name: str = Field(description="driver name (sim, lti, rtde, replay, zenoh, ...)")
    joint_names: list[str] = Field(description="the arm's joint names, base first")
    period: float = Field(description="controller sample period Ts, s")
    limits: JointLimitsRecord = Field(description="the driver's hard limits")
    capabilities: list[str] = Field(description="what the driver declared: virtual_time, truth, real_robot, replay, linear, sim "
                                                "(urtune.messages.CAPABILITIES)")
    model: str = Field(description="robot model (e.g. ur10)")
    extra: dict[str, Any] = Field(description="driver-specific details (open-ended)")


class Baseline(Section):
    """The pre-roll at rest: the joint's velocity offset and noise."""

    velocity: float = Field(description="mean measured velocity at rest, rad/s")
    noise_std: float = Field(description="standard deviation of the measured velocity at rest, rad/s")


# -- identification -------------------------------------------------------------------------

class Diagnostics(Section):
    """How the frequency point was obtained: windows, transient length, bias, noise, standard errors."""

    OPTIONAL = frozenset({"disturbed_samples", "disturbance_pole", "slope_disturbed"})

    start: int = Field(description="index of the sine's first sample in the record")
    stop: int = Field(description="one past the sine's last sample")
    window: list[int] = Field(description="steady-state fit window [from, to), samples from the sine start")
    window_s: list[float] = Field(description="the same window, s")
    transient_length: int = Field(description="K: samples of the transient summed for the slope")
    transient_length_s: float = Field(description="K in seconds")
    bias: float = Field(description="constant fitted with the steady state, rad/s")
    noise_std: float = Field(description="residual noise of the fit, rad/s")
    se_P: float = Field(description="standard error (rms |error|) of P")
    se_dP: float = Field(description="standard error of dP/dω, s")
    se_S: float | None = Field(description="standard error of S (closed loop)")
    se_dS: float | None = Field(description="standard error of dS/dω, s (closed loop)")
    slope_method: str = Field(description="how dP/dω was obtained (sampled, continuous; +survey when combined)")
    dP_transient: Complex | None = Field(description="dP/dω from the sine's transient alone, s (when combined)")
    se_dP_transient: float | None = Field(description="its standard error, s")
    dP_survey: Complex | None = Field(description="dP/dω of the survey's picture at ω̄, s (when combined)")
    se_dP_survey: float | None = Field(description="its standard error, s")
    amplitude: float = Field(description="sine amplitude A, rad/s")
    period: float = Field(description="sample period, s")
    disturbed_samples: int | None = _opt("sine samples in which the robot ran a late, older command (0: none)")
    disturbance_pole: float | None = _opt("pole of the Laguerre basis that modelled the loop's response to them, rad/s")
    slope_disturbed: bool | None = _opt("a late command inside the transient sum: dP/dω is the survey's alone")


class ErrorBound(Section):
    """Relative bounds meant to cover the identification's bias and noise (≥ 90 %)."""

    P_rel: float = Field(description="bound on |ΔP|/|P|")
    dP_rel: float = Field(description="bound on |Δ(dP/dω)|/|dP/dω|")


class ErrorBoundTerms(ErrorBound):
    """The error bound and the terms it sums (all relative)."""

    noise_P_rel: float = Field(description="2.5 standard errors of P over |P|")
    noise_dP_rel: float = Field(description="2.5 standard errors of dP/dω over |dP/dω|")
    pose_drift_rel: float = Field(description="change of S between the sine's start and the start pose")
    survey_gap_P_rel: float = Field(description="sine test versus survey on P(jω̄)")
    survey_gap_dP_rel: float = Field(description="transient versus survey on dP/dω")


class Identification(Section):
    """The identified point at ω̄ (closed-loop single sine): S, P and their slopes."""

    omega: float = Field(description="test frequency ω̄, rad/s")
    S: Complex | None = Field(description="sensitivity S(jω̄) of the test loop")
    dS: Complex | None = Field(description="dS/dω at ω̄, s")
    P: Complex = Field(description="process response P(jω̄) (velocity command → measured velocity)")
    dP: Complex = Field(description="dP/dω at ω̄, s")
    controller_gain: float | None = Field(description="P gain C of the test controller")
    diagnostics: Diagnostics = Field(description="how the point was obtained")
    error_bound: ErrorBound = Field(description="relative error bounds the verdict checks")
    error_bound_terms: ErrorBoundTerms = Field(description="the bounds and the terms they sum")


# -- design ----------------------------------------------------------------------------------

#: The statements beside a null margin (urtune/method/margins.py), by margin name.
NO_CROSSING = ("by margin name ('gm', 'pm_deg'): where no crossing was found, e.g. 'no phase crossover in the measured "
               "band up to 50.3 rad/s' (a certified GM is then the bound's 1/max|L| above the band)")
UNKNOWN = "by margin name: why that margin is not known (null, never a pass), e.g. a gain crossover outside the band"


class Margins(Section):
    """Stability margins of a loop L = P·C (null: no crossing)."""

    OPTIONAL = frozenset({"band", "unmeasured_gain", "w_unmeasured", "no_crossing", "unknown"})

    gm: float | None = Field(description="gain margin (×)")
    pm_deg: float | None = Field(description="phase margin, degrees")
    ms: float | None = Field(description="peak sensitivity max |1/(1 + L)|")
    w_gm: float | None = Field(description="phase crossover frequency, rad/s")
    w_pm: float | None = Field(description="gain crossover frequency, rad/s")
    w_ms: float | None = Field(description="frequency of the sensitivity peak, rad/s")
    band: list[float] | None = _opt("predicted: the measured band the crossings were searched over, rad/s")
    unmeasured_gain: float | None = _opt("predicted: the largest |L| above the band the survey cannot exclude "
                                         "(its high tones, then the stated roll-off assumption)")
    w_unmeasured: float | None = _opt("predicted: where that largest |L| is, rad/s")
    no_crossing: dict[str, str] | None = _opt(NO_CROSSING)
    unknown: dict[str, str] | None = _opt(UNKNOWN)


class StepMetrics(Section):
    """Metrics of a velocity step response (null: not reached within the step)."""

    OPTIONAL = frozenset({"band_pct", "late_cycles", "round"})

    overshoot_pct: float | None = Field(description="overshoot of the 15 ms moving average, %")
    rise_time: float | None = Field(description="10 → 90 % rise time, s")
    settling_time: float | None = Field(description="time to stay within the settling band, s")
    iae: float | None = Field(description="integrated absolute error, rad (units of the step × s)")
    final_error: float | None = Field(description="step minus the mean of the last 20 %, rad/s")
    band_pct: float | None = _opt("settling band, % of the step (max of 2 % and 3 noise σ)")
    late_cycles: int | None = _opt("cycles of the step in which the robot ran a late, older command")
    round: int | None = _opt("validation round the step was measured in (a step with late cycles is measured again)")


class PredictedSteps(Section):
    """Unit steps predicted from the measured picture for the chosen weights."""

    OPTIONAL = frozenset({"pid_b1"})

    default: StepMetrics = Field(description="the robot's own controller")
    pid: StepMetrics = Field(description="the PID with the chosen setpoint weights")
    pid_b1: StepMetrics | None = _opt("the PID with b = 1")


class SetpointWeight(Section):
    """The 2-DOF PID's setpoint weights and why they were chosen."""

    OPTIONAL = frozenset({"predicted"})

    b: float = Field(description="setpoint weight on the proportional term")
    c: float = Field(description="setpoint weight on the derivative term")
    reason: str = Field(description="why these weights ('given' when the spec set b)")
    predicted: PredictedSteps | None = _opt("the predicted steps the choice was made from")


class Uncertainty(Section):
    """How much the PID moves with the identification's error bounds (sampled KC designs) and,
    with an automatic ω̄, with the choice of ω̄ (a scan step either side)."""

    OPTIONAL = frozenset({"kp_rel_std_omega", "ti_rel_std_omega", "td_rel_std_omega"})

    samples: int = Field(description="number of perturbed designs")
    infeasible_fraction: float = Field(description="fraction of them with no KC design")
    kp_rel_std: float | None = Field(description="relative standard deviation of Kp (both parts)")
    ti_rel_std: float | None = Field(description="relative standard deviation of Ti (both parts)")
    td_rel_std: float | None = Field(description="relative standard deviation of Td (both parts)")
    kp_rel_std_omega: float | None = _opt("the automatic ω̄'s share of Kp's: its change a scan step away")
    ti_rel_std_omega: float | None = _opt("the automatic ω̄'s share of Ti's")
    td_rel_std_omega: float | None = _opt("the automatic ω̄'s share of Td's")


class PidResult(Section):
    """The KC design: the PID (ISA form and parallel gains, setpoint weights), the loop point
    on the forbidden circle at ω̄, and what is predicted of it."""

    kp: float = Field(description="proportional gain Kp (ISA form Kp·(1 + 1/(s·Ti) + s·Td))")
    ti: float = Field(description="integral time Ti, s")
    td: float = Field(description="derivative time Td, s")
    ki: float = Field(description="parallel integral gain Kp/Ti, 1/s")
    kd: float = Field(description="parallel derivative gain Kp·Td, s")
    b: float = Field(description="setpoint weight on the proportional term (as used)")
    c: float = Field(description="setpoint weight on the derivative term (as used)")
    alpha_deg: float = Field(description="angle α of the loop point on the forbidden circle, degrees")
    L: Complex = Field(description="loop point L(jω̄) = P·C")
    dL: Complex = Field(description="loop slope dL/dω at ω̄, s")
    C: Complex = Field(description="controller response C(jω̄)")
    slope_mismatch_deg: float = Field(description="angle between dL/dω and the circle's tangent at α, degrees")
    slope_mismatch: float = Field(description="the same angle, rad")
    omega: float = Field(description="design frequency ω̄, rad/s")
    gm: float = Field(description="gain margin designed for (×)")
    pm_deg: float = Field(description="phase margin designed for, degrees")
    Cc: float = Field(description="forbidden circle: distance of its centre −Cc from the origin")
    R: float = Field(description="forbidden circle: radius")
    rule: str = Field(description="the third condition, in words (e.g. 'Ti = 8·Td')")
    third_condition: str = Field(description="ti_ratio, fixed_td or fixed_ti")
    period: float | None = Field(description="sample period of the discrete PID designed for, s (null: ideal PID)")
    n_filter: float | None = Field(description="derivative filter N designed for (null: ideal PID)")
    roots_deg: list[float] = Field(description="every tangency α found, degrees")
    notes: list[str] = Field(description="the design's remarks")
    setpoint_weight: SetpointWeight = Field(description="how b and c were chosen")
    uncertainty: Uncertainty = Field(description="how much the PID moves with the identification's noise")
    predicted: Margins | None = Field(description="margins predicted from the measured picture (null: no survey)")


class Check(Section):
    """One named verdict check: the measured value, its limit, whether it passed, in words."""

    OPTIONAL = frozenset({"uncertainty", "decision", "unknown", "no_crossing"})

    value: float | None = Field(description="the measured value (null: not finite or not available)")
    limit: float = Field(description="the limit it is held to")
    passed: bool = Field(description="whether the check passed")
    what: str = Field(description="what is checked, in words (with units)")
    uncertainty: float | None = _opt("a predicted margin's own error, in its unit (from the picture's error)")
    decision: str | None = _opt("a predicted margin: 'clear' (farther from its limit than its error) or 'uncertain'")
    unknown: str | None = _opt("a margin not known (value null): why; such a check never passes (not certified)")
    no_crossing: str | None = _opt("a margin without a crossing where it was searched, as stated by the margins")


class Verdict(Section):
    """Is the design good enough to recommend? From measured evidence only (never the truth)."""

    OPTIONAL = frozenset({"beats_default", "not_validated", "not_certified"})

    accepted: bool = Field(description="the design is recommended")
    reasons: list[str] = Field(description="why not (empty when accepted), each with advice")
    checks: dict[str, Check] = Field(
        description="by name: predicted_gm, predicted_pm, predicted_ms, slope_mismatch, P_error_bound, "
                    "dP_error_bound, survey_agreement, iae_vs_default, overshoot_vs_default, settles")
    beats_default: bool | None = _opt("lower step IAE than the robot's own controller, at most 5 points more "
                                      "overshoot (null: no validation; absent: no design)")
    not_certified: str | None = _opt("present when no margin was predicted (no survey): the margins are unknown, "
                                     "accepted on the sine test's point only")
    not_validated: str | None = _opt("present when no step test ran on the arm (step 0): accepted on the measured "
                                     "data only, not validated")


# -- survey and the choice of ω̄ ----------------------------------------------------------------

class Multisine(Section):
    """The survey's reference: w(t) = Σ aᵢ·sin(ωᵢ·t + φᵢ)."""

    omega: list[float] = Field(description="tone frequencies ωᵢ, rad/s")
    amplitude: list[float] = Field(description="tone amplitudes aᵢ, rad/s")
    phase: list[float] = Field(description="tone phases φᵢ, rad (Schroeder)")
    base_period: float = Field(description="base period T_b, s (every tone has whole periods in it)")
    periods: int = Field(description="base periods fitted (after one lead-in period)")


class Tones(Section):
    """P at every tone of the survey with its standard error."""

    omega: list[float] = Field(description="tone frequencies, rad/s")
    P_re: list[float] = Field(description="real part of P(jωᵢ)")
    P_im: list[float] = Field(description="imaginary part of P(jωᵢ)")
    se_P: list[float] = Field(description="standard error of each P(jωᵢ)")


class TestGain(Section):
    """The test controller's gain: the survey's (the spec's, or lower after its watchdog
    tripped) and the sine's (lowered when the test loop's |S| peaks too high), and why."""

    survey: float = Field(description="P gain the survey ran at")
    sine: float = Field(description="P gain the sine test ran at")
    reason: str = Field(description="why")
    surveys_given_up: list[str] = Field(description="why each survey given up was stopped (its watchdog)")


class RemeasureAttempt(Section):
    """One repeated survey the tuner ran by itself."""

    uncertain: list[str] = Field(description="the predicted-margin checks within their own error of the limit before it")
    remedy: str = Field(description="what was measured again, in words")
    robot_time: float = Field(description="robot time it took (counted in motion_time), s")
    uncertain_after: list[str] = Field(description="the checks still uncertain after it")
    error_before: dict[str, float] = Field(description="each uncertain check's own error before it (its units)")
    error_after: dict[str, float] = Field(description="the same checks' errors after it")


class Remeasure(Section):
    """Measuring again by itself: a predicted margin within its own error of its limit made the
    tuner survey once more (the pictures averaged), at most twice; then the verdict decides."""

    attempts: list[RemeasureAttempt] = Field(description="each repeated survey, in order")
    decided: str = Field(description="how it ended, in words")


class Picture(Section):
    """The measured frequency picture: P at the tones above the noise."""

    OPTIONAL = frozenset({"tones"})

    omega: list[float] = Field(description="tone frequencies kept, rad/s")
    P_re: list[float] = Field(description="real part of P(jωᵢ)")
    P_im: list[float] = Field(description="imaginary part of P(jωᵢ)")
    se_P: list[float] = Field(description="standard error of each P(jωᵢ)")
    dc_gain: float = Field(description="static gain (the travel's y/u; at rest the lowest tone's |P|)")
    tones: Tones | None = _opt("every tone the survey measured, also those too noisy to interpolate: the band "
                               "the margins are certified over")


class Survey(Section):
    """The multisine frequency survey with the test controller."""

    multisine: Multisine = Field(description="the reference played")
    picture: Picture = Field(description="what it measured")


class Candidate(Section):
    """One scanned frequency of the automatic ω̄ choice (design and predictions on the picture)."""

    OPTIONAL = frozenset({"infeasible", "kp", "ti", "td", "gm", "pm_deg", "ms", "shortfall", "b", "iae",
                          "overshoot_pct", "confirmed", "anchor"})

    omega: float = Field(description="scanned frequency, rad/s")
    infeasible: str | None = _opt("why no KC design exists there")
    kp: float | None = _opt("Kp of its design")
    ti: float | None = _opt("Ti of its design, s")
    td: float | None = _opt("Td of its design, s")
    gm: float | None = _opt("predicted gain margin (×; 1e9: no phase crossover)")
    pm_deg: float | None = _opt("predicted phase margin, degrees (null: unknown, the gain crossover outside the "
                                "measured band; such a frequency is never chosen)")
    ms: float | None = _opt("predicted peak sensitivity")
    shortfall: float | None = _opt("how far the worst margin falls short (0: all met), relative")
    b: float | None = _opt("setpoint weight chosen for its predicted step")
    iae: float | None = _opt("predicted unit-step IAE, s")
    overshoot_pct: float | None = _opt("predicted step overshoot, %")
    confirmed: bool | None = _opt("confirmed with the discrete design as it will run")
    anchor: bool | None = _opt("the phase anchor itself, evaluated because it lies inside the flat region")


class OmegaChoice(Section):
    """The automatic test frequency and how it was chosen."""

    OPTIONAL = frozenset({"anchor"})

    omega: float = Field(description="the chosen ω̄, rad/s")
    anchor: float | None = _opt("where the picture's phase reaches −180° + PM − ANCHOR_LEAD, rad/s (the rule "
                                "prefers it; absent when the phase does not reach it in the scan)")
    reason: str = Field(description="why, in words")
    candidates: list[Candidate] = Field(description="every scanned frequency")


# -- validation and truth ----------------------------------------------------------------------

class Validation(Section):
    """The validation step tests: the robot's own controller alone versus the designed PID."""

    OPTIONAL = frozenset({"travelling", "skipped"})

    step: float = Field(description="velocity step, rad/s")
    travelling: float | None = _opt("travel velocity the steps were made at, rad/s (0: at rest)")
    default: StepMetrics = Field(description="the robot's own controller")
    pid: StepMetrics | None = Field(description="the designed PID (null: not run)")
    skipped: str | None = _opt("why the PID step was not run")


class Truth(Section):
    """The simulator's exact answer (drivers with the 'truth' capability): for comparison only,
    never used by the verdict."""

    OPTIONAL = frozenset({"gm", "pm_deg", "ms", "w_gm", "w_pm", "w_ms", "omega", "L_re", "L_im", "no_crossing", "unknown"})

    P: Complex = Field(description="true P(jω̄)")
    dP: Complex = Field(description="true dP/dω at ω̄, s")
    omega_bar: float = Field(description="the test frequency ω̄, rad/s")
    gm: float | None = _opt("true gain margin of the designed loop (×; null: no phase crossover)")
    pm_deg: float | None = _opt("true phase margin, degrees")
    ms: float | None = _opt("true peak sensitivity")
    w_gm: float | None = _opt("phase crossover frequency, rad/s")
    w_pm: float | None = _opt("gain crossover frequency, rad/s")
    w_ms: float | None = _opt("frequency of the sensitivity peak, rad/s")
    no_crossing: dict[str, str] | None = _opt(NO_CROSSING)
    unknown: dict[str, str] | None = _opt(UNKNOWN)
    omega: list[float] | None = _opt("frequency grid of the true loop, rad/s")
    L_re: list[float] | None = _opt("real part of the true loop L = P·C on the grid")
    L_im: list[float] | None = _opt("imaginary part of the true loop on the grid")
    P_rel_error: float = Field(description="true relative error of the identified P")
    dP_rel_error: float = Field(description="true relative error of the identified dP/dω")
    bound_covers_P: bool = Field(description="the error bound on P covers its true error")
    bound_covers_dP: bool = Field(description="the error bound on dP/dω covers its true error")


# -- records and events --------------------------------------------------------------------------

class Trace(Section):
    """One phase's per-cycle record, equal-length arrays."""

    OPTIONAL = frozenset({"q", "wall", "lag"})

    t: list[float] = Field(description="driver time, s")
    w: list[float] = Field(description="reference of the joint under test, rad/s")
    y: list[float] = Field(description="measured velocity relative to the baseline (and the travel), rad/s")
    u: list[float] = Field(description="velocity command sent, rad/s")
    q: list[float] | None = _opt("joint position, rad")
    wall: list[float] | None = _opt("wall-clock receive time from the first state, s (real-time drivers)")
    lag: list[int] | None = _opt("per cycle, how many commands behind the robot ran (present only when any was late)")


class SineTrace(Trace):
    """The sine test's record, with its error and the error's transient."""

    OPTIONAL = Trace.OPTIONAL | {"e", "e_tr"}

    e: list[float] | None = _opt("error w − y, rad/s")
    e_tr: list[float] | None = _opt("transient of the error (steady-state sine and bias removed), rad/s")


class Records(Section):
    """Every phase's per-cycle record (other phases, if any, as further Trace-valued keys)."""

    OPTIONAL = frozenset({"sine", "steps", "pre_roll", "travel_out", "survey", "travel_back", "travel_end",
                          "post_roll", "design", "return_", "return2", "resurvey_out", "survey2", "resurvey_end",
                          "resurvey_fit", "design2"})
    __pydantic_extra__: dict[str, Trace] = Field(init=False)

    sine: SineTrace | None = _opt("the closed-loop sine test")
    steps: dict[str, Trace] | None = _opt("the validation phases: travel, default, reverse, pid, stop")
    pre_roll: Trace | None = _opt("at rest: baseline and noise")
    travel_out: Trace | None = _opt("ramp to the travel velocity and settle")
    survey: Trace | None = _opt("the multisine frequency survey")
    travel_back: Trace | None = _opt("reversal of the travel (while the survey is fitted)")
    travel_end: Trace | None = _opt("ramp from the travel velocity to rest")
    post_roll: Trace | None = _opt("test controller holding zero reference")
    design: Trace | None = _opt("arm held still while identifying and designing")
    return_: Trace | None = Field(None, alias="return", description="return to the start pose")
    return2: Trace | None = _opt("the second return to the start pose (a phase entered again keeps its earlier "
                                 "traces as NAME2, NAME3…; the first return precedes the validation steps)")
    resurvey_out: Trace | None = _opt("measuring again (`remeasure`): ramp to the travel velocity and settle")
    survey2: Trace | None = _opt("measuring again: the survey repeated")
    resurvey_end: Trace | None = _opt("measuring again: ramp from the travel velocity to rest")
    resurvey_fit: Trace | None = _opt("measuring again: arm held still while the repeat is fitted and averaged")
    design2: Trace | None = _opt("measuring again: arm held still while redesigning on the averaged picture")


class Event(Section):
    """One experiment event (urtune.messages.ExperimentEvent)."""

    t: float = Field(description="driver time, s")
    kind: str = Field(description="phase | progress | abort | info | warning | result")
    phase: str = Field(description="the phase the experiment was in")
    message: str = Field(description="what happened, in words")
    data: dict[str, Any] = Field(description="numbers of the event (open-ended)")


class PhaseTiming(Section):
    """Late and missed controller cycles in one phase."""

    cycles: int = Field(description="cycles received")
    late: int = Field(description="cycles received more than one period after the controller produced them")
    missed: int = Field(description="controller cycles whose state never reached the engine")
    max_delay_ms: float = Field(description="largest receive delay, ms")


class Timing(Section):
    """The real-time loop's punctuality (real-time drivers only)."""

    OPTIONAL = frozenset({"driver"})

    phases: dict[str, PhaseTiming] = Field(description="per phase")
    late: int = Field(description="late cycles in all")
    missed: int = Field(description="missed cycles in all")
    definition: str = Field(description="what late and missed mean")
    driver: dict[str, Any] | None = _opt("the driver's own counters (open-ended)")


class ArmMatrixRecord(Section):
    """The joint survey's frequency-response matrix of the tuned joints (urtune.method.joint_survey)."""

    joints: list[int] = Field(description="the tuned joints, paper's 1-based numbers, in matrix order")
    omega: list[float] = Field(description="frequency grid (every tone of every joint), rad/s")
    P_re: list[list[list[float]]] = Field(description="Re P[f][i][m]: velocity command of joint m → measured velocity of joint i")
    P_im: list[list[list[float]]] = Field(description="Im P[f][i][m]")
    se_P: list[list[list[float]]] = Field(description="standard error (rms |error|) of each entry")
    dc_gain: list[float] = Field(description="static gain of each diagonal entry (the travel's y/u)")
    model_order: int = Field(description="poles of the common-pole rational model that joined the interleaved tones")
    chi2_dof: float | None = Field(description="that model's weighted residual per degree of freedom (1: the noise)")
    measured: dict[str, Any] = Field(description="per joint m: its tones and the measured column m of the loops' "
                                     "sensitivity S there (S_re, S_im, se_S)")
    pictures: list[list[Picture | None]] = Field(description="each entry's picture (null: lost in the noise)")


class PhaseTime(Section):
    """One run of a phase (a phase run twice is listed twice)."""

    phase: str = Field(description="phase name (a repeat numbered: return_2)")
    seconds: float = Field(description="driver time it ran, s")


class RobotTime(Section):
    """Every cycle the driver ran, counted once."""

    total: float = Field(description="driver time of the whole run, s")
    cycles: int = Field(description="controller cycles")
    phases: list[PhaseTime] = Field(description="each phase run, in order")


class ArmSines(Section):
    """The parallel sine tests: every joint a pair of sines at ω̄ ± δ, all at once (urtune.method.coupled_sine)."""

    omega: list[float] = Field(description="each joint's ω̄, rad/s")
    delta: list[float] = Field(description="each joint's half gap δ of its pair, rad/s")
    amplitude: list[float] = Field(description="each tone's amplitude, rad/s")
    seconds: float = Field(description="how long they ran, s")
    settle: float = Field(description="what was left out of the fit at the start, s")
    fade: float = Field(description="the references' fade-in, s")
    coupling: list[dict[str, Any]] = Field(description="per joint how the coupling was taken out (urtune.method.coupled_sine)")


class ArmSection(Section):
    """The arm tuned as one system (several joints at one pose): shared by every joint's result."""

    OPTIONAL = frozenset({"truth"})

    joints: list[int] = Field(description="the tuned joints, paper's 1-based numbers")
    matrix: ArmMatrixRecord = Field(description="the joint survey's matrix")
    multisine: dict[str, Any] = Field(description="the zippered multisines played (per joint: tones, amplitudes, phases)")
    sines: ArmSines = Field(description="the parallel sine tests")
    robot_time: RobotTime = Field(description="the run's true robot time")
    baselines: list[float] = Field(description="each tuned joint's velocity at rest, rad/s")
    noise_std: list[float] = Field(description="each tuned joint's velocity noise at rest, rad/s")
    records: dict[str, Any] = Field(description="per phase the arm's per-cycle record (t, and per cycle a row per joint)")
    notes: list[str] = Field(description="remarks on the arm's run")
    truth: dict[str, Any] | None = _opt("the simulator's true matrix on the grid (joints travelling, others held; "
                                        "and with every joint's friction out) and the measured one's errors")


class PhaseEnvelope(Section):
    """One phase's planned peak command and commanded acceleration (urtune.envelope)."""

    command_velocity: float = Field(description="largest |command| the phase sends, rad/s")
    command_acceleration: float = Field(description="largest |d command/dt| it plans, rad/s²")
    what: str = Field(description="the phase, in words")


class EnvelopeRecord(Section):
    """The motion envelope announced before motion and enforced during it, with what was measured."""

    peak_velocity: float = Field(description="announced peak joint velocity, rad/s (a joint measured faster aborts)")
    peak_acceleration: float = Field(description="announced peak commanded acceleration, rad/s² (the limit, clamped to)")
    planned_acceleration: float = Field(description="the phases' largest planned commanded acceleration, rad/s²")
    command_velocity: float = Field(description="largest command any phase sends, rad/s (commands clamped to it)")
    pid_range: float = Field(description="the PID's command range around the travel velocity, rad/s")
    return_speed: float = Field(description="the returns' velocity cap, rad/s")
    fastest: str = Field(description="the phase whose command sets the peak")
    phases: dict[str, PhaseEnvelope] = Field(description="per phase kind")
    measured_velocity: float = Field(description="largest |joint velocity| measured on any joint, rad/s")
    measured_command_acceleration: float = Field(description="largest commanded acceleration sent, rad/s²")


class TuneResult(Section):
    """Everything a tune produced, JSON-serialisable (complex numbers as {"re","im"})."""

    OPTIONAL = frozenset({"timing", "robot", "arm", "envelope", "test_gain", "remeasure"})

    urtune_version: str = Field(description="the urtune version that ran the tune")
    spec: SpecRecord = Field(description="the TuneSpec as run")
    driver: DriverRecord = Field(description="the driver")
    joint: int = Field(description="joint under test, the paper's 1-based number")
    joint_name: str = Field(description="its name")
    start_pose: list[float] = Field(description="joint positions at the start, rad")
    baseline: Baseline = Field(description="velocity offset and noise at rest")
    omega: float = Field(description="the test frequency ω̄ used (chosen when the spec says 'auto'), rad/s")
    identification: Identification = Field(description="the identified frequency point")
    pid: PidResult | None = Field(description="the KC design (null: no design)")
    verdict: Verdict = Field(description="whether the design is recommended, and why")
    motion_time: float = Field(description="time the robot was driven by the experiment, s")
    survey: Survey | None = Field(None, description="the frequency survey (null: none)")
    omega_choice: OmegaChoice | None = Field(None, description="the automatic ω̄ choice (null: ω̄ given)")
    test_gain: TestGain | None = _opt("the test gains the survey and the sine ran at, and why (with a survey)")
    remeasure: Remeasure | None = _opt("the surveys the tuner repeated by itself for an uncertain predicted margin")
    validation: Validation | None = Field(None, description="the validation steps (null: none run)")
    truth: Truth | None = Field(None, description="the simulator's exact answer (null: driver has no truth)")
    records: Records = Field(description="per-cycle records of every phase (see slim_result)")
    events: list[Event] = Field(description="every experiment event, in order")
    notes: list[str] = Field(default_factory=list, description="remarks on the run (limits hit, lowered amplitude)")
    timing: Timing | None = _opt("late and missed cycles (real-time drivers only)")
    robot: str | None = _opt("the robot's name, when the CLI tuned several robots (a zenoh fleet)")
    arm: ArmSection | None = _opt("several joints tuned together at one pose: the matrix, the sines, the robot time")
    envelope: EnvelopeRecord | None = _opt("the motion envelope announced and enforced, and the peaks measured")

    def to_json(self, **kw: Any) -> str:
        """The result as a JSON string (keywords as `model_dump_json`)."""
        return self.model_dump_json(**kw)


class ValidatedPid(Section):
    """The PID `urtune validate` ran (ISA form, setpoint weights)."""

    kp: float = Field(description="proportional gain Kp")
    ti: float = Field(description="integral time Ti, s")
    td: float = Field(description="derivative time Td, s")
    b: float = Field(description="setpoint weight on the proportional term")
    c: float = Field(description="setpoint weight on the derivative term")


class GateRecord(Section):
    """validate's gate: where the PID came from and what its predicted margins decided."""

    OPTIONAL = frozenset({"picture", "margins_fail", "ran"})

    source: str = Field(description="the gains and their source (joint, pose, driver, verdict), in words")
    mismatch: list[str] = Field(description="what of the source does not fit this run (another joint, a rejected "
                                            "result, another period)")
    forced: bool = Field(description="run on a real robot with --force despite the gate")
    picture: str | None = _opt("where the predicted margins came from (the saved picture, or a survey now)")
    margins_fail: list[str] | None = _opt("the predicted margins that fail their limits")
    ran: bool | None = _opt("whether the PID step ran")


class ValidateResult(Section):
    """What `urtune validate` produced: a given PID's step tests against the robot's own controller."""

    OPTIONAL = frozenset({"timing", "joint_name", "start_pose", "predicted", "gate", "verdict", "survey", "envelope",
                          "motion_time", "notes"})

    urtune_version: str = Field(description="the urtune version that ran the validation")
    spec: SpecRecord = Field(description="the TuneSpec as run (its step and limits)")
    driver: DriverRecord = Field(description="the driver")
    joint: int = Field(description="joint under test, the paper's 1-based number")
    pid: ValidatedPid = Field(description="the PID validated")
    joint_name: str | None = _opt("its name")
    start_pose: list[float] | None = _opt("joint positions at the start, rad")
    predicted: Margins | None = _opt("the PID's margins predicted on a picture of this joint at this pose")
    gate: GateRecord | None = _opt("where the PID came from and what the gate decided")
    verdict: Verdict | None = _opt("whether the PID is recommended here, and why (as a tune's)")
    baseline: Baseline = Field(description="velocity offset and noise at rest")
    survey: Survey | None = _opt("the survey measured for the prediction (absent: the saved result's picture)")
    validation: Validation | None = Field(description="the step tests (null: the gate did not run them)")
    envelope: EnvelopeRecord | None = _opt("the motion envelope announced and enforced, and the peaks measured")
    motion_time: float | None = _opt("time the robot was driven, s")
    notes: list[str] | None = _opt("remarks on the run (a gate overridden, limits hit)")
    records: Records = Field(description="per-cycle records of the steps")
    events: list[Event] = Field(description="every experiment event, in order")
    timing: Timing | None = _opt("late and missed cycles (real-time drivers only)")


# -- the arm: the tuned joints as one system (several joints tuned at one pose) ------------------
# The arm section (the matrix, the sines, the robot time) carries these beside it:
# `together` (TogetherMargins), `validation` (TogetherValidation), `together_truth` (TogetherTruth).

class SetStability(Section):
    """The whole set's stability by the generalized Nyquist criterion over the measured band."""

    stable: bool | None = Field(description="every closed-loop pole inside the unit circle (null: the band cannot decide)")
    unstable_poles: int | None = Field(description="closed-loop poles outside the unit circle the count implies")
    phase_change_deg: float | None = Field(description="Δ arg det(I + L) from ω → 0+ to π/Ts, as counted, degrees")
    expected_deg: float = Field(description="what a stable set gives: 90° per integrating loop")
    top_gain: float | None = Field(description="σ̄(L) at the band's top (below 1 for the count to hold)")
    min_distance: float | None = Field(description="smallest |1 + λ| of the characteristic loci over the band")
    w_min_distance: float | None = Field(description="where, rad/s")
    reason: str = Field(description="the count, or why there is no decision, in words")


class DiskMargin(Section):
    """The set's simultaneous balanced disk margin: every loop's gain and phase perturbed at once."""

    alpha: float | None = Field(description="disk margin α (a certified lower bound: μ bounded above)")
    w: float | None = Field(description="frequency of the worst case, rad/s")
    gm: float | None = Field(description="every loop's gain may change within [1/gm, gm] at once (×)")
    pm_deg: float | None = Field(description="or every loop's phase by ±pm_deg at once, degrees")


class PredictedStep(Section):
    """A predicted together step's metrics (the step's size)."""

    iae: float | None = Field(description="IAE, rad")
    overshoot_pct: float | None = Field(description="overshoot, %")
    settling_time: float | None = Field(description="settling time, s (null: not within the step)")


class TogetherPrediction(Section):
    """A joint's predicted together steps, from the measured matrix."""

    b: float = Field(description="the setpoint weight b chosen")
    c: float = Field(description="the setpoint weight c chosen")
    reason: str = Field(description="why these weights")
    default: PredictedStep = Field(description="the robot's own controller on every joint (on P_ii; reported only: "
                                   "the measured band does not show the low frequencies it is decided at)")
    pid: PredictedStep = Field(description="every tuned PID running (on the effective plant)")


class TogetherJoint(Section):
    """One tuned joint's loop in each view, over the measured band."""

    OPTIONAL = frozenset({"held", "before", "b", "c", "together_pm_se", "omega", "predicted"})

    joint: int = Field(description="the joint, the paper's 1-based number")
    alone: Margins = Field(description="its loop with the other joints moving and their PIDs open (the matrix diagonal)")
    together: Margins = Field(description="its loop with every other tuned PID closed (the effective plant)")
    certified: bool = Field(description="the together phase margin is certified on the band (its crossover inside it)")
    held: Margins | None = _opt("its loop with the other joints held (its own survey picture, as the single-joint verdict)")
    before: Margins | None = _opt("together, with the alone designs (before any redesign)")
    scale: float = Field(description="κ the design was slowed by to hold together (1: not slowed): the alone design, "
                               "or with `omega` its KC design at the effective plant")
    omega: float | None = _opt("ω̄ of its KC design redone at its effective plant (every other tuned PID closed), "
                               "rad/s; absent: the alone design, kept or slowed")
    predicted: TogetherPrediction | None = _opt("its predicted together steps (the PIDs' on the effective plant, the "
                                                "robot's own on the matrix's diagonal entry) and the weights chosen")
    kp: float = Field(description="the PID run together: Kp")
    ti: float = Field(description="Ti, s")
    td: float = Field(description="Td, s")
    b: float | None = _opt("its setpoint weight b (chosen for the together step)")
    c: float | None = _opt("its setpoint weight c (chosen for the together step)")
    together_pm_se: float | None = _opt("standard deviation of the together PM under the matrix's measurement "
                                        "noise, degrees (reported; the verdict holds the PM itself to its limit)")


class TogetherMargins(Section):
    """The tuned PIDs run together: each joint's margins with the others closed, the whole
    set's stability and disk margin, from the measured matrix only (never the truth)."""

    band: list[float] = Field(description="the measured band the margins hold over, rad/s [lo, hi]")
    holds: bool = Field(description="every joint meets the specification held and together, and the set is stable")
    joints: list[TogetherJoint] = Field(description="per tuned joint, in the matrix's order")
    stability: SetStability = Field(description="the whole set's stability")
    disk: DiskMargin | None = Field(description="the whole set's simultaneous disk margin (null: not computed)")
    notes: list[str] = Field(default_factory=list, description="how the designs were changed to hold together, or why not")


class TogetherStepMetrics(StepMetrics):
    """A together step's metrics on the stepped joint, and its cross-talk on the others."""

    crosstalk: float | None = Field(description="largest |velocity| of the other tuned joints per unit step (rad/s per rad/s)")
    crosstalk_joint: int | None = Field(description="the joint it occurs on (1-based)")


class TogetherStep(Section):
    """A step on one joint while the others hold their reference: the robot's own controller
    on every joint versus every tuned PID running."""

    OPTIONAL = frozenset({"skipped"})

    joint: int = Field(description="the stepped joint, 1-based")
    default: TogetherStepMetrics = Field(description="every joint on the robot's own controller")
    pid: TogetherStepMetrics | None = Field(description="every tuned PID running (null: not run)")
    beats_default: bool | None = Field(description="lower IAE than the robot's own, at most 5 points more overshoot")
    skipped: str | None = _opt("why the PID step was not run")


class TogetherValidation(Section):
    """The validation with every tuned PID running at once."""

    OPTIONAL = frozenset({"skipped"})

    step: float = Field(description="velocity step, rad/s")
    duration: float = Field(description="each step's duration, s")
    travelling: list[float] = Field(description="per tuned joint, the travel velocity the steps ran at, rad/s (0: at rest)")
    joints: list[TogetherStep] = Field(description="a step on each tuned joint in turn")
    beats_default: int = Field(description="how many joints' together steps beat the robot's own controller")
    skipped: str | None = _opt("why the together steps were not run (a real robot and a set predicted to fail)")


class TogetherTruthJoint(Section):
    """A joint's true margins from the simulator's linear model with every joint's friction out."""

    joint: int = Field(description="the joint, 1-based")
    alone: Margins = Field(description="its loop alone (the others moving, their PIDs open)")
    together: Margins = Field(description="its loop with every other tuned PID closed")


class TogetherTruth(Section):
    """The simulator's exact together margins (drivers with truth and the matrix): for
    comparison only, never used by the verdict."""

    model: str = Field(description="which linear model (the 6×6 small-signal model, every joint's friction out)")
    joints: list[TogetherTruthJoint] = Field(description="per tuned joint")
    stability: SetStability = Field(description="the true set's stability (generalized Nyquist on the whole circle)")
    disk: DiskMargin | None = Field(description="the true set's simultaneous disk margin")


# -- slimming ------------------------------------------------------------------------------------

_TRUTH_CURVE = ("omega", "L_re", "L_im")


def _decimate(trace: dict[str, Any], points: int) -> dict[str, Any]:
    """`points` samples of each equal-length array, evenly spread, first and last kept (the
    time array is cut alike, so a plot of the result stays true to time)."""
    n = max((len(v) for v in trace.values() if isinstance(v, list)), default=0)
    if n <= points:
        return dict(trace)
    idx = [round(i * (n - 1) / (points - 1)) for i in range(points)]
    return {k: [v[i] for i in idx] if isinstance(v, list) and len(v) == n else v for k, v in trace.items()}


def _slim_records(records: dict[str, Any], points: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in records.items():
        if name == "steps" and isinstance(value, dict):
            out[name] = {k: _decimate(v, points) if isinstance(v, dict) else v for k, v in value.items()}
        elif isinstance(value, dict):
            out[name] = _decimate(value, points)
        else:
            out[name] = value
    return out


def slim_result(result: dict[str, Any], level: SlimLevel) -> dict[str, Any]:
    """A TuneResult JSON dict with less data: "full" as is; "summary" every per-cycle trace
    (and the true loop curve) decimated to ≤ SUMMARY_POINTS samples, enough to plot; "none"
    no records at all (`records` empty) and no true loop curve, events and every scalar kept.
    The input is not modified; the output still validates as a TuneResult."""
    if level not in ("none", "summary", "full"):
        raise ValueError(f"slim level must be none, summary or full, got {level!r}")
    out = dict(result)
    if level == "full":
        return out
    truth = out.get("truth")
    arm = out.get("arm")
    if level == "none":
        out["records"] = {}
        if isinstance(truth, dict):
            out["truth"] = {k: v for k, v in truth.items() if k not in _TRUTH_CURVE}
        if isinstance(arm, dict):
            out["arm"] = {**arm, "records": {}}
        return out
    out["records"] = _slim_records(out.get("records") or {}, SUMMARY_POINTS)
    if isinstance(arm, dict):
        out["arm"] = {**arm, "records": _slim_records(arm.get("records") or {}, SUMMARY_POINTS)}
    if isinstance(truth, dict) and isinstance(truth.get("omega"), list):
        out["truth"] = {**truth, **_decimate({k: truth[k] for k in _TRUTH_CURVE if k in truth}, SUMMARY_POINTS)}
    return out
