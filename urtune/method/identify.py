"""Single-sine identification: a frequency point and its slope from one sine test.

Given an input x[n] = A·sin(Ω·n) that starts at n = 0 from rest and the output y[n] of a
stable discrete-time LTI system, this module estimates G(e^{jΩ}) and dG/dω exactly on
sampled data (design notes §2):

* steady state: least-squares fit of sin, cos and a constant on the settled window
  (IEEE-1057 three-parameter fit; exact for any window, also estimates the bias);
* slope: the transient y_tr = y − y_ss − b summed with the sampled-data kernel

      dG/dω = −(2·Ts/A)·Σ_{n<K} y_tr[n]·e^{−jΩn} − 2·Ts·Im(G)/(1 − e^{−2jΩ})

  which tends to the paper's eq. 31/33 as Ts → 0 (`slope_method="continuous"` gives that
  formula, for comparison).

Both estimates are linear in y, so their standard errors follow exactly from the weights
and the residual noise level. The closed-loop test (paper §3.3) identifies S from the
reference and the error and converts with the corrected eq. 36–39:
P = (1 − S)/(C·S), dP/dω = −(dS/dω)/(C·S²).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from urtune.calibration import COHERENCE_LIMIT
from urtune.method.disturbance import fitted_columns
from urtune.errors import IdentificationError, TransientTooLong
from urtune.messages import complex_json

__all__ = [
    "FrequencyPoint",
    "SineFit",
    "identify_closed_loop",
    "identify_open_loop",
    "fit_single_sine",
    "process_from_sensitivity",
]





@dataclass(frozen=True)
class SineFit:
    """One single-sine estimate of G and dG/dω with the diagnostics that produced it."""

    G: complex
    dG: complex
    omega: float
    period: float
    amplitude: float
    start: int  # index of the sine's first sample (n = 0) in the record given
    stop: int  # one past the sine's last sample
    window: tuple[int, int]  # steady-state window, relative to `start`
    transient_length: int  # K, relative to `start`
    bias: float
    noise_std: float
    se_G: float  # predicted rms |error| of G
    se_dG: float  # predicted rms |error| of dG/dω
    slope_method: str
    weights_G: np.ndarray  # G = weights_G · y[start:stop]
    weights_dG: np.ndarray
    G_start: complex | None = None  # with drift: G at the sine's start, which dG refers to
    weights_G_start: np.ndarray | None = None
    disturbed: int = 0  # samples whose input was not the recorded one (a late command)
    disturbance_pole: float | None = None  # rad/s: the basis that modelled their response (None: nothing late)
    slope_disturbed: bool = False  # a disturbed sample lies inside the transient sum: dG is not usable


@dataclass(frozen=True)
class FrequencyPoint:
    """The identified point at ω̄: S and dS/dω (closed loop only), P and dP/dω, and how
    they were obtained (window, transient length K, bias, noise, standard errors)."""

    omega: float
    P: complex
    dP: complex
    S: complex | None = None
    dS: complex | None = None
    controller_gain: float | None = None
    period: float = 0.0
    amplitude: float = 0.0
    start: int = 0
    stop: int = 0
    window: tuple[int, int] = (0, 0)
    transient_length: int = 0
    bias: float = 0.0
    noise_std: float = 0.0
    se_P: float = 0.0
    se_dP: float = 0.0
    se_S: float | None = None
    se_dS: float | None = None
    slope_method: str = "sampled"
    S_start: complex | None = None  # with a drift fit: S at the sine's start (what dS/dω refers to)
    dP_transient: complex | None = None  # when dP combines two estimates: the transient's alone
    se_dP_transient: float | None = None
    dP_survey: complex | None = None  # and the frequency survey's slope at ω̄
    se_dP_survey: float | None = None
    disturbed: int = 0  # sine samples whose command came late (the robot ran an older one)
    disturbance_pole: float | None = None  # rad/s: the basis that modelled the loop's response to them
    slope_disturbed: bool = False  # the transient's slope could not be used (taken from the survey)

    @property
    def diagnostics(self) -> dict[str, Any]:
        """Window (samples from the sine start), K, bias, noise level, standard errors."""
        return {
            "start": self.start,
            "stop": self.stop,
            "window": list(self.window),
            "window_s": [self.window[0] * self.period, self.window[1] * self.period],
            "transient_length": self.transient_length,
            "transient_length_s": self.transient_length * self.period,
            "bias": self.bias,
            "noise_std": self.noise_std,
            "se_P": self.se_P,
            "se_dP": self.se_dP,
            "se_S": self.se_S,
            "se_dS": self.se_dS,
            "slope_method": self.slope_method,
            "dP_transient": complex_json(self.dP_transient),
            "se_dP_transient": self.se_dP_transient,
            "dP_survey": complex_json(self.dP_survey),
            "se_dP_survey": self.se_dP_survey,
            "amplitude": self.amplitude,
            "period": self.period,
            "disturbed_samples": self.disturbed,
            "disturbance_pole": self.disturbance_pole,
            "slope_disturbed": self.slope_disturbed,
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON form: complex numbers as {"re", "im"}."""
        return {
            "omega": self.omega,
            "S": complex_json(self.S),
            "dS": complex_json(self.dS),
            "P": complex_json(self.P),
            "dP": complex_json(self.dP),
            "controller_gain": self.controller_gain,
            "diagnostics": self.diagnostics,
        }


