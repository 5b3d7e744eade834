"""An analytic coupled 2×2 plant and the discrete PID written out for python-control: the
independent reference the together-margin and together-design tests check against."""

from __future__ import annotations

import control
import numpy as np

TS = 0.002
NF = 10.0


def pid_tf(kp: float, ti: float, td: float) -> control.TransferFunction:
    """The discrete PID of urtune.method.pid, written out as a z-transfer function from its
    docstring: Kp·[1 + (Ts/Ti)·z/(z − 1) + g·(z − 1)/(z − β)], g = Td·N/(Td + N·Ts)."""
    z = control.tf([1, 0], [1], TS)
    beta = td / (td + NF * TS)
    g = td * NF / (td + NF * TS)
    return kp * (1 + (TS / ti) * z / (z - 1) + g * (z - 1) / (z - beta))


def plant(coupling: float = 1.0, k12: float = 0.8, k21: float = 0.9) -> control.StateSpace:
    """A velocity-servo-like 2×2 plant with coupling (each entry continuous, ZOH at TS; the
    MIMO system assembled from the four SISO blocks: u → [u1, u2, u1, u2], y = sums)."""
    s = control.tf("s")
    entries = [1 / ((0.025 * s + 1) * (0.01 * s + 1)),
               coupling * k12 * 0.02 * s / ((0.025 * s + 1) * (0.02 * s + 1)),  # inertial: band-pass
               coupling * k21 * 0.02 * s / ((0.03 * s + 1) * (0.015 * s + 1)),
               1.2 / ((0.02 * s + 1) * (0.012 * s + 1))]
    blocks = control.append(*[control.c2d(control.ss(e), TS, method="zoh") for e in entries])
    inputs = control.ss([], [], [], np.array([[1.0, 0], [0, 1], [1, 0], [0, 1]]), TS)
    outputs = control.ss([], [], [], np.array([[1.0, 1, 0, 0], [0, 0, 1, 1]]), TS)
    return outputs * blocks * inputs


def diag(a: control.TransferFunction | None, b: control.TransferFunction | None) -> control.StateSpace:
    """diag(a, b) as a discrete state-space system (None: a zero entry)."""
    zero = control.ss([], [], [], [[0.0]], TS)
    return control.append(control.ss(a) if a is not None else zero, control.ss(b) if b is not None else zero)


def poles_outside(sys: control.StateSpace, pids) -> int:
    """Closed-loop poles outside the unit circle with both PIDs closed (python-control)."""
    closed = control.feedback(sys * diag(pid_tf(*pids[0]), pid_tf(*pids[1])), np.eye(2))
    return int(np.sum(np.abs(closed.poles()) > 1 + 1e-9))


def matrix(sys: control.StateSpace, w: np.ndarray) -> np.ndarray:
    """P(e^{jωTs}) as (m, n, n) from python-control's own frequency response."""
    fr = control.frequency_response(sys, w)
    resp = np.asarray(fr.complex)  # (outputs, inputs, m)
    return np.moveaxis(resp, -1, 0)


