"""A common-pole rational model of frequency-response data: vector fitting.

Several frequency responses of one linear system share its poles. Given each one's
measured values at its own frequencies (with standard errors), `fit_common_poles` finds
poles a_p common to all and, per response k, real coefficients of

    H_k(jω) = d_k + Σ_p r_kp / (jω/ω_s − a_p)      (conjugate pairs in real form)

by vector fitting (Gustavsen & Semlyen, "Rational approximation of frequency domain
responses by vector fitting", IEEE Trans. Power Delivery 14(3), 1999): a linear weighted
least-squares fit of σ(s)·H(s) ≈ p(s) with σ's poles fixed, then σ's zeros become the new
poles, repeated. With the poles fixed the coefficients are linear in the data, so each
response's value anywhere has a standard error from the fit's covariance. `choose_order`
takes the fewest poles whose residuals match the measurement noise; `resampled_se` gives the
values' standard errors with the poles refitted to resampled data (the poles move with the
noise too).

It turns values measured at interleaved frequencies (one response here, another there)
into one model valid at every frequency of the band: the joint survey's interpolation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from urtune.errors import IdentificationError

__all__ = ["ResponseData", "RationalFit", "fit_common_poles", "choose_order", "resampled_se"]


@dataclass(frozen=True)
class ResponseData:
    """One measured frequency response: values H(jω_i) at ω_i (rad/s) with standard errors
    (rms |error| of each complex value, > 0)."""

    omega: np.ndarray
    value: np.ndarray
    se: np.ndarray


@dataclass(frozen=True)
class RationalFit:
    """Common poles (scaled: s = jω/ω_s), each response's real coefficients [real-form
    residues…, d] and their covariance, and the weighted residual per degree of freedom."""

    poles: np.ndarray
    scale: float
    coef: np.ndarray  # (n_responses, n_basis)
    cov: np.ndarray  # (n_responses, n_basis, n_basis)
    chi2_dof: float
    dof: int

    @property
    def order(self) -> int:
        return int(self.poles.size)

    def basis(self, omega: np.ndarray) -> np.ndarray:
        """(len(omega), n_basis) complex: the real-form partial fractions and the constant."""
        return _basis(1j * np.asarray(omega, dtype=float) / self.scale, self.poles)

    def evaluate(self, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every response at ω: values (n_responses, len(ω)) and their standard errors (rms
        |error|, the covariance scaled up by the residual when it exceeds the noise)."""
        A = self.basis(omega)
        val = self.coef @ A.T
        inflate = max(self.chi2_dof, 1.0)
        # var of a real-coefficient linear combination with complex weights: a^H Σ a
        var = np.einsum("fi,kij,fj->kf", A.conj(), self.cov, A).real * inflate
        return val, np.sqrt(np.maximum(var, 0.0))


def _basis(s: np.ndarray, poles: np.ndarray) -> np.ndarray:
    cols = []
    i = 0
    while i < poles.size:
        a = poles[i]
        if a.imag != 0.0:  # a conjugate pair: two real coefficients
            cols.append(1 / (s - a) + 1 / (s - np.conj(a)))
            cols.append(1j / (s - a) - 1j / (s - np.conj(a)))
            i += 2
        else:
            cols.append(1 / (s - a))
            i += 1
    cols.append(np.ones_like(s))
    return np.column_stack(cols)


