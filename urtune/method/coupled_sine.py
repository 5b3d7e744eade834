"""Sine tests of several joints at once, each at its own frequency, with every test loop
closed: each joint's P and dP/dω at its ω̄, the coupling taken out with the measured matrix.

Each joint i tracks a pair of sines at ω̄_i ± δ_i (`PairedSines`), every tone of every joint
distinct; all start together (faded in) and the record is fitted once its transients have
died (`settle`). Joint i's error is e_i = Σ_m S_im * w_m with S = (I + C·P)⁻¹ the closed
loops' sensitivity matrix, so at each of its own two tones only its own reference excites:

* one least-squares fit of e_i with a sine and a cosine at every tone of every joint (a
  constant, and a drift of its own two tones as the joint travels through its start pose)
  gives S_ii(ω̄_i ± δ_i) — the sensitivity with every other test loop closed — without the
  others' sines, which are tones of their own in the fit;
* P_eff = (1 − S_ii)/(C_i·S_ii) is the joint's plant with the other test loops closed,
  P_ii − q_i, q_i = P_io·(I + C_o·P_oo)⁻¹·C_o·P_oi (o: the other joints); q_i, a second-order
  term (the coupling out and back), comes from the joint survey's matrix, so
  P_ii(ω̄_i ± δ_i) = P_eff + q_i;
* P(ω̄) and dP/dω are the pair's mean and central difference, each corrected for the
  curvature the picture of P_ii shows between the tones (δ²/2·P'' and δ²/6·P''').

The slope is a difference of two steady states, not the paper's transient sum: with every
joint's sine running at once the transient holds all their transients (first-order coupled),
which the steady states do not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from urtune.errors import IdentificationError
from urtune.method.identify import FrequencyPoint
from urtune.method.joint_survey import MatrixPicture

__all__ = ["PairedSines", "CouplingTerms", "plan_pairs", "identify_paired_sines", "coupling_terms",
           "MIN_SEPARATION", "PAIR_HALF_GAP", "SETTLE", "FADE", "GRID", "assign_omegas", "half_gap"]

#: Every tone on a grid of this step (rad/s), each pair at ω̄ ± one step, no two tones of the
#: set on one point: over the ≈ 2.7 s window two tones a step apart correlate by
#: sinc(Δω·T/2) < 0.25, and the drift of a joint's own tones (±1/T wide) stays off its neighbours'.
GRID = 2.5
MIN_SEPARATION = GRID
PAIR_HALF_GAP = GRID
#: The fit starts this long after the sines (s): the test loops' transients have died.
SETTLE = 0.8
#: The references fade in over this long (s).
FADE = 0.3
#: Draws of the matrix within its standard errors for the correction's uncertainty.
DRAWS = 24


@dataclass(frozen=True)
class PairedSines:
    """Per joint: ω̄ (rad/s), the half gap δ of its pair, the amplitude of each tone (rad/s);
    w_i(t) = fade(t)·A_i·(sin((ω̄_i − δ_i)t) + sin((ω̄_i + δ_i)t))."""

    omega: np.ndarray
    delta: np.ndarray
    amplitude: np.ndarray
    seconds: float
    settle: float = SETTLE
    fade: float = FADE

    @property
    def tones(self) -> np.ndarray:
        """(n, 2): each joint's two tones."""
        out: np.ndarray = np.column_stack([self.omega - self.delta, self.omega + self.delta])
        return out

    def samples(self, period: float) -> np.ndarray:
        """(N, n) every joint's reference at every cycle of the sine phase."""
        t = np.arange(int(round(self.seconds / period))) * period
        f = np.where(t < self.fade, 0.5 * (1 - np.cos(np.pi * t / self.fade)), 1.0)
        tones = self.tones
        cols = [f * self.amplitude[k] * (np.sin(tones[k, 0] * t) + np.sin(tones[k, 1] * t)) for k in range(tones.shape[0])]
        return np.column_stack(cols)

    def to_dict(self) -> dict[str, Any]:
        return {"omega": self.omega.tolist(), "delta": self.delta.tolist(), "amplitude": self.amplitude.tolist(),
                "seconds": self.seconds, "settle": self.settle, "fade": self.fade}


def half_gap(omega: float) -> float:
    """δ of the pair at ω̄ (one grid step)."""
    return PAIR_HALF_GAP


def assign_omegas(wanted: Sequence[float], bands: Sequence[tuple[float, float]]) -> list[float]:
    """Each joint's ω̄ on the grid, nearest (in log frequency) to what it wanted, its two tones
    on grid points no other joint's tone takes, within its band; the joints in order."""
    used: set[int] = set()
    out = []
    for want, (lo, hi) in zip(wanted, bands):
        k_lo, k_hi = max(int(math.ceil(lo / GRID)), 2), max(int(math.floor(hi / GRID)), 3)
        ks = sorted(range(k_lo, k_hi + 1), key=lambda k: abs(math.log(k * GRID / max(want, 1e-9))))
        pick = next((k for k in ks if k - 1 not in used and k + 1 not in used), None)
        if pick is None:  # the band is full: the nearest free point above it
            pick = next(k for k in range(k_hi + 1, k_hi + 4 * len(bands) + 4) if k - 1 not in used and k + 1 not in used)
        used |= {pick - 1, pick + 1}
        out.append(pick * GRID)
    return out


