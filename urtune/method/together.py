"""Margins of the tuned joints running together, from a frequency-response matrix.

P(jω) is the n×n matrix of the tuned joints (entry [k, i, m]: joint m's velocity command
to joint i's measured velocity at ω_k), C(jω) the diagonal of their PIDs as they will run
(the discrete `pid_response`). Two views of the set (docs/method.md §11):

- **Loop at a time**: the loop broken at joint i's command with every other tuned PID
  closed sees the effective plant

      P_eff,i = P_ii − P_i,o·(I + C_o·P_oo)⁻¹·C_o·P_o,i      (o: the other tuned joints)

  and its GM, PM and Ms with C_i are read as for one joint (`loop_margins`). A decoupled
  plant gives P_eff,i = P_ii: together = alone.
- **The whole set**: stability by the generalized Nyquist criterion (MacFarlane & Postlethwaite
  1977; Skogestad & Postlethwaite, *Multivariable Feedback Control*, ch. 4): the phase of
  det(I + L(e^{jωTs})), L = P·diag(C), over the band, the band's ends closed by stated
  assumptions (`set_stability`); and the simultaneous disk margin (Blight, Dailey & Gangsaas
  1994; Seiler, Packard & Gahinet 2020): every loop's gain and phase perturbed at once and
  independently, α = 1 / max_ω μ(S_I − I/2), μ bounded above with diagonal scaling
  (`disk_margin`).

Everything is evaluated on the grid given — the measured band only, so a margin here is
certified where it was measured. Pure numerics (numpy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Sequence

import numpy as np

from urtune.method.margins import Margins, loop_margins
from urtune.method.pid import pid_response

__all__ = ["PIDGains", "sample_matrix", "together_pm_spread", "controller_matrix", "effective_plant",
           "effective_plants", "band_margins", "loop_at_a_time", "SetStability", "set_stability", "DiskMargin",
           "disk_margin", "TogetherMargins", "together_margins", "band_grid"]

#: (Kp, Ti, Td) of a PID in the ISA form (Ti = inf: no integral action).
PIDGains = tuple[float, float, float]


def band_grid(band: tuple[float, float], points: int = 600) -> np.ndarray:
    """A log-spaced grid over the measured band [lo, hi], rad/s (both ends included)."""
    lo, hi = float(band[0]), float(band[1])
    if not (0 < lo < hi and math.isfinite(hi)):
        raise ValueError(f"band must be 0 < lo < hi (got {band})")
    return np.logspace(math.log10(lo), math.log10(hi), int(points))


def sample_matrix(matrix: Any, points: int = 600) -> tuple[np.ndarray, np.ndarray]:
    """The measured matrix on a log grid over its band, shape (points, n, n). A matrix that
    keeps its measured points (`omega`, `P`: urtune.method.joint_survey.MatrixPicture) is read
    from them, linearly interpolated in log ω between them (re and im): the entries' own pictures
    smooth a coupled entry's shape — on the simulator's paper pose their interpolation put the
    elbow's together PM 8° above what the points give, and the points agree with the truth to
    1°. Any other matrix is asked for its `response` on the grid."""
    w = band_grid(matrix.band, points)
    omega, P = getattr(matrix, "omega", None), getattr(matrix, "P", None)
    if omega is None or P is None:
        return w, np.asarray(matrix.response(w))
    lw, lg = np.log(np.asarray(omega, dtype=float)), np.log(w)
    P = np.asarray(P, dtype=complex)
    n = P.shape[1]
    out = np.empty((w.size, n, n), dtype=complex)
    for i in range(n):
        for m in range(n):
            out[:, i, m] = np.interp(lg, lw, P[:, i, m].real) + 1j * np.interp(lg, lw, P[:, i, m].imag)
    return w, out


def together_pm_spread(matrix: Any, pids: Sequence[PIDGains], *, period: float, n_filter: float,
                       points: int = 300, draws: int = 16, seed: int = 0) -> list[float] | None:
    """Each joint's together phase margin's standard deviation under the matrix's measurement
    noise: the measured points redrawn with their standard errors (complex Gaussian, rms |δ| =
    se, independent per point and entry; a fixed seed keeps it deterministic), the margins read
    again (`sample_matrix`). None for a matrix without its points and standard errors. NaN draws
    (a crossover out of the band) are left out."""
    omega, P, se = (getattr(matrix, k, None) for k in ("omega", "P", "se_P"))
    if omega is None or P is None or se is None:
        return None
    P, se = np.asarray(P, dtype=complex), np.asarray(se, dtype=float)

    class _Points:
        band = matrix.band

        def __init__(self, values: np.ndarray) -> None:
            self.omega, self.P = omega, values

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(draws):
        z = (rng.standard_normal(P.shape) + 1j * rng.standard_normal(P.shape)) / math.sqrt(2)
        w, Pd = sample_matrix(_Points(P + se * z), points)
        C = controller_matrix(pids, w, period=period, n_filter=n_filter)
        out.append([m.pm_deg for m in loop_at_a_time(w, Pd, C)])
    arr = np.asarray(out, dtype=float)
    return [float(np.nanstd(arr[:, k], ddof=1)) if np.sum(np.isfinite(arr[:, k])) > 2 else math.nan
            for k in range(arr.shape[1])]


def controller_matrix(pids: Sequence[PIDGains], omega: np.ndarray, *, period: float, n_filter: float
                      ) -> np.ndarray:
    """C_j(e^{jωTs}) of each joint's discrete PID as it runs (feedback path), shape (m, n)."""
    w = np.asarray(omega, dtype=float)
    cols = [pid_response(float(kp), float(ti), float(td), w, period=period, n_filter=n_filter)[0]
            for kp, ti, td in pids]
    return np.stack(cols, axis=-1) if cols else np.zeros((w.size, 0), complex)


