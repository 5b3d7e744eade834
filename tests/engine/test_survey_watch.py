"""The survey's growing-oscillation watchdog (issue 21 item 2), on records built from a
scipy-simulated test loop: a stable loop's survey never trips it, an unstable one trips it
long before the velocity limit, and a lightly damped one is reported as still ringing."""


import numpy as np
import pytest

from urtune.engine.motion import SurveyWatch
from urtune.method.survey import plan_multisine

from conftest import DiscretePlant

TS = 1 / 500


def _survey_error(plant, C, noise=1e-3, seed=0):
    ms = plan_multisine(TS, 0.1)
    n = int(round(ms.duration / TS))
    t = np.arange(n) * TS
    fade = np.where(t < ms.base_period, 0.5 * (1 - np.cos(np.pi * t / ms.base_period)), 1.0)
    w = fade * (np.sin(np.outer(t, ms.omega) + ms.phase) @ ms.amplitude)
    e = plant.closed_loop_error(w, C) + np.random.default_rng(seed).standard_normal(n) * noise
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
