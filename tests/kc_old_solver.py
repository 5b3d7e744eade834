"""FROZEN COPY of urtune/kc.py before issue #9 (commit f1b54e0), kept only as a regression
reference for tests/method/test_kc_roots.py: where it found a true tangency the new solver must agree.

The KC auto-tuner (paper §3.4): a PID from one frequency point P(jω̄) and its slope.

The forbidden region is the circle centred at −Cc with radius R through −1/GM and
through −cos(PM) − j·sin(PM). For α ∈ [0°, 90°] the loop is placed on the circle,
L = −Cc + R·cos α − j·R·sin α, which fixes C(jω̄) = L/P; a third condition (the paper
leaves it unstated; default Ti = 4·Td) closes the PID. α is chosen where the loop's
Nyquist slope dL/dω = P·dC/dω + C·dP/dω is tangent to the circle (eq. 40, solved as a
root of the angle between dL/dω and the circle's tangent, refined continuously rather
than on the paper's 1° grid).

With `period` given, the PID is designed with the frequency response of the discrete
controller as it will run (`urtune.method.pid.pid_response`, derivative filter N).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from scipy.optimize import brentq

from urtune.errors import DesignError
from urtune.method.pid import ideal_pid_response, pid_response

__all__ = ["PIDDesign", "kc_design", "forbidden_circle", "THIRD_CONDITIONS"]

ThirdCondition = Literal["ti_ratio", "fixed_td", "fixed_ti"]
THIRD_CONDITIONS: tuple[str, ...] = ("ti_ratio", "fixed_td", "fixed_ti")


def forbidden_circle(gm: float, pm_deg: float) -> tuple[float, float]:
    """Centre distance Cc and radius R of the circle through −1/GM and −e^{j·PM}."""
    if not (gm > 1 and math.isfinite(gm)):
        raise DesignError(f"gm must be > 1 (got {gm}); typical values 1.7–3")
    if not (0 < pm_deg < 90):
        raise DesignError(f"pm must be between 0 and 90 degrees (got {pm_deg}); typical values 30–60")
    pm = math.radians(pm_deg)
    denom = 2 * (math.cos(pm) - 1 / gm)
    if abs(denom) < 1e-12:
        raise DesignError(f"gm={gm} and pm={pm_deg}° put −1/GM on the unit circle at the PM point: no circle")
    cc = (1 - 1 / gm**2) / denom
    r = cc - 1 / gm
    if not (cc > 0 and r > 0):
        raise DesignError(
            f"gm={gm}, pm={pm_deg}°: cos(PM) must exceed 1/GM for a forbidden circle around −1 "
            f"(cos PM = {math.cos(pm):.3f}, 1/GM = {1 / gm:.3f}); raise gm or lower pm"
        )
    return cc, r


@dataclass(frozen=True)
class PIDDesign:
    """A KC design: the PID (ISA form) and where it puts the loop at ω̄."""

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

    @property
    def ki(self) -> float:
        """Integral gain of the parallel form Kp + Ki/s + Kd·s."""
        return self.kp / self.ti

    @property
    def kd(self) -> float:
        """Derivative gain of the parallel form."""
        return self.kp * self.td

    def to_dict(self) -> dict[str, Any]:
        return {
            "kp": self.kp, "ti": self.ti, "td": self.td, "ki": self.ki, "kd": self.kd,
            "alpha_deg": self.alpha_deg,
            "L": {"re": self.L.real, "im": self.L.imag},
            "dL": {"re": self.dL.real, "im": self.dL.imag},
            "C": {"re": self.C.real, "im": self.C.imag},
            "slope_mismatch_deg": self.slope_mismatch_deg,
            "slope_mismatch": math.radians(self.slope_mismatch_deg),
            "omega": self.omega, "gm": self.gm, "pm_deg": self.pm_deg, "Cc": self.Cc, "R": self.R,
            "rule": self.rule, "third_condition": self.third_condition,
            "period": self.period, "n_filter": self.n_filter,
            "roots_deg": list(self.roots), "notes": list(self.notes),
        }


class _Infeasible(Exception):
    pass


def _solve_continuous(c: complex, w: float, rule: str, ratio: float, ti_fix: float | None, td_fix: float | None) -> tuple[float, float, float]:
    kp = c.real
    if kp <= 0:
        raise _Infeasible("Kp ≤ 0")
    x = c.imag / kp  # = ωTd − 1/(ωTi)
    if rule == "ti_ratio":
        td = (x + math.sqrt(x * x + 4.0 / ratio)) / (2 * w)
        ti = ratio * td
    elif rule == "fixed_td":
        assert td_fix is not None
        td = td_fix
        s = w * td - x
        if s <= 0:
            raise _Infeasible("Ti ≤ 0")
        ti = 1 / (w * s)
    else:
        assert ti_fix is not None
        ti = ti_fix
        td = (x + 1 / (w * ti)) / w
        if td < 0:
            raise _Infeasible("Td < 0")
    return kp, ti, td


def _solve(c: complex, w: float, rule: str, ratio: float, ti_fix: float | None, td_fix: float | None,
           period: float | None, nf: float) -> tuple[float, float, float]:
    """Kp, Ti, Td with C(jω̄) = c under the third condition; with `period`, for the
    discrete PID: C = Kp·F(p) with one free time constant p, so arg F(p) = arg c is a 1-D
    root (bracketed on a log grid, the root nearest the continuous solution wins)."""
    kp_c, ti_c, td_c = _solve_continuous(c, w, rule, ratio, ti_fix, td_fix)
    if period is None:
        return kp_c, ti_c, td_c

    def split(p: float) -> tuple[float, float]:  # (ti, td) for free parameter p
        if rule == "ti_ratio":
            return ratio * p, p
        if rule == "fixed_td":
            return p, float(td_fix)  # type: ignore[arg-type]
        return float(ti_fix), p  # type: ignore[arg-type]

    def F(p: float) -> complex:
        i, d = split(p)
        return complex(pid_response(1.0, i, d, w, period=period, n_filter=nf)[0])

    def g(p: float) -> float:
        r = c / F(p)
        return math.atan2(r.imag, r.real)

    p_c = ti_c if rule == "fixed_td" else td_c
    lo = 1e-6 if rule != "fixed_td" else 1e-5
    grid = np.logspace(math.log10(lo), 2, 240)
    vals = [g(float(p)) for p in grid]
    roots = []
    for k in range(len(grid) - 1):
        v0, v1 = vals[k], vals[k + 1]
        if v0 == 0.0:
            roots.append(float(grid[k]))
        elif v0 * v1 < 0 and abs(v0 - v1) < math.pi:
            roots.append(brentq(g, grid[k], grid[k + 1], xtol=1e-15, rtol=1e-13))
    good = []
    for p in roots:
        kp = (c / F(p)).real
        i, d = split(p)
        if kp > 0 and i > 0 and d >= 0:
            good.append((abs(math.log(p / p_c)) if p_c > 0 else 0.0, kp, i, d))
    if not good:
        raise _Infeasible("no discrete PID matches")
    _, kp, i, d = min(good)
    return kp, i, d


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
    grid_deg: float = 0.5,
) -> PIDDesign:
    """Design a PID with the KC auto-tuner from P(jω̄), dP/dω and the margins.

    `third_condition` fixes the PID's third parameter: "ti_ratio" (Ti = ti_ratio·Td,
    default 4, the classic rule that reproduces the paper's Kp and Td), "fixed_td" (Td
    given) or "fixed_ti" (Ti given). Raises DesignError when no α ∈ [0°, alpha_max]
    gives a positive PID, saying what to try.
    """
    P, dP = complex(P), complex(dP)
    if not (omega > 0 and math.isfinite(omega)):
        raise DesignError(f"omega must be a positive frequency in rad/s (got {omega})")
    if P == 0 or not (math.isfinite(P.real) and math.isfinite(P.imag) and math.isfinite(dP.real) and math.isfinite(dP.imag)):
        raise DesignError(f"P must be a finite non-zero complex number (got {P}, dP {dP})")
    if third_condition not in THIRD_CONDITIONS:
        raise DesignError(f"third_condition must be one of {', '.join(THIRD_CONDITIONS)} (got {third_condition!r})")
    if third_condition == "ti_ratio" and not ti_ratio > 0:
        raise DesignError(f"ti_ratio must be > 0 (got {ti_ratio})")
    if third_condition == "fixed_td" and not (td is not None and td >= 0):
        raise DesignError("third_condition 'fixed_td' needs td ≥ 0 (seconds)")
    if third_condition == "fixed_ti" and not (ti is not None and ti > 0):
        raise DesignError("third_condition 'fixed_ti' needs ti > 0 (seconds)")
    if not (math.isfinite(n_filter) and n_filter >= 1):
        raise DesignError(f"n_filter (derivative filter N) must be ≥ 1 (got {n_filter}); typical values 5–20")
    if period is not None and not (0 < period and omega * period < math.pi):
        raise DesignError(f"period {period} s puts omega {omega} rad/s above the Nyquist frequency")
    cc, R = forbidden_circle(gm, pm_deg)
    w = float(omega)

    def evaluate(alpha: float) -> tuple[float, float, float, complex, complex, complex, float]:
        L = -cc + R * math.cos(alpha) - 1j * R * math.sin(alpha)
        c = L / P
        kp, i, d = _solve(c, w, third_condition, ti_ratio, ti, td, period, n_filter)
        if period is None:
            C, dC = ideal_pid_response(kp, i, d, w)
        else:
            C, dC = pid_response(kp, i, d, w, period=period, n_filter=n_filter)
        dL = P * complex(dC) + complex(C) * dP
        tangent = -R * math.sin(alpha) - 1j * R * math.cos(alpha)  # dL/dα along the circle
        # signed angle between dL/dω and the tangent *line*, folded into (−90°, 90°]
        ang = math.atan2((dL * tangent.conjugate()).imag, (dL * tangent.conjugate()).real)
        if ang > math.pi / 2:
            ang -= math.pi
        elif ang <= -math.pi / 2:
            ang += math.pi
        return kp, i, d, L, dL, complex(C), ang

    amax = math.radians(alpha_max_deg)
    grid = np.linspace(0.0, amax, int(round(alpha_max_deg / grid_deg)) + 1)
    values: list[float | None] = []
    for a in grid:
        try:
            values.append(evaluate(float(a))[6])
        except _Infeasible:
            values.append(None)
    feasible = [v is not None for v in values]
    if not any(feasible):
        raw = math.degrees(math.atan2(P.imag, P.real))  # in (−180°, 180°]
        if -90.0 < raw < 90.0:
            move = (f"the plant's phase at ω̄ is {raw:+.0f}°, too little lag for a PID to reach the circle: "
                    "try a higher test frequency (omega)")
        else:
            lag = -raw if raw < 0 else 360.0 - raw
            move = f"the plant lags {lag:.0f}° at ω̄: try a lower test frequency (omega)"
        hint = (
            f"the loop cannot be placed on the forbidden circle with positive Kp, Ti, Td; {move}, "
            "a different third condition (e.g. fixed_td), or relaxed margins"
        )
        raise DesignError(f"no feasible PID for α in [0°, {alpha_max_deg:g}°] at ω̄={w:g} rad/s: {hint}")
    roots: list[float] = []
    ok = [k for k, v in enumerate(values) if v is not None]
    for k0, k1 in zip(ok, ok[1:]):
        if k1 - k0 > 2:
            continue  # an infeasible stretch in between: no continuous branch to follow
        v0, v1 = values[k0], values[k1]
        assert v0 is not None and v1 is not None
        if v0 == 0.0:
            roots.append(float(grid[k0]))
        elif v0 * v1 < 0 and abs(v0 - v1) < math.pi / 2:  # a real zero, not a ±90° fold
            try:
                roots.append(brentq(lambda a: evaluate(a)[6], grid[k0], grid[k1], xtol=1e-12))
            except (_Infeasible, ValueError):
                continue
    notes: list[str] = []
    if roots:
        # prefer the tangency where the loop moves along the circle as ω increases
        # towards decreasing α (clockwise round −1, as a lag loop does): dL·t < 0
        def moving_right(a: float) -> bool:
            _, _, _, _, dL, _, _ = evaluate(a)
            t = -math.sin(a) - 1j * math.cos(a)
            return (dL * t.conjugate()).real < 0

        preferred = [a for a in roots if moving_right(a)]
        alpha = (preferred or roots)[0]
        if len(roots) > 1:
            notes.append(f"{len(roots)} tangency angles found: {', '.join(f'{math.degrees(a):.2f}°' for a in roots)}")
    else:
        idx = [k for k, v in enumerate(values) if v is not None]
        best = min(idx, key=lambda k: abs(values[k]))  # type: ignore[arg-type]
        alpha = float(grid[best])
        notes.append("no exact tangency: α minimises the slope mismatch on the grid (paper eq. 40)")
    kp, i, d, L, dL, C, ang = evaluate(alpha)
    if third_condition == "ti_ratio":
        rule = f"Ti = {ti_ratio:g}·Td"
    elif third_condition == "fixed_td":
        rule = f"Td fixed at {td:g} s"
    else:
        rule = f"Ti fixed at {ti:g} s"
    return PIDDesign(
        kp=kp, ti=i, td=d, alpha_deg=math.degrees(alpha), L=L, dL=dL, C=C,
        slope_mismatch_deg=math.degrees(ang), omega=w, gm=gm, pm_deg=pm_deg, Cc=cc, R=R, rule=rule,
        third_condition=third_condition, period=period, n_filter=n_filter if period is not None else None,
        roots=tuple(math.degrees(a) for a in roots), notes=tuple(notes),
    )


def design_uncertainty(
    P: complex, dP: complex, omega: float, se_P: float, se_dP: float, *, samples: int = 40, seed: int = 0,
    **options: Any,
) -> dict[str, Any]:
    """How much the PID moves with the identification's noise: KC designs (ideal PID, fast)
    from P and dP/dω perturbed by their standard errors (complex Gaussian, rms |δ| = se).

    Returns the relative standard deviations of Kp, Ti and Td and the share of perturbed
    points with no feasible design. A fixed seed keeps the answer deterministic (replay).
    """
    options = {k: v for k, v in options.items() if k not in ("period", "n_filter")}
    rng = np.random.default_rng(seed)
    z = (rng.standard_normal((samples, 2)) + 1j * rng.standard_normal((samples, 2))) / math.sqrt(2)
    got: list[tuple[float, float, float]] = []
    for zp, zd in z:
        try:
            d = kc_design(P + se_P * zp, dP + se_dP * zd, omega, **options)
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
