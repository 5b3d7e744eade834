"""The joint survey: one multisine per tuned joint, all at once, giving the n × n
frequency-response matrix P(jω) of the tuned joints (the others held) with standard errors.

Excitation (Pintelon & Schoukens, *System Identification: A Frequency Domain Approach*,
2nd ed. 2012, ch. 2–3, and the "zippered" multisines of their MIMO chapter; Wernholt &
Gunnarsson, "Nonparametric identification of industrial robots", and Wernholt's thesis,
Linköping 2007, on the robot case): the base period is n times the single-joint
survey's (T_b = n·0.5 s), so the harmonics of 2π/T_b come in groups of n adjacent lines,
and joint m takes the m-th line of every group — disjoint, interleaved frequency sets, each
joint's tones as far apart as the single survey's (12.6 rad/s) and every frequency excited
by exactly one joint. Each joint's reference is its own Schroeder-phased multisine, with the
P test controller closing each joint's loop: u_i = C·(w_i − y_i) (plus the travel).

Estimation, in three steps:
1. every joint's error e_i is fitted by least squares on the whole base periods after a
   lead-in, with a sine and a cosine at every tone of every joint (and a constant, a drift,
   and the late-command Laguerre columns of `urtune.method.disturbance` for each joint's
   command deviation), so each tone of joint m gives column m of the closed loop's
   sensitivity S = (I + C·P)⁻¹ at that frequency, S_im = E_i/W_m, with its standard error;
2. the n² entries — each known only at its column's tones — are joined by one rational
   model with common poles (vector fitting, `urtune.method.rational`), since they are
   responses of one linear system; the order is the smallest the noise allows. This is the
   interpolation a zippered design needs (a spline between one joint's tones, 12.6 rad/s
   apart, misses the servo's resonance near crossover by 10–30 %); the model's covariance
   gives every entry's standard error at every frequency;
3. on the frequency grid of all tones, P = (S⁻¹ − I)/C, its standard errors by linearising
   the inverse; each entry's picture is built as the single-joint survey's is
   (`FrequencyPicture`: tones whose error exceeds MAX_TONE_NOISE of |P| left out).

The static gain of a diagonal entry is the travel's y/u, as in the single-joint survey;
an off-diagonal entry has no measured static gain (the travel moves every tuned joint at
once) and its picture takes the lowest grid frequency's magnitude below the band, as the
single-joint survey does at rest — below the band a picture is not a measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from urtune.errors import IdentificationError
from urtune.method.disturbance import fitted_columns, laguerre_columns
from urtune.calibration import MAX_TONE_NOISE
from urtune.method.rational import ResponseData, choose_order, resampled_se
from urtune.method.survey import FrequencyPicture

__all__ = ["JointMultisine", "MatrixPicture", "plan_joint_multisine", "fit_joint_multisine", "GROUPS",
           "SINGLE_BASE", "LEAD_IN", "MIN_FIT"]

#: The single-joint survey's base period, s: the spacing of one joint's tones, 2π/0.5 = 12.6 rad/s.
SINGLE_BASE = 0.5
#: Groups of n lines used (group g holds the harmonics g·n … g·n + n − 1 of 2π/T_b): every
#: group to 100 rad/s, then every other (the single survey's 10, 12, 14, 16 above 8).
GROUPS = (1, 2, 3, 4, 5, 6, 7, 9)
#: Lead-in before the fitted window, s (the reference fades in over it).
LEAD_IN = 0.5
#: Shortest fitted window, s (the single survey fits 3 × 0.5 s).
MIN_FIT = 1.5
#: The static anchor of the rational model: S at this frequency (rad/s) taken as S(0) from
#: the travel's gains (an integrating servo: no static coupling), with this standard error.
STATIC_ANCHOR = 0.2
STATIC_ANCHOR_SE = 0.02
#: The lead-in's left-over transient in the window: Laguerre sequences at this pole (rad/s), this many.
TRANSIENT_POLE = 10.0
TRANSIENT_ORDER = 8


@dataclass(frozen=True)
class JointMultisine:
    """Per tuned joint m: its tones omega[m] (rad/s), amplitudes and phases; the reference
    is w_m(t) = fade(t)·Σ_k a_mk·sin(ω_mk·t + φ_mk). Every tone is a harmonic of 2π/T_b."""

    omega: tuple[np.ndarray, ...]
    amplitude: tuple[np.ndarray, ...]
    phase: tuple[np.ndarray, ...]
    base_period: float
    periods: int
    lead_in: float = LEAD_IN

    @property
    def n(self) -> int:
        return len(self.omega)

    @property
    def duration(self) -> float:
        return self.lead_in + self.base_period * self.periods

    def fade(self, t: float) -> float:
        """The raised-cosine fade-in over the lead-in (1 after it)."""
        return 0.5 * (1 - math.cos(math.pi * t / self.lead_in)) if t < self.lead_in else 1.0

    def value(self, t: float) -> np.ndarray:
        """Every joint's reference at time t (s) from the survey's start, faded in."""
        f = self.fade(t)
        return np.array([f * float(np.dot(a, np.sin(w * t + p)))
                         for w, a, p in zip(self.omega, self.amplitude, self.phase)])

    def samples(self, period: float) -> np.ndarray:
        """(N, n): the references at every cycle of the survey (N = duration/period)."""
        t = np.arange(int(round(self.duration / period))) * period
        fade = np.where(t < self.lead_in, 0.5 * (1 - np.cos(np.pi * t / self.lead_in)), 1.0)
        cols = [fade * (np.sin(np.outer(t, w) + p) @ a) for w, a, p in zip(self.omega, self.amplitude, self.phase)]
        return np.column_stack(cols)

    def peak(self) -> np.ndarray:
        """Each joint's largest |reference| after the fade-in (over one base period)."""
        t = np.linspace(0.0, self.base_period, 4096, endpoint=False)
        return np.array([float(np.max(np.abs(np.sin(np.outer(t, w) + p) @ a)))
                         for w, a, p in zip(self.omega, self.amplitude, self.phase)])

    def to_dict(self) -> dict[str, Any]:
        return {"omega": [w.tolist() for w in self.omega], "amplitude": [a.tolist() for a in self.amplitude],
                "phase": [p.tolist() for p in self.phase], "base_period": self.base_period,
                "periods": self.periods, "lead_in": self.lead_in}


