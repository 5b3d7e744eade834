"""FROZEN COPY of urtune/pid.py before issue #9 (commit f1b54e0): the reference for the
bit-identity of the default (b = 1, c = 0) PID in tests/method/test_pid_2dof.py."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PID", "pid_response", "ideal_pid_response"]


def ideal_pid_response(kp: float, ti: float, td: float, omega: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Continuous ideal PID C(jω) = Kp·(1 + 1/(jωTi) + jωTd) and dC/dω."""
    w = np.asarray(omega, dtype=float)
    inv_ti = 0.0 if math.isinf(ti) else 1.0 / ti
    C = kp * (1 + inv_ti / (1j * w) + 1j * w * td)
    dC = 1j * kp * (inv_ti / w**2 + td)
    return C, dC


def pid_response(
    kp: float, ti: float, td: float, omega: np.ndarray | float, *, period: float, n_filter: float = 10.0
) -> tuple[np.ndarray, np.ndarray]:
    """The discrete PID's C(e^{jωTs}) and dC/dω (feedback path), exactly as `PID` runs."""
    w = np.asarray(omega, dtype=float)
    ts = period
    z = np.exp(1j * w * ts)
    dz = 1j * ts * z  # dz/dω
    inv_ti = 0.0 if math.isinf(ti) else 1.0 / ti
    integ = (ts * inv_ti) * z / (z - 1)
    dinteg = (ts * inv_ti) * (-1 / (z - 1) ** 2) * dz
    if td > 0:
        beta = td / (td + n_filter * ts)
        g = td * n_filter / (td + n_filter * ts)
        zi = 1 / z
        der = g * (1 - zi) / (1 - beta * zi)
        # d/dz of (1 − z⁻¹)/(1 − β z⁻¹) = (1 − β)·z⁻²/(1 − β z⁻¹)²
        dder = g * (1 - beta) * zi**2 / (1 - beta * zi) ** 2 * dz
    else:
        der = np.zeros_like(z)
        dder = np.zeros_like(z)
    return kp * (1 + integ + der), kp * (dinteg + dder)


@dataclass
class PID:
    """A running discrete PID; call `update(reference, measurement)` once per cycle."""

    kp: float
    ti: float
    td: float
    period: float
    n_filter: float = 10.0
    u_min: float = -math.inf
    u_max: float = math.inf

    def __post_init__(self) -> None:
        self._ki_ts = 0.0 if math.isinf(self.ti) else self.kp * self.period / self.ti
        if self.td > 0:
            self._beta = self.td / (self.td + self.n_filter * self.period)
            self._gd = self.kp * self.td * self.n_filter / (self.td + self.n_filter * self.period)
        else:
            self._beta = 0.0
            self._gd = 0.0
        tt = math.sqrt(self.ti * self.td) if self.td > 0 and not math.isinf(self.ti) else self.ti / 2
        self._track_gain = min(self.period / tt, 1.0) if tt > 0 and not math.isinf(tt) else 0.0
        self.reset()

    def reset(self, output: float = 0.0, measurement: float | None = None) -> None:
        """Bumpless start: the integrator takes the current output, the derivative is zero."""
        self.integral = float(output)
        self.output = float(output)
        self.derivative = 0.0
        self._y_prev = measurement

    def update(self, reference: float, measurement: float) -> float:
        """One cycle: returns the command, limited to [u_min, u_max] without windup
        (conditional integration: while saturated, the integrator only moves back)."""
        e = reference - measurement
        if self._y_prev is not None and self._gd:
            self.derivative = self._beta * self.derivative - self._gd * (measurement - self._y_prev)
        self._y_prev = measurement
        p = self.kp * e
        integral = self.integral + self._ki_ts * e
        u = p + integral + self.derivative
        if u > self.u_max:
            u = self.u_max
            if integral > self.integral:
                integral = self.integral
        elif u < self.u_min:
            u = self.u_min
            if integral < self.integral:
                integral = self.integral
        self.integral = integral
        self.output = u
        return u

    def track(self, applied: float) -> None:
        """Back-calculation: the loop applied `applied` instead of the last output (another
        limit downstream, e.g. on acceleration); bleed the difference into the integrator
        with the tracking time constant Tt = √(Ti·Td) (Ti/2 without D), so it does not wind up
        against commands that were never sent."""
        if self._ki_ts == 0.0:
            return
        diff = applied - self.output
        if diff:
            self.integral += diff * self._track_gain
            self.output = applied

    def frequency_response(self, omega: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """C(e^{jωTs}) and dC/dω of this controller's linear (unsaturated) part."""
        return pid_response(self.kp, self.ti, self.td, omega, period=self.period, n_filter=self.n_filter)
