"""Brent's scalar root finder and bounded minimiser, in plain Python floats.

The KC design refines a tangency found on its vectorised grid with these two (a root in a
sign-changing bracket; a dip of the tangency function that may only touch zero). They
follow R. P. Brent, *Algorithms for Minimization Without Derivatives* (1973), ch. 4 and 5,
in the variants scipy ships (`scipy.optimize.brentq`, `minimize_scalar(method="bounded")`),
operation for operation, so the design is the same to the last bit (a test holds them to
that) without importing scipy on the tune's path (≈0.4 s of CPU per process).
"""

from __future__ import annotations

import math
from typing import Callable

__all__ = ["brent_root", "brent_minimum"]

_GOLDEN = 0.5 * (3.0 - math.sqrt(5.0))
#: scipy's square root of the double epsilon, as it writes it (√2.2e-16)
_SQRT_EPS = math.sqrt(2.2e-16)


def brent_root(f: Callable[[float], float], a: float, b: float, *, xtol: float, rtol: float,
               maxiter: int = 100) -> float | None:
    """A root of f in [a, b], where f(a) and f(b) differ in sign: inverse quadratic (or
    secant) steps where they shrink the bracket fast enough, bisection otherwise; within
    xtol + rtol·|x|. None when f(a)·f(b) > 0 or it has not converged in `maxiter` steps.
    Exceptions raised by f propagate."""
    x_prev, x_cur = float(a), float(b)
    f_prev, f_cur = f(x_prev), f(x_cur)
    if f_prev * f_cur > 0:
        return None
    if f_prev == 0:
        return x_prev
    if f_cur == 0:
        return x_cur
    x_blk = f_blk = s_prev = s_cur = 0.0
    for _ in range(maxiter):
        if f_prev != 0 and f_cur != 0 and (math.copysign(1.0, f_prev) != math.copysign(1.0, f_cur)):
            # the bracket's far end is the previous point: restart the step history
            x_blk, f_blk = x_prev, f_prev
            s_prev = s_cur = x_cur - x_prev
        if abs(f_blk) < abs(f_cur):  # keep the best estimate in x_cur
            x_prev, x_cur, x_blk = x_cur, x_blk, x_cur
            f_prev, f_cur, f_blk = f_cur, f_blk, f_cur
        tol = (xtol + rtol * abs(x_cur)) / 2
        half = (x_blk - x_cur) / 2
        if f_cur == 0 or abs(half) < tol:
            return x_cur
        step = half
        if abs(s_prev) > tol and abs(f_cur) < abs(f_prev):
            if x_prev == x_blk:  # secant
                trial = -f_cur * (x_cur - x_prev) / (f_cur - f_prev)
            else:  # inverse quadratic through the three points
                d_prev = (f_prev - f_cur) / (x_prev - x_cur)
                d_blk = (f_blk - f_cur) / (x_blk - x_cur)
                trial = -f_cur * (f_blk * d_blk - f_prev * d_prev) / (d_blk * d_prev * (f_blk - f_prev))
            if 2 * abs(trial) < min(abs(s_prev), 3 * abs(half) - tol):
                s_prev, s_cur = s_cur, trial
            else:
                s_prev = s_cur = step
        else:
            s_prev = s_cur = step
        x_prev, f_prev = x_cur, f_cur
        x_cur += s_cur if abs(s_cur) > tol else (tol if half > 0 else -tol)
        f_cur = f(x_cur)
    return None


def brent_minimum(f: Callable[[float], float], lo: float, hi: float, *, xatol: float,
                  maxiter: int = 500) -> tuple[float, float]:
    """(x, f(x)) at a local minimum of f in [lo, hi]: parabolic steps through the three
    best points where they are acceptable, golden-section steps otherwise; to within
    `xatol` (absolute) plus √eps·|x|."""
    a, b = float(lo), float(hi)
    v = w = x = a + _GOLDEN * (b - a)  # the best point, the second best, the previous w
    fx = f(x)
    fv = fw = fx
    d = e = 0.0  # the last step and the one before it
    calls = 1
    mid = 0.5 * (a + b)
    tol1 = _SQRT_EPS * abs(x) + xatol / 3.0
    tol2 = 2.0 * tol1
    while abs(x - mid) > tol2 - 0.5 * (b - a):
        golden = True
        if abs(e) > tol1:  # try a parabola through x, w, v
            golden = False
            r = (x - w) * (fx - fv)
            q = (x - v) * (fx - fw)
            p = (x - v) * q - (x - w) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            r, e = e, d
            if abs(p) < abs(0.5 * q * r) and p > q * (a - x) and p < q * (b - x):
                d = (p + 0.0) / q
                u = x + d
                if (u - a) < tol2 or (b - u) < tol2:  # not too near an end
                    d = tol1 * (_sign(mid - x) + ((mid - x) == 0))
            else:
                golden = True
        if golden:
            e = (a - x) if x >= mid else (b - x)
            d = _GOLDEN * e
        u = x + (_sign(d) + (d == 0)) * max(abs(d), tol1)
        fu = f(u)
        calls += 1
        if fu <= fx:
            if u >= x:
                a = x
            else:
                b = x
            v, fv, w, fw, x, fx = w, fw, x, fx, u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, fv, w, fw = w, fw, u, fu
            elif fu <= fv or v == x or v == w:
                v, fv = u, fu
        mid = 0.5 * (a + b)
        tol1 = _SQRT_EPS * abs(x) + xatol / 3.0
        tol2 = 2.0 * tol1
        if calls >= maxiter:
            break
    return x, fx


def _sign(v: float) -> float:
    return 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)