#: The motion a joint's own reference is planned to give (peak velocity deviation, rad/s),
#: from a prior of the test loop (PRIOR_BANDWIDTH): what the single survey gives at its
#: lowest tones, spread evenly over the band. The coupled joints move more (the others'
#: references reach them too); the engine keeps every joint short of a reversal.
MOTION = 0.01
#: The prior's corner (rad/s): |P0(jω)| = (1 + (ω/ω_p)²)^−1.5, a velocity servo with its
#: command smoothing — only to spread the motion over the tones, never used as a model.
PRIOR_BANDWIDTH = 30.0
#: A tone's amplitude is at most this multiple of the joint's lowest tone's.
MAX_SHAPING = 12.0
#: Below this frequency (rad/s) each tone carries LOW_BOOST times the motion: there the
#: servo resonates and the crossovers lie, and one joint's tones are fewest per octave.
LOW_BAND = 40.0
LOW_BOOST = 2.0


def _prior_closed_loop(omega: np.ndarray, controller_gain: float) -> np.ndarray:
    """|T0| of the test loop with the prior plant (magnitudes only)."""
    p0 = (1 + (omega / PRIOR_BANDWIDTH) ** 2) ** -1.5
    out: np.ndarray = controller_gain * p0 / (1 + controller_gain * p0)
    return out


