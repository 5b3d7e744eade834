"""The frequency survey: a short multisine with the test controller, giving P at a set of
tones — the measured frequency picture that the automatic ω̄, the predicted margins and
the setpoint-weight choice are built on (a real robot has no truth to ask).

The reference is a sum of tones at harmonics of a base frequency 2π/T_b with Schroeder
phases (low crest factor); after a lead-in of one base period the error is fitted by least
squares on whole base periods (sin/cos per tone, a constant and a linear drift), so every
tone's S(jω_i) and its standard error come from one linear fit, and P = (1 − S)/(C·S).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from urtune.calibration import (HIGH_TONE_ACCELERATION, HIGH_TONE_TOP, MAX_TONE_NOISE, NOISE_CORNER, NOISE_HARMONICS,
                                NOISE_T_LOW, NOISE_TONE_TARGET, ROLL_OFF, SURVEY_BASE_PERIOD, SURVEY_PERIODS, TEST_MS_LIMIT,
                                TEST_MS_TARGET)
from urtune.method.disturbance import fitted_columns
from urtune.method.spline import CubicSpline
from urtune.errors import IdentificationError, NoisySurvey

__all__ = ["Multisine", "Tones", "FrequencyPicture", "plan_multisine", "plan_noise_multisine", "test_loop_motion",
           "fit_multisine", "sine_test_gain"]


@dataclass(frozen=True)
class Multisine:
    """Tones ω_i (rad/s), amplitudes a_i and phases φ_i: w[n] = Σ a_i·sin(ω_i·n·Ts + φ_i)."""

    omega: np.ndarray
    amplitude: np.ndarray
    phase: np.ndarray
    base_period: float  # T_b, s: every tone has an integer number of periods in it
    periods: int  # base periods in the fit window (after one lead-in period)

    def value(self, t: float) -> float:
        """The reference at time t (s) from the survey's start."""
        return float(np.dot(self.amplitude, np.sin(self.omega * t + self.phase)))

    @property
    def duration(self) -> float:
        return self.base_period * (self.periods + 1)

    def to_dict(self) -> dict[str, Any]:
        return {"omega": self.omega.tolist(), "amplitude": self.amplitude.tolist(), "phase": self.phase.tolist(),
                "base_period": self.base_period, "periods": self.periods}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Multisine":
        """The multisine `to_dict` wrote (a run's 'survey plan' event, a result's survey)."""
        return cls(np.asarray(d["omega"], dtype=float), np.asarray(d["amplitude"], dtype=float),
                   np.asarray(d["phase"], dtype=float), float(d["base_period"]), int(d["periods"]))

    def reference_peak(self, period: float) -> float:
        """max|w| over one base period on the controller's grid, rad/s."""
        t = np.arange(0.0, self.base_period, period)
        return float(np.max(np.abs(np.sin(np.outer(t, self.omega) + self.phase) @ self.amplitude)))


#: Harmonics of the base frequency used as tones: near log-spaced, 1…16 (12.6–201 rad/s at T_b = 0.5 s).
HARMONICS = (1, 2, 3, 4, 5, 6, 7, 8, 10, 12, 14, 16)
#: Harmonics above the main set, up to HIGH_TONE_TOP·π/Ts: they measure where a PID's rising
#: high-frequency gain could bring |C·P| back near 1 (a resonance above the design band), so
#: the margins are certified over a band that was measured (urtune/method/certify.py).
HIGH_HARMONICS = (16, 20, 25, 32, 40, 50, 64, 80, 100)


