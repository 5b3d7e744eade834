"""TuneSpec: what experiment to run and within which limits (validated at the edge).

Units are SI (rad, rad/s, rad/s², N·m, s), except `pm` (degrees, as users state it).
`check_against(info)` refuses an experiment that would exceed the declared or the
driver's limits *before anything moves*, with the numbers.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from urtune.calibration import AUTO_OMEGA_MIN, SURVEY_BASE_PERIOD, SURVEY_PERIODS
from urtune.envelope import Envelope, exceeds, motion_envelope
from urtune.errors import ConfigError, SafetyError
from urtune.inputs import InputModel, _is_number, format_validation_error, joint_index
from urtune.messages import DriverInfo

__all__ = ["TuneSpec", "Limits", "joint_index", "load_spec", "applied_limits"]

#: The offset test's timeline (s): the ramp to/from the travel velocity, the settling at it
#: before a test starts (the offset's transient must be dead: the slope sums the sine's
#: transient alone); the multisine survey's length is `TuneSpec.survey_seconds`.
TRAVEL_RAMP = 0.2
TRAVEL_SETTLE = 0.8
#: Travelling validation steps: the settling at the travel velocity before a step, and the
#: rest at it after one (s).
STEP_SETTLE = 0.3
STEP_REST = 0.4
#: The default travel velocity (rad/s): fast enough that friction (a few mm/s wide) never
#: sees a reversal with a useful sine on top, slow enough to fit the default excursion.
DEFAULT_OFFSET = 0.04


class Limits(InputModel):
    """The safety envelope the user declares; the engine also honours the driver's."""

    max_velocity: float = Field(0.5, gt=0, le=3.2, description="peak joint velocity, rad/s")
    max_acceleration: float = Field(20.0, gt=0, le=40.0, description="peak commanded joint acceleration, rad/s²")
    max_excursion: float = Field(0.15, gt=0, le=1.0, description="max position change from the start pose, rad")
    max_effort: float | None = Field(None, gt=0, le=10000.0, description="max |joint torque|, N·m (None: the driver's limit)")


