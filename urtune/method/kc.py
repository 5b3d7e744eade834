"""The KC auto-tuner (paper §3.4): a PID from one frequency point P(jω̄) and its slope.

The forbidden region is the circle centred at −Cc with radius R through −1/GM and
through −cos(PM) − j·sin(PM). For α ∈ [0°, 90°] the loop is placed on the circle,
L = −Cc + R·cos α − j·R·sin α, which fixes C(jω̄) = L/P; a third condition (the paper
leaves it unstated; default Ti = 4·Td) closes the PID. α is chosen where the loop's
Nyquist slope dL/dω = P·dC/dω + C·dP/dω is tangent to the circle (eq. 40).

Every tangency in [0°, α_max] is found (a dense vectorised scan: sign changes of the
tangency function, local minima of its magnitude for near-double roots, and the ends of
every feasible arc), refined continuously, and listed. A tangency whose PID is degenerate
(essentially a pure integrator or a pure differentiator at ω̄) is listed but never chosen.
When no acceptable tangency exists the design fails with `KCDesignError`, whose
`omega_direction` says which way to move ω̄ (found from the first-order extrapolation
P(ω̄ + δ) ≈ P + dP/dω·δ): the tuner never returns a silent best-effort design.

With `period` given, the PID is designed with the frequency response of the discrete
controller as it will run (`urtune.method.pid.pid_response`, derivative filter N).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from urtune.messages import complex_json
from urtune.errors import DesignError
from urtune.method.brent import brent_minimum, brent_root
from urtune.method.pid import ideal_pid_response, pid_response

__all__ = ["PIDDesign", "KCDesignError", "kc_design", "design_uncertainty", "forbidden_circle",
           "degenerate_reason", "THIRD_CONDITIONS"]

ThirdCondition = Literal["ti_ratio", "fixed_td", "fixed_ti"]
THIRD_CONDITIONS: tuple[str, ...] = ("ti_ratio", "fixed_td", "fixed_ti")

# The degenerate rule (docs/method.md §3): at ω̄ the PID is Kp·(1 + 1/(jω̄Ti) + jω̄Td); a
# design whose proportional part is negligible there is not a PID but an integrator or a
# differentiator with a vestigial P, and is rejected.
MIN_OMEGA_TI = 0.01  # ω̄·Ti below: the integral term is > 100× the proportional one (pure integrator)
MAX_OMEGA_TI = 1e4  # ω̄·Ti above: no integral action to speak of (Ti > 1600 periods of ω̄)
MAX_OMEGA_TD = 100.0  # ω̄·Td above: the derivative term is > 100× the proportional one (pure differentiator)
# How far the direction probe extrapolates P (fractions of ω̄, tried nearest first).
PROBE_STEPS: tuple[float, ...] = (0.03, 0.06, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5)
_ROOT_TOL = 1e-9  # |sin(mismatch)| accepted as an exact tangency after refinement


class KCDesignError(DesignError):
    """No acceptable KC design; `omega_direction` (+1 higher, −1 lower, 0 unknown) says
    which way to move ω̄, `suggested_omega` where the extrapolated plant first has one."""

    def __init__(self, message: str, *, kind: str = "spec", omega_direction: int = 0,
                 suggested_omega: float | None = None, roots_deg: tuple[float, ...] = ()):
        super().__init__(message)
        self.kind = kind  # "spec" | "infeasible" | "no_tangency" | "degenerate"
        self.omega_direction = omega_direction
        self.suggested_omega = suggested_omega
        self.roots_deg = roots_deg


def forbidden_circle(gm: float, pm_deg: float) -> tuple[float, float]:
    """Centre distance Cc and radius R of the circle through −1/GM and −e^{j·PM}."""
    if not (gm > 1 and math.isfinite(gm)):
        raise KCDesignError(f"gm must be > 1 (got {gm}); typical values 1.7–3")
    if not (0 < pm_deg < 90):
        raise KCDesignError(f"pm must be between 0 and 90 degrees (got {pm_deg}); typical values 30–60")
    pm = math.radians(pm_deg)
    if not math.cos(pm) - 1 / gm > 1e-9:  # cos 60° = 0.5000000000000001: GM 2, PM 60° has no circle
        raise KCDesignError(
            f"gm={gm:g}, pm={pm_deg:g}°: cos(PM) must exceed 1/GM for a forbidden circle around −1 "
            f"(cos PM = {math.cos(pm):.3f}, 1/GM = {1 / gm:.3f}); raise gm or lower pm"
        )
    cc = (1 - 1 / gm**2) / (2 * (math.cos(pm) - 1 / gm))
    r = cc - 1 / gm
    return cc, r


@dataclass(frozen=True)
class PIDDesign:
    """A KC design: the PID (ISA form, setpoint weights b, c) and where it puts the loop at ω̄."""

    kp: float
    ti: float
    td: float
    alpha_deg: float
    L: complex  # loop point at ω̄
    dL: complex  # loop slope dL/dω at ω̄
    C: complex  # controller response at ω̄
    slope_mismatch_deg: float  # angle between dL/dω and the circle tangent at α
    omega: float
    gm: float
    pm_deg: float
    Cc: float
    R: float
    rule: str  # the third condition, in words
    third_condition: str
    period: float | None = None
    n_filter: float | None = None
    roots: tuple[float, ...] = ()  # every tangency α found (degrees); the chosen one is alpha_deg
    notes: tuple[str, ...] = field(default_factory=tuple)
    b: float = 1.0  # proportional setpoint weight (2-DOF PID; kc_design leaves it at 1)
    c: float = 0.0  # derivative setpoint weight (0: derivative on the measurement)

    @property
    def ki(self) -> float:
        """Integral gain of the parallel form Kp + Ki/s + Kd·s."""
        return self.kp / self.ti

    @property
    def kd(self) -> float:
        """Derivative gain of the parallel form."""
        return self.kp * self.td

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (what `tune` writes under "pid")."""
        return {
            "kp": self.kp, "ti": self.ti, "td": self.td, "ki": self.ki, "kd": self.kd,
            "b": self.b, "c": self.c,
            "alpha_deg": self.alpha_deg,
            "L": complex_json(self.L),
            "dL": complex_json(self.dL),
            "C": complex_json(self.C),
            "slope_mismatch_deg": self.slope_mismatch_deg,
            "slope_mismatch": math.radians(self.slope_mismatch_deg),
            "omega": self.omega, "gm": self.gm, "pm_deg": self.pm_deg, "Cc": self.Cc, "R": self.R,
            "rule": self.rule, "third_condition": self.third_condition,
            "period": self.period, "n_filter": self.n_filter,
            "roots_deg": list(self.roots), "notes": list(self.notes),
        }