def plan_multisine(period: float, peak: float, *, base_period: float = SURVEY_BASE_PERIOD, periods: int = SURVEY_PERIODS,
                   max_fraction_of_nyquist: float = 0.5, high_acceleration: float = HIGH_TONE_ACCELERATION) -> Multisine:
    """Tones up to `max_fraction_of_nyquist`·π/Ts, amplitudes ∝ √harmonic, scaled so that
    the reference's peak is `peak` (rad/s); then the high tones (`HIGH_HARMONICS` above them,
    up to HIGH_TONE_TOP·π/Ts), a Schroeder set of their own added on top (the main tones stay
    as they were), sharing the reference acceleration Σ a·ω = `high_acceleration` rad/s²
    equally (0: none) — the joint barely moves at those frequencies, the command does."""
    w0 = 2 * math.pi / base_period
    wmax = max_fraction_of_nyquist * math.pi / period
    k = np.array([h for h in HARMONICS if h * w0 <= wmax], dtype=float)
    if k.size < 4:
        raise IdentificationError(f"sample period {period} s leaves fewer than 4 survey tones below {wmax:.3g} rad/s")
    n = k.size
    phase = _schroeder(n)
    omega = k * w0
    t = np.arange(0.0, base_period, period)
    # amplitudes rise as √k: the joint moves with |T|, which falls with frequency, so the high
    # tones can be larger for the same motion (and a low-pass plant's P stays above the noise)
    weight = np.sqrt(k / k[0])
    shape = (weight * np.sin(np.outer(t, omega) + phase)).sum(axis=1)
    amp = weight * (peak / float(np.max(np.abs(shape))))
    return _with_high_tones(Multisine(omega, amp, phase, base_period, periods), k[-1], period, high_acceleration)


def _schroeder(n: int) -> np.ndarray:
    """Schroeder phases of n tones: a low crest factor."""
    return -math.pi * np.arange(n) * (np.arange(n) + 1) / n


def _with_high_tones(ms: Multisine, k_last: float, period: float, high_acceleration: float) -> Multisine:
    """`ms` with the HIGH_HARMONICS above its last harmonic `k_last` (up to HIGH_TONE_TOP of the
    Nyquist frequency) added, sharing `high_acceleration` rad/s² between them (0: none added)."""
    w0 = 2 * math.pi / ms.base_period
    top = HIGH_TONE_TOP * math.pi / period
    kh = np.array([h for h in HIGH_HARMONICS if h > k_last and h * w0 <= top * (1 + 1e-9)], dtype=float)
    if not (high_acceleration > 0 and kh.size):
        return ms
    m = kh.size
    return Multisine(np.concatenate([ms.omega, kh * w0]), np.concatenate([ms.amplitude, high_acceleration / m / (kh * w0)]),
                     np.concatenate([ms.phase, _schroeder(m)]), ms.base_period, ms.periods)


def test_loop_motion(omega: np.ndarray, gain: float) -> np.ndarray:
    """The noise survey's model of |T(jω)| of the test loop at gain C (see NOISE_T_LOW)."""
    w = np.asarray(omega, dtype=float)
    low = min(NOISE_T_LOW * gain / (1.0 + gain), 1.0)
    out: np.ndarray = low * np.minimum(1.0, (NOISE_CORNER / np.maximum(w, 1e-12)) ** 2)
    return out


def plan_noise_multisine(period: float, motion: float, gain: float, reference_limit: float, *,
                         base_period: float = SURVEY_BASE_PERIOD, periods: int = SURVEY_PERIODS,
                         high_acceleration: float = 0.0) -> Multisine:
    """The survey for a noisy joint: the tones NOISE_HARMONICS only (below half the Nyquist
    frequency), each with the amplitude that moves the joint by the same amount on the test
    loop's model |T| (`test_loop_motion`: a_i ∝ 1/|T_i|, so the higher tones, which move it
    least, get the most reference), scaled so that the summed motion Σ a_i·|T_i| is `motion`
    (rad/s: the joint never reverses) and the reference's peak at most `reference_limit`
    (rad/s: the command C·e stays inside the announced envelope); the high tones as
    `plan_multisine` adds them, sharing `high_acceleration` rad/s² (0: none)."""
    w0 = 2 * math.pi / base_period
    wmax = 0.5 * math.pi / period
    k = np.array([h for h in NOISE_HARMONICS if h * w0 <= wmax], dtype=float)
    if k.size < 3:
        raise IdentificationError(f"sample period {period} s leaves fewer than 3 survey tones below {wmax:.3g} rad/s")
    n = k.size
    phase = _schroeder(n)
    omega = k * w0
    T = test_loop_motion(omega, gain)
    weight = 1.0 / (T * (1.0 - np.minimum(T, 0.8)))  # a tone's P is known to se/(|S|·|T|·a): |S| ≈ 1 − |T|
    weight = weight / weight[0]
    amp = weight * (motion / float(np.sum(weight * T)))
    peak = Multisine(omega, amp, phase, base_period, periods).reference_peak(period)
    if peak > reference_limit:
        amp = amp * (reference_limit / peak)
    return _with_high_tones(Multisine(omega, amp, phase, base_period, periods), k[-1], period, high_acceleration)