def _pole_block(poles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) of the real state-space whose transfer c·(sI − A)⁻¹·b has the real-form basis."""
    n = poles.size
    A = np.zeros((n, n))
    b = np.zeros(n)
    i = 0
    while i < n:
        a = poles[i]
        if a.imag != 0.0:
            A[i:i + 2, i:i + 2] = [[a.real, a.imag], [-a.imag, a.real]]
            b[i] = 2.0
            i += 2
        else:
            A[i, i] = a.real
            b[i] = 1.0
            i += 1
    return A, b


#: The least damping ratio a pole may have: a lighter one would be a resonance between the
#: measured frequencies that no value shows (the fit's freedom, not the system's).
MIN_DAMPING = 0.1


def _ordered(roots: np.ndarray) -> np.ndarray:
    """Stable (reflected into the left half-plane) and damped at least MIN_DAMPING,
    conjugate pairs adjacent (+imag first), then the real ones."""
    roots = np.where(roots.real > 0, -roots.real + 1j * roots.imag, roots)
    floor = -MIN_DAMPING * np.abs(roots)
    roots = np.where(roots.real > floor, floor + 1j * roots.imag, roots)
    tol = 1e-9
    pairs = sorted((z for z in roots if z.imag > tol * max(1.0, abs(z))), key=abs)
    reals = sorted((z.real for z in roots if abs(z.imag) <= tol * max(1.0, abs(z))), key=abs)
    out: list[complex] = []
    for z in pairs:
        out += [complex(z), complex(np.conj(z))]
    out += [complex(r, 0.0) for r in reals]
    return np.array(out[: roots.size], dtype=complex)


def _initial_poles(order: int, lo: float, hi: float) -> np.ndarray:
    npair = order // 2
    beta = np.geomspace(lo, hi, npair) if npair > 1 else np.array([math.sqrt(lo * hi)])
    poles: list[complex] = []
    for b in beta:
        poles += [complex(-b / 100, b), complex(-b / 100, -b)]
    if order % 2:
        poles.append(complex(-math.sqrt(lo * hi), 0.0))
    return np.array(poles, dtype=complex)


def fit_common_poles(data: Sequence[ResponseData], order: int, *, iterations: int = 10) -> RationalFit:
    """Vector fitting of every response in `data` with `order` common poles (see module)."""
    if order < 1:
        raise IdentificationError(f"rational fit: order must be ≥ 1, got {order}")
    omegas = np.concatenate([np.asarray(d.omega, dtype=float) for d in data])
    if omegas.size == 0 or not np.all(omegas > 0):
        raise IdentificationError("rational fit: needs positive frequencies")
    scale = float(math.exp(np.mean(np.log(omegas))))
    lo, hi = float(omegas.min()) / scale, float(omegas.max()) / scale
    poles = _initial_poles(order, lo, hi)
    weighted = []
    for d in data:
        se = np.asarray(d.se, dtype=float)
        if not (np.all(np.isfinite(se)) and np.all(se > 0)):
            raise IdentificationError("rational fit: standard errors must be finite and positive")
        weighted.append((1j * np.asarray(d.omega, dtype=float) / scale, np.asarray(d.value, dtype=complex),
                         1.0 / se))
    nb = order + 1
    for _ in range(iterations):
        rows, rhs = [], []
        for s, f, wt in weighted:
            Phi = _basis(s, poles)
            # unknowns: this response's [residues, d] and σ's residues (shared): σ·f ≈ p
            M = np.hstack([Phi, -f[:, None] * Phi[:, :-1]]) * wt[:, None]
            r = f * wt
            Mr = np.vstack([M.real, M.imag])
            rr = np.concatenate([r.real, r.imag])
            # eliminate this response's own unknowns: keep the part of the system in σ alone
            Q, R = np.linalg.qr(Mr)
            if R.shape[0] <= nb:
                continue
            rows.append(R[nb:, nb:])
            rhs.append((Q.T @ rr)[nb:])
        if not rows:
            raise IdentificationError("rational fit: too few values per response for the order")
        sig = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
        A, b = _pole_block(poles)
        poles = _ordered(np.linalg.eigvals(A - np.outer(b, sig)))
    coef = np.empty((len(data), nb))
    cov = np.empty((len(data), nb, nb))
    chi2 = 0.0
    n_data = 0
    for k, (s, f, wt) in enumerate(weighted):
        Phi = _basis(s, poles) * wt[:, None]
        Mr = np.vstack([Phi.real, Phi.imag])
        # each complex value's se is its rms |error|: the real and imaginary parts carry half the variance each
        rr = np.concatenate([(f * wt).real, (f * wt).imag]) * math.sqrt(2.0)
        Mr = Mr * math.sqrt(2.0)
        c, *_ = np.linalg.lstsq(Mr, rr, rcond=None)
        coef[k] = c
        cov[k] = np.linalg.pinv(Mr.T @ Mr)
        res = rr - Mr @ c
        chi2 += float(res @ res)
        n_data += rr.size
    dof = max(n_data - len(data) * nb - order, 1)
    return RationalFit(poles, scale, coef, cov, chi2 / dof, dof)


def choose_order(data: Sequence[ResponseData], orders: Sequence[int] = (4, 6, 8, 10, 12)) -> RationalFit:
    """The fit with the fewest poles whose weighted residual is what the noise explains
    (χ²/dof within 3 standard deviations of 1); else the one with the smallest χ²/dof."""
    best: RationalFit | None = None
    for order in orders:
        try:
            fit = fit_common_poles(data, order)
        except (IdentificationError, np.linalg.LinAlgError):
            continue
        if fit.chi2_dof <= 1.0 + 3.0 * math.sqrt(2.0 / fit.dof):
            return fit
        if best is None or fit.chi2_dof < best.chi2_dof:
            best = fit
    if best is None:
        raise IdentificationError("rational fit: no order could be fitted to the data")
    return best


def resampled_se(fit: RationalFit, data: Sequence[ResponseData], omega: np.ndarray, *, draws: int = 10,
                 seed: int = 0, iterations: int = 6) -> np.ndarray:
    """(n_responses, len(ω)) standard errors of the fit's values at ω with the poles refitted
    to the data perturbed within its standard errors (deterministic draws): what the noise
    does to the poles too, which the covariance of fixed poles leaves out."""
    rng = np.random.default_rng(seed)
    val, _ = fit.evaluate(omega)
    acc = np.zeros(val.shape)
    done = 0
    for _ in range(draws):
        pert = []
        for d in data:
            se = np.asarray(d.se, dtype=float)
            z = (rng.standard_normal(se.size) + 1j * rng.standard_normal(se.size)) / math.sqrt(2)
            pert.append(ResponseData(d.omega, np.asarray(d.value) + se * z, se))
        try:
            f = fit_common_poles(pert, fit.order, iterations=iterations)
        except (IdentificationError, np.linalg.LinAlgError):
            continue
        v, _ = f.evaluate(omega)
        acc += np.abs(v - val) ** 2
        done += 1
    out: np.ndarray = np.sqrt(acc / max(done, 1))
    return out