def plan_pairs(omegas: Sequence[float], amplitudes: Sequence[float], seconds: float) -> PairedSines:
    """The pairs at the given ω̄ (checked: every two tones of different joints MIN_SEPARATION apart)."""
    om = np.asarray(omegas, dtype=float)
    d = np.array([half_gap(w) for w in om])
    ps = PairedSines(om, d, np.asarray(amplitudes, dtype=float), float(seconds))
    tones = ps.tones
    for k in range(om.size):
        for m in range(k + 1, om.size):
            gap = float(np.min(np.abs(tones[k][:, None] - tones[m][None, :])))
            if gap < MIN_SEPARATION - 1e-9:
                raise IdentificationError(f"paired sines: joints {k + 1} and {m + 1} have tones {gap:.3g} rad/s apart, "
                                          f"closer than {MIN_SEPARATION:g} rad/s")
    if seconds < settle_min(om):
        raise IdentificationError(f"paired sines: {seconds:g} s leaves too short a window after the settle")
    return ps


def settle_min(omegas: np.ndarray) -> float:
    """The shortest sine phase: the settle, then a window resolving every pair (one beat, 2π/(2δ))."""
    d = np.array([half_gap(w) for w in omegas])
    return SETTLE + 2 * math.pi / (2 * float(np.min(d)))


@dataclass(frozen=True)
class CouplingTerms:
    """How the coupling entered joint i's sine test: the second-order term q_i added to its
    plant with the other test loops closed, at its two tones, with standard errors."""

    q: tuple[complex, complex]
    se_q: tuple[float, float]
    P_effective: tuple[complex, complex]

    def to_dict(self) -> dict[str, Any]:
        def c(z: complex) -> dict[str, float]:
            return {"re": float(z.real), "im": float(z.imag)}
        return {"q": [c(z) for z in self.q], "se_q": list(self.se_q), "P_effective": [c(z) for z in self.P_effective]}


def _picture_se(matrix: MatrixPicture, omega: float) -> np.ndarray:
    out = np.empty((matrix.n, matrix.n))
    for i in range(matrix.n):
        for m in range(matrix.n):
            out[i, m] = float(np.interp(omega, matrix.omega, matrix.se_P[:, i, m]))
    return out


def coupling_terms(matrix: MatrixPicture, i: int, omega: np.ndarray, C: np.ndarray, *, seed: int = 0
                   ) -> tuple[np.ndarray, np.ndarray]:
    """q_i = P_io·(I + C_o·P_oo)⁻¹·C_o·P_oi at each ω (the term the other closed test loops
    take from joint i's plant) and its standard error (draws of the matrix within its errors)."""
    others = [k for k in range(matrix.n) if k != i]
    w = np.atleast_1d(np.asarray(omega, dtype=float))

    def q_of(P: np.ndarray) -> complex:
        if not others:
            return 0j
        M = np.eye(len(others)) + C[others][:, None] * P[np.ix_(others, others)]
        return complex(P[i, others] @ np.linalg.solve(M, C[others] * P[others, i]))

    Pw = matrix.response(w)
    q = np.array([q_of(Pw[k]) for k in range(w.size)])
    rng = np.random.default_rng(seed)
    dev = np.zeros(w.size)
    for _ in range(DRAWS):
        for k in range(w.size):
            se = _picture_se(matrix, float(w[k]))
            z = (rng.standard_normal(se.shape) + 1j * rng.standard_normal(se.shape)) / math.sqrt(2)
            dev[k] += abs(q_of(Pw[k] + se * z) - q[k]) ** 2
    se_q: np.ndarray = np.sqrt(dev / DRAWS)
    return q, se_q


