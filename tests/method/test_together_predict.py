"""Predicted together steps against independent references: python-control's closed loop of
an analytic coupled 2×2 and 3×3 plant with every discrete PID closed (the PIDs' step) and its
diagonal entry's own step (the robot's own controller's); the batch simulator against
`predict.simulate_steps` (the single-joint arithmetic), column by column; the step matrix's
completion below a band against the analytic plant it was sampled from."""

from __future__ import annotations

import control
import numpy as np
import pytest
from mimo_support import NF, TS, matrix, pid_tf, plant

from urtune.method.predict import simulate_steps
from urtune.method.steps import step_metrics
from urtune.method.together_predict import StepBatch, StepMatrix, complete_below, predict_together_step

PIDS2 = [(1.75, 0.057, 0.0071), (1.4, 0.057, 0.0071)]  # PIDS of test_together slowed ×0.7
DURATION = 0.5
WIDE = dict(v_limit=1e3, a_limit=1e6)  # limits that never act: a linear loop


def plant3(servo: bool = False) -> control.StateSpace:
    """A 3×3 plant: lags on the diagonal, band-pass coupling between neighbours and a weak one
    between 1 and 3; `servo`: as the robot's speed servos are — unit static gains, the coupling
    vanishing as ω² (the others' servos integrate the inertial torque away)."""
    s = control.tf("s")
    if servo:
        srv = (400 + 25 * s) / (s**2 + 25 * s + 400)
        ent = {(i, i): srv / ((tau * s + 1) * (0.01 * s + 1)) for i, tau in enumerate((0.02, 0.015, 0.025))}
        for (i, m), k in {(0, 1): 0.0012, (1, 0): 0.0015, (1, 2): 0.0018, (2, 1): 0.0010, (0, 2): 0.0003,
                          (2, 0): 0.0004}.items():
            ent[(i, m)] = -k * s**2 * srv / (0.05 * s + 1) ** 2  # |P_im| ≈ 0.2–0.35 |P_ii| near 20 rad/s
        return _assemble(ent)
    ent = {(0, 0): 1 / ((0.025 * s + 1) * (0.01 * s + 1)), (1, 1): 1.2 / ((0.02 * s + 1) * (0.012 * s + 1)),
           (2, 2): 0.9 / ((0.03 * s + 1) * (0.008 * s + 1)),
           (0, 1): 0.016 * s / ((0.025 * s + 1) * (0.02 * s + 1)), (1, 0): 0.018 * s / ((0.03 * s + 1) * (0.015 * s + 1)),
           (1, 2): 0.02 * s / ((0.02 * s + 1) * (0.02 * s + 1)), (2, 1): 0.015 * s / ((0.03 * s + 1) * (0.01 * s + 1)),
           (0, 2): 0.004 * s / ((0.02 * s + 1) * (0.02 * s + 1)), (2, 0): 0.005 * s / ((0.025 * s + 1) * (0.01 * s + 1))}
    return _assemble(ent)


def _assemble(ent: dict) -> control.StateSpace:
    """The MIMO system of SISO entries {(output, input): tf}, each discretised (ZOH at TS)."""
    keys = sorted(ent)
    blocks = control.append(*[control.c2d(control.ss(ent[k]), TS, method="zoh") for k in keys])
    U = np.zeros((len(keys), 3))
    Y = np.zeros((3, len(keys)))
    for c, (i, m) in enumerate(keys):
        U[c, m] = 1.0
        Y[i, c] = 1.0
    return control.ss([], [], [], Y, TS) * blocks * control.ss([], [], [], U, TS)


class Known:
    """An analytic plant as a matrix that knows every frequency."""

    def __init__(self, sys: control.StateSpace):
        self.sys = sys
        self.joints = tuple(range(sys.noutputs))
        self.band = (5.0, 500.0)

    def response(self, w):
        return matrix(self.sys, np.maximum(np.atleast_1d(w), 1e-6))