class TuneSpec(InputModel):
    """The experiment: joint, test sine, test gain, KC margins, validation steps, limits."""

    joint: int | str = Field(2, description="joint under test: UR name or the paper's 1-based number")
    omega: float | Literal["auto"] = Field(
        "auto", description="test frequency ω̄, rad/s, or 'auto' (chosen per joint from the frequency survey)")
    amplitude: float = Field(0.1, ge=1e-3, le=1.0, description="largest reference sine amplitude A, rad/s (lowered so the joint never "
                                                               "reverses)")
    periods: int | None = Field(None, ge=4, le=500, description="sine periods in the test (default: about sine_seconds)")
    sine_seconds: float = Field(3.5, ge=0.5, le=60.0, description="sine test length when periods is not given, s (at least 6 periods)")
    offset: float | None = Field(None, ge=0.0, le=0.5, description="velocity the joint travels at during the tests, rad/s (0: the paper's "
                                                                   "test at rest; default 0.04, 0 on a driver whose plant is linear)")
    reverse_settle: float = Field(0.8, ge=0.3, le=10.0, description="settling after the travel reverses, before the sine, s (longer on a "
                                                                    "real robot while the test frequency is chosen)")
    survey: bool = Field(True, description="run the multisine frequency survey (needed for omega='auto' and the predicted margins)")
    survey_periods: int = Field(SURVEY_PERIODS, ge=1, le=60, description="base periods (0.5 s each) the survey fits after its "
                                                                       "lead-in: more lift its tones above a noisy joint's "
                                                                       "noise, at the offset's travel per period")
    b: float | None = Field(None, ge=0.0, le=1.0, description="PID setpoint weight on the proportional term (default: chosen by the tuner)")
    c: float = Field(0.0, ge=0.0, le=1.0, description="PID setpoint weight on the derivative term")
    test_gain: float = Field(0.5, ge=1e-3, le=50.0, description="P gain C of the test controller")
    gm: float = Field(2.0, gt=1.0, le=10.0, description="required gain margin (×)")
    pm: float = Field(45.0, gt=0.0, lt=90.0, description="required phase margin, degrees")
    third_condition: Literal["ti_ratio", "fixed_td", "fixed_ti"] = Field("ti_ratio", description="PID third condition")
    ti_ratio: float = Field(8.0, ge=0.1, le=100.0, description="Ti = ti_ratio·Td when third_condition='ti_ratio' (8: a damped loop that "
                                                               "beats the robot's own controller; 4 is the paper's classic rule)")
    ti: float | None = Field(None, ge=1e-3, le=100.0, description="Ti, s, when third_condition='fixed_ti'")
    td: float | None = Field(None, ge=1e-4, le=10.0, description="Td, s, when third_condition='fixed_td'")
    n_filter: float = Field(10.0, ge=2.0, le=100.0, description="derivative filter N (Td/N time constant)")
    discrete_design: bool = Field(True, description="design with the discrete PID as it runs (false: the ideal PID); no fallback: a "
                                                    "discrete design that fails is no design")
    pre_roll: float = Field(0.5, ge=0.05, le=10.0, description="rest before the test (baseline, noise), s")
    post_roll: float = Field(0.5, ge=0.0, le=10.0, description="rest after the test, s")
    design_hold: float = Field(0.5, ge=0.0, le=10.0, description="arm held still while identifying and designing, s")
    step: float = Field(0.05, ge=0.0, le=1.0, description="validation velocity step, rad/s (0: no validation)")
    step_duration: float = Field(1.0, gt=0.05, le=10.0, description="duration of each validation step, s")
    return_to_start: bool = Field(True, description="move back to the start pose at the end")
    limits: Limits = Field(default_factory=Limits)

    @field_validator("omega", mode="before")
    @classmethod
    def _omega_auto_or_frequency(cls, v: Any) -> float | str:
        if isinstance(v, str) and v.strip().lower() == "auto":
            return "auto"
        if isinstance(v, bool):
            raise ValueError("expected 'auto' or a frequency 0 < omega ≤ 200 rad/s")
        try:
            w = float(v)
        except (TypeError, ValueError):
            raise ValueError("expected 'auto' or a frequency 0 < omega ≤ 200 rad/s") from None
        if not (0 < w <= 200.0):
            raise ValueError(f"expected 'auto' or a frequency 0 < omega ≤ 200 rad/s (got {w:g})")
        return w

    @field_validator("joint")
    @classmethod
    def _joint_known(cls, v: int | str) -> int | str:
        joint_index(v)
        return int(v) if isinstance(v, str) and _is_number(v) else v  # "3" from the CLI is joint 3

    @model_validator(mode="after")
    def _third(self) -> "TuneSpec":
        if self.third_condition == "fixed_td" and self.td is None:
            raise ValueError("third_condition 'fixed_td' needs td (seconds)")
        if self.third_condition == "fixed_ti" and self.ti is None:
            raise ValueError("third_condition 'fixed_ti' needs ti (seconds)")
        pm, gm = math.radians(self.pm), self.gm
        if not math.cos(pm) - 1 / gm > 1e-9:  # as kc.forbidden_circle: cos 60° = 0.5000000000000001
            raise ValueError(f"gm={gm:g} with pm={self.pm:g}°: need cos(pm) > 1/gm for a forbidden circle")
        return self

    @property
    def joint_index(self) -> int:
        return joint_index(self.joint)

    @property
    def auto_omega(self) -> bool:
        return self.omega == "auto"

    def sine_periods(self, omega: float) -> int:
        """Periods of the sine test at ω̄: as given, or about `sine_seconds` (at least 6)."""
        if self.periods is not None:
            return self.periods
        return max(6, int(math.ceil(self.sine_seconds * omega / (2 * math.pi))))

    @property
    def survey_seconds(self) -> float:
        """The survey's length, s: a lead-in base period and `survey_periods` fitted ones."""
        return SURVEY_BASE_PERIOD * (self.survey_periods + 1)

    def sine_duration(self, omega: float) -> float:
        return self.sine_periods(omega) * 2 * math.pi / omega

    def _planned_offset(self, offset: float | None) -> float:
        """The travel velocity a plan assumes: the one given, else the spec's, else the default."""
        if offset is not None:
            return offset
        return self.offset if self.offset is not None else DEFAULT_OFFSET

    def travel_velocity(self, info: DriverInfo) -> float:
        """The travel offset this test uses on this driver (see `offset`)."""
        if self.offset is not None:
            return self.offset
        return 0.0 if info.has("linear") else DEFAULT_OFFSET

    def auto_omega_min(self) -> float:
        """The lowest ω̄ the automatic choice may take: the survey's lowest tone, and high
        enough that the given number of periods fits in `sine_seconds`."""
        if self.periods is None:
            return AUTO_OMEGA_MIN
        return max(AUTO_OMEGA_MIN, 2 * math.pi * self.periods / self.sine_seconds)

    def omega_bound(self, period: float) -> float:
        """The highest ω̄ the test can use: the given one, or the automatic scan's top."""
        return float(self.omega) if not self.auto_omega else min(80.0, 0.2 * math.pi / period)

    def travel_plan(self, period: float, offset: float | None = None) -> dict[str, float]:
        """Durations (s) and travel (rad) of the offset test: out at +offset through the
        survey, back at −offset through the sine; worst case over the ω̄ the test may use."""
        ramp, settle = TRAVEL_RAMP, TRAVEL_SETTLE
        survey = self.survey_seconds if (self.survey or self.auto_omega) else 0.0
        sine = self.sine_duration(float(self.omega) if not self.auto_omega else self.auto_omega_min())
        v0 = self._planned_offset(offset)
        if survey:
            out = v0 * (ramp / 2 + settle + survey + ramp)  # then reversing over 2·ramp
            back = v0 * (ramp + self.reverse_settle + sine + ramp / 2)
        else:
            out, back = 0.0, v0 * (ramp / 2 + settle + sine + ramp / 2)
        return {"out": out, "back": back, "end": out - back, "sine_s": sine, "survey_s": survey}

    def envelope(self, info: DriverInfo, *, validate_only: bool = False, survey: bool | None = None,
                 offset: float | None = None) -> Envelope:
        """The run's motion envelope on this driver (`urtune.envelope.motion_envelope`): a
        tune, or a validation (`validate_only`: steps, with a survey when `survey`)."""
        j = self.joint_index
        run_survey = (self.survey or self.auto_omega) if survey is None else survey
        return motion_envelope(
            period=info.period, v0=self.travel_velocity(info) if offset is None else offset,
            amplitude=self.amplitude, omega_max=self.omega_bound(info.period), test_gain=self.test_gain,
            step=self.step, velocity_limit=min(self.limits.max_velocity, info.limits.velocity[j]),
            acceleration_limit=min(self.limits.max_acceleration, info.limits.acceleration[j]), ramp=TRAVEL_RAMP,
            sine=not validate_only, survey=run_survey, steps=self.step > 0, pid=True, returns=self.return_to_start)

    def predicted(self, period: float = 0.002, offset: float | None = None, *, validate_only: bool = False,
                  survey: bool | None = None, info: DriverInfo | None = None) -> dict[str, float]:
        """Worst-case figures of the planned motion (what the confirmation prompt shows): the
        envelope's peak velocity and commanded acceleration (every phase, the returns and the
        PID's commands included) and the excursion from the start pose.

        The sine's position deviation is T·A/ω with T = PC/(1 + PC) the test loop's
        complementary sensitivity, |T| ≤ 1 for a test loop with sane margins (the default
        C = 0.5 on a unit-gain velocity servo gives |T| ≈ 0.3–0.4)."""
        w = self.omega_bound(period)
        v0 = self._planned_offset(offset)
        run_survey = (self.survey or self.auto_omega) if survey is None else survey
        if info is None:  # the spec's own limits only (no driver yet)
            info = _plain_info(period, self.joint_index)
        env = self.envelope(info, validate_only=validate_only, survey=run_survey, offset=v0)
        if v0:  # one step in the travel direction, out for the default and back for the PID
            step_exc = v0 * (TRAVEL_RAMP * 1.5 + STEP_SETTLE + self.step_duration + STEP_REST) \
                + 1.1 * self.step * self.step_duration
        else:
            step_exc = 1.3 * self.step * self.step_duration
        if not self.step:
            step_exc = 0.0
        if validate_only:
            # the survey travels out and ramps to rest; the return brings it back before the steps
            out = v0 * (TRAVEL_RAMP / 2 + TRAVEL_SETTLE + self.survey_seconds + TRAVEL_RAMP / 2) if run_survey else 0.0
            travel = out
        else:
            # a sine deviation T·A/ω in position, |T| ≤ 1 (at rest the paper's test: 2·A/ω)
            sine_exc = (1.0 if v0 else 2.0) * self.amplitude / (
                float(self.omega) if not self.auto_omega else self.auto_omega_min())
            plan = self.travel_plan(period, v0)
            travel = max(plan["out"], abs(plan["end"])) + sine_exc
        sine = (0.0, 0.0) if validate_only else (self.amplitude * w * 2.0, env.phases["sine"].command_acceleration)
        return {
            "peak_velocity": env.peak_velocity,
            "peak_acceleration": env.peak_acceleration,
            "excursion": max(travel, step_exc),
            "travel_excursion": travel,
            "peak_command": env.command_velocity,
            "sine_acceleration": sine[0],
            "peak_command_rate": sine[1],
        }

    def check_against(self, info: DriverInfo, *, validate_only: bool = False, survey: bool | None = None) -> None:
        """Refuse (SafetyError) an experiment that would exceed the declared or the driver's
        limits; nothing has moved when this raises. A validation (`validate_only`) is held
        to its own phases' limits (its steps, and its survey when `survey`), not the sine's."""
        j = self.joint_index
        if j >= info.n_joints:
            raise SafetyError(f"joint {self.joint!r}: the driver has {info.n_joints} joints")
        if not validate_only and not self.auto_omega and float(self.omega) * info.period >= math.pi / 4:
            raise SafetyError(
                f"omega {self.omega:g} rad/s is too fast for the {1 / info.period:g} Hz driver "
                f"(need omega < {math.pi / 4 / info.period:.4g} rad/s, 8 samples per period)"
            )
        lim = self.limits
        vmax = min(lim.max_velocity, info.limits.velocity[j])
        amax = min(lim.max_acceleration, info.limits.acceleration[j])
        v0 = self.travel_velocity(info)
        p = self.predicted(info.period, v0, validate_only=validate_only, survey=survey, info=info)
        env = self.envelope(info, validate_only=validate_only, survey=survey)
        problems = []
        for name, ph in env.phases.items():
            if exceeds(ph.command_velocity, vmax):
                problems.append(f"{ph.what}: command {ph.command_velocity:.3g} rad/s > limit {vmax:.3g} rad/s "
                                f"({_ADVICE.get(name, 'lower amplitude, step or offset')})")
        if exceeds(p["sine_acceleration"], amax):
            problems.append(
                f"peak acceleration {p['sine_acceleration']:.3g} rad/s² > limit {amax:.3g} rad/s² (lower amplitude or omega)"
            )
        if exceeds(p["peak_command_rate"], amax):
            problems.append(
                f"test command rate {p['peak_command_rate']:.3g} rad/s² > limit {amax:.3g} rad/s² (lower test_gain, "
                "amplitude or omega)"
            )
        if exceeds(p["excursion"], lim.max_excursion):
            if p["travel_excursion"] >= p["excursion"] and v0:  # the tests' travel, not a step, sets it
                advice = (f"raise max_excursion to {math.ceil(p['excursion'] * 100) / 100:g}, or lower survey_periods, "
                          "periods/sine_seconds or offset")
            else:
                advice = "lower step, step_duration or amplitude"
            problems.append(f"excursion {p['excursion']:.3g} rad > limit {lim.max_excursion:.3g} rad ({advice})")
        if problems:
            raise SafetyError("experiment refused before motion: " + "; ".join(problems))

    def effective_limits(self, info: DriverInfo) -> dict[str, float]:
        """The limits the monitor enforces: the tighter of the spec's and the driver's."""
        return applied_limits(self.limits, info.limits, self.joint_index)