def _check(P: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    P = np.asarray(P, dtype=complex)
    C = np.asarray(C, dtype=complex)
    if P.ndim != 3 or P.shape[1] != P.shape[2]:
        raise ValueError(f"P must have shape (m, n, n), got {P.shape}")
    if C.shape != P.shape[:2]:
        raise ValueError(f"C must have shape {P.shape[:2]} (one PID per joint and frequency), got {C.shape}")
    return P, C


def effective_plant(P: np.ndarray, C: np.ndarray, i: int) -> np.ndarray:
    """P_eff,i(jω) (shape (m,)): what joint i's loop sees with every other loop closed."""
    P, C = _check(P, C)
    n = P.shape[1]
    if not 0 <= i < n:
        raise ValueError(f"joint index {i} outside 0..{n - 1}")
    o = [k for k in range(n) if k != i]
    if not o:
        alone: np.ndarray = P[:, i, i].copy()
        return alone
    Poo = P[:, o][:, :, o]
    Co = C[:, o]
    M = np.eye(len(o))[None] + Co[:, :, None] * Poo  # I + C_o·P_oo
    X = np.linalg.solve(M, (Co * P[:, o, i])[..., None])[..., 0]  # (I + C_o P_oo)⁻¹ C_o P_o,i
    out: np.ndarray = P[:, i, i] - np.einsum("kj,kj->k", P[:, i, o], X)
    return out


def effective_plants(P: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Every joint's effective plant, shape (m, n)."""
    P, C = _check(P, C)
    return np.stack([effective_plant(P, C, i) for i in range(P.shape[1])], axis=-1)


def band_margins(omega: np.ndarray, L: np.ndarray) -> Margins:
    """`loop_margins` of L on the band, with the phase margin NaN (not certified) when the
    gain crossover may lie outside the band: |L| below 1 at its bottom (an integrating loop
    crosses 1 lower down) or above 1 at its top."""
    m = loop_margins(omega, L)
    if abs(L[0]) < 1.0 or abs(L[-1]) > 1.0:
        return replace(m, pm_deg=math.nan, w_pm=None)
    return m


def loop_at_a_time(omega: np.ndarray, P: np.ndarray, C: np.ndarray) -> list[Margins]:
    """GM, PM and Ms of each joint's loop broken at its command, the others closed, over the
    band (`band_margins`)."""
    Pe = effective_plants(P, C)
    return [band_margins(omega, Pe[:, i] * C[:, i]) for i in range(Pe.shape[1])]


@dataclass(frozen=True)
class SetStability:
    """The generalized Nyquist criterion over the band. `stable` is None when the band does
    not allow a decision (the loop gain is not below 1 at the band's top); `unstable_poles`
    is the number of closed-loop poles outside the unit circle the count implies."""

    stable: bool | None
    unstable_poles: int | None
    phase_change_deg: float  # Δ arg det(I + L) from ω → 0+ to ω = π/Ts, as counted
    expected_deg: float  # what a stable set gives: 90° per integrating loop
    top_gain: float  # σ̄(L) at the band's top (< 1 for the upper assumption to hold)
    min_distance: float  # smallest |1 + λ_k(L)| over the band (characteristic loci to −1)
    w_min_distance: float
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return {"stable": self.stable, "unstable_poles": self.unstable_poles,
                "phase_change_deg": _finite(self.phase_change_deg), "expected_deg": self.expected_deg,
                "top_gain": _finite(self.top_gain), "min_distance": _finite(self.min_distance),
                "w_min_distance": _finite(self.w_min_distance), "reason": self.reason}


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _wrap(x: np.ndarray | float) -> np.ndarray:
    """Angle into (−π, π]."""
    out: np.ndarray = np.pi - np.mod(np.pi - np.asarray(x), 2 * np.pi)
    return out


def set_stability(omega: np.ndarray, P: np.ndarray, C: np.ndarray, *, integrating: Sequence[bool] | None = None,
                  loci: bool = True) -> SetStability:
    """Closed-loop stability of the whole set by the generalized Nyquist criterion.

    The open loop L = P·diag(C) is stable apart from the PIDs' integrators at z = 1 (the
    joints' servos are stable), so with the Nyquist contour indented round z = 1 the set is
    stable iff Δ arg det(I + L(e^{jωTs})) over 0+ < ω < π/Ts equals n_I·90° (n_I integrating
    loops; each unstable closed-loop pole takes 180° off). Over the band the phase is
    unwrapped on the grid; the ends are closed by two stated assumptions:

    - below the band, each characteristic locus λ_k moves from its integral-action asymptote
      (−90°) to its value at the band's bottom without circling −1 (the change of
      arg(1 + λ_k) there is its principal value);
    - above the band, σ̄(L) stays below 1 as it is at the band's top (checked: otherwise
      `stable` is None), so each 1 + λ_k keeps a positive real part and det(I + L) returns
      to a positive real number at ω = π/Ts without circling the origin.

    `loci` False skips the characteristic loci's distance to −1 over the band (reported only).
    """
    P, C = _check(P, C)
    w = np.asarray(omega, dtype=float)
    n = P.shape[1]
    n_int = n if integrating is None else int(sum(bool(x) for x in integrating))
    L = P * C[:, None, :]  # P·diag(C)
    F = np.linalg.det(np.eye(n)[None] + L)
    if loci:
        dist = np.abs(1 + np.linalg.eigvals(L)).min(axis=1)
        k_min = int(np.argmin(dist))
        d_min, w_d = float(dist[k_min]), float(w[k_min])
    else:
        d_min = w_d = math.nan
    lam_lo, lam_hi = np.linalg.eigvals(L[0]), np.linalg.eigvals(L[-1])
    band_change = float(np.sum(_wrap(np.diff(np.angle(F)))))
    below = float(np.sum(_wrap(np.angle(1 + lam_lo) + math.pi / 2))) if n_int == n else float(
        np.sum(_wrap(np.angle(1 + lam_lo))))  # without integrators every locus starts on the real axis
    top_gain = float(np.linalg.svd(L[-1], compute_uv=False)[0])
    above = -float(np.sum(np.angle(1 + lam_hi)))  # Re(1 + λ) > 0 there: principal values
    change = below + band_change + above
    expected = n_int * math.pi / 2
    if n_int not in (0, n):
        return SetStability(None, None, math.degrees(change), math.degrees(expected), top_gain, d_min, w_d,
                            "some loops integrate and some do not: the low-frequency closure is not stated for that")
    if not top_gain < 1.0:
        return SetStability(None, None, math.degrees(change), math.degrees(expected), top_gain, d_min, w_d,
                            f"loop gain σ̄(L) = {top_gain:.2f} ≥ 1 at the band's top ({w[-1]:.3g} rad/s): "
                            "the set's stability cannot be decided from the measured band")
    poles = int(round((expected - change) / math.pi))
    stable = poles == 0
    why = (f"generalized Nyquist: Δ arg det(I + L) = {math.degrees(change):.0f}° "
           f"(stable: {math.degrees(expected):.0f}°)"
           + ("" if stable else f": {poles} closed-loop pole{'s' if abs(poles) != 1 else ''} outside the unit circle"))
    return SetStability(stable, poles, math.degrees(change), math.degrees(expected), top_gain, d_min, w_d, why)


@dataclass(frozen=True)
class DiskMargin:
    """Simultaneous balanced disk margin α of the set (every loop perturbed at once,
    independently, by a gain and phase in the disk), and the gain and phase variation it
    guarantees at every loop at the same time."""

    alpha: float
    w: float
    gm: float  # every loop's gain may change by a factor within [1/gm, gm] at once
    pm_deg: float  # or its phase by ±pm_deg at once

    def to_dict(self) -> dict[str, float | None]:
        return {"alpha": _finite(self.alpha), "w": _finite(self.w), "gm": _finite(self.gm),
                "pm_deg": _finite(self.pm_deg)}


def _osborne(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """σ̄(D·M·D⁻¹) with D from Osborne's balancing of |M| (row and column norms of the
    off-diagonal part made equal), for a stack of matrices (m, n, n): an upper bound of μ for
    diagonal complex perturbations, never above σ̄(M); and the scalings D (m, n)."""
    A = np.abs(M)
    m, n, _ = A.shape
    off = 1.0 - np.eye(n)[None]
    d = np.ones((m, n))
    for _ in range(60):
        B = A * off * d[:, :, None] / d[:, None, :]
        r = np.sqrt(np.sum(B**2, axis=2))
        c = np.sqrt(np.sum(B**2, axis=1))
        ok = (r > 0) & (c > 0)
        f = np.where(ok, np.sqrt(np.where(ok, c, 1.0) / np.where(ok, r, 1.0)), 1.0)
        d = d * f
        if np.max(np.abs(np.log(f))) < 1e-6:
            break
    scaled = M * d[:, :, None] / d[:, None, :]
    return np.minimum(np.linalg.svd(scaled, compute_uv=False)[:, 0], np.linalg.svd(M, compute_uv=False)[:, 0]), d


def _refine(M: np.ndarray, d: np.ndarray, start: float) -> float:
    """min over positive diagonal D of σ̄(D·M·D⁻¹), from Osborne's D by coordinate passes."""
    n = M.shape[0]

    def sv(x: np.ndarray) -> float:
        e = np.exp(x)
        return float(np.linalg.svd(M * e[:, None] / e[None, :], compute_uv=False)[0])

    x = np.log(d)
    best = min(sv(x), start)
    step = 0.5
    while step > 1e-3:
        improved = False
        for i in range(n):
            for s in (step, -step):
                y = x.copy()
                y[i] += s
                v = sv(y)
                if v < best - 1e-12:
                    x, best, improved = y, v, True
        if not improved:
            step /= 2
    return best


def _mu_peak(M: np.ndarray) -> tuple[float, int]:
    """The largest upper bound of μ over a stack of matrices, and where: Osborne's bound
    everywhere, refined (by `_refine`) from the highest down until no unrefined bound can
    exceed the refined maximum — so the peak is an upper bound at every frequency."""
    ub, d = _osborne(M)
    if M.shape[1] == 1:
        k = int(np.argmax(ub))
        return float(ub[k]), k
    order = np.argsort(-ub)
    peak, at = -math.inf, int(order[0])
    for k in order:
        if ub[k] <= peak:
            break
        v = _refine(M[k], d[k], float(ub[k]))
        if v > peak:
            peak, at = v, int(k)
    return float(peak), at


def disk_margin(omega: np.ndarray, P: np.ndarray, C: np.ndarray) -> DiskMargin:
    """The set's simultaneous balanced disk margin over the grid (loops broken at the joints'
    commands: S_I = (I + diag(C)·P)⁻¹), α = 1 / max_ω μ(S_I − I/2), μ bounded above (so α is
    a lower bound: certified); GM = (2 + α)/(2 − α), PM = 2·atan(α/2)."""
    P, C = _check(P, C)
    n = P.shape[1]
    Li = C[:, :, None] * P  # diag(C)·P
    S = np.linalg.inv(np.eye(n)[None] + Li)
    peak, k = _mu_peak(S - 0.5 * np.eye(n)[None])
    alpha = 1.0 / peak if peak > 0 else math.inf
    gm = (2 + alpha) / (2 - alpha) if alpha < 2 else math.inf
    return DiskMargin(float(alpha), float(np.asarray(omega)[k]), float(gm), math.degrees(2 * math.atan(alpha / 2)))


@dataclass(frozen=True)
class TogetherMargins:
    """Every tuned joint's margins alone (P_ii·C_i, the others' loops open) and together
    (the others closed), and the whole set's stability and disk margin, over `band`."""

    joints: tuple[int, ...]  # 0-based joint indices, in the matrix's order
    band: tuple[float, float]
    alone: tuple[Margins, ...]
    together: tuple[Margins, ...]
    stability: SetStability
    disk: DiskMargin | None  # None: not computed
    notes: tuple[str, ...] = field(default_factory=tuple)

    def for_joint(self, joint: int) -> tuple[Margins, Margins]:
        """(alone, together) margins of a joint (0-based index)."""
        k = self.joints.index(joint)
        return self.alone[k], self.together[k]

    def to_dict(self) -> dict[str, Any]:
        return {"joints": [j + 1 for j in self.joints], "band": list(self.band),
                "alone": [m.to_dict() for m in self.alone], "together": [m.to_dict() for m in self.together],
                "stability": self.stability.to_dict(), "disk": None if self.disk is None else self.disk.to_dict(),
                "notes": list(self.notes)}


def together_margins(omega: np.ndarray, P: np.ndarray, pids: Sequence[PIDGains], *, period: float,
                     n_filter: float, joints: Sequence[int] | None = None, disk: bool = True) -> TogetherMargins:
    """Alone and together margins of each joint, the set's stability and (unless `disk` is
    False: a search's inner loop) its disk margin and the loci's distance to −1, for the
    matrix P sampled on `omega` (the measured band) and the PIDs as they will run."""
    w = np.asarray(omega, dtype=float)
    P = np.asarray(P, dtype=complex)
    n = P.shape[1]
    if len(pids) != n:
        raise ValueError(f"one PID per joint of the matrix: {n} joints, {len(pids)} PIDs")
    C = controller_matrix(pids, w, period=period, n_filter=n_filter)
    alone = tuple(band_margins(w, P[:, i, i] * C[:, i]) for i in range(n))
    together = tuple(loop_at_a_time(w, P, C))
    integrating = [math.isfinite(ti) for _, ti, _ in pids]
    stab = set_stability(w, P, C, integrating=integrating, loci=disk)
    dm = disk_margin(w, P, C) if disk else None
    return TogetherMargins(tuple(range(n)) if joints is None else tuple(int(j) for j in joints),
                           (float(w[0]), float(w[-1])), alone, together, stab, dm)
