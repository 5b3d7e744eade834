"""The discrete PID: its frequency response matches a simulation, limits don't wind up."""

import math

import numpy as np
import pytest

from urtune import PID, identify_open_loop
from urtune.method.pid import pid_response


@pytest.mark.parametrize("omega", [5.0, 22.0, 80.0])
@pytest.mark.parametrize("ti", [0.2, math.inf])
def test_frequency_response_matches_simulated_controller(omega, ti):
    """Drive the running PID with a sine and identify it (the integrator's constant
    transient is absorbed by the bias; its slope is only checked without it)."""
    ts = 0.002
    pid = PID(kp=1.3, ti=ti, td=0.03, period=ts, n_filter=8)
    n = 6000
    y = 0.01 * np.sin(omega * ts * np.arange(n))  # measurement, reference 0: u = −C·y
    pid.reset(0.0, 0.0)
    u = np.array([pid.update(0.0, v) for v in y])
    fp = identify_open_loop(np.arange(n) * ts, y, -u, omega)
    C, dC = pid.frequency_response(omega)
    assert abs(fp.P - complex(C)) / abs(C) < 1e-6
    if math.isinf(ti):
        assert abs(fp.dP - complex(dC)) / abs(dC) < 1e-6


def test_slope_is_the_derivative_of_the_response():
    h = 1e-6
    C0, dC = pid_response(2.0, 0.3, 0.05, 22.0, period=0.002, n_filter=10)
    Cp, _ = pid_response(2.0, 0.3, 0.05, 22.0 + h, period=0.002, n_filter=10)
    Cm, _ = pid_response(2.0, 0.3, 0.05, 22.0 - h, period=0.002, n_filter=10)
    assert abs((Cp - Cm) / (2 * h) - dC) / abs(dC) < 1e-6


def test_tends_to_ideal_pid_as_sampling_gets_fast():
    from urtune.method.pid import ideal_pid_response

    C_d, _ = pid_response(2.0, 0.3, 0.05, 10.0, period=1e-6, n_filter=1e6)
    C_i, _ = ideal_pid_response(2.0, 0.3, 0.05, 10.0)
    assert abs(C_d - C_i) / abs(C_i) < 1e-3


def test_anti_windup_and_limits():
    pid = PID(kp=1.0, ti=0.1, td=0.0, period=0.01, u_min=-0.5, u_max=0.5)
    pid.reset()
    out = [pid.update(10.0, 0.0) for _ in range(500)]  # huge error for 5 s
    assert max(out) <= 0.5
    # the error reverses: without windup the output leaves the limit at once
    u = pid.update(-1.0, 0.0)
    assert u < 0.5


def test_bumpless_start():
    pid = PID(kp=2.0, ti=0.5, td=0.1, period=0.002)
    pid.reset(output=0.3, measurement=1.0)
    assert pid.update(1.0, 1.0) == pytest.approx(0.3)


def test_saturation_never_flips_the_integrator():
    """A large error while saturated must not drive the integrator to the other side."""
    pid = PID(kp=1.0, ti=0.1, td=0.0, period=0.01, u_min=-0.5, u_max=0.5)
    pid.reset(output=0.3)  # integral already at 0.3
    assert pid.update(10.0, 0.0) == 0.5  # saturated
    assert pid.integral == pytest.approx(0.3)  # neither wound up nor flipped
    assert pid.update(0.0, 0.0) == pytest.approx(0.3)  # the error gone: back to the integral


def test_tracking_stops_windup_against_a_downstream_limit():
    """The loop can only apply 0 (a limit the PID does not know): with tracking the
    integrator settles; without it, it grows without bound."""
    tracked = PID(kp=1.0, ti=0.1, td=0.01, period=0.002)
    free = PID(kp=1.0, ti=0.1, td=0.01, period=0.002)
    tracked.reset(), free.reset()
    for _ in range(5000):
        tracked.update(1.0, 0.0)
        tracked.track(0.0)
        free.update(1.0, 0.0)
    assert abs(tracked.integral) < 2.0 and free.integral > 50.0