@dataclass(frozen=True)
class Tones:
    """P at every tone of the survey with its standard error: what was measured, noisy or not."""

    omega: np.ndarray
    P: np.ndarray
    se_P: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        return {"omega": self.omega.tolist(), "P_re": self.P.real.tolist(), "P_im": self.P.imag.tolist(),
                "se_P": self.se_P.tolist()}

    @classmethod
    def from_record(cls, rec: Any) -> "Tones | None":
        if hasattr(rec, "model_dump"):
            rec = rec.model_dump()
        if not isinstance(rec, Mapping):
            return None
        try:
            w = np.asarray(rec["omega"], dtype=float)
            P = np.asarray(rec["P_re"], dtype=float) + 1j * np.asarray(rec["P_im"], dtype=float)
            se = np.asarray(rec["se_P"], dtype=float)
        except (KeyError, TypeError, ValueError):
            return None
        return cls(w, P, se) if w.size and w.size == P.size == se.size else None


@dataclass(frozen=True)
class FrequencyPicture:
    """Measured P(jω_i) at the survey's tones (with standard errors) and the static gain;
    `P(ω)` and `dP(ω)` interpolate log|P| and the unwrapped phase with a cubic spline."""

    omega: np.ndarray
    P: np.ndarray
    se_P: np.ndarray  # rms |error| of each P_i
    dc_gain: float
    #: every tone the survey measured (also those too noisy for the interpolation): the band
    #: the margins are certified over (None: a picture recorded before the high tones)
    tones: "Tones | None" = None

    def __post_init__(self) -> None:
        w = np.concatenate([[0.0], self.omega])
        mag = np.log(np.abs(np.concatenate([[self.dc_gain], self.P])))
        ph = np.unwrap(np.concatenate([[0.0], np.angle(self.P)]))
        # the phase is odd in ω, the log-magnitude even: clamp their slopes at ω = 0 to match
        object.__setattr__(self, "_mag", CubicSpline(w, mag, (1, 0.0), "not-a-knot"))
        object.__setattr__(self, "_ph", CubicSpline(w, ph, "not-a-knot", "not-a-knot"))

    @classmethod
    def from_record(cls, pic: Any) -> "FrequencyPicture | None":
        """The picture a result records (`survey.picture`: omega, P_re, P_im, se_P, dc_gain,
        every field required by `urtune.results.Picture`), or None when it is absent or
        unusable (fewer than 2 tones, lengths that differ, a P not finite or zero)."""
        if hasattr(pic, "model_dump"):
            pic = pic.model_dump()
        if not isinstance(pic, Mapping):
            return None
        try:
            w = np.asarray(pic["omega"], dtype=float)
            P = np.asarray(pic["P_re"], dtype=float) + 1j * np.asarray(pic["P_im"], dtype=float)
            se = np.asarray(pic["se_P"], dtype=float)
            if w.size < 2 or not (w.size == P.size == se.size) or not np.all(np.isfinite(P)) or np.any(P == 0):
                return None
            return cls(w, P, se, float(pic["dc_gain"]), Tones.from_record(pic.get("tones")))
        except (KeyError, TypeError, ValueError):
            return None

    @property
    def band(self) -> tuple[float, float]:
        return float(self.omega[0]), float(self.omega[-1])

    def response(self, omega: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated P(jω) and dP/dω inside the band; beyond it the magnitude rolls off
        as 1/ω² (a velocity servo with its command filter) and the phase keeps its slope
        (a delay): never a rise the data did not show."""
        w = np.asarray(omega, dtype=float)
        lo, hi = 0.0, self.band[1]
        wc = np.clip(w, lo, hi)
        m, p = self._mag(wc), self._ph(wc)  # type: ignore[attr-defined]
        dm, dp = self._mag(wc, 1), self._ph(wc, 1)  # type: ignore[attr-defined]
        over = w > hi
        if np.any(over):
            wo = np.where(over, w, hi)
            m = np.where(over, m - ROLL_OFF * np.log(wo / hi), m)
            dm = np.where(over, -ROLL_OFF / wo, dm)
            p = np.where(over, p + dp * (w - hi), p)
        P = np.exp(m + 1j * p)
        return P, P * (dm + 1j * dp)

    def slope_se(self, omega: float, *, draws: int = 24, seed: int = 0) -> float:
        """Standard error of the interpolated dP/dω at ω: its spread over pictures with the
        tones perturbed by their standard errors (deterministic draws), plus half the change
        when the tone nearest ω is left out (the interpolation's own error)."""
        _, d0 = self.response(omega)
        rng = np.random.default_rng(seed)
        z = (rng.standard_normal((draws, self.P.size)) + 1j * rng.standard_normal((draws, self.P.size))) / math.sqrt(2)
        spread = []
        for zk in z:
            _, d = FrequencyPicture(self.omega, self.P + self.se_P * zk, self.se_P, self.dc_gain).response(omega)
            spread.append(abs(complex(d) - complex(d0)))
        noise = float(np.sqrt(np.mean(np.square(spread))))
        loo = 0.0
        if self.P.size > 4:
            k = int(np.argmin(np.abs(self.omega - omega)))
            keep = np.arange(self.P.size) != k
            _, d1 = FrequencyPicture(self.omega[keep], self.P[keep], self.se_P[keep], self.dc_gain).response(omega)
            loo = 0.5 * abs(complex(d1) - complex(d0))
        return float(math.hypot(noise, loo))

    def to_dict(self) -> dict[str, Any]:
        out = {"omega": self.omega.tolist(), "P_re": self.P.real.tolist(), "P_im": self.P.imag.tolist(),
               "se_P": self.se_P.tolist(), "dc_gain": self.dc_gain}
        if self.tones is not None:
            out["tones"] = self.tones.to_dict()
        return out


def sine_test_gain(picture: FrequencyPicture, gain: float) -> tuple[float, str]:
    """The test gain for the sine from the survey run at `gain`: `gain` itself when the test
    loop's sensitivity at the survey's well-measured tones, max|1/(1 + C·P_i)|, is within
    TEST_MS_LIMIT; else the largest gain (a geometric scan down to gain/50) that keeps it
    within TEST_MS_TARGET — a lightly damped mode makes |S| peak there — and why."""
    tones = picture.tones
    if tones is not None:
        good = tones.se_P <= MAX_TONE_NOISE * np.abs(tones.P)
        w, P = tones.omega[good], tones.P[good]
    else:
        w, P = picture.omega, picture.P
    if P.size == 0:
        return gain, "the survey's gain (no tone to check the test loop on)"

    def ms(c: float) -> tuple[float, float]:
        S = np.abs(1.0 / (1.0 + c * P))
        k = int(np.argmax(S))
        return float(S[k]), float(w[k])

    s0, w0 = ms(gain)
    if s0 <= TEST_MS_LIMIT:
        return gain, f"the survey's gain: the test loop's |S| peaks at {s0:.2f} on the survey's tones"
    for c in gain * np.geomspace(1.0, 0.02, 60)[1:]:
        s1, _ = ms(float(c))
        if s1 <= TEST_MS_TARGET:
            return float(c), (f"lowered from {gain:g}: the test loop's |S| reached {s0:.2f} at {w0:.3g} rad/s on the "
                              f"survey's tones (a lightly damped mode); at {c:.3g} it is {s1:.2f}")
    return float(gain * 0.02), (f"lowered from {gain:g} to {gain * 0.02:.3g}: the test loop's |S| reached {s0:.2f} at "
                                f"{w0:.3g} rad/s and stays above {TEST_MS_TARGET:g} at every lower gain scanned")


def fit_multisine(t: np.ndarray, w: np.ndarray, e: np.ndarray, u_dc: float, y_dc: float, ms: Multisine,
                  controller_gain: float, disturbance: np.ndarray | None = None) -> FrequencyPicture:
    """S at each tone from the error of the survey (lead-in period dropped), then P; the
    static gain is the travel's y/u (1 when there is no offset). `disturbance` (per sample,
    0 where on time) is how far the command the robot ran differed from the recorded one
    (late commands): the loop's response to it is fitted beside the tones and taken out
    (urtune/disturbance.py)."""
    t = np.asarray(t, dtype=float) - float(t[0])
    e = np.asarray(e, dtype=float)
    if not (np.all(np.isfinite(e)) and t.size == e.size == np.asarray(w).size):
        raise IdentificationError("survey: error record is not finite or lengths differ")
    keep = t >= ms.base_period - 1e-9
    tt, ee = t[keep], e[keep]
    if tt.size < 4 * ms.omega.size + 4:
        raise IdentificationError("survey: record too short for its tones")
    arg = np.outer(tt, ms.omega)
    tau = (tt - tt[0]) / max(tt[-1] - tt[0], 1e-12)
    X = np.column_stack([np.sin(arg), np.cos(arg), np.ones_like(tt), tau])
    period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    if disturbance is not None:
        dv = np.asarray(disturbance, dtype=float)
        if dv.size != t.size or not np.all(np.isfinite(dv)):
            raise IdentificationError(f"survey: disturbance: expected one finite value per sample ({t.size})")
        found = fitted_columns(dv, period, X, ee, keep) if period > 0 else None
        if found is not None:
            X = np.column_stack([X, found[0][keep]])
    coef, *_ = np.linalg.lstsq(X, ee, rcond=None)
    r = ee - X @ coef
    n = ms.omega.size
    sigma = float(np.sqrt(np.dot(r, r) / max(tt.size - X.shape[1], 1)))
    cov = np.linalg.pinv(X.T @ X) * sigma**2
    z = coef[:n] + 1j * coef[n:2 * n]
    ref = ms.amplitude * np.exp(1j * ms.phase)
    S = z / ref
    var_z = np.diag(cov)[:n] + np.diag(cov)[n:2 * n]
    se_S = np.sqrt(var_z) / ms.amplitude
    C = float(controller_gain)
    P = (1 - S) / (C * S)
    se_P = se_S / (C * np.abs(S) ** 2)
    # the static gain: measured while travelling; at rest, the lowest tone's magnitude
    dc = y_dc / u_dc if u_dc else float(np.abs(P[0]))
    if not (math.isfinite(dc) and dc > 0):
        dc = float(np.abs(P[0]))
    # tones lost in noise (the high ones of a low-pass plant) are left out of the picture; the
    # high tones (above the main set, HARMONICS) are certified tone by tone, not interpolated
    main = ms.omega <= HARMONICS[-1] * 2 * math.pi / ms.base_period * (1 + 1e-9)
    keep = (se_P <= MAX_TONE_NOISE * np.abs(P)) & main
    if int(np.sum(keep)) < 3:
        rel = np.sort((se_P / np.maximum(np.abs(P), 1e-300))[main])
        worst = float(rel[2]) if rel.size >= 3 else math.inf
        target = NOISE_TONE_TARGET * MAX_TONE_NOISE
        needed = int(math.ceil(ms.periods * (worst / target) ** 2)) if math.isfinite(worst) else 0
        raise NoisySurvey(
            f"survey: only {int(np.sum(keep))} tones above the noise (their P has a standard error above "
            f"{MAX_TONE_NOISE:.0%} of |P|; the fit's residual σ = {sigma:.2g} rad/s): the joint's response to the "
            "survey is too small against that within the survey's limits, or the test loop rang through it",
            periods_needed=needed)
    return FrequencyPicture(ms.omega[keep].copy(), P[keep], se_P[keep], float(dc), Tones(ms.omega.copy(), P, se_P))
