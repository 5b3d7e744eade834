"""The test plan for the noise the pre-roll measured: the test gain, the survey's multisine and
the sine's length, chosen within what the run announced before it moved.

At the default noise (σ ≤ NOISE_REF) the plan is the spec's, unchanged. Above it:

* the test gain rises as σ/NOISE_REF (when the spec does not set it), at most NOISE_GAIN_MAX×,
  within the announced command velocity (v0 + 2·C·|w| for the survey's and the sine's
  references) and so that the command's own noise, C·σ·√2/Ts per cycle, leaves the acceleration
  limit room (NOISE_RATE_SIGMAS of it, with the sine's planned rate, inside NOISE_RATE_SHARE of
  the limit): at 500 Hz a gain that feeds 1e-2 rad/s of noise back hits 20 rad/s² by itself;
* the survey runs the few tones where the designs live (`plan_noise_multisine`), each moving
  the joint as much as the others (the joint's motion, not the reference, lifts a tone above
  the noise), their summed motion within the sine's own (v0 − REVERSAL_MARGIN: the joint never
  reverses); the high tones get what the acceleration limit leaves after the command's noise;
* the sine runs as long as the noise asks (its P within NOISE_SINE_SE at the sine's motion),
  at most as long as the way back allows inside the announced excursion (the back leg ends no
  farther from the start than the survey's leg went: `TuneSpec.predicted` already announces
  that distance).

The survey's length is the spec's (`survey_periods`): when the noise needs more than it gives,
`survey_periods_needed` says how many, and the tune refuses before it moves with advice (a
longer survey and the excursion it needs, which the run then announces).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from urtune.calibration import (HIGH_TONE_ACCELERATION, MAX_TONE_NOISE, NOISE_GAIN_MAX, NOISE_MOTION_FACTOR,
                                NOISE_RATE_SHARE, NOISE_RATE_SIGMAS, NOISE_REF, NOISE_SINE_SE, NOISE_SURVEY_SCALE,
                                NOISE_TONE_TARGET, REVERSAL_MARGIN, SURVEY_BASE_PERIOD, SURVEY_PEAK)
from urtune.method.survey import Multisine, plan_noise_multisine
from urtune.spec import TRAVEL_RAMP, TRAVEL_SETTLE, TuneSpec

__all__ = ["NoisePlan", "noise_plan", "longest_sine", "survey_periods_needed", "REVERSAL_MARGIN"]

@dataclass(frozen=True)
class NoisePlan:
    """The test gain, the survey's multisine and the sine's length for the measured noise,
    and why (`reason`, for the result's `test_gain.reason`)."""

    noise: float
    test_gain: float
    multisine: Multisine
    sine_seconds: float
    reason: str
    adapted: bool = False  # False: the spec's plan (noise at or below NOISE_REF)

    def sine_periods(self, spec: TuneSpec, omega: float) -> int:
        """The sine's periods at ω̄: the spec's `periods` when given, else about `sine_seconds`."""
        if spec.periods is not None or not self.adapted:
            return spec.sine_periods(omega)
        return max(6, int(math.ceil(self.sine_seconds * omega / (2 * math.pi))))


def noise_plan(spec: TuneSpec, noise: float, command_velocity: float, acceleration_limit: float, period: float,
               v0: float, default_multisine: Multisine) -> NoisePlan:
    """The plan for the pre-roll's noise σ = `noise` (see the module's docstring):
    `command_velocity` is the run's announced command bound (its envelope, which the engine
    enforces), `default_multisine` the spec's own survey (kept at the default noise)."""
    C = spec.test_gain
    if not noise > NOISE_REF:
        return NoisePlan(noise, C, default_multisine, spec.sine_seconds, f"the spec's ({C:g})")
    w_top = spec.omega_bound(period)
    motion = max(abs(v0) - REVERSAL_MARGIN, 0.0) if v0 else SURVEY_PEAK * min(spec.amplitude / 0.1, 1.0) * 0.3
    reference = max(spec.amplitude, SURVEY_PEAK * min(spec.amplitude / 0.1, 1.0))
    rate_per_gain = NOISE_RATE_SIGMAS * noise * math.sqrt(2.0) / period
    if "test_gain" in spec.model_fields_set:
        gain, why = C, f"the spec's ({C:g})"
    else:
        env_cap = (command_velocity - abs(v0)) / (2 * reference)
        # the sine's planned rate 2·C·A·ω̄ (A at most the joint's motion over |T| ≥ 0.1) and the noise's
        sine_rate = 2 * min(spec.amplitude, 10 * max(motion, 1e-3)) * w_top
        rate_cap = NOISE_RATE_SHARE * acceleration_limit / (rate_per_gain + sine_rate)
        cap = min(env_cap, rate_cap)
        raised = min(C * noise / NOISE_REF, C * NOISE_GAIN_MAX, cap)
        if raised > C:
            gain, why = float(raised), (f"raised from {C:g} to {raised:.3g} for the pre-roll's noise {noise:.2g} rad/s "
                                        f"(the announced command allows {env_cap:.3g}, the acceleration limit with "
                                        f"the command's noise {rate_cap:.3g})")
        else:
            gain, why = C, (f"the spec's ({C:g}): the limits allow no higher for the measured noise {noise:.2g} rad/s "
                            f"(the announced command {env_cap:.3g}, the acceleration limit with the command's noise "
                            f"{rate_cap:.3g})")
    reference_limit = (command_velocity - abs(v0)) / (2 * gain)
    high = max(0.0, min(HIGH_TONE_ACCELERATION, NOISE_RATE_SHARE * acceleration_limit - gain * rate_per_gain))
    ms = plan_noise_multisine(period, motion * NOISE_MOTION_FACTOR, gain, reference_limit, periods=spec.survey_periods,
                              high_acceleration=high if high >= 0.25 * HIGH_TONE_ACCELERATION else 0.0)
    sine_s = spec.sine_seconds
    if v0 and motion > 0:
        wanted = (2 * noise / (NOISE_SINE_SE * motion)) ** 2 * period
        sine_s = max(spec.sine_seconds, min(wanted, longest_sine(spec)))
    why = (f"{why}; survey: {ms.omega.size} tones for the noise, joint motion {motion:.3g} rad/s shared equally"
           + (f"; sine {sine_s:.3g} s" if sine_s != spec.sine_seconds else ""))
    return NoisePlan(noise, gain, ms, float(sine_s), why, adapted=True)


def longest_sine(spec: TuneSpec) -> float:
    """The longest sine whose way back ends no farther from the start than the survey's leg
    went (what `TuneSpec.predicted` announces as the travel's excursion), s."""
    survey = spec.survey_seconds
    out = TRAVEL_RAMP / 2 + TRAVEL_SETTLE + survey + TRAVEL_RAMP
    return max(spec.sine_seconds, 2 * out - TRAVEL_RAMP - spec.reverse_settle - TRAVEL_RAMP / 2)


def survey_periods_needed(noise: float, period: float, motion: float) -> int:
    """The survey's base periods the noise σ needs for three tones within NOISE_TONE_TARGET of
    MAX_TONE_NOISE at the joint motion `motion` (the calibrated NOISE_SURVEY_SCALE model)."""
    target = NOISE_TONE_TARGET * MAX_TONE_NOISE
    cycles = (NOISE_SURVEY_SCALE * noise / (target * max(motion, 1e-6))) ** 2
    return max(1, int(math.ceil(cycles * period / SURVEY_BASE_PERIOD)))
