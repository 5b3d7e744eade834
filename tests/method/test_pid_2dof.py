"""The 2-DOF PID (setpoint weights b, c, as it runs): the running controller
against its frequency responses, a closed loop against python-control with the controller's
transfer functions written independently from the difference equations, the default
bit-identical to the pre-#9 PID (tests/pid_old.py), bumpless start and anti-windup with b < 1."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

import pid_old
from urtune import PID, identify_open_loop, kc_design, loop_margins
from urtune.method.pid import pid_response, setpoint_response

TS = 0.002


@pytest.mark.parametrize("b,c", [(1.0, 0.0), (0.6, 0.0), (0.3, 0.5), (0.0, 1.0)])
@pytest.mark.parametrize("omega", [5.0, 22.0, 80.0])
def test_running_pid_matches_its_frequency_responses(b, c, omega):
    """A reference sine (measurement 0) identifies C_r; a measurement sine (reference 0)
    identifies −C, whatever b and c are."""
    n = 6000
    s = 0.01 * np.sin(omega * TS * np.arange(n))
    t = np.arange(n) * TS
    pid = PID(kp=1.3, ti=0.2, td=0.03, period=TS, n_filter=8, b=b, c=c)
    pid.reset(0.0, 0.0, 0.0)
    u = np.array([pid.update(v, 0.0) for v in s])
    fp = identify_open_loop(t, s, u, omega)
    Cr = complex(setpoint_response(1.3, 0.2, 0.03, omega, period=TS, n_filter=8, b=b, c=c))
    assert abs(fp.P - Cr) / abs(Cr) < 1e-6
    assert complex(pid.reference_response(omega)) == Cr
    pid.reset(0.0, 0.0, 0.0)
    u = np.array([pid.update(0.0, v) for v in s])
    fp = identify_open_loop(t, s, -u, omega)
    C, _ = pid_response(1.3, 0.2, 0.03, omega, period=TS, n_filter=8)
    assert abs(fp.P - complex(C)) / abs(C) < 1e-6


def _plant():
    """2/((0.05 s + 1)(0.01 s + 1)), ZOH at 500 Hz, with a 5-sample delay (python-control)."""
    Pc = control.tf([2.0], [0.05, 1.0]) * control.tf([1.0], [0.01, 1.0])
    return control.c2d(Pc, TS, "zoh") * control.tf([1.0], [1.0, 0, 0, 0, 0, 0], TS)


def _pid_tfs(kp, ti, td, nf, b, c):
    """C(z) and C_r(z) from the difference equations: I: (Ts/Ti)·z/(z − 1),
    D: (Td·N/(Td + N·Ts))·(z − 1)/(z − β)."""
    beta = td / (td + nf * TS)
    g = td * nf / (td + nf * TS)
    integ = control.tf([TS / ti, 0.0], [1.0, -1.0], TS)
    der = control.tf([g, -g], [1.0, -beta], TS)
    one = control.tf([1.0], [1.0], TS)
    return kp * (one + integ + der), kp * (b * one + integ + c * der)


def _design(w: float = 22.0):
    P = _plant()
    z = np.exp(1j * w * TS)
    h = 1e-6
    Pw = complex(P(z))
    dP = (complex(P(np.exp(1j * (w + h) * TS))) - complex(P(np.exp(1j * (w - h) * TS)))) / (2 * h)
    return kc_design(Pw, dP, w, period=TS, n_filter=10)


def _simulate(P, pid: PID, r: np.ndarray) -> np.ndarray:
    """The loop sample by sample: y[k] from the plant's difference equation (strictly proper),
    then u[k] = pid.update(r[k], y[k])."""
    num, den = (np.atleast_1d(np.squeeze(v)) for v in control.tfdata(P))
    num = np.concatenate([np.zeros(den.size - num.size), num]) / den[0]
    den = den / den[0]
    assert num[0] == 0.0
    n = den.size - 1
    u_hist, y_hist = np.zeros(n), np.zeros(n)  # most recent first
    y_out = np.empty(r.size)
    pid.reset(0.0, 0.0, 0.0)
    for k in range(r.size):
        y = float(num[1:] @ u_hist - den[1:] @ y_hist)
        u = pid.update(float(r[k]), y)
        y_out[k] = y
        u_hist = np.concatenate([[u], u_hist[:-1]])
        y_hist = np.concatenate([[y], y_hist[:-1]])
    return y_out


@pytest.mark.parametrize("b,c", [(1.0, 0.0), (0.5, 0.0), (0.7, 0.4)])
def test_closed_loop_step_matches_python_control(b, c):
    d = _design()
    P = _plant()
    C, Cr = _pid_tfs(d.kp, d.ti, d.td, 10.0, b, c)
    T = control.feedback(control.ss(P), control.ss(C)) * control.ss(Cr)  # r → y = P·C_r/(1 + P·C)
    k = np.arange(1500)
    r = np.ones(k.size)
    ref = control.forced_response(T, k * TS, r).outputs
    y = _simulate(P, PID(d.kp, d.ti, d.td, TS, 10.0, b=b, c=c), r)
    assert np.max(np.abs(y - ref)) < 1e-9
    assert abs(ref[-1] - 1.0) < 1e-3  # integral action: no steady-state error


def _overshoot(y: np.ndarray) -> float:
    return float(np.max(y) - 1.0)


def test_b_below_one_cuts_overshoot_and_leaves_the_margins():
    d = _design(40.0)  # a design whose proportional part drives the overshoot
    P = _plant()
    r = np.ones(1500)
    y1 = _simulate(P, PID(d.kp, d.ti, d.td, TS, 10.0), r)
    y_half = _simulate(P, PID(d.kp, d.ti, d.td, TS, 10.0, b=0.5), r)
    assert _overshoot(y1) > 0.2  # the KC design (PM 45°) overshoots with b = 1 (33 %)
    assert _overshoot(y_half) < 0.6 * _overshoot(y1)
    # the loop (feedback path) is the same: identical closed-loop poles and margins
    C1, _ = _pid_tfs(d.kp, d.ti, d.td, 10.0, 1.0, 0.0)
    Ch, Crh = _pid_tfs(d.kp, d.ti, d.td, 10.0, 0.5, 0.3)
    p1 = np.sort_complex(control.poles(control.feedback(P, C1)))
    ph = np.sort_complex(control.poles(control.feedback(P, Ch)))
    assert np.allclose(p1, ph, rtol=1e-9, atol=1e-12)
    w = np.logspace(-1, np.log10(0.98 * np.pi / TS), 4000)
    Pw = np.array([complex(P(np.exp(1j * x * TS))) for x in w])
    run1 = PID(d.kp, d.ti, d.td, TS, 10.0)
    run2 = PID(d.kp, d.ti, d.td, TS, 10.0, b=0.5, c=0.3)
    m1 = loop_margins(w, Pw * run1.frequency_response(w)[0])
    m2 = loop_margins(w, Pw * run2.frequency_response(w)[0])
    assert (m1.gm, m1.pm_deg, m1.ms) == (m2.gm, m2.pm_deg, m2.ms)
    gm, pm, *_ = control.stability_margins(control.frd(P * Ch, w))
    assert m2.gm == pytest.approx(gm, rel=2e-3) and m2.pm_deg == pytest.approx(pm, abs=0.1)


def test_default_is_bit_identical_to_the_pre_2dof_pid():
    """b = 1, c = 0: the same floats as before, through limits, tracking and resets."""
    rng = np.random.default_rng(4)
    for ti, td in ((0.2, 0.03), (math.inf, 0.05), (0.1, 0.0)):
        new = PID(1.7, ti, td, TS, 8.0, u_min=-0.4, u_max=0.5)
        ref = pid_old.PID(1.7, ti, td, TS, 8.0, u_min=-0.4, u_max=0.5)
        new.reset(0.1, 0.2)
        ref.reset(0.1, 0.2)
        for k in range(3000):
            r, y = rng.normal(0, 0.5), rng.normal(0, 0.5)
            assert new.update(r, y) == ref.update(r, y)
            if k % 7 == 0:
                a = rng.normal(0, 0.3)
                new.track(a)
                ref.track(a)
            assert new.integral == ref.integral and new.derivative == ref.derivative
    w = np.linspace(1, 700, 50)
    for got, want in zip(pid_response(1.7, 0.2, 0.03, w, period=TS, n_filter=8.0),
                         pid_old.pid_response(1.7, 0.2, 0.03, w, period=TS, n_filter=8.0)):
        assert np.array_equal(got, want)


@pytest.mark.parametrize("b,c", [(0.5, 0.0), (0.2, 0.7)])
def test_bumpless_start_with_setpoint_weights(b, c):
    pid = PID(kp=2.0, ti=0.5, td=0.1, period=TS, b=b, c=c)
    pid.reset(output=0.3, measurement=1.0)  # the loop at rest: reference = measurement
    assert pid.update(1.0, 1.0) == pytest.approx(0.3, abs=1e-15)
    # with an error standing at the start: no proportional jump, only the integrator's
    # Kp·Ts/Ti·e per cycle
    pid.reset(output=0.3, measurement=1.0, reference=1.2)
    step = 2.0 * TS / 0.5 * 0.2
    assert pid.update(1.2, 1.0) == pytest.approx(0.3 + step, abs=1e-12)
    assert pid.update(1.2, 1.0) == pytest.approx(0.3 + 2 * step, abs=1e-12)


def test_anti_windup_with_b_below_one():
    pid = PID(kp=1.0, ti=0.1, td=0.0, period=0.01, u_min=-0.5, u_max=0.5, b=0.3)
    pid.reset()
    out = [pid.update(10.0, 0.0) for _ in range(500)]  # a huge error for 5 s
    assert max(out) <= 0.5 and pid.integral <= 0.5
    assert pid.update(-1.0, 0.0) < 0.5  # the error reverses: the output leaves the limit at once
    pid = PID(kp=1.0, ti=0.1, td=0.0, period=0.01, u_min=-0.5, u_max=0.5, b=0.3)
    pid.reset(output=0.3)
    assert pid.update(10.0, 0.0) == 0.5  # saturated
    assert pid.integral == pytest.approx(0.3)  # neither wound up nor flipped
    tracked = PID(kp=1.0, ti=0.1, td=0.01, period=0.002, b=0.5, c=0.5)
    tracked.reset()
    for _ in range(5000):
        tracked.update(1.0, 0.0)
        tracked.track(0.0)
    assert abs(tracked.integral) < 2.0


def test_weights_outside_zero_one_are_refused():
    with pytest.raises(ValueError, match="b"):
        PID(1.0, 0.1, 0.0, TS, b=1.5)
    with pytest.raises(ValueError, match="c"):
        PID(1.0, 0.1, 0.0, TS, c=-0.1)


def test_design_carries_default_weights():
    d = _design()
    assert (d.b, d.c) == (1.0, 0.0)
    assert d.to_dict()["b"] == 1.0 and d.to_dict()["c"] == 0.0