def _control_steps(sys: control.StateSpace, pids, i: int, b: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """python-control: joint i's own step (y = P_ii·w) and its step with every PID closed and
    the others holding zero (u_i = Kp·(b·r − y_i) + I + D(−y_i)), on the time grid t."""
    n = sys.noutputs
    z = control.tf([1, 0], [1], TS)
    K = control.append(*[control.ss(pid_tf(*g)) for g in pids])
    kp, ti, _ = pids[i]
    path = kp * (b + (TS / ti) * z / (z - 1))  # the reference path, c = 0
    R = np.zeros((n, 1))
    R[i, 0] = 1.0
    closed = control.feedback(sys, K) * control.ss(path) * control.ss([], [], [], R, TS)
    y_pid = np.asarray(control.step_response(closed, T=t).outputs)[i].ravel()
    y_own = np.asarray(control.step_response(sys[i, i], T=t).outputs).ravel()
    return y_own, y_pid


@pytest.mark.parametrize("case", ["2x2", "3x3"])
def test_together_steps_are_python_controls_closed_loop(case):
    sys = plant(1.0, 1.1, 1.1) if case == "2x2" else plant3()
    pids = PIDS2 if case == "2x2" else PIDS2 + [(1.2, 0.06, 0.0075)]
    sm = StepMatrix(Known(sys))
    batch = StepBatch(sm, period=TS, n_filter=NF, duration=DURATION, step=0.05, **WIDE)
    for i in range(len(pids)):
        for b in (1.0, 0.6):
            y_own, y_pid = _control_steps(sys, pids, i, b, batch.t)
            mine = batch.pid_steps(batch.effective(pids, i)[:, None], [pids[i]], [(b, 0.0)])[:, 0]
            assert np.max(np.abs(mine - y_pid)) < 2e-3, (i, b)
            assert np.max(np.abs(batch.own(i) - y_own)) < 2e-3, i
            # the coupling matters: with the other loops closed the step is not the alone loop's
            alone = batch.pid_steps(sm.response(batch.omega)[:, i, i][:, None], [pids[i]], [(b, 0.0)])[:, 0]
            assert np.max(np.abs(alone - y_pid)) > 1e-2
    # the metrics as `predict_together_step` reports them
    p = predict_together_step(sm, 0, pids, [(1.0, 0.0)], period=TS, n_filter=NF, duration=DURATION, step=0.05, **WIDE)
    y_own, y_pid = _control_steps(sys, pids, 0, 1.0, batch.t)
    assert p.pid[0]["iae"] == pytest.approx(step_metrics(batch.t, y_pid, 1.0, 0.0)["iae"], rel=0.02)
    assert p.own["iae"] == pytest.approx(step_metrics(batch.t, y_own, 1.0, 0.0)["iae"], rel=0.02)


def test_the_batch_is_simulate_steps_column_by_column():
    """Under limits that act (0.5 rad/s, 20 rad/s² for a 0.05 rad/s step): each column of the
    batch is `predict.simulate_steps` on the same plant, gains and weights, to rounding."""
    sm = StepMatrix(Known(plant(1.0, 1.1, 1.1)))
    batch = StepBatch(sm, period=TS, n_filter=NF, duration=DURATION, step=0.05, v_limit=0.5, a_limit=20.0)
    gains = [(4.0, 0.05, 0.006), PIDS2[0], (0.8, float("inf"), 0.0)]
    weights = [(1.0, 0.0), (0.4, 0.0), (0.7, 0.5)]

    class Pic:
        band = (5.0, 500.0)

        def __init__(self, H):
            self.H = H

        def response(self, w):
            return self.H, np.zeros_like(self.H)

    H = batch.effective([gains[0], PIDS2[1]], 0)
    Y = batch.pid_steps(np.repeat(H[:, None], 3, axis=1), gains, weights)
    for k in range(3):
        _, y_def, ys = simulate_steps(Pic(H), *gains[k], TS, NF, DURATION, [weights[k]], 0.5 / 0.05, 20.0 * TS / 0.05)
        assert np.max(np.abs(Y[:, k] - ys[0])) < 1e-12
    _, y_def, _ = simulate_steps(Pic(sm.response(batch.omega)[:, 1, 1]), *gains[0], TS, NF, DURATION, [], 10.0, 0.8)
    assert np.max(np.abs(batch.own(1) - y_def)) < 1e-12


def test_completion_below_the_band_follows_an_analytic_servo():
    """Sampled from a velocity servo (unit static gain, lag) only at ω ≥ 12.6 rad/s, the
    completion from the lowest points' value and slope follows the servo down to 0.3 rad/s
    (a coupled entry vanishing as ω²: its magnitude within 50 %, phase within 5°)."""
    s = control.tf("s")
    servo = 1 / ((0.02 * s + 1) * (0.01 * s + 1)) * (400 + 25 * s) / (s**2 + 25 * s + 400)
    coupled = -0.002 * s**2 / ((0.05 * s + 1) * (0.02 * s + 1)) * (400 + 25 * s) / (s**2 + 25 * s + 400)
    w_lo = 12.6
    pts = np.array([w_lo, w_lo * 1.04, w_lo * 1.08])
    w = np.array([0.3, 1.0, 3.0, 6.0, 10.0])
    for sys, order, dc, mag_tol, deg_tol in ((servo, 0, 1.0, 0.03, 3.0), (coupled, 2, None, 0.5, 5.0)):
        fr = np.asarray(control.frequency_response(sys, pts).complex).ravel()
        z = np.log(np.abs(fr)) + 1j * np.unwrap(np.angle(fr))
        dz = np.polyfit(pts - pts[0], z.real, 2)[-2] + 1j * np.polyfit(pts - pts[0], z.imag, 2)[-2]
        got = complete_below(w, w_lo, complex(z[0]), complex(dz), order, dc)
        want = np.asarray(control.frequency_response(sys, w).complex).ravel()
        assert np.all(np.abs(np.abs(got) / np.abs(want) - 1) < mag_tol), (order, np.abs(got) / np.abs(want))
        assert np.all(np.abs(np.degrees(np.angle(got / want))) < deg_tol), order


def test_a_step_matrix_from_band_points_predicts_the_pid_step():
    """A servo-like matrix known only at points on 12.6–124 rad/s (as the joint survey measures
    it): the PIDs' together step predicted on its step matrix within 3 % (IAE) of the one on the
    analytic plant — a closed loop is decided near its crossover, where the points are — and
    the robot's own within 10 %."""
    sys = plant3(servo=True)
    w = np.logspace(np.log10(12.6), np.log10(124.0), 48)

    class Points:
        joints = (0, 1, 2)
        band = (float(w[0]), float(w[-1]))
        omega = w
        P = matrix(sys, w)

        def response(self, omega):
            raise AssertionError("the step matrix reads the points")

    pids = [(1.0, 0.08, 0.01), (0.9, 0.08, 0.01), (1.0, 0.09, 0.011)]
    for i in range(3):
        kw = dict(period=TS, n_filter=NF, duration=1.0, step=0.05, v_limit=0.5, a_limit=20.0)
        got = predict_together_step(StepMatrix(Points()), i, pids, [(1.0, 0.0)], **kw)
        want = predict_together_step(StepMatrix(Known(sys)), i, pids, [(1.0, 0.0)], **kw)
        assert got.pid[0]["iae"] == pytest.approx(want.pid[0]["iae"], rel=0.03), i
        assert got.own["iae"] == pytest.approx(want.own["iae"], rel=0.10), i
