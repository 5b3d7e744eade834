"""Sine tests of several joints at once, each at its own frequency, with every test loop
closed: each joint's P and dP/dω at its ω̄ as the single-joint test gives them, the
coupling taken out with the measured matrix.

All sines start together (w_m = A_m·sin(Ω_m·n) from n = 0, Ω_m distinct). Joint i's error
is e_i = Σ_m S_im * w_m with S = (I + C·P)⁻¹ the closed loops' sensitivity matrix. So:

* at Ω_i only w_i excites: the fit of e_i at Ω_i gives S_ii (the sensitivity with every
  other test loop closed), and the other joints' sines are fitted beside it as tones of
  their own (steady states at Ω_m, drift included);
* the transient sum at Ω_i (the slope, `urtune.method.identify`) also holds the other
  sines' transients; their part is known in closed form from S_im at Ω_m (just fitted) and
  at Ω_i (the joint survey's matrix): Σ_{n≥0} tr[n]·b⁻ⁿ = (A_m/2j)·[(S(b) − S(a))/(1 − a/b) −
  (S(b) − S(ā))/(1 − ā/b)], a = e^{jΩ_m}, b = e^{jΩ_i}; it is subtracted, its uncertainty
  added to the slope's;
* the single-loop formulas then give the effective plant with the other test loops closed,
  P_eff = (1 − S_ii)/(C_i·S_ii) = P_ii − q_i, q_i = P_io·(I + C_o·P_oo)⁻¹·C_o·P_oi (o: the other
  joints), and P_ii = P_eff + q_i with q_i and dq_i/dω from the matrix (a second-order
  correction: the coupling out and back).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from urtune.errors import IdentificationError
from urtune.method.identify import FrequencyPoint, identify_closed_loop
from urtune.method.joint_survey import MatrixPicture

__all__ = ["CouplingTerms", "identify_coupled_sine", "coupling_terms", "other_sines_removed", "MIN_SEPARATION"]

#: Sines of different joints this far apart at least, rad/s (a fit window of 2.5 s resolves 2.5 rad/s).
MIN_SEPARATION = 4.0
#: Draws of the matrix within its standard errors for the corrections' uncertainty.
DRAWS = 24


@dataclass(frozen=True)
class CouplingTerms:
    """How the coupling entered joint i's sine test: the second-order term q_i(ω̄) (and its
    slope) added to the effective plant, the other sines' transients taken out of the
    transient sum (in dS/dω), each with its standard error."""

    q: complex
    dq: complex
    se_q: float
    se_dq: float
    dS_others: complex
    se_dS_others: float
    S_others: tuple[complex, ...]  # S_im at Ω_m as the fit of e_i measured it (m ≠ i)
    P_effective: complex
    dP_effective: complex

    def to_dict(self) -> dict[str, Any]:
        def c(z: complex) -> dict[str, float]:
            return {"re": float(z.real), "im": float(z.imag)}
        return {"q": c(self.q), "dq": c(self.dq), "se_q": self.se_q, "se_dq": self.se_dq,
                "dS_others": c(self.dS_others), "se_dS_others": self.se_dS_others,
                "S_others": [c(z) for z in self.S_others], "P_effective": c(self.P_effective),
                "dP_effective": c(self.dP_effective)}


def _sensitivity(matrix_P: np.ndarray, C: np.ndarray) -> np.ndarray:
    n = matrix_P.shape[-1]
    out: np.ndarray = np.linalg.inv(np.eye(n) + C[:, None] * matrix_P)
    return out


def coupling_terms(matrix: MatrixPicture, i: int, omega: float, C: np.ndarray, *, h: float = 0.05,
                   seed: int = 0) -> tuple[complex, complex, float, float, np.ndarray, np.ndarray]:
    """The term the other closed test loops take from joint i's plant at ω,
    q = P_io·(I + C_o·P_oo)⁻¹·C_o·P_oi (P_eff = P_ii − q), its slope (central difference of
    the pictures), their standard errors (draws of the matrix within its errors: the value's
    spread, the slope's at least in the same proportion), and S = (I + C·P)⁻¹ at ω with the
    errors of its row i (for the other sines' transients)."""
    others = [k for k in range(matrix.n) if k != i]

    def q_of(P: np.ndarray) -> complex:
        if not others:
            return 0j
        M = np.eye(len(others)) + C[others][:, None] * P[np.ix_(others, others)]
        return complex(P[i, others] @ np.linalg.solve(M, C[others] * P[others, i]))

    w = np.array([omega - h, omega, omega + h])
    Pw = matrix.response(w)
    qs = [q_of(Pw[k]) for k in range(3)]
    q, dq = qs[1], (qs[2] - qs[0]) / (2 * h)
    S = _sensitivity(Pw[1], C)
    rng = np.random.default_rng(seed)
    se = _picture_se(matrix, omega)
    dev_q, dev_dq, dev_S = [], [], []
    for _ in range(DRAWS):
        z = (rng.standard_normal(se.shape) + 1j * rng.standard_normal(se.shape)) / math.sqrt(2)
        Pd = Pw + (se * z)[None]  # one error across the three frequencies: the picture's is smooth
        qd = [q_of(Pd[k]) for k in range(3)]
        dev_q.append(qd[1] - q)
        dev_dq.append((qd[2] - qd[0]) / (2 * h) - dq)
        dev_S.append(_sensitivity(Pd[1], C)[i] - S[i])
    se_q = float(np.sqrt(np.mean(np.abs(dev_q) ** 2)))
    se_dq = max(float(np.sqrt(np.mean(np.abs(dev_dq) ** 2))), abs(dq) * se_q / max(abs(q), 1e-12))
    se_S = np.sqrt(np.mean(np.abs(np.asarray(dev_S)) ** 2, axis=0))
    return complex(q), complex(dq), se_q, se_dq, S, se_S


def _picture_se(matrix: MatrixPicture, omega: float) -> np.ndarray:
    """(n, n) standard errors of the matrix at ω, interpolated from its grid."""
    out = np.empty((matrix.n, matrix.n))
    for i in range(matrix.n):
        for m in range(matrix.n):
            out[i, m] = float(np.interp(omega, matrix.omega, matrix.se_P[:, i, m]))
    return out


def other_sines_removed(t: np.ndarray, e: np.ndarray, omegas: np.ndarray | Sequence[float], i: int, *, start: float,
                        drift: bool) -> tuple[np.ndarray, np.ndarray]:
    """Joint i's error with the other sines' steady states (fitted beside its own on the
    settled second part of the record, each with its drift) subtracted everywhere, and
    those steady states as S-like phasors per unit amplitude at the sines' start (the
    caller divides by the amplitudes)."""
    tt = np.asarray(t, dtype=float) - float(t[0])
    n = np.arange(tt.size, dtype=float)
    keep = tt >= start
    tau = n / max(n[-1], 1.0)
    cols = [np.ones_like(tt)] + ([tau] if drift else [])
    others = [k for k in range(len(omegas)) if k != i]
    for k in [i, *others]:
        s, c = np.sin(omegas[k] * tt), np.cos(omegas[k] * tt)
        cols += [s, c] + ([tau * s, tau * c] if drift else [])
    X = np.column_stack(cols)
    coef, *_ = np.linalg.lstsq(X[keep], e[keep], rcond=None)
    per = 4 if drift else 2
    base = (2 if drift else 1) + per  # the constant (and drift), then joint i's own columns
    clean = np.array(e, dtype=float)
    phasors = []
    for j in range(len(others)):
        b = base + j * per
        clean -= X[:, b:b + per] @ coef[b:b + per]
        phasors.append(complex(coef[b], coef[b + 1]))  # at the start (τ = 0): c·sin + d·cos → c + jd
    return clean, np.array(phasors)


def _transient_sum(S_b: complex, S_a: complex, Om_m: float, Om_i: float, amp_m: float) -> complex:
    """Σ_{n≥0} of the transient of S_im's response to amp_m·sin(Ω_m·n), times b⁻ⁿ (b = e^{jΩ_i})."""
    a, b = np.exp(1j * Om_m), np.exp(1j * Om_i)
    S_ab = np.conj(S_a)
    return complex(amp_m / 2j * ((S_b - S_a) / (1 - a / b) - (S_b - S_ab) / (1 - np.conj(a) / b)))


def identify_coupled_sine(t: np.ndarray, w: np.ndarray, e: np.ndarray, i: int, omegas: Sequence[float],
                          amplitudes: Sequence[float], gains: Sequence[float], matrix: MatrixPicture, *,
                          drift: bool = False, at: int | None = None, disturbance: np.ndarray | None = None,
                          settle_start: float | None = None) -> tuple[FrequencyPoint, CouplingTerms]:
    """Joint i's P and dP/dω at Ω_i from the parallel sines' record (see the module): t (N,),
    w and e (N, n) every joint's reference and error, `omegas` and `amplitudes` every sine,
    `gains` each joint's test gain, `matrix` the joint survey's (its joints in the same
    order). The FrequencyPoint's S and dS are the sensitivity with every test loop closed;
    P and dP/dω are joint i's own plant (the coupling corrections in CouplingTerms)."""
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    w = np.asarray(w, dtype=float)
    n = len(omegas)
    if e.shape != (t.size, n) or w.shape != (t.size, n):
        raise IdentificationError(f"coupled sines: expected (N, {n}) references and errors")
    om = np.asarray(omegas, dtype=float)
    for k in range(n):
        for m in range(k + 1, n):
            if abs(om[k] - om[m]) < MIN_SEPARATION - 1e-9:
                raise IdentificationError(f"coupled sines: joints {k + 1} and {m + 1} at {om[k]:.4g} and {om[m]:.4g} "
                                          f"rad/s, closer than {MIN_SEPARATION:g} rad/s")
    C = np.asarray(gains, dtype=float)
    ts = float(np.median(np.diff(t)))
    start = 0.5 * (t[-1] - t[0]) if settle_start is None else settle_start
    clean, phasors = other_sines_removed(t, e[:, i], om, i, start=start, drift=drift)
    fp = identify_closed_loop(t, w[:, i], clean, float(om[i]), float(C[i]), drift=drift, at=at,
                              disturbance=disturbance)
    q, dq, se_q, se_dq, S_pic, se_S = coupling_terms(matrix, i, float(om[i]), C)
    others = [k for k in range(n) if k != i]
    Om_i = om[i] * ts
    A_i = float(fp.amplitude)
    corr, var = 0j, 0.0
    S_meas = []
    for j, k in enumerate(others):
        S_a = complex(phasors[j]) / float(amplitudes[k])
        S_meas.append(S_a)
        tr = _transient_sum(complex(S_pic[i, k]), S_a, om[k] * ts, Om_i, float(amplitudes[k]))
        corr += tr
        # its sensitivity to S_im(b): ∂/∂S_b = (A_m/2j)·[1/(1 − a/b) − 1/(1 − ā/b)]
        a, b = np.exp(1j * om[k] * ts), np.exp(1j * Om_i)
        g = abs(float(amplitudes[k]) / 2 * (1 / (1 - a / b) - 1 / (1 - np.conj(a) / b)))
        var += (g * float(se_S[k])) ** 2
    # dS = −(2Ts/A)·Σ tr·e^{−jΩn} − kern·Im S: the other sines' part of the sum comes out
    dS_others = complex(-(2 * ts / A_i) * corr)
    se_dS_others = float(2 * ts / A_i * math.sqrt(var))
    dS = complex(fp.dS or 0j) - dS_others
    S = complex(fp.S or 0j)
    S0 = complex(fp.S_start) if fp.S_start is not None else S
    Ci = float(C[i])
    P_eff = (1 - S) / (Ci * S)
    dP_eff = -dS / (Ci * S0 * S0)
    P = P_eff + q
    dP = dP_eff + dq
    se_P = math.hypot(fp.se_P, se_q)
    se_dP = math.sqrt(fp.se_dP**2 + (se_dS_others / (Ci * abs(S0) ** 2)) ** 2 + se_dq**2)
    terms = CouplingTerms(q=q, dq=dq, se_q=se_q, se_dq=se_dq, dS_others=dS_others,
                          se_dS_others=se_dS_others, S_others=tuple(S_meas), P_effective=complex(P_eff),
                          dP_effective=complex(dP_eff))
    out = dataclasses.replace(fp, P=complex(P), dP=complex(dP), dS=dS, se_P=se_P, se_dP=se_dP,
                              slope_method=fp.slope_method + "+coupled")
    return out, terms
