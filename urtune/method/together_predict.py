"""Predicted together steps: both controllers' steps on the plant each really runs on.

A together step on joint i runs twice (docs/method.md §11d):

- **the robot's own controller**: every joint on it, joint i's command stepped, the others'
  held: y_i = P_ii·w, the measured matrix's diagonal entry — not the effective plant, which
  has the other PIDs closed;
- **the PIDs**: every tuned PID running, the others holding a zero reference: the SISO loop
  of C_i round the effective plant P_eff,i = P_ii − P_i,o·(I + C_o·P_oo)⁻¹·C_o·P_o,i.

Both are simulated as they will run (`predict.simulate_steps`: the engine's limits, the PID's
arithmetic) on a **step matrix**: the measured points inside the band and, outside it, what
the data and the servos' structure give (`StepMatrix`). The matrix is measured over 12.6–124
rad/s only, and a 1 s step is decided down to ~1 rad/s; the entries' own pictures interpolate
from a static value towards the band — a coupled entry from its lowest measured magnitude (the
elbow's answer to the shoulder 0.75 at 1 rad/s where the truth is 0.003), a diagonal entry
with twice its phase lag — and predicted the robot's own step on the simulator's paper pose
1.2–2.2× slower than it runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from urtune.calibration import ROLL_OFF
from urtune.method.predict import PIDBank, _fft_grid, limited_step, simulate_steps

__all__ = ["StepMatrix", "complete_below", "TogetherStep", "predict_together_step", "StepBatch", "SLOPE_POINTS",
           "STATIC_GAIN"]

#: How many of an entry's lowest (highest) measured points give its slope at the edge.
SLOPE_POINTS = 3
#: The diagonal's static gain: the robot's speed servo meets a constant speed command (the
#: together steps of the robot's own controller end within 0.3 % of the step on the simulator;
#: the joint survey's travel gain reads a wrist that has not yet reached its travel speed).
STATIC_GAIN = 1.0


def _log_slope(w: np.ndarray, P: np.ndarray) -> tuple[complex, complex]:
    """log P and d log P/dω at w[0] from a quadratic fit in ω through the points (phase unwrapped)."""
    z = np.log(np.abs(P)) + 1j * np.unwrap(np.angle(P))
    x = w - w[0]
    deg = min(2, w.size - 1)
    cr = np.polyfit(x, z.real, deg)
    ci = np.polyfit(x, z.imag, deg)
    return complex(cr[-1], ci[-1]), complex(cr[-2], ci[-2])


def complete_below(omega: np.ndarray, w_lo: float, z_lo: complex, dz_lo: complex, order: int,
                   dc: float | None = None) -> np.ndarray:
    """An entry below its lowest measured frequency w_lo, from log P and d log P/dω there
    (z_lo, dz_lo), as a real-rational response behaves near ω = 0: P = (jω)^order·Q with
    log|Q| even and arg Q odd in ω about a real Q(0) — log|Q| = m0 + c2·ω² (+ c4·ω⁴ when the
    static gain `dc` is known, order 0), arg Q = φ0 + a1·ω + a3·ω³ (φ0 the multiple of π, 2π
    for a known positive static gain, that the phase's tangent at w_lo points to), each matched
    to the value and slope at w_lo. `order` 0: a diagonal entry (the servo meets a constant
    command); 2: a coupled one (no static coupling, inertial coupling through the servos'
    integral action rises as ω²)."""
    w = np.asarray(omega, dtype=float)
    z = complex(z_lo) - order * (math.log(w_lo) + 0.5j * math.pi)
    dz = complex(dz_lo) - order / w_lo
    if dc is not None and order == 0 and dc > 0:
        m0 = math.log(dc)
        c2, c4 = np.linalg.solve(np.array([[w_lo**2, w_lo**4], [2 * w_lo, 4 * w_lo**3]]), [z.real - m0, dz.real])
        mag = m0 + c2 * w**2 + c4 * w**4
        period = 2 * math.pi
    else:
        c2 = dz.real / (2 * w_lo)
        mag = (z.real - c2 * w_lo**2) + c2 * w**2
        period = math.pi
    phi0 = period * round((z.imag - w_lo * dz.imag) / period)
    a1, a3 = np.linalg.solve(np.array([[w_lo, w_lo**3], [1.0, 3 * w_lo**2]]), [z.imag - phi0, dz.imag])
    out: np.ndarray = (1j * w) ** order * np.exp(mag + 1j * (phi0 + a1 * w + a3 * w**3))
    return out


class StepMatrix:
    """The measured matrix as the step predictions read it, at any ω ≥ 0: inside the band its
    measured points (`omega`, `P`), linearly interpolated in log ω (as the margins read them);
    below it each entry completed from its lowest points (`complete_below`: the diagonal to the
    travel's static gain, a coupled entry vanishing as ω²); above it each entry rolling off as
    1/ω² with its phase slope kept (as a `FrequencyPicture`). A matrix without measured points
    (a model that knows every frequency, e.g. the simulator's truth) is read as it is."""

    def __init__(self, matrix: Any) -> None:
        self.matrix = matrix
        self._memo: dict[tuple[int, bytes], np.ndarray] = {}
        self.band: tuple[float, float] = tuple(matrix.band)
        omega, P = getattr(matrix, "omega", None), getattr(matrix, "P", None)
        self.points = None if omega is None or P is None else (np.asarray(omega, dtype=float),
                                                               np.asarray(P, dtype=complex))
        if self.points is None:
            return
        w, P = self.points
        n = P.shape[1]
        tones = getattr(matrix, "tones", None)
        # column m is measured from joint m's lowest tone up (below it the joint survey's model
        # interpolates towards its static anchor)
        self.lowest = np.array([float(np.min(tones[m])) if tones is not None and len(tones) == n and len(tones[m])
                                else float(w[0]) for m in range(n)])
        self.low = []
        for i in range(n):
            row = []
            for m in range(n):
                at = np.flatnonzero(w >= self.lowest[m] * (1 - 1e-9))[:SLOPE_POINTS]
                row.append((float(w[at[0]]),) + _log_slope(w[at], P[at, i, m]))
            self.low.append(row)
        top = min(SLOPE_POINTS, int(w.size))
        self.high = [[_log_slope(w[::-1][:top], P[::-1][:top, i, m]) for m in range(n)] for i in range(n)]

    @property
    def n(self) -> int:
        return int(self.points[1].shape[1]) if self.points is not None else len(self.matrix.joints)

    def response(self, omega: Any) -> np.ndarray:
        """(len(ω), n, n) at ω (rad/s, ≥ 0); the last few grids asked for are remembered (the
        predictions ask for one FFT grid again and again)."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        key = (w.size, w.tobytes())
        hit = self._memo.get(key)
        if hit is not None:
            return hit
        out = self._response(w)
        out.setflags(write=False)
        if len(self._memo) >= 4:
            self._memo.pop(next(iter(self._memo)))
        self._memo[key] = out
        return out

    def _response(self, w: np.ndarray) -> np.ndarray:
        if self.points is None:
            return np.array(self.matrix.response(np.maximum(w, 1e-6)), dtype=complex)
        pw, P = self.points
        n = P.shape[1]
        hi = float(pw[-1])
        out = np.zeros((w.size, n, n), dtype=complex)
        lw = np.log(pw)
        above = w > hi
        for i in range(n):
            for m in range(n):
                lo, z, dz = self.low[i][m]
                inside = (w >= lo) & ~above
                lg = np.log(w[inside])
                out[inside, i, m] = np.interp(lg, lw, P[:, i, m].real) + 1j * np.interp(lg, lw, P[:, i, m].imag)
                below = w < lo
                if np.any(below) and np.isfinite(z) and np.isfinite(dz):
                    out[below, i, m] = complete_below(w[below], lo, z, dz, 0 if i == m else 2,
                                                      STATIC_GAIN if i == m else None)
                if np.any(above):
                    z, dz = self.high[i][m]  # log P and its slope at hi (the fit through the top points)
                    if np.isfinite(z):
                        wa = w[above]
                        out[above, i, m] = np.exp(z.real - ROLL_OFF * np.log(wa / hi) + 1j * (z.imag + dz.imag * (wa - hi)))
        return out


@dataclass(frozen=True)
class TogetherStep:
    """Predicted together steps of one joint, unit step: the robot's own controller's metrics
    and, per setpoint weights (b, c), the PIDs'."""

    own: dict[str, Any]
    pid: list[dict[str, Any]]
    weights: list[tuple[float, float]]


def _picture(fn: Any, band: tuple[float, float]) -> Any:
    class _P:
        def __init__(self) -> None:
            self.band = band

        def response(self, omega: Any) -> tuple[np.ndarray, np.ndarray]:
            v = fn(np.asarray(omega, dtype=float))
            return v, np.zeros_like(v)

    return _P()


def predict_together_step(step_matrix: StepMatrix, i: int, pids: Sequence[tuple[float, float, float]],
                          weights: Sequence[tuple[float, float]], *, period: float, n_filter: float, duration: float,
                          step: float, v_limit: float, a_limit: float) -> TogetherStep:
    """Joint i's (matrix index) together steps: the robot's own on P_ii, the PIDs' on the
    effective plant with every other PID in `pids` closed, simulated as they will run
    (`predict.simulate_steps`, the step's size and the engine's velocity and acceleration
    limits in units of the step)."""
    from urtune.method.steps import step_metrics
    from urtune.method.together import controller_matrix, effective_plant

    kp, ti, td = pids[i]
    s = max(step, 1e-3)

    def eff(w: np.ndarray) -> np.ndarray:
        P = step_matrix.response(w)
        C = controller_matrix(pids, np.maximum(w, 1e-6), period=period, n_filter=n_filter)
        return effective_plant(P, C, i)

    def own(w: np.ndarray) -> np.ndarray:
        out: np.ndarray = step_matrix.response(w)[:, i, i]
        return out

    band = step_matrix.band
    u, du = v_limit / s, a_limit * period / s
    t, _, ys = simulate_steps(_picture(eff, band), kp, ti, td, period, n_filter, duration, list(weights), u, du)
    _, y_own, _ = simulate_steps(_picture(own, band), kp, ti, td, period, n_filter, duration, [], u, du)
    return TogetherStep(step_metrics(t, y_own, 1.0, 0.0), [step_metrics(t, y, 1.0, 0.0) for y in ys], list(weights))


class StepBatch:
    """Many together steps at once on one step matrix (the search's inner loop): the plants on
    `predict`'s FFT grid, each column its own plant, PID gains and weights, simulated cycle by
    cycle together with the arithmetic of `predict.simulate_steps` (`predict.PIDBank`: `urtune.PID`'s
    operations with every state a vector; the plant's convolution a sum per column) — equal to
    `simulate_steps` column by column to rounding (tested)."""

    def __init__(self, step_matrix: StepMatrix, *, period: float, n_filter: float, duration: float, step: float,
                 v_limit: float, a_limit: float) -> None:
        self.period, self.n_filter = period, n_filter
        self.n_fft, self.omega = _fft_grid(duration, period)
        self.m = int(round(duration / period))
        self.t = np.arange(self.m) * period
        self.P = step_matrix.response(self.omega)
        s = max(step, 1e-3)
        self.u_limit, self.du_limit = v_limit / s, a_limit * period / s
        self.u0 = limited_step(self.m, self.u_limit, self.du_limit)  # the robot's own controller, as simulate_steps
        self._own: dict[int, np.ndarray] = {}
        self._pid: dict[tuple[float, float, float], np.ndarray] = {}
        self._eff_key: tuple[tuple[float, float, float], ...] | None = None
        self._eff = np.zeros((0, 0), complex)

    def own(self, i: int) -> np.ndarray:
        """The robot's own controller's unit step on P_ii (joint i, matrix index)."""
        if i not in self._own:
            h = np.fft.irfft(self.P[:, i, i], self.n_fft)
            self._own[i] = np.concatenate([[0.0], np.convolve(h[1:self.m], self.u0)[:self.m - 1]])
        return self._own[i]

    def effective(self, gains: Sequence[tuple[float, float, float]], i: int) -> np.ndarray:
        """Joint i's effective plant on the grid with the other PIDs of `gains` closed (every
        joint's at once for the last set of gains asked for: `_effective_plants`)."""
        from urtune.method.pid import pid_response

        key = tuple((float(kp), float(ti), float(td)) for kp, ti, td in gains)
        if key != self._eff_key:
            for g in key:
                if g not in self._pid:
                    self._pid[g] = pid_response(g[0], g[1], g[2], np.maximum(self.omega, 1e-6), period=self.period,
                                                n_filter=self.n_filter)[0]
            self._eff = _effective_plants(self.P, np.stack([self._pid[g] for g in key], axis=-1))
            self._eff_key = key
        return self._eff[:, i]

    def pid_steps(self, plants: np.ndarray, gains: Sequence[tuple[float, float, float]],
                  weights: Sequence[tuple[float, float]]) -> np.ndarray:
        """Unit steps (m, K) of K loops: column k the PID gains[k] with weights[k] round the
        plant plants[:, k] (on the grid), under the limits."""
        H = np.fft.irfft(np.asarray(plants), self.n_fft, axis=0)
        m, K = self.m, H.shape[1]
        hr = H[1:m + 1][::-1].copy()  # strictly causal: y[k] = Σ_{i≥1} h[i]·u[k−i]
        bank = PIDBank(gains, weights, self.period, self.n_filter, self.u_limit)
        U = np.zeros((m, K))
        Y = np.zeros((m, K))
        prev = np.zeros(K)
        for k in range(m):
            y = np.einsum("jk,jk->k", hr[m - k:], U[:k]) if k else np.zeros(K)
            Y[k] = y
            want = bank.update(y)
            v = np.minimum(np.maximum(want, -self.u_limit), self.u_limit)
            v = np.minimum(np.maximum(v, prev - self.du_limit), prev + self.du_limit)
            bank.track(v)
            U[k] = prev = v
        return Y


def _effective_plants(P: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Every joint's effective plant (m, n) from one inverse per frequency: with every loop
    closed the input sensitivity S_I = (I + C·P)⁻¹ has [S_I]_ii = 1/(1 + C_i·P_eff,i), so
    P_eff,i = (1/[S_I]_ii − 1)/C_i — `together.effective_plant`'s Schur complement to rounding
    (which the margins keep: exactly P_ii for a decoupled plant), for all joints at once."""
    n = P.shape[1]
    if n == 1:
        alone: np.ndarray = P[:, :, 0].copy()
        return alone
    S = np.linalg.inv(np.eye(n)[None] + C[:, :, None] * P)
    out: np.ndarray = (1.0 / np.einsum("kii->ki", S) - 1.0) / C
    return out