def _period(t: np.ndarray) -> float:
    if t.ndim != 1 or t.size < 3:
        raise IdentificationError("t: need a 1-D time vector with at least 3 samples")
    dt = np.diff(t)
    ts = float(np.median(dt))
    if not ts > 0 or np.max(np.abs(dt - ts)) > 1e-6 * ts + 1e-12:
        raise IdentificationError("t: samples must be equally spaced (constant sample period)")
    return ts


def _active_sine(x: np.ndarray, omega_d: float) -> tuple[int, int, float]:
    """Find where the sine x = A·sin(Ω·(k − k0)) starts (k0, after any pre-roll of zeros),
    where it stops, and its amplitude; reject a reference that is no such sine."""
    scale = float(np.max(np.abs(x))) if x.size else 0.0
    if not scale > 0:
        raise IdentificationError("the input/reference is identically zero: no sine test in the record")
    nz = np.flatnonzero(np.abs(x) > 1e-12 * scale)
    first, last = int(nz[0]), int(nz[-1])
    start = max(first - 1, 0)
    stop = last + 1
    if stop < x.size and abs(math.sin(omega_d * (stop - start))) < 1e-9:
        stop += 1  # include the final zero crossing sample
    n = np.arange(stop - start)
    s = np.sin(omega_d * n)
    amp = float(np.dot(x[start:stop], s) / np.dot(s, s))
    resid = x[start:stop] - amp * s
    if not amp > 0 or np.max(np.abs(resid)) > 1e-6 * scale:
        raise IdentificationError(
            "the input/reference is not A·sin(ω̄·t) starting at zero phase from rest "
            f"(best fit amplitude {amp:.4g}, worst misfit {np.max(np.abs(resid)):.3g}); check --omega"
        )
    return start, stop, amp


def _sine_columns(n: np.ndarray, omega_d: float, bias: bool, drift: float = 0.0) -> np.ndarray:
    """Columns sin, cos[, 1][, τ·sin, τ·cos, τ] with τ = n/drift: with `drift` (a time scale
    in samples) the steady state may vary linearly along the record — a test made while the
    joint travels sees its plant change slowly with the pose."""
    cols = [np.sin(omega_d * n), np.cos(omega_d * n)]
    if bias:
        cols.append(np.ones_like(n, dtype=float))
    if drift:
        tau = n / drift
        cols += [tau * np.sin(omega_d * n), tau * np.cos(omega_d * n)]
        if bias:
            cols.append(tau)
    return np.column_stack(cols)


