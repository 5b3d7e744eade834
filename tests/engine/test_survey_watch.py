"""The survey's growing-oscillation watchdog (issue 21 item 2), on records built from a
scipy-simulated test loop: a stable loop's survey never trips it, an unstable one trips it
long before the velocity limit, and a lightly damped one is reported as still ringing."""

import math

import numpy as np
import pytest

from urtune.engine.motion import SurveyWatch

from conftest import DiscretePlant, survey_record

TS = 1 / 500


def _survey_error(plant, C, noise=1e-3, seed=0):
    ms, t, w, e = survey_record(plant, TS, C, noise, seed)
    peak = float(np.max(np.abs(np.sin(np.outer(t[t < ms.base_period], ms.omega) + ms.phase) @ ms.amplitude)))
    base = int(round(ms.base_period / TS))
    return SurveyWatch(base, peak, noise, start=2 * base), e, w


def _first_trip(watch, e):
    for n, x in enumerate(e):
        why = watch.update(n, float(x))
        if why is not None:
            return n, why
    return None, None


def test_a_stable_test_loop_never_trips_it():
    plant = DiscretePlant([625.0], [1.0, 30.0, 625.0], TS, delay_samples=3)
    for seed in range(3):
        watch, e, _ = _survey_error(plant, 0.5, seed=seed)
        assert _first_trip(watch, e) == (None, None)
        assert watch.ringing() is None


@pytest.mark.parametrize("num,den,delay", [([3600.0], [1.0, 12.0, 3600.0], 5), ([1600.0], [1.0, 4.0, 1600.0], 4)])
def test_an_unstable_test_loop_trips_it_before_the_velocity_limit(num, den, delay):
    # issue 21: at C = 0.5 these test loops have a pole at |z| = 1.003–1.005
    plant = DiscretePlant(num, den, TS, delay_samples=delay)
    watch, e, w = _survey_error(plant, 0.5)
    n, why = _first_trip(watch, e)
    assert n is not None, "the watchdog never tripped"
    y = w[: n + 1] - e[: n + 1]
    assert np.max(np.abs(y)) < 0.5  # the joint never reached the 0.5 rad/s limit
    assert "test loop" in why or "growing" in why


def test_a_lightly_damped_but_stable_loop_is_reported_as_ringing():
    # ζ 0.05 at 40 rad/s at C = 0.25: stable (|z| 0.9995) but its mode outlasts the lead-in
    plant = DiscretePlant([1600.0], [1.0, 4.0, 1600.0], TS, delay_samples=4)
    watch, e, _ = _survey_error(plant, 0.25)
    n, why = _first_trip(watch, e)
    assert n is not None or watch.ringing() is not None


def test_a_joint_that_oscillates_at_rest_stops_the_tune_in_the_pre_roll():
    """The pre-roll's watchdog: a joint whose velocity grows into an oscillation while its own
    controller holds it (a 12 Hz mode rising 20 % a half-period, injected in the measurement)
    stops the tune before any test, the arm commanded to stop."""
    import anyio

    from urtune import TuneSpec, tune
    from urtune.errors import ExperimentAborted
    from urtune.messages import JointState
    from urtune_lti import LtiDriver

    class Ringing(LtiDriver):
        async def read(self) -> JointState:
            s = await super().read()
            t = self.k * self.ts
            bump = 0.002 * math.exp(4.4 * t) * math.sin(2 * math.pi * 12 * t)
            return JointState(s.t, s.q, tuple(v + (bump if i == 1 else 0.0) for i, v in enumerate(s.qd)), s.effort)

    async def main():
        async with Ringing(seed=1) as d:
            with pytest.raises(ExperimentAborted) as ei:
                await tune(d, TuneSpec(pre_roll=2.0))
            return ei.value

    exc = anyio.run(main)
    assert "at rest" in exc.reason and "nothing was tested" in exc.reason and exc.stopped
    assert list(exc.partial["records"]) == ["pre_roll"]