def identify_paired_sines(t: np.ndarray, w: np.ndarray, e: np.ndarray, i: int, sines: PairedSines,
                          gains: Sequence[float], matrix: MatrixPicture, *, at: float | None = None,
                          matrix_index: int | None = None, loop_gains: Sequence[float] | None = None
                          ) -> tuple[FrequencyPoint, CouplingTerms]:
    """Joint i's P and dP/dω at ω̄_i from the paired sines' record (see the module): t (N,),
    w and e (N, n) every joint's reference and error, `gains` each joint's test gain,
    `matrix` the joint survey's (joints in the same order), `at` the fraction of the fit
    window where the joint passes its start pose (P reported there; None: the window's middle).
    When only some of the matrix's joints ran sines (a batch; the others travelled with their
    loops open), `matrix_index` is joint i's place in the matrix and `loop_gains` every matrix
    joint's test gain, 0 for an open loop. The FrequencyPoint's S is the sensitivity with the
    other test loops closed (at ω̄, the pair's mean); P and dP/dω are the joint's own plant."""
    t = np.asarray(t, dtype=float) - float(np.asarray(t, dtype=float)[0])
    e = np.asarray(e, dtype=float)
    n = sines.omega.size
    if e.shape != (t.size, n) or np.asarray(w).shape != (t.size, n) or not np.all(np.isfinite(e)):
        raise IdentificationError(f"paired sines: expected finite (N, {n}) references and errors")
    keep = t >= sines.settle - 1e-9
    tt = t[keep]
    if tt.size < 40:
        raise IdentificationError("paired sines: the record is too short after the settle")
    tau = (tt - tt[0]) / max(tt[-1] - tt[0], 1e-12) - 0.5  # −½ … ½ over the window
    tones = sines.tones
    own = tones[i]
    cols = [np.ones_like(tt), tau]
    for k in range(n):
        for wk in tones[k]:
            cols += [np.sin(wk * tt), np.cos(wk * tt)]
    for wk in own:  # the own tones' drift along the travel: the pose changes their response
        cols += [tau * np.sin(wk * tt), tau * np.cos(wk * tt)]
    X = np.column_stack(cols)
    Q, R = np.linalg.qr(X)
    coef = np.linalg.solve(R, Q.T @ e[keep, i])
    r = e[keep, i] - X @ coef
    sigma2 = float(r @ r) / max(tt.size - X.shape[1], 1)
    Rinv = np.linalg.solve(R, np.eye(R.shape[0]))
    cov = (Rinv @ Rinv.T) * sigma2
    base = 2 + 4 * i
    drift = 2 + 4 * n
    x = 0.0 if at is None else float(min(max(at, 0.0), 1.0)) - 0.5
    A = float(sines.amplitude[i])
    S = np.empty(2, dtype=complex)
    se_S = np.empty(2)
    for j in range(2):
        a, b = base + 2 * j, drift + 2 * j
        S[j] = complex(coef[a] + x * coef[b], coef[a + 1] + x * coef[b + 1]) / A
        g = np.zeros(X.shape[1])
        g[a], g[b] = 1.0, x
        h = np.zeros(X.shape[1])
        h[a + 1], h[b + 1] = 1.0, x
        se_S[j] = math.sqrt(float(g @ cov @ g + h @ cov @ h)) / A
    C = np.asarray(gains, dtype=float)
    Ci = float(C[i])
    mi = i if matrix_index is None else int(matrix_index)
    CM = C if loop_gains is None else np.asarray(loop_gains, dtype=float)
    P_eff = (1 - S) / (Ci * S)
    se_eff = se_S / (Ci * np.abs(S) ** 2)
    q, se_q = coupling_terms(matrix, mi, own, CM)
    Pp = P_eff + q
    se_Pp = np.hypot(se_eff, se_q)
    # the mean and the central difference, corrected by the picture's curvature between the tones
    d = float(sines.delta[i])
    w_bar = float(sines.omega[i])
    pic = matrix.picture(mi, mi)
    curv = third = 0j
    if pic is not None:
        hh = max(d, 0.5)
        Pm, _ = pic.response(np.array([w_bar - hh, w_bar, w_bar + hh]))
        curv = complex((Pm[2] - 2 * Pm[1] + Pm[0]) / hh**2)
        _, dPm = pic.response(np.array([w_bar - hh, w_bar, w_bar + hh]))
        third = complex((dPm[2] - 2 * dPm[1] + dPm[0]) / hh**2)
    P = complex(0.5 * (Pp[0] + Pp[1]) - 0.5 * d * d * curv)
    dP = complex((Pp[1] - Pp[0]) / (2 * d) - d * d / 6 * third)
    se_P = 0.5 * float(np.hypot(se_Pp[0], se_Pp[1]))
    se_dP = float(np.hypot(se_Pp[0], se_Pp[1])) / (2 * d)
    # the curvature correction is a model's: half of it counts as error too
    se_P = math.hypot(se_P, 0.25 * d * d * abs(curv))
    se_dP = math.hypot(se_dP, d * d / 12 * abs(third))
    S_bar = complex(1 / (1 + Ci * (P - 0.5 * (q[0] + q[1]))))
    ts = float(np.median(np.diff(t)))
    start = int(np.flatnonzero(keep)[0])
    noise = math.sqrt(sigma2)
    fp = FrequencyPoint(
        omega=w_bar, P=P, dP=dP, S=S_bar, dS=None, controller_gain=Ci, period=ts, amplitude=A, start=0,
        stop=int(t.size), window=(start, int(t.size)), transient_length=start, bias=float(coef[0]), noise_std=noise,
        se_P=se_P, se_dP=se_dP, se_S=float(np.max(se_S)), se_dS=None, slope_method="paired sines (central difference)",
        S_start=None)
    return fp, CouplingTerms((complex(q[0]), complex(q[1])), (float(se_q[0]), float(se_q[1])),
                             (complex(P_eff[0]), complex(P_eff[1])))