def degenerate_reason(kp: float, ti: float, td: float, omega: float) -> str | None:
    """Why a PID is not a usable PID at ω̄ (None when it is): non-positive or non-finite
    gains, or a proportional part negligible beside the integral or derivative part."""
    if not (math.isfinite(kp) and kp > 0 and ti > 0 and td >= 0 and math.isfinite(td)):
        return f"Kp={kp:.3g}, Ti={ti:.3g}, Td={td:.3g} are not a positive PID"
    wti, wtd = omega * ti, omega * td
    if wti < MIN_OMEGA_TI:
        return (f"ω̄·Ti = {wti:.3g} < {MIN_OMEGA_TI:g}: essentially a pure integrator "
                f"(Kp = {kp:.3g}, Ki = {kp / ti:.3g})")
    if wti > MAX_OMEGA_TI:
        return f"ω̄·Ti = {wti:.3g} > {MAX_OMEGA_TI:g}: no integral action (Ti = {ti:.3g} s)"
    if wtd > MAX_OMEGA_TD:
        return f"ω̄·Td = {wtd:.3g} > {MAX_OMEGA_TD:g}: essentially a pure differentiator (Td = {td:.3g} s)"
    return None


@dataclass(frozen=True)
class _Eval:
    """The candidate PIDs and the tangency function at an array of α (radians)."""

    ok: np.ndarray  # a positive PID exists at this α
    kp: np.ndarray
    ti: np.ndarray
    td: np.ndarray
    L: np.ndarray
    C: np.ndarray
    dL: np.ndarray
    h: np.ndarray  # sin of the angle between dL/dω and the tangent: 0 ⇔ tangency; continuous, no ±90° fold
    ang: np.ndarray  # that angle folded into (−π/2, π/2]
    clockwise: np.ndarray  # the loop moves towards decreasing α as ω grows


