"""The test plan for a noisy joint (urtune/method/noise_plan.py): the spec's plan at the
default noise, and above it a survey, a test gain and a sine that stay inside what the run
announced — the reference's peak inside the announced command, the joint's motion (on an
analytic velocity servo, not the plan's own model) short of a reversal, the command's own
noise inside the acceleration limit (sampled, not the plan's formula), the sine's way back
inside the announced excursion — and a survey length that scales with σ²."""

from __future__ import annotations

import math

import numpy as np
import pytest

from urtune.calibration import NOISE_REF, REVERSAL_MARGIN
from urtune.method.noise_plan import longest_sine, noise_plan, survey_periods_needed
from urtune.method.pipeline import survey_multisine
from urtune.spec import TRAVEL_RAMP, TRAVEL_SETTLE, TuneSpec

V0 = 0.04
AMAX = 20.0
#: the default spec's announced command velocity on the sim (its pid_step: v0 + 3·step)
COMMAND = 0.19


def _plan(noise: float, ts: float, spec: TuneSpec | None = None):
    spec = spec or TuneSpec()
    return spec, noise_plan(spec, noise, COMMAND, AMAX, ts, V0, survey_multisine(spec, ts, spec.test_gain))


def _servo_T(omega: np.ndarray, gain: float, ts: float) -> np.ndarray:
    """|T| of the test loop C·P/(1 + C·P) around a joint velocity servo 625/(s² + 30s + 625)
    with a 6 ms delay and the cycle's own (the sim's UR10 is of this kind; issue 21's lti family)."""
    s = 1j * omega
    P = 625.0 / (s**2 + 30.0 * s + 625.0) * np.exp(-s * (0.006 + ts))
    L = gain * P
    out: np.ndarray = L / (1 + L)
    return out


@pytest.mark.parametrize("ts", [1 / 500, 1 / 125])
def test_at_the_default_noise_the_plan_is_the_specs(ts):
    spec, plan = _plan(1e-3, ts)
    default = survey_multisine(spec, ts, spec.test_gain)
    assert not plan.adapted and plan.test_gain == spec.test_gain and plan.sine_seconds == spec.sine_seconds
    for a, b in ((plan.multisine.omega, default.omega), (plan.multisine.amplitude, default.amplitude),
                 (plan.multisine.phase, default.phase)):
        assert np.array_equal(a, b)
    assert plan.sine_periods(spec, 28.0) == spec.sine_periods(28.0)


@pytest.mark.parametrize("ts", [1 / 500, 1 / 125])
@pytest.mark.parametrize("noise", [3e-3, 1e-2])
def test_a_noisy_plan_stays_inside_the_announced_command_and_never_reverses_the_joint(ts, noise):
    spec, plan = _plan(noise, ts)
    assert plan.adapted and plan.test_gain >= spec.test_gain
    ms = plan.multisine
    t = np.arange(0.0, ms.base_period, ts / 4)
    w = np.sin(np.outer(t, ms.omega) + ms.phase) @ ms.amplitude
    # the survey's command v0 + 2·C·|w| (the envelope's sensitivity bound) inside the announced one
    assert V0 + 2 * plan.test_gain * np.max(np.abs(w)) <= COMMAND + 1e-9
    # the joint moves |T|·w on an analytic servo: well short of reversing the travel
    T = _servo_T(ms.omega, plan.test_gain, ts)
    y = np.sin(np.outer(t, ms.omega) + ms.phase + np.angle(T)) @ (ms.amplitude * np.abs(T))
    assert np.max(np.abs(y)) < V0 - 0.01
    # and the tones each move it alike (within a factor of 3): none is left under the noise
    main = ms.omega <= 70.0
    motion = ms.amplitude[main] * np.abs(T[main])
    assert motion.max() / motion.min() < 3.0
    # more motion than the spec's own survey at the tones that measure the crossover (25–63 rad/s)
    default = survey_multisine(spec, ts, spec.test_gain)
    for wk, mk in zip(ms.omega[main], motion):
        if wk > 20:
            k = int(np.argmin(np.abs(default.omega - wk)))
            assert mk > 2 * default.amplitude[k] * abs(_servo_T(default.omega[k:k + 1], spec.test_gain, ts)[0])


@pytest.mark.parametrize("ts", [1 / 500, 1 / 125])
def test_the_test_gains_own_noise_stays_inside_the_acceleration_limit(ts):
    """A sampled noise record, not the plan's formula: C·Δn/Ts over a long sine never reaches
    the limit at the plan's gain; at 500 Hz and 1e-2 the old cap (0.68, the envelope alone) did."""
    noise = 1e-2
    spec, plan = _plan(noise, ts)
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(20):
        n = rng.standard_normal(int(6.0 / ts)) * noise
        worst = max(worst, float(np.max(np.abs(np.diff(n)))) / ts)
    sine_rate = 2 * plan.test_gain * spec.amplitude * 0.3 * spec.omega_bound(ts)  # A·|S| ≤ the sine's lowered amplitude
    assert plan.test_gain * worst + sine_rate < AMAX
    if ts == 1 / 500:
        assert plan.test_gain < 0.6
        assert 0.68 * worst + sine_rate > 0.95 * AMAX  # the envelope's cap alone left no room


def test_a_gain_the_user_set_is_theirs_and_the_survey_still_adapts():
    spec, plan = _plan(1e-2, 1 / 500, TuneSpec(test_gain=0.3))
    assert plan.test_gain == 0.3 and plan.adapted and int(np.sum(plan.multisine.omega < 70)) == 5


@pytest.mark.parametrize("periods", [3, 9, 30])
def test_the_sine_runs_longer_for_the_noise_and_comes_back_inside_the_announced_excursion(periods):
    spec = TuneSpec(survey_periods=periods)
    _, plan = _plan(1e-2, 1 / 500, spec)
    assert plan.sine_seconds > spec.sine_seconds
    # the timeline by hand: out through the survey, back through the sine
    out = V0 * (TRAVEL_RAMP / 2 + TRAVEL_SETTLE + 0.5 * (periods + 1) + TRAVEL_RAMP)
    back = V0 * (TRAVEL_RAMP + spec.reverse_settle + plan.sine_seconds + TRAVEL_RAMP / 2)
    assert abs(out - back) <= out + 1e-12
    assert plan.sine_seconds <= longest_sine(spec) + 1e-12
    announced = spec.predicted(1 / 500, V0)["excursion"]
    assert max(out, abs(out - back)) <= announced + 1e-12
    # periods at ω̄ follow the plan's length; a user's periods are theirs
    assert plan.sine_periods(spec, 30.0) == math.ceil(plan.sine_seconds * 30.0 / (2 * math.pi))
    assert plan.sine_periods(TuneSpec(periods=20), 30.0) == 20


def test_the_survey_length_the_noise_needs_scales_as_its_variance():
    a = survey_periods_needed(3e-3, 1 / 500, V0 - REVERSAL_MARGIN)
    b = survey_periods_needed(1e-2, 1 / 500, V0 - REVERSAL_MARGIN)
    c = survey_periods_needed(1e-2, 1 / 125, V0 - REVERSAL_MARGIN)
    assert a <= 3 < b  # 3e-3 fits the default survey at 500 Hz, 1e-2 does not
    assert b == pytest.approx(a * (1e-2 / 3e-3) ** 2, rel=0.25)
    assert c == pytest.approx(4 * b, rel=0.15)  # a quarter of the samples per period
    assert survey_periods_needed(NOISE_REF, 1 / 500, V0 - REVERSAL_MARGIN) == 1
