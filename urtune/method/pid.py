"""The discrete PID that runs in the loop, and its exact frequency response.

Two-degree-of-freedom ISA form with setpoint weights b (proportional) and c (derivative):
u = Kp·(b·r − y) + (Kp/Ti)∫(r − y) + Kp·Td·d(c·r − y)/dt, the derivative filtered by Td/N;
b = 1, c = 0 (the defaults) is the classic PID with derivative on the measurement. Output
limits with anti-windup (conditional integration plus back-calculation clamp), bumpless
start. Discretisation (period Ts), e = r − y, v = c·r − y:

    I[k] = I[k−1] + (Kp·Ts/Ti)·e[k]                       (backward Euler)
    D[k] = β·D[k−1] + Kp·Td·N/(Td + N·Ts)·(v[k] − v[k−1]),  β = Td/(Td + N·Ts)
    u[k] = Kp·(b·r[k] − y[k]) + I[k] + D[k]

so u = C_r(z)·r − C(z)·y with the feedback path (what sets the loop, its margins)
C(z) = Kp·[1 + (Ts/Ti)·z/(z − 1) + (Td·N/(Td + N·Ts))·(1 − z⁻¹)/(1 − β·z⁻¹)]
and the reference path
C_r(z) = Kp·[b + (Ts/Ti)·z/(z − 1) + c·(Td·N/(Td + N·Ts))·(1 − z⁻¹)/(1 − β·z⁻¹)];
the reference-to-output response is P·C_r/(1 + P·C). `pid_response` returns C and dC/dω at
z = e^{jωTs} (the KC design and the true margins use it, so the design matches what runs);
`setpoint_response` returns C_r. b and c change only C_r: they shape the setpoint response
(less overshoot for b < 1) without touching the margins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PID", "pid_response", "setpoint_response", "ideal_pid_response"]


def ideal_pid_response(
    kp: np.ndarray | float, ti: np.ndarray | float, td: np.ndarray | float, omega: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """Continuous ideal PID C(jω) = Kp·(1 + 1/(jωTi) + jωTd) and dC/dω (all arguments broadcast)."""
    w = np.asarray(omega, dtype=float)
    inv_ti = _inverse_ti(ti)
    C = kp * (1 + inv_ti / (1j * w) + 1j * w * td)
    dC = 1j * kp * (inv_ti / w**2 + td)
    return C, dC


def _inverse_ti(ti: np.ndarray | float) -> np.ndarray | float:
    """1/Ti, 0 for Ti = ∞ (no integral action)."""
    if np.ndim(ti) == 0:
        return 0.0 if math.isinf(ti) else 1.0 / float(ti)
    t = np.asarray(ti, dtype=float)
    with np.errstate(divide="ignore"):
        return np.where(np.isinf(t), 0.0, 1.0 / t)


def pid_response(
    kp: np.ndarray | float, ti: np.ndarray | float, td: np.ndarray | float, omega: np.ndarray | float, *,
    period: float, n_filter: float = 10.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The discrete PID's C(e^{jωTs}) and dC/dω (feedback path), exactly as `PID` runs.

    Kp, Ti, Td and ω broadcast against each other, so the KC solver evaluates many
    candidate PIDs in one call."""
    w = np.asarray(omega, dtype=float)
    ts = period
    z = np.exp(1j * w * ts)
    dz = 1j * ts * z  # dz/dω
    inv_ti = _inverse_ti(ti)
    integ = (ts * inv_ti) * z / (z - 1)
    dinteg = (ts * inv_ti) * (-1 / (z - 1) ** 2) * dz
    der, dder = _derivative_path(td, z, dz, ts, n_filter)
    return kp * (1 + integ + der), kp * (dinteg + dder)


def setpoint_response(
    kp: float, ti: float, td: float, omega: np.ndarray | float, *, period: float, n_filter: float = 10.0,
    b: float = 1.0, c: float = 0.0,
) -> np.ndarray:
    """The discrete PID's reference path C_r(e^{jωTs}) (u = C_r·r − C·y), exactly as `PID`
    runs with setpoint weights b, c; the closed loop r → y is P·C_r/(1 + P·C)."""
    w = np.asarray(omega, dtype=float)
    ts = period
    z = np.exp(1j * w * ts)
    dz = 1j * ts * z
    integ = (ts * _inverse_ti(ti)) * z / (z - 1)
    der, _ = _derivative_path(td, z, dz, ts, n_filter)
    out: np.ndarray = kp * (b + integ + c * der)
    return out