def applied_limits(spec_limits: Any, driver_limits: Any, j: int) -> dict[str, float]:
    """The limits a run applies to joint j (0-based): the tighter of the spec's (`Limits` or
    its record) and the driver's own (`JointLimits` or its record) — what the engine enforces
    (`TuneSpec.effective_limits`) and the summary prints as applied."""
    effort = driver_limits.effort[j] if driver_limits.effort else math.inf
    if spec_limits.max_effort is not None:
        effort = min(effort, spec_limits.max_effort)
    return {
        "velocity": min(spec_limits.max_velocity, driver_limits.velocity[j]),
        "acceleration": min(spec_limits.max_acceleration, driver_limits.acceleration[j]),
        "excursion": spec_limits.max_excursion,
        "effort": effort,
    }


#: What to lower when a phase's command would pass the velocity limit.
_ADVICE = {"sine": "lower test_gain or amplitude", "survey": "lower test_gain or amplitude",
           "post_roll": "lower test_gain or amplitude", "travel": "lower offset",
           "default_step": "lower step or offset", "pid_step": "lower step or offset",
           "return": "lower step or offset"}


def _plain_info(period: float, j: int) -> DriverInfo:
    """A driver info with no limits of its own (3.2 rad/s, 40 rad/s²: the spec's are tighter)."""
    from urtune.messages import JointLimits

    n = max(j + 1, 6)
    return DriverInfo(name="plan", joint_names=tuple(f"j{i + 1}" for i in range(n)), period=period,
                      limits=JointLimits(velocity=(3.2,) * n, acceleration=(40.0,) * n, effort=(), position_lower=(),
                                        position_upper=()))


def load_spec(data: dict[str, Any]) -> TuneSpec:
    """Validate a spec from a dict (CLI, TOML, a log); errors name the field and range."""
    try:
        return TuneSpec.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, prefix="spec ", model=TuneSpec)) from None