def plan_joint_multisine(n: int, period: float, motion: float | Sequence[float] = MOTION, *, controller_gain: float = 0.5,
                         max_rate: float = 15.0, groups: Sequence[int] = GROUPS, single_base: float = SINGLE_BASE,
                         lead_in: float = LEAD_IN, min_fit: float = MIN_FIT,
                         max_fraction_of_nyquist: float = 0.5) -> JointMultisine:
    """The zippered multisine of n joints (see the module): T_b = n·single_base, joint m
    on the lines g·n + m of every group (joint 0 has no line in group 0, which would be
    DC), tones up to max_fraction_of_nyquist·π/Ts, Schroeder phases; whole base periods
    fitted for at least `min_fit` s.

    Amplitudes: each tone's planned motion |T0(jω)|·a is the same (the prior test loop's
    |T0|, `_prior_closed_loop`, a tone at most MAX_SHAPING times the lowest), so every tone
    carries the same share of the motion and P is measured to about the same relative
    accuracy across the band; each joint's reference is scaled so that its own planned
    motion peaks at `motion` (rad/s, one value or one per joint), and lowered if the test
    command's rate C·|dw/dt| would pass `max_rate` (rad/s²)."""
    if n < 2:
        raise IdentificationError(f"joint survey: needs at least 2 joints, got {n}")
    motions = np.broadcast_to(np.asarray(motion, dtype=float), (n,))
    if not np.all(np.isfinite(motions) & (motions > 0)):
        raise IdentificationError("joint survey: each joint's motion must be positive and finite")
    tb = n * single_base
    w0 = 2 * math.pi / tb
    wmax = max_fraction_of_nyquist * math.pi / period
    omega, amp, phase = [], [], []
    t = np.arange(0.0, tb, period)
    for m in range(n):
        k = np.array([g * n + m for g in groups if g * n + m > 0 and (g * n + m) * w0 <= wmax], dtype=float)
        if k.size < 4:
            raise IdentificationError(f"sample period {period} s leaves fewer than 4 tones per joint below {wmax:.3g} rad/s")
        w = k * w0
        K = k.size
        ph = -math.pi * np.arange(K) * (np.arange(K) + 1) / K
        t0 = _prior_closed_loop(w, controller_gain)
        weight = np.minimum(1.0 / t0, MAX_SHAPING / t0[0]) * np.where(w < LOW_BAND, LOW_BOOST, 1.0)
        move = np.sin(np.outer(t, w) + ph) @ (weight * t0)  # the planned motion, tone phases as the reference's
        a = weight * (motions[m] / float(np.max(np.abs(move))))
        rate = controller_gain * float(np.max(np.abs(np.cos(np.outer(t, w) + ph) @ (a * w))))
        if rate > max_rate:
            a = a * (max_rate / rate)
        omega.append(w)
        amp.append(a)
        phase.append(ph)
    periods = max(1, int(math.ceil(min_fit / tb - 1e-9)))
    return JointMultisine(tuple(omega), tuple(amp), tuple(phase), tb, periods, lead_in)