def fit_single_sine(
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    omega: float,
    *,
    window: tuple[int, int] | None = None,
    transient_length: int | None = None,
    slope_method: Literal["sampled", "continuous"] = "sampled",
    fit_bias: bool = True,
    drift: bool = False,
    at: int | None = None,
    min_window_periods: float = 2.0,
    disturbance: np.ndarray | None = None,
) -> SineFit:
    """Estimate G(e^{jΩ}) and dG/dω from input x (a sine from rest) and output y.

    `window` (steady-state fit, samples from the sine start) and `transient_length` (K)
    are chosen from the data unless given: the residual of a fit on the second half is cut
    into one-period blocks; a block is quiet when its rms lies inside the noise band
    (σ·(1 + 3/√(2·block)), σ from the fit) *and* its projection on e^{−jΩn} is not
    significant (below COHERENCE_LIMIT noise units). K is the start of the first two
    consecutive quiet blocks, and the fit window runs from K to the end of the sine
    (refitted until K stops moving).

    `drift=True` lets the steady state (amplitude, phase, bias) vary linearly in time, for a
    test made while the joint travels (the velocity-offset test): G is then the steady state
    at the sine's start (n = 0), the state the transient sum refers to; `at` (a sample of
    the sine, e.g. where the joint passes its start pose) reports G there instead, and the
    start value stays in `G_start` for the slope.

    `disturbance` (per sample of the record, 0 where on time) is how far the input the
    system actually ran differed from the recorded one — a real-time robot that ran an older
    command because the new one came late (`urtune.method.disturbance.command_deviation`). Its
    response is fitted with Laguerre columns beside the sines (urtune/method/disturbance.py),
    so it is taken out of the fit, the quiet-block test and the transient sum; a late sample
    inside the transient sum (n < K) still makes the slope unusable, which `slope_disturbed`
    reports (G stays valid).

    The steps: check the record (`_sample_period`), find the sine (`_active_sine`), build
    the regressors (`_regressors`), fit the steady state on a given or settled window
    (`_fit_window`, `_settled_window`), the transient length K, the slope from the transient
    sum (`_slope`), G at the pose asked for (`_at_pose`), and the standard errors.
    """
    t, x, y = (np.asarray(a, dtype=float) for a in (t, x, y))
    ts = _checked_period(t, x, y, omega)
    omega_d = omega * ts
    start, stop, amp = _active_sine(x, omega_d)
    yy = y[start:stop]
    N = yy.size
    spp = 2 * math.pi / omega_d  # samples per period
    block = max(int(round(spp)), 4)
    if N < (min_window_periods + 1) * spp:
        raise IdentificationError(
            f"record too short: {N / spp:.1f} periods of the sine; need at least {min_window_periods + 1:.0f}"
        )
    reg = _regressors(t, yy, ts, omega_d, start, stop, fit_bias, drift, disturbance)
    if window is not None:
        w0, w1 = _given_window(window, N, fit_bias, reg.X.shape[1])
        fit = _fit(reg.X, yy, w0, w1)
    else:
        w0, w1, fit = _settled_window(reg, yy, omega_d, amp, block, spp, min_window_periods)
    K = _transient_length(transient_length, N, w0, block)
    G = complex(fit.coef[0], fit.coef[1]) / amp
    wG, wIm = _weights_of_G(fit, N, w0, w1, amp)
    dG, w_dG = _slope(reg.X, yy, fit, N, w0, w1, K, omega_d, omega, ts, amp, G, wIm, slope_method)
    G_start, wG_start = G, wG
    if drift and at is not None:
        G, wG = _at_pose(fit, at, N, w0, w1, amp, fit_bias)
    se_G = fit.sigma * float(np.sqrt(np.sum(np.abs(wG) ** 2)))
    se_dG = fit.sigma * float(np.sqrt(np.sum(np.abs(w_dG) ** 2)))
    return SineFit(
        G=G, dG=complex(dG), omega=float(omega), period=ts, amplitude=amp, start=start, stop=stop,
        window=(w0, w1), transient_length=K, bias=float(fit.coef[2]) if fit_bias else 0.0, noise_std=fit.sigma,
        se_G=se_G, se_dG=se_dG, slope_method=slope_method, weights_G=wG, weights_dG=w_dG, G_start=G_start,
        weights_G_start=wG_start, disturbed=int(reg.late.sum()), disturbance_pole=reg.pole,
        slope_disturbed=bool(reg.late[:K].any()),
    )