def _check_weight(name: str, value: float) -> float:
    if not (0.0 <= value <= 1.0):
        raise ValueError(f"setpoint weight {name} must be in [0, 1] (got {value})")
    return float(value)


def _derivative_path(
    td: np.ndarray | float, z: np.ndarray, dz: np.ndarray, ts: float, n_filter: float
) -> tuple[np.ndarray, np.ndarray]:
    """D(z)/Kp = (Td·N/(Td + N·Ts))·(1 − z⁻¹)/(1 − β·z⁻¹) and its ω-derivative (0 where Td = 0)."""
    if np.ndim(td) == 0:
        if not td > 0:
            return np.zeros_like(z), np.zeros_like(z)
        beta = td / (td + n_filter * ts)
        g = td * n_filter / (td + n_filter * ts)
    else:
        t = np.asarray(td, dtype=float)
        pos = t > 0
        beta = np.where(pos, t / (t + n_filter * ts), 0.0)
        g = np.where(pos, t * n_filter / (t + n_filter * ts), 0.0)
    zi = 1 / z
    der = g * (1 - zi) / (1 - beta * zi)
    # d/dz of (1 − z⁻¹)/(1 − β z⁻¹) = (1 − β)·z⁻²/(1 − β z⁻¹)²
    dder = g * (1 - beta) * zi**2 / (1 - beta * zi) ** 2 * dz
    return der, dder


@dataclass
class PID:
    """A running discrete PID (2-DOF: setpoint weights b, c); call `update(reference,
    measurement)` once per cycle."""

    kp: float
    ti: float
    td: float
    period: float
    n_filter: float = 10.0
    u_min: float = -math.inf
    u_max: float = math.inf
    b: float = 1.0  # proportional setpoint weight: Kp·(b·r − y)
    c: float = 0.0  # derivative setpoint weight: Kp·Td·d(c·r − y)/dt (0: on the measurement)

    def __post_init__(self) -> None:
        self.b = _check_weight("b", self.b)
        self.c = _check_weight("c", self.c)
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

    def reset(self, output: float = 0.0, measurement: float | None = None, reference: float | None = None) -> None:
        """Bumpless start: the next update with this reference and measurement returns
        `output` plus one cycle of integral action, no proportional jump (the integrator
        takes `output` less Kp·(b·r − y); the derivative starts at zero). `reference`
        defaults to the measurement (the loop at rest)."""
        r0 = measurement if reference is None else reference
        offset = 0.0
        if measurement is not None and r0 is not None and (self.b != 1.0 or reference is not None):
            offset = self.kp * (self.b * r0 - measurement)
        self.integral = float(output) - offset
        self.output = float(output)
        self.derivative = 0.0
        self._y_prev = measurement
        self._r_prev = reference  # None: taken from the first update (no derivative kick at start)

    def update(self, reference: float, measurement: float) -> float:
        """One cycle: returns the command, limited to [u_min, u_max] without windup
        (conditional integration: while saturated, the integrator only moves back)."""
        e = reference - measurement
        if self._r_prev is None:
            self._r_prev = reference
        if self._y_prev is not None and self._gd:
            if self.c == 0.0:
                self.derivative = self._beta * self.derivative - self._gd * (measurement - self._y_prev)
            else:
                dv = (self.c * reference - measurement) - (self.c * self._r_prev - self._y_prev)
                self.derivative = self._beta * self.derivative + self._gd * dv
        self._y_prev = measurement
        self._r_prev = reference
        p = self.kp * e if self.b == 1.0 else self.kp * (self.b * reference - measurement)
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

    def reference_response(self, omega: np.ndarray | float) -> np.ndarray:
        """C_r(e^{jωTs}) of this controller's reference path (setpoint weights b, c)."""
        return setpoint_response(self.kp, self.ti, self.td, omega, period=self.period, n_filter=self.n_filter,
                                 b=self.b, c=self.c)