class _Problem:
    """One KC problem (plant point, circle, third condition, controller form), evaluated
    for many α at once."""

    def __init__(self, P: complex, dP: complex, w: float, cc: float, R: float, rule: str, ratio: float,
                 ti_fix: float | None, td_fix: float | None, period: float | None, nf: float):
        self.P, self.dP, self.w, self.cc, self.R = P, dP, w, cc, R
        self.rule, self.ratio, self.ti_fix, self.td_fix = rule, ratio, ti_fix, td_fix
        self.period, self.nf = period, nf
        if period is not None:
            self._q = self._discrete_polynomial()

    # --- the PID that puts the loop at L --------------------------------------------------
    def _continuous(self, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Ideal PID with C(jω̄) = c under the third condition: (ok, Kp, Ti, Td)."""
        w = self.w
        kp = c.real
        ok = kp > 0
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            x = np.where(ok, c.imag / np.where(ok, kp, 1.0), 0.0)  # = ωTd − 1/(ωTi)
            if self.rule == "ti_ratio":
                k = 4.0 / self.ratio
                root = np.sqrt(x * x + k)
                # (x + √(x² + k))/2ω, written without cancellation for x ≪ 0
                td = np.where(x >= 0, (x + root) / (2 * w), k / (2 * w * (root - x)))
                ti = self.ratio * td
            elif self.rule == "fixed_td":
                td = np.full_like(kp, float(self.td_fix))  # type: ignore[arg-type]
                s = w * td - x
                ok = ok & (s > 0)
                ti = 1 / (w * np.where(s > 0, s, 1.0))
            else:
                ti = np.full_like(kp, float(self.ti_fix))  # type: ignore[arg-type]
                td = (x + 1 / (w * ti)) / w
                ok = ok & (td >= 0)
        ok = ok & np.isfinite(kp) & np.isfinite(ti) & np.isfinite(td)
        return ok, kp, ti, td

    def _split(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Ti, Td) of the discrete PID for its free time constant p."""
        if self.rule == "ti_ratio":
            return self.ratio * p, p
        if self.rule == "fixed_td":
            return p, np.full_like(p, float(self.td_fix))  # type: ignore[arg-type]
        return np.full_like(p, float(self.ti_fix)), p  # type: ignore[arg-type]

    def _discrete_polynomial(self) -> np.ndarray:
        """Q(p) (complex coefficients, highest power first) with F(p)·c̄ real ⇔ Im(c̄·Q(p)) = 0.

        The discrete PID is C = Kp·F(p): F = 1 + B/Ti + Td·N·u/(Td·u + N·Ts) with
        B = Ts·z/(z − 1), u = 1 − z⁻¹ at z = e^{jω̄Ts}. Writing F = Num(p)/Den(p),
        F·c̄ is real exactly where Num·conj(Den)·c̄ is (|Den|² > 0), a real polynomial in p."""
        ts, nf, w = float(self.period), self.nf, self.w  # type: ignore[arg-type]
        z = complex(np.exp(1j * w * ts))
        u = 1 - 1 / z
        B = ts * z / (z - 1)
        nt = nf * ts
        if self.rule == "ti_ratio":  # Ti = r·p, Td = p: Num/Den = [p(pu + NTs) + (B/r)(pu + NTs) + p²Nu]/[p(pu + NTs)]
            r = self.ratio
            num = np.array([u * (1 + nf), nt + B * u / r, B * nt / r])
            cden = np.array([u.conjugate(), nt])  # conj(Den)/p (p > 0)
        elif self.rule == "fixed_td":  # Ti = p: Num/Den = [(1 + D)p + B]/p
            d = float(self.td_fix)  # type: ignore[arg-type]
            D = d * nf * u / (d * u + nt) if d > 0 else 0.0
            num = np.array([1 + D, B])
            cden = np.array([1.0 + 0j])  # conj(Den)/p
        else:  # Td = p: Num/Den = [(1 + B/Ti)(pu + NTs) + pNu]/(pu + NTs)
            A = 1 + B / float(self.ti_fix)  # type: ignore[arg-type]
            num = np.array([A * u + nf * u, A * nt])
            cden = np.array([u.conjugate(), nt])
        return np.polymul(num, cden)

    def _discrete(self, c: np.ndarray) -> tuple[np.ndarray, ...]:
        """Discrete PID with C(e^{jω̄Ts}) = c: (ok, Kp, Ti, Td, C/Kp, (dC/dω)/Kp); of the time
        constants p > 0 that match arg c with Kp > 0, the one nearest the continuous solution
        (in log p)."""
        ok_c, _, ti_c, td_c = self._continuous(c)
        p_c = ti_c if self.rule == "fixed_td" else td_c
        q = self._q
        coef = c.real[:, None] * q.imag[None, :] - c.imag[:, None] * q.real[None, :]  # real, per α
        n, deg = coef.shape[0], coef.shape[1] - 1
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            lead = coef[:, :1]
            mon = coef[:, 1:] / np.where(lead == 0, np.nan, lead)
            p = _real_roots(mon)
            for _ in range(2):  # Newton polish on the real polynomial
                val = np.zeros_like(p)
                der = np.zeros_like(p)
                for k in range(deg + 1):
                    der = der * p + val
                    val = val * p + coef[:, k : k + 1]
                step = val / der
                p = np.where(np.isfinite(step) & (np.abs(step) <= 0.1 * np.abs(p)), p - step, p)
            lo = 0.0 if self.rule == "fixed_ti" else 1e-12
            p = np.where(np.isfinite(p) & (p >= lo), p, np.nan)
            ti, td = self._split(p)
            F, dF = pid_response(1.0, ti, td, self.w, period=float(self.period), n_filter=self.nf)  # type: ignore[arg-type]
            ratio = c[:, None] / F
            kp = ratio.real
            good = np.isfinite(p) & (kp > 0) & (np.abs(ratio.imag) <= 1e-6 * np.abs(ratio.real))
            pc = np.where(ok_c & (p_c > 0), p_c, np.nan)[:, None]
            score = np.where(good, np.abs(np.log(np.where(good, np.maximum(p, 1e-300), 1.0) / pc)), np.inf)
            score = np.where(np.isnan(score) & good, np.inf, score)
        best = np.argmin(score, axis=1)
        rows = np.arange(n)
        ok = ok_c & np.isfinite(score[rows, best])

        def pick(a: np.ndarray) -> np.ndarray:
            return np.where(ok, a[rows, best], np.nan)

        return ok, pick(kp), pick(ti), pick(td), F[rows, best], dF[rows, best]

    def evaluate(self, alpha: np.ndarray) -> _Eval:
        """Loop point, PID and tangency function at each α (radians)."""
        a = np.atleast_1d(np.asarray(alpha, dtype=float))
        L = -self.cc + self.R * np.cos(a) - 1j * self.R * np.sin(a)
        c = L / self.P
        if self.period is None:
            ok, kp, ti, td = self._continuous(c)
            kp_, ti_, td_ = np.where(ok, kp, 1.0), np.where(ok, ti, 1.0), np.where(ok, td, 0.0)
            C, dC = ideal_pid_response(kp_, ti_, td_, self.w)
        else:
            ok, kp, ti, td, F, dF = self._discrete(c)
            kp_ = np.where(ok, kp, 1.0)
            C, dC = kp_ * F, kp_ * dF  # = pid_response(Kp, Ti, Td): Kp·(1 + …) with F = 1 + …
        dL = self.P * dC + C * self.dP
        tangent = -np.sin(a) - 1j * np.cos(a)  # direction of dL/dα along the circle
        prod = dL * tangent.conjugate()
        mag = np.abs(prod)
        ok = ok & np.isfinite(mag) & (mag > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            h = np.where(ok, prod.imag / np.where(ok, mag, 1.0), np.nan)
        ang = np.arctan2(prod.imag, prod.real)
        ang = np.where(ang > np.pi / 2, ang - np.pi, np.where(ang <= -np.pi / 2, ang + np.pi, ang))
        return _Eval(ok=ok, kp=kp, ti=ti, td=td, L=L, C=C, dL=dL, h=h, ang=ang, clockwise=prod.real < 0)

    def h(self, alpha: float) -> float:
        """The tangency function at one α (NaN where no positive PID exists)."""
        return float(self.evaluate(np.array([alpha])).h[0])

    # --- every tangency -------------------------------------------------------------------
    def tangencies(self, amax: float, step: float) -> tuple[np.ndarray, bool]:
        """Every α in [0, amax] with dL/dω tangent to the circle (radians, ascending), and
        whether any α there admits a positive PID at all."""
        grid = np.linspace(0.0, amax, max(int(math.ceil(amax / step)), 2) + 1)
        ev = self.evaluate(grid)
        ok = ev.ok
        if not ok.any():
            return np.empty(0), False
        a, h, ok = self._with_arc_ends(grid, ev.h, ok)
        roots: list[float] = [float(x) for x in a[ok & (h == 0.0)]]
        both = ok[:-1] & ok[1:]
        sc = np.nonzero(both & (h[:-1] * h[1:] < 0))[0]
        roots.extend(self._refine_all(a[sc], a[sc + 1], h[sc], h[sc + 1]))
        # near-double roots: |h| dips towards 0 between grid points without a sign change
        # (screened all at once: a local minimum of |h| whose parabola gets near 0)
        h0, h1, h2 = h[:-2], h[1:-1], h[2:]
        with np.errstate(invalid="ignore", divide="ignore"):
            same = (ok[:-2] & ok[1:-1] & ok[2:]) & (h0 * h1 > 0) & (h1 * h2 > 0)
            s = np.sign(h1)
            curv = h0 - 2 * h1 + h2
            vertex = np.where(curv != 0, h1 - (h2 - h0) ** 2 / (8 * np.where(curv != 0, curv, 1.0)), h1)
            dip = same & (s * h1 <= s * h0) & (s * h1 <= s * h2) & (s * vertex <= 0.25 * np.abs(h1))
        for k in np.nonzero(dip)[0] + 1:
            roots.extend(self._dip(a[k - 1], a[k + 1], float(s[k - 1])))
        roots.sort()
        out: list[float] = []
        for r in roots:
            if not out or r - out[-1] > 1e-9:
                out.append(r)
        return np.array(out), True

    def _with_arc_ends(self, grid: np.ndarray, h: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Add, at every change of feasibility between grid points, the α just inside the
        feasible side (vectorised multisection), so a tangency near an arc's end is bracketed."""
        edges = np.nonzero(ok[:-1] != ok[1:])[0]
        if edges.size == 0:
            return grid, h, ok
        inside = np.where(ok[edges], grid[edges], grid[edges + 1])
        outside = np.where(ok[edges], grid[edges + 1], grid[edges])
        frac = np.linspace(0.0, 1.0, 17)[1:-1]
        for _ in range(3):  # multisection, 16× per round: 0.1° / 16³ ≈ 4e-7 rad, in three evaluations
            pts = inside[:, None] + (outside - inside)[:, None] * frac[None, :]
            feas = self.evaluate(pts.ravel()).ok.reshape(pts.shape)
            # the last feasible point counted from the inside, then the next one
            n_in = np.argmin(np.concatenate([feas, np.zeros((feas.shape[0], 1), bool)], axis=1), axis=1)
            new_in = np.where(n_in > 0, pts[np.arange(pts.shape[0]), np.maximum(n_in - 1, 0)], inside)
            new_out = np.where(n_in < frac.size, pts[np.arange(pts.shape[0]), np.minimum(n_in, frac.size - 1)], outside)
            inside, outside = new_in, new_out
        ev = self.evaluate(inside)
        a = np.concatenate([grid, inside])
        order = np.argsort(a, kind="stable")
        return a[order], np.concatenate([h, ev.h])[order], np.concatenate([ok, ev.ok])[order]

    def _refine_all(self, lo: np.ndarray, hi: np.ndarray, flo: np.ndarray, fhi: np.ndarray) -> list[float]:
        """Roots of h in sign-changing brackets, all at once (Illinois regula falsi, one
        vectorised evaluation per step); a bracket whose change is a jump (the discrete
        solution switching branch, an infeasible gap) rather than a zero gives nothing."""
        if lo.size == 0:
            return []
        lo, hi, flo, fhi = lo.copy(), hi.copy(), flo.copy(), fhi.copy()
        side = np.zeros(lo.size, dtype=int)
        x = 0.5 * (lo + hi)
        for _ in range(60):
            x = np.where(fhi != flo, (lo * fhi - hi * flo) / (fhi - flo), 0.5 * (lo + hi))
            x = np.where((x > lo) & (x < hi), x, 0.5 * (lo + hi))
            fx = self.evaluate(x).h
            bad = ~np.isfinite(fx)
            fx = np.where(bad, 0.0, fx)
            left = np.sign(fx) == np.sign(flo)  # the root is in [x, hi]
            hi_new, lo_new = np.where(left, hi, x), np.where(left, x, lo)
            fhi_new, flo_new = np.where(left, fhi, fx), np.where(left, fx, flo)
            # Illinois: halve the stale end's value when the same end is kept twice
            fhi_new = np.where(left & (side == 1), fhi_new / 2, fhi_new)
            flo_new = np.where(~left & (side == -1), flo_new / 2, flo_new)
            side = np.where(left, 1, -1)
            lo, hi, flo, fhi = lo_new, hi_new, flo_new, fhi_new
            lo = np.where(bad, np.nan, lo)
            if np.all(~np.isfinite(lo) | (hi - lo <= 1e-13) | (np.abs(fx) <= 1e-14)):
                break
        x = np.where(np.isfinite(lo), x, np.nan)
        res = self.evaluate(np.nan_to_num(x)).h
        good = np.isfinite(x) & np.isfinite(res) & (np.abs(res) < _ROOT_TOL)
        return [float(v) for v in x[good]]

    def _refine(self, lo: float, hi: float) -> float | None:
        """The root of h in a sign-changing bracket, or None when the change is a jump
        (a switch of the discrete solution's branch, an infeasible gap), not a zero."""
        def f(x: float) -> float:
            v = self.h(x)
            if not math.isfinite(v):
                raise ValueError("infeasible inside the bracket")
            return v
        try:
            r = brent_root(f, lo, hi, xtol=1e-13, rtol=4 * np.finfo(float).eps)
        except ValueError:
            return None
        return r if r is not None and abs(self.h(r)) < _ROOT_TOL else None

    def _dip(self, lo: float, hi: float, s: float) -> list[float]:
        """Roots where s·h has a local minimum at or below 0 in [lo, hi]: two if it crosses,
        one (a double root) if it only touches."""
        def f(x: float) -> float:
            v = self.h(x)
            return s * v if math.isfinite(v) else math.inf
        xm, fm = brent_minimum(f, lo, hi, xatol=1e-13)
        if fm < 0:
            return [r for r in (self._refine(lo, xm), self._refine(xm, hi)) if r is not None]
        if fm < _ROOT_TOL:
            return [xm]
        return []


def _real_roots(mon: np.ndarray) -> np.ndarray:
    """Real roots of monic real polynomials x^d + mon[:, 0]·x^(d−1) + … (d ≤ 3, one per row),
    in closed form; NaN where a row has fewer real roots (or is not finite)."""
    n, deg = mon.shape
    out = np.full((n, 3), np.nan)
    if deg == 1:
        out[:, 0] = -mon[:, 0]
    elif deg == 2:
        b, c = mon[:, 0], mon[:, 1]
        disc = b * b / 4 - c
        s = np.sqrt(np.where(disc >= 0, disc, np.nan))
        out[:, 0], out[:, 1] = -b / 2 + s, -b / 2 - s
    else:
        a, b, c = mon[:, 0], mon[:, 1], mon[:, 2]
        p = b - a * a / 3
        q = 2 * a**3 / 27 - a * b / 3 + c
        shift = -a / 3
        three = 4 * p**3 + 27 * q * q < 0  # three distinct real roots (p < 0)
        m = 2 * np.sqrt(np.where(three, -p / 3, 0.0))
        arg = np.where(three, 3 * q / (np.where(three, p, -1.0) * np.where(m > 0, m, 1.0)), 0.0)
        theta = np.arccos(np.clip(arg, -1.0, 1.0)) / 3
        for k in range(3):
            out[:, k] = np.where(three, m * np.cos(theta - 2 * np.pi * k / 3) + shift, np.nan)
        s = np.sqrt(np.where(three, 0.0, q * q / 4 + p**3 / 27))
        one = np.cbrt(-q / 2 + s) + np.cbrt(-q / 2 - s) + shift
        out[:, 0] = np.where(three, out[:, 0], one)
    return out


def _rule_text(third_condition: str, ti_ratio: float, ti: float | None, td: float | None) -> str:
    if third_condition == "ti_ratio":
        return f"Ti = {ti_ratio:g}·Td"
    if third_condition == "fixed_td":
        return f"Td fixed at {td:g} s"
    return f"Ti fixed at {ti:g} s"


@dataclass(frozen=True)
class _Found:
    """What the search found at one ω̄: every tangency, and the chosen acceptable one."""

    feasible: bool
    roots: np.ndarray  # radians
    chosen: int | None  # index into roots
    rejected: tuple[tuple[float, str], ...]  # (α rad, why) of the degenerate tangencies
    ev: _Eval | None  # evaluation at the roots


def _search(prob: _Problem, amax: float, step: float) -> _Found:
    """Every tangency at this problem, and the preferred non-degenerate one: the loop moving
    clockwise round −1 as ω grows (as a lag loop does), smallest α first; else the smallest α."""
    roots, feasible = prob.tangencies(amax, step)
    if roots.size == 0:
        return _Found(feasible, roots, None, (), None)
    ev = prob.evaluate(roots)
    rejected: list[tuple[float, str]] = []
    good: list[int] = []
    for k in range(roots.size):
        why = degenerate_reason(float(ev.kp[k]), float(ev.ti[k]), float(ev.td[k]), prob.w) if ev.ok[k] else "infeasible"
        if why is None:
            good.append(k)
        else:
            rejected.append((float(roots[k]), why))
    preferred = [k for k in good if ev.clockwise[k]]
    chosen = (preferred or good)[0] if (preferred or good) else None
    return _Found(feasible, roots, chosen, tuple(rejected), ev)


def _probe_direction(prob: _Problem, amax: float, step: float) -> tuple[int, float | None]:
    """Which way to move ω̄ for an acceptable design, from the first-order extrapolation
    P(ω̄ + δ) ≈ P + dP/dω·δ (nearest δ first; lower frequency on a tie: gentler motion)."""
    w = prob.w
    for f in PROBE_STEPS:
        hits = []
        for sign in (-1, +1):
            w2 = w * (1 + sign * f)
            if prob.period is not None and not w2 * prob.period < math.pi:
                continue
            P2 = prob.P + prob.dP * (w2 - w)
            if P2 == 0:
                continue
            p2 = _Problem(P2, prob.dP, w2, prob.cc, prob.R, prob.rule, prob.ratio, prob.ti_fix, prob.td_fix,
                          prob.period, prob.nf)
            if _search(p2, amax, step).chosen is not None:
                hits.append((sign, w2))
        if hits:
            return hits[0]
    return 0, None


def _phase_window(prob: _Problem) -> tuple[float, float]:
    """The phase range (radians) of C(jω̄)/Kp over every non-degenerate PID of this form."""
    w = prob.w
    p = np.logspace(math.log10(1e-5 / w), math.log10(1e5 / w), 801)
    if prob.rule == "ti_ratio":
        ti, td = prob.ratio * p, p
    elif prob.rule == "fixed_td":
        ti, td = p, np.full_like(p, float(prob.td_fix))  # type: ignore[arg-type]
    else:
        ti, td = np.full_like(p, float(prob.ti_fix)), p  # type: ignore[arg-type]
    keep = (w * ti >= MIN_OMEGA_TI) & (w * ti <= MAX_OMEGA_TI) & (w * td <= MAX_OMEGA_TD)
    if not keep.any():
        return 0.0, 0.0
    ti, td = ti[keep], td[keep]
    if prob.period is None:
        F, _ = ideal_pid_response(1.0, ti, td, w)
    else:
        F, _ = pid_response(1.0, ti, td, w, period=prob.period, n_filter=prob.nf)
    ph = np.angle(F)
    return float(ph.min()), float(ph.max())


def _phase_direction(prob: _Problem, amax: float) -> tuple[int, str]:
    """Direction from phase alone. Reading the plant's phase as a lag in [0°, 360°) (a
    causal plant at its test frequency), the PID must lead by ∠L + lag; where on the arc that
    is more (less) than any non-degenerate PID of this form gives, the plant lags too much
    (too little): move ω̄ the way its lag shrinks (grows). The lag's trend is
    d∠P/dω = Im(dP/P), assumed to grow with ω when flat."""
    lo, hi = _phase_window(prob)
    a = np.linspace(0.0, amax, 91)
    L = -prob.cc + prob.R * np.cos(a) - 1j * prob.R * np.sin(a)
    phase_L = -(-np.angle(L) % (2 * np.pi))  # ∠L in (−360°, 0°]: −180° … −144° for GM 2, PM 45°
    lag = -math.atan2(prob.P.imag, prob.P.real) % (2 * math.pi)
    lead = phase_L + lag  # the phase the PID must give
    more, less = lead > hi, lead < lo
    if not (more.any() or less.any()):
        return 0, ""
    slope = (prob.dP / prob.P).imag  # d∠P/dω, rad per rad/s
    flat = abs(slope) * prob.w <= 1e-3
    lags_more_when_higher = flat or slope < 0
    too_much = int(np.count_nonzero(more)) >= int(np.count_nonzero(less))
    direction = (-1 if lags_more_when_higher else 1) if too_much else (1 if lags_more_when_higher else -1)
    form = "discrete PID" if prob.period is not None else "PID"
    share = np.count_nonzero(more | less) / a.size
    if too_much:
        what = (f"the plant lags too much at ω̄ ({math.degrees(lag):.0f}°): on {share:.0%} of the arc the {form} "
                f"would need up to {math.degrees(lead.max()):.0f}° of phase lead, and a non-degenerate one gives "
                f"at most {math.degrees(hi):.0f}°")
    else:
        what = (f"the plant lags too little at ω̄ ({math.degrees(lag):.0f}°): on {share:.0%} of the arc the {form} "
                f"would need {math.degrees(lead.min()):.0f}° of phase, below the {math.degrees(lo):.0f}° it can give")
    trend = ("assuming its lag grows with ω" if flat else
             f"its lag {'grows' if slope < 0 else 'shrinks'} with ω (d∠P/dω = {math.degrees(slope):+.2g}°/(rad/s))")
    return direction, f"{what}; {trend}"


def kc_design(
    P: complex,
    dP: complex,
    omega: float,
    *,
    gm: float = 2.0,
    pm_deg: float = 45.0,
    third_condition: ThirdCondition = "ti_ratio",
    ti_ratio: float = 4.0,
    ti: float | None = None,
    td: float | None = None,
    period: float | None = None,
    n_filter: float = 10.0,
    alpha_max_deg: float = 90.0,
    grid_deg: float = 0.1,
) -> PIDDesign:
    """Design a PID with the KC auto-tuner from P(jω̄), dP/dω and the margins.

    `third_condition` fixes the PID's third parameter: "ti_ratio" (Ti = ti_ratio·Td,
    default 4, the classic rule that reproduces the paper's Kp and Td), "fixed_td" (Td
    given) or "fixed_ti" (Ti given). Raises KCDesignError (a DesignError) when no
    α ∈ [0°, alpha_max] gives an exact tangency with a non-degenerate PID; its
    `omega_direction` says which way to move ω̄.
    """
    return _solve_design(P, dP, omega, gm=gm, pm_deg=pm_deg, third_condition=third_condition, ti_ratio=ti_ratio,
                   ti=ti, td=td, period=period, n_filter=n_filter, alpha_max_deg=alpha_max_deg,
                   grid_deg=grid_deg, probe=True)


def _solve_design(P: complex, dP: complex, omega: float, *, gm: float, pm_deg: float, third_condition: str,
            ti_ratio: float, ti: float | None, td: float | None, period: float | None, n_filter: float,
            alpha_max_deg: float, grid_deg: float, probe: bool) -> PIDDesign:
    P, dP = complex(P), complex(dP)
    if not (omega > 0 and math.isfinite(omega)):
        raise KCDesignError(f"omega must be a positive frequency in rad/s (got {omega})")
    if P == 0 or not (math.isfinite(P.real) and math.isfinite(P.imag) and math.isfinite(dP.real) and math.isfinite(dP.imag)):
        raise KCDesignError(f"P must be a finite non-zero complex number (got {P}, dP {dP})")
    if third_condition not in THIRD_CONDITIONS:
        raise KCDesignError(f"third_condition must be one of {', '.join(THIRD_CONDITIONS)} (got {third_condition!r})")
    if third_condition == "ti_ratio" and not ti_ratio > 0:
        raise KCDesignError(f"ti_ratio must be > 0 (got {ti_ratio})")
    if third_condition == "fixed_td" and not (td is not None and td >= 0):
        raise KCDesignError("third_condition 'fixed_td' needs td ≥ 0 (seconds)")
    if third_condition == "fixed_ti" and not (ti is not None and ti > 0):
        raise KCDesignError("third_condition 'fixed_ti' needs ti > 0 (seconds)")
    if not (math.isfinite(n_filter) and n_filter >= 1):
        raise KCDesignError(f"n_filter (derivative filter N) must be ≥ 1 (got {n_filter}); typical values 5–20")
    if period is not None and not (0 < period and omega * period < math.pi):
        raise KCDesignError(f"period {period} s puts omega {omega} rad/s above the Nyquist frequency")
    if not (0 < alpha_max_deg <= 90 and 0 < grid_deg <= 1):
        raise KCDesignError(f"need 0 < alpha_max_deg ≤ 90 and 0 < grid_deg ≤ 1 (got {alpha_max_deg}, {grid_deg})")
    cc, R = forbidden_circle(gm, pm_deg)
    w = float(omega)
    prob = _Problem(P, dP, w, cc, R, third_condition, ti_ratio, ti, td, period, n_filter)
    amax, step = math.radians(alpha_max_deg), math.radians(grid_deg)
    found = _search(prob, amax, step)
    roots_deg = tuple(math.degrees(a) for a in found.roots)
    if found.chosen is None:
        raise _failure(prob, found, amax, step, alpha_max_deg, probe)
    k = found.chosen
    ev = found.ev
    assert ev is not None
    notes: list[str] = []
    if len(roots_deg) > 1:
        notes.append(f"{len(roots_deg)} tangency angles found: {', '.join(f'{a:.2f}°' for a in roots_deg)}; "
                     f"chose {roots_deg[k]:.2f}°"
                     + (" (clockwise)" if ev.clockwise[k] else " (none clockwise and acceptable)"))
    for a, why in found.rejected:
        notes.append(f"tangency at {math.degrees(a):.2f}° rejected: {why}")
    return PIDDesign(
        kp=float(ev.kp[k]), ti=float(ev.ti[k]), td=float(ev.td[k]), alpha_deg=roots_deg[k],
        L=complex(ev.L[k]), dL=complex(ev.dL[k]), C=complex(ev.C[k]),
        slope_mismatch_deg=math.degrees(float(ev.ang[k])), omega=w, gm=gm, pm_deg=pm_deg, Cc=cc, R=R,
        rule=_rule_text(third_condition, ti_ratio, ti, td), third_condition=third_condition, period=period,
        n_filter=n_filter if period is not None else None, roots=roots_deg, notes=tuple(notes),
    )


def _failure(prob: _Problem, found: _Found, amax: float, step: float, alpha_max_deg: float, probe: bool) -> KCDesignError:
    """The KCDesignError for a problem without an acceptable tangency: what is wrong, and
    which way to move ω̄ (and why)."""
    w, P = prob.w, prob.P
    phase = -(-math.degrees(math.atan2(P.imag, P.real)) % 360.0)  # ∠P as a lag, in (−360°, 0°]
    where = f"for α in [0°, {alpha_max_deg:g}°] at ω̄={w:g} rad/s (∠P = {phase:+.1f}°)"
    form = "discrete" if prob.period is not None else "ideal"
    if not found.feasible:
        kind = "infeasible"
        what = f"no feasible PID {where}: the loop cannot be placed on the forbidden circle with positive Kp, Ti, Td"
    elif found.roots.size == 0:
        kind = "no_tangency"
        grid = np.linspace(0.0, amax, max(int(math.ceil(amax / step)), 2) + 1)
        ev = prob.evaluate(grid)
        idx = np.nonzero(ev.ok)[0]
        best = idx[np.argmin(np.abs(ev.ang[idx]))]
        what = (f"no exact tangency ({form} PID) {where}: the loop's slope misses the circle's by at least "
                f"{math.degrees(abs(ev.ang[best])):.1f}° (at α = {math.degrees(grid[best]):.1f}°)")
    else:
        kind = "degenerate"
        what = (f"every tangency ({form} PID) {where} gives a degenerate PID: "
                + "; ".join(f"{math.degrees(a):.2f}°: {why}" for a, why in found.rejected))
    direction, w_new = _probe_direction(prob, amax, step) if probe else (0, None)
    if direction and w_new is not None:
        move = "higher" if direction > 0 else "lower"
        why = (f"try a {move} test frequency (omega): the first-order extrapolation P(ω) ≈ P + dP/dω·(ω − ω̄) "
               f"has an acceptable tangency at ω ≈ {w_new:.3g} rad/s ({(w_new / w - 1) * 100:+.0f} %)")
    else:
        direction, reason = _phase_direction(prob, amax)
        if direction:
            move = "higher" if direction > 0 else "lower"
            why = f"try a {move} test frequency (omega): {reason}"
            if probe:
                why += f" (the first-order extrapolation finds no tangency within ±{max(PROBE_STEPS):.0%} of ω̄)"
        else:
            why = ("no nearby frequency gives a tangency by first-order extrapolation (±"
                   f"{max(PROBE_STEPS):.0%} of ω̄)" if probe else "direction not probed")
    other = "a larger derivative filter N (n_filter), " if prob.period is not None else ""
    hint = f"{why}; or {other}a different third condition (e.g. fixed_td), or relaxed margins"
    return KCDesignError(f"{what}; {hint}", kind=kind, omega_direction=direction, suggested_omega=w_new,
                         roots_deg=tuple(math.degrees(a) for a in found.roots))


def design_uncertainty(
    P: complex, dP: complex, omega: float, se_P: float, se_dP: float, *, samples: int = 40, seed: int = 0,
    **options: Any,
) -> dict[str, Any]:
    """How much the PID moves with the identification's noise: KC designs (ideal PID, fast)
    from P and dP/dω perturbed by their standard errors (complex Gaussian, rms |δ| = se).

    Returns the relative standard deviations of Kp, Ti and Td and the share of perturbed
    points with no acceptable design (no tangency, or a degenerate one). A fixed seed keeps
    the answer deterministic (replay).
    """
    options = {k: v for k, v in options.items() if k not in ("period", "n_filter")}
    kw: dict[str, Any] = dict(gm=2.0, pm_deg=45.0, third_condition="ti_ratio", ti_ratio=4.0, ti=None, td=None,
                              period=None, n_filter=10.0, alpha_max_deg=90.0, grid_deg=0.1)
    unknown = set(options) - set(kw)
    if unknown:
        raise TypeError(f"design_uncertainty: unexpected options {sorted(unknown)}")
    kw.update(options)
    rng = np.random.default_rng(seed)
    z = (rng.standard_normal((samples, 2)) + 1j * rng.standard_normal((samples, 2))) / math.sqrt(2)
    got: list[tuple[float, float, float]] = []
    for zp, zd in z:
        try:
            d = _solve_design(P + se_P * zp, dP + se_dP * zd, omega, probe=False, **kw)
        except DesignError:
            continue
        got.append((d.kp, d.ti, d.td))
    if len(got) < 2:
        return {"samples": samples, "infeasible_fraction": 1 - len(got) / samples,
                "kp_rel_std": None, "ti_rel_std": None, "td_rel_std": None}
    arr = np.asarray(got)
    rel = np.std(arr, axis=0, ddof=1) / np.abs(np.mean(arr, axis=0))
    return {"samples": samples, "infeasible_fraction": 1 - len(got) / samples,
            "kp_rel_std": float(rel[0]), "ti_rel_std": float(rel[1]), "td_rel_std": float(rel[2])}