def _checked_period(t: np.ndarray, x: np.ndarray, y: np.ndarray, omega: float) -> float:
    """The record's sample period, after checking lengths, finiteness and the frequency."""
    if not (t.shape == x.shape == y.shape):
        raise IdentificationError(f"t, input and output must have equal lengths (got {t.size}, {x.size}, {y.size})")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise IdentificationError("input/output contain NaN or infinite samples")
    if not (omega > 0 and math.isfinite(omega)):
        raise IdentificationError(f"omega must be a positive frequency in rad/s (got {omega})")
    ts = _period(t)
    if omega * ts >= math.pi:
        raise IdentificationError(f"omega {omega} rad/s is above the Nyquist frequency {math.pi / ts:.4g} rad/s")
    return ts


@dataclass(frozen=True)
class _Regressors:
    """The fit's columns over the sine (sines, bias, drift, late-command response), which
    samples ran late, and the pole of the late-command basis (None: nothing late)."""

    X: np.ndarray
    late: np.ndarray
    pole: float | None


def _regressors(t: np.ndarray, yy: np.ndarray, ts: float, omega_d: float, start: int, stop: int, fit_bias: bool,
                drift: bool, disturbance: np.ndarray | None) -> _Regressors:
    N = yy.size
    n = np.arange(N, dtype=float)
    X = _sine_columns(n, omega_d, fit_bias, float(N) if drift else 0.0)
    late = np.zeros(N, dtype=bool)
    pole = None
    if disturbance is not None:
        dv = np.asarray(disturbance, dtype=float)
        if dv.shape != t.shape or not np.all(np.isfinite(dv)):
            raise IdentificationError(f"disturbance: expected one finite value per sample ({t.size}), got {dv.size}")
        late = dv[start:stop] != 0
        half = slice(N // 2, N)  # the pole is chosen on the second half, where the sine has settled
        found = fitted_columns(dv, ts, X[half], yy[half], slice(start + N // 2, stop))
        if found is not None:
            cols, pole = found
            X = np.column_stack([X, cols[start:stop]])
    return _Regressors(X, late, pole)


@dataclass(frozen=True)
class _Fit:
    """A least-squares fit on a window: coefficients, the pseudo-inverse (the coefficients'
    weights on the window's samples) and the residual noise level."""

    coef: np.ndarray
    pinv: np.ndarray  # (p, Nw)
    sigma: float


def _fit(X: np.ndarray, yy: np.ndarray, w0: int, w1: int) -> _Fit:
    Xw = X[w0:w1]
    pinv = np.linalg.pinv(Xw)
    coef = pinv @ yy[w0:w1]
    r = yy[w0:w1] - Xw @ coef
    dof = max(w1 - w0 - Xw.shape[1], 1)
    return _Fit(coef, pinv, float(np.sqrt(np.dot(r, r) / dof)))


def _given_window(window: tuple[int, int], N: int, fit_bias: bool, columns: int) -> tuple[int, int]:
    w0, w1 = int(window[0]), int(window[1])
    if not (0 <= w0 < w1 <= N and w1 - w0 >= 3 + int(fit_bias)):
        raise IdentificationError(f"window {window} is outside the sine (0..{N}) or too small")
    if w1 - w0 < columns + 2:
        raise IdentificationError(f"window {window} is too small for the fit")
    return w0, w1


def _settled_window(reg: _Regressors, yy: np.ndarray, omega_d: float, amp: float, block: int, spp: float,
                    min_window_periods: float) -> tuple[int, int, _Fit]:
    """The steady-state window from the first two quiet periods to the end (see
    `fit_single_sine`), refitted until its start stops moving; raises when the transient
    has not died out before the last `min_window_periods`."""
    X, N = reg.X, yy.size
    min_w = int(math.ceil(min_window_periods * spp))
    w0, w1 = N // 2, N
    for _ in range(3):
        fit = _fit(X, yy, w0, w1)
        k_dead = _first_quiet(yy - X @ fit.coef, fit.sigma, omega_d, amp, block, yy)
        settled = k_dead <= N - min_w
        new_w0 = min(max(k_dead, 0), N - min_w)
        if new_w0 == w0:
            break
        w0 = new_w0
    else:
        fit = _fit(X, yy, w0, w1)
    if not settled:
        raise TransientTooLong(
            f"the transient has not died out within the record ({N / spp:.1f} periods; no two quiet periods "
            f"before the last {min_window_periods:g}): P and dP/dω would be wrong. The test loop settles too "
            "slowly: use more periods, or a test gain that damps it better"
            + (f" ({int(reg.late.sum())} samples ran a late command: the client paused; rerun on a less loaded host)"
               if reg.late.any() else "")
        )
    return w0, w1, fit


def _first_quiet(resid: np.ndarray, sigma: float, omega_d: float, amp: float, block: int, yy: np.ndarray) -> int:
    """The first sample of the first two consecutive quiet one-period blocks of the residual
    (the record's length when there are none)."""
    N = resid.size
    nb = N // block
    blocks = resid[: nb * block].reshape(nb, block)
    rms = np.sqrt(np.mean(blocks**2, axis=1))
    # a block whose residual is below 1e-9·A is dead whatever the noise estimate says
    # (noise-free records: its effect on P and dP/dω is far below the 1e-6 target)
    floor = 1e-9 * amp + 8 * np.finfo(float).eps * float(np.max(np.abs(yy)))
    thr = sigma * (1.0 + 3.0 / math.sqrt(2.0 * block)) + floor
    # what the slope sums is the residual's projection on e^{−jΩn}: a transient tail
    # too small to lift a block's rms out of the noise can still be coherent there.
    # under noise alone |projection|/(σ·√(block/2)) is Rayleigh(1); see COHERENCE_LIMIT
    proj = np.abs(blocks @ np.exp(-1j * omega_d * np.arange(block))) / (sigma * math.sqrt(block / 2) + floor)
    quiet = (rms <= floor) | ((rms <= thr) & (proj <= COHERENCE_LIMIT))
    # the first block that starts a run of two quiet blocks: a late noise block
    # that happens to exceed the band must not push K to the end of the record
    runs = np.flatnonzero(quiet[:-1] & quiet[1:]) if nb > 1 else np.flatnonzero(quiet)
    return int(runs[0] * block) if runs.size else N


def _transient_length(given: int | None, N: int, w0: int, block: int) -> int:
    """K: as given, else where the steady-state window starts (at least one period)."""
    if given is None:
        return max(w0, block)
    K = int(given)
    if not 0 <= K <= N:
        raise IdentificationError(f"transient_length {K} outside 0..{N}")
    return K


def _weights_of_G(fit: _Fit, N: int, w0: int, w1: int, amp: float) -> tuple[np.ndarray, np.ndarray]:
    """G and Im G as linear functionals of the sine's samples (for the standard errors)."""
    wG = np.zeros(N, dtype=complex)
    wG[w0:w1] = (fit.pinv[0] + 1j * fit.pinv[1]) / amp
    wIm = np.zeros(N)
    wIm[w0:w1] = fit.pinv[1] / amp
    return wG, wIm


def _slope(X: np.ndarray, yy: np.ndarray, fit: _Fit, N: int, w0: int, w1: int, K: int, omega_d: float,
           omega: float, ts: float, amp: float, G: complex, wIm: np.ndarray, slope_method: str
           ) -> tuple[complex, np.ndarray]:
    """dG/dω from the transient sum Σ_{n<K} (y − c sin − d cos − b)·e^{−jΩn} (sampled
    kernel, or the paper's continuous formula), and its weights on the samples."""
    ek = np.exp(-1j * omega_d * np.arange(N, dtype=float)[:K])
    trans = complex(np.dot(yy[:K] - X[:K] @ fit.coef, ek))
    w_tr = np.zeros(N, dtype=complex)
    w_tr[:K] = ek
    proj = X[:K].T @ ek  # Σ sin·e, Σ cos·e, Σ 1·e over n<K
    coef_w = np.zeros((fit.pinv.shape[0], N))
    coef_w[:, w0:w1] = fit.pinv
    w_tr = w_tr - proj @ coef_w
    if slope_method == "sampled":
        kern = 2 * ts / (1 - np.exp(-2j * omega_d))
        return -(2 * ts / amp) * trans - kern * G.imag, -(2 * ts / amp) * w_tr - kern * wIm
    if slope_method == "continuous":
        return -(2 * ts / amp) * trans + 1j * G.imag / omega, -(2 * ts / amp) * w_tr + (1j / omega) * wIm
    raise IdentificationError(f"slope_method must be 'sampled' or 'continuous' (got {slope_method!r})")


def _at_pose(fit: _Fit, at: int, N: int, w0: int, w1: int, amp: float, fit_bias: bool) -> tuple[complex, np.ndarray]:
    """With a drift fit, G at sample `at` of the sine (and its weights) instead of at its start."""
    c, d = fit.coef[0], fit.coef[1]
    x = min(max(int(at), 0), N - 1) / float(N)
    k = 3 if fit_bias else 2  # the τ·sin, τ·cos columns
    G = complex(c + x * fit.coef[k], d + x * fit.coef[k + 1]) / amp
    wG = np.zeros(N, dtype=complex)
    wG[w0:w1] = (fit.pinv[0] + x * fit.pinv[k] + 1j * (fit.pinv[1] + x * fit.pinv[k + 1])) / amp
    return G, wG


def process_from_sensitivity(S: complex, dS: complex, controller_gain: float) -> tuple[complex, complex]:
    """P and dP/dω from S = 1/(1 + P·C) and dS/dω with a P test controller (corrected
    eq. 36 and 39): P = (1 − S)/(C·S), dP/dω = −(dS/dω)/(C·S²)."""
    C = float(controller_gain)
    if C == 0 or S == 0:
        raise IdentificationError("controller gain and S must be non-zero to recover P")
    return (1 - S) / (C * S), -dS / (C * S * S)


def identify_open_loop(t: np.ndarray, u: np.ndarray, y: np.ndarray, omega: float, **options: Any) -> FrequencyPoint:
    """The open-loop single-sine test (paper §3.1–3.2): u is the sine, y the output."""
    f = fit_single_sine(t, u, y, omega, **options)
    return FrequencyPoint(
        omega=f.omega, P=f.G, dP=f.dG, period=f.period, amplitude=f.amplitude, start=f.start, stop=f.stop,
        window=f.window, transient_length=f.transient_length, bias=f.bias, noise_std=f.noise_std,
        se_P=f.se_G, se_dP=f.se_dG, slope_method=f.slope_method,
    )


def identify_closed_loop(
    t: np.ndarray,
    reference: np.ndarray,
    error: np.ndarray,
    omega: float,
    controller_gain: float,
    **options: Any,
) -> FrequencyPoint:
    """The closed-loop single-sine test (paper §3.3): the reference w is the sine, the
    error e = w − y is the output of S = 1/(1 + P·C); P follows with C the test gain."""
    if not (isinstance(controller_gain, (int, float)) and math.isfinite(controller_gain) and controller_gain != 0):
        raise IdentificationError(f"controller_gain must be a non-zero real P gain (got {controller_gain!r})")
    f = fit_single_sine(t, reference, error, omega, **options)
    S, dS = f.G, f.dG
    S0 = f.G_start if f.G_start is not None else S  # the slope refers to the sine's start
    w0 = f.weights_G_start if f.weights_G_start is not None else f.weights_G
    P, _ = process_from_sensitivity(S, dS, controller_gain)
    _, dP = process_from_sensitivity(S0, dS, controller_gain)
    C = float(controller_gain)
    wP = -f.weights_G / (C * S * S)
    wdP = -f.weights_dG / (C * S0 * S0) + (2 * dS / (C * S0**3)) * w0
    se_P = f.noise_std * float(np.sqrt(np.sum(np.abs(wP) ** 2)))
    se_dP = f.noise_std * float(np.sqrt(np.sum(np.abs(wdP) ** 2)))
    return FrequencyPoint(
        omega=f.omega, P=P, dP=dP, S=S, dS=dS, controller_gain=C, period=f.period, amplitude=f.amplitude,
        start=f.start, stop=f.stop, window=f.window, transient_length=f.transient_length, bias=f.bias,
        noise_std=f.noise_std, se_P=se_P, se_dP=se_dP, se_S=f.se_G, se_dS=f.se_dG, slope_method=f.slope_method,
        S_start=f.G_start, disturbed=f.disturbed, disturbance_pole=f.disturbance_pole,
        slope_disturbed=f.slope_disturbed,
    )