@dataclass(frozen=True)
class MatrixPicture:
    """The measured frequency-response matrix of the tuned joints on a frequency grid:
    P[f, i, m] from the velocity command of joint m to the measured velocity of joint i
    (indices into `joints`), its standard errors (rms |error|), each entry's picture
    (`FrequencyPicture`, None for an entry lost in the noise), and how it was obtained."""

    joints: tuple[int, ...]  # 0-based joint indices, in matrix order
    omega: np.ndarray  # (F,) rad/s
    P: np.ndarray  # (F, n, n)
    se_P: np.ndarray  # (F, n, n)
    dc_gain: np.ndarray  # (n,) the diagonal entries' static gains
    pictures: tuple[tuple[FrequencyPicture | None, ...], ...]
    tones: tuple[np.ndarray, ...] = ()  # per joint m: its tones (rad/s)
    S_tones: tuple[np.ndarray, ...] = ()  # per joint m: (K_m, n) the measured column m of S at its tones
    se_S_tones: tuple[np.ndarray, ...] = ()
    model_order: int = 0
    chi2_dof: float = float("nan")
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.joints)

    @property
    def band(self) -> tuple[float, float]:
        return float(self.omega[0]), float(self.omega[-1])

    def picture(self, i: int, m: int) -> FrequencyPicture | None:
        """Entry (i, m)'s picture (matrix indices)."""
        return self.pictures[i][m]

    def response(self, omega: np.ndarray | float) -> np.ndarray:
        """(len(ω), n, n): every entry's picture interpolated at ω (0 for an entry lost in
        the noise)."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        out = np.zeros((w.size, self.n, self.n), dtype=complex)
        for i in range(self.n):
            for m in range(self.n):
                pic = self.pictures[i][m]
                if pic is not None:
                    out[:, i, m] = pic.response(w)[0]
        return out

    def coupling(self) -> np.ndarray:
        """(F, n): per row the largest |P_im|/|P_ii| over m ≠ i (0 for one joint)."""
        mag = np.abs(self.P)
        diag = np.einsum("fii->fi", mag)
        off = mag.copy()
        idx = np.arange(self.n)
        off[:, idx, idx] = 0.0
        out: np.ndarray = off.max(axis=2) / diag
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"joints": [j + 1 for j in self.joints], "omega": self.omega.tolist(),
                "P_re": self.P.real.tolist(), "P_im": self.P.imag.tolist(), "se_P": self.se_P.tolist(),
                "dc_gain": self.dc_gain.tolist(), "model_order": self.model_order,
                "chi2_dof": self.chi2_dof if math.isfinite(self.chi2_dof) else None,
                "measured": {"omega": [w.tolist() for w in self.tones],
                             "S_re": [s.real.tolist() for s in self.S_tones],
                             "S_im": [s.imag.tolist() for s in self.S_tones],
                             "se_S": [s.tolist() for s in self.se_S_tones]},
                "pictures": [[None if p is None else p.to_dict() for p in row] for row in self.pictures],
                **self.extra}


def _tone_fit(t: np.ndarray, e: np.ndarray, ms: JointMultisine, disturbance: np.ndarray | None,
              transient: bool = True) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per joint m: (K_m, n) complex error phasors E_i at joint m's tones and their rms
    errors, from one least-squares fit per joint's error over the fitted window."""
    n = ms.n
    keep = (t >= ms.lead_in - 1e-9) & (t < ms.duration - 1e-9)
    tt = t[keep]
    all_w = np.concatenate(ms.omega)
    nt = all_w.size
    if tt.size < 2 * nt + 8:
        raise IdentificationError("joint survey: record too short for its tones")
    arg = np.outer(tt, all_w)
    tau = (tt - tt[0]) / max(tt[-1] - tt[0], 1e-12)
    period = float(np.median(np.diff(t)))
    # what is left of the lead-in's transient: the test loops' slowest modes (a damped
    # oscillation near the servo's bandwidth) decaying into the window, as discrete Laguerre
    # sequences from the window's start (Heuberger et al.'s orthonormal basis)
    kick = np.zeros(tt.size)
    kick[0] = 1.0
    decay = laguerre_columns(kick, period, TRANSIENT_POLE, TRANSIENT_ORDER) if transient else np.empty((tt.size, 0))
    X0 = np.column_stack([np.sin(arg), np.cos(arg), np.ones_like(tt), tau, decay])
    Z = np.empty((nt, n), dtype=complex)
    SE = np.empty((nt, n))

    def solve(X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Coefficients (p, k) of the columns of Y and the variances of the tone columns."""
        Q, R = np.linalg.qr(X)
        coef = np.linalg.solve(R, Q.T @ Y)
        r = Y - X @ coef
        sigma2 = np.sum(r * r, axis=0) / max(X.shape[0] - X.shape[1], 1)
        Rinv = np.linalg.solve(R, np.eye(R.shape[0]))
        dia = np.sum(Rinv[: 2 * nt] ** 2, axis=1)  # diag((XᵀX)⁻¹) of the sine and cosine columns
        return coef, dia[:, None] * sigma2[None, :]

    if disturbance is None:  # one design for every joint's error
        coef, var = solve(X0, e[keep])
        Z[:] = coef[:nt] + 1j * coef[nt:2 * nt]
        SE[:] = np.sqrt(var[:nt] + var[nt:2 * nt])
    else:
        for i in range(n):
            ei = e[keep, i]
            X = X0
            for m in range(disturbance.shape[1]):
                found = fitted_columns(disturbance[:, m], period, X, ei, keep)
                if found is not None:
                    X = np.column_stack([X, found[0][keep]])
            coef, var = solve(X, ei[:, None])
            Z[:, i] = coef[:nt, 0] + 1j * coef[nt:2 * nt, 0]
            SE[:, i] = np.sqrt(var[:nt, 0] + var[nt:2 * nt, 0])
    out_z, out_se = [], []
    start = 0
    for m in range(n):
        k = ms.omega[m].size
        out_z.append(Z[start:start + k])
        out_se.append(SE[start:start + k])
        start += k
    return out_z, out_se


def fit_joint_multisine(t: np.ndarray, w: np.ndarray, e: np.ndarray, u_dc: Sequence[float], y_dc: Sequence[float],
                        ms: JointMultisine, controller_gain: float, *, joints: Sequence[int] | None = None,
                        disturbance: np.ndarray | None = None, anchor: bool = True) -> MatrixPicture:
    """The matrix P(jω) of the tuned joints from a joint survey's record (see the module).

    t (N,) from the survey's start, w and e (N, n) every joint's reference and error
    w − y, u_dc and y_dc (n,) each joint's command and velocity while travelling (0: at
    rest), `controller_gain` the test gain C, `disturbance` (N, n) each joint's command
    deviation (late commands; 0 where on time)."""
    t = np.asarray(t, dtype=float) - float(np.asarray(t, dtype=float)[0])
    e = np.asarray(e, dtype=float)
    w = np.asarray(w, dtype=float)
    n = ms.n
    if e.shape != (t.size, n) or w.shape != (t.size, n) or not np.all(np.isfinite(e)):
        raise IdentificationError(f"joint survey: expected finite (N, {n}) reference and error records")
    if disturbance is not None:
        disturbance = np.asarray(disturbance, dtype=float)
        if disturbance.shape != (t.size, n) or not np.all(np.isfinite(disturbance)):
            raise IdentificationError("joint survey: disturbance: expected one finite value per sample and joint")
        if not np.any(disturbance):
            disturbance = None
    C = float(controller_gain)
    Z, SEZ = _tone_fit(t, e, ms, disturbance)
    S_tones, se_tones = [], []
    data: list[ResponseData] = []
    floor = 1e-12
    for m in range(n):
        ref = ms.amplitude[m] * np.exp(1j * ms.phase[m])
        S_m = Z[m] / ref[:, None]
        se_m = SEZ[m] / ms.amplitude[m][:, None]
        S_tones.append(S_m)
        se_tones.append(se_m)
    # the static anchor: the joints' velocity servos integrate (a constant command is met, so
    # P(0) has the travel's gains on its diagonal and no static coupling): S(0) = (I + C·P(0))⁻¹
    dc_diag = np.array([float(y_dc[i]) / float(u_dc[i]) if u_dc[i] else 1.0 for i in range(n)])
    dc_diag = np.where(np.isfinite(dc_diag) & (dc_diag > 0), dc_diag, 1.0)
    S0 = np.linalg.inv(np.eye(n) + C * np.diag(dc_diag))
    for i in range(n):
        for m in range(n):
            w_m = np.concatenate([[STATIC_ANCHOR], ms.omega[m]]) if anchor else ms.omega[m]
            v_m = np.concatenate([[S0[i, m]], S_tones[m][:, i]]) if anchor else S_tones[m][:, i]
            se_m = np.concatenate([[STATIC_ANCHOR_SE], se_tones[m][:, i]]) if anchor else se_tones[m][:, i]
            data.append(ResponseData(w_m, v_m, np.maximum(se_m, floor)))
    fit = choose_order(data)
    grid = np.sort(np.concatenate(ms.omega))
    S_val, S_se = fit.evaluate(grid)  # (n², F)
    S_se = np.maximum(S_se, resampled_se(fit, data, grid))
    S = S_val.reshape(n, n, -1).transpose(2, 0, 1)
    seS = S_se.reshape(n, n, -1).transpose(2, 0, 1)
    try:
        Sinv = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        raise IdentificationError("joint survey: the measured sensitivity matrix is singular") from None
    eye = np.eye(n)
    P = (Sinv - eye[None]) / C
    # dP = −S⁻¹·dS·S⁻¹/C with independent entries of dS
    a2 = np.abs(Sinv) ** 2
    var = np.einsum("fik,fkl,flj->fij", a2, seS**2, a2) / C**2
    seP = np.sqrt(var)
    dc = np.empty(n)
    for i in range(n):
        ratio = float(y_dc[i]) / float(u_dc[i]) if u_dc[i] else float("nan")
        dc[i] = ratio if math.isfinite(ratio) and ratio > 0 else float(np.abs(P[0, i, i]))
    pictures: list[tuple[FrequencyPicture | None, ...]] = []
    for i in range(n):
        row: list[FrequencyPicture | None] = []
        for m in range(n):
            ok = seP[:, i, m] <= MAX_TONE_NOISE * np.abs(P[:, i, m])
            if i == m and int(ok.sum()) < 3:
                # a joint that the others' coupling drowns: its own tones (its measured column)
                # with errors up to twice the limit, stated in the picture's standard errors
                own = np.isin(grid, ms.omega[m])
                ok = ok | (own & (seP[:, i, m] <= 2 * MAX_TONE_NOISE * np.abs(P[:, i, m])))
                if int(ok.sum()) < 3:  # all its own tones: the picture's errors say how little they hold
                    ok = ok | own
            if int(ok.sum()) < 3:
                if i == m:
                    raise IdentificationError(
                        f"joint survey: joint {(joints[i] + 1) if joints is not None else i + 1}: only {int(ok.sum())} "
                        "frequencies above the noise (|P| too small or the noise too high); raise --amplitude")
                row.append(None)
                continue
            dcg = dc[i] if i == m else float(np.abs(P[ok, i, m][0]))
            row.append(FrequencyPicture(grid[ok].copy(), P[ok, i, m].copy(), seP[ok, i, m].copy(), dcg))
        pictures.append(tuple(row))
    return MatrixPicture(
        joints=tuple(int(j) for j in (joints if joints is not None else range(n))), omega=grid, P=P, se_P=seP,
        dc_gain=dc, pictures=tuple(pictures), tones=tuple(ms.omega), S_tones=tuple(S_tones),
        se_S_tones=tuple(se_tones), model_order=fit.order, chi2_dof=fit.chi2_dof)
