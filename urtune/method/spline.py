"""The survey picture's interpolating cubic spline, in numpy alone.

`CubicSpline(x, y, start, end)` is the C² cubic through the points with a boundary condition
at each end: "not-a-knot" (the third derivative continuous at the second and the
next-to-last point) or `(1, slope)` (the first derivative given). The node slopes solve the
usual tridiagonal system by Gaussian elimination with partial pivoting, and each piece is
evaluated as a power series in (x − x_i), in the same operations and order as scipy's
`CubicSpline` (LAPACK's `dgtsv`, `PPoly`), so the two agree to the last bit (a test holds
them to that): the tune's path needs no scipy import (≈0.5 s of CPU per process).
"""

from __future__ import annotations

from typing import Union

import numpy as np

__all__ = ["CubicSpline", "Boundary"]

#: "not-a-knot", or (1, slope): the first derivative at that end.
Boundary = Union[str, tuple[int, float]]


class CubicSpline:
    """Cubic spline through (x_i, y_i), x strictly increasing (at least 3 points); call it
    with points inside [x_0, x_n] and the derivative order (0 or 1)."""

    def __init__(self, x: np.ndarray, y: np.ndarray, start: Boundary = "not-a-knot",
                 end: Boundary = "not-a-knot") -> None:
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if x.ndim != 1 or x.shape != y.shape or x.size < 3:
            raise ValueError("spline: x and y must be 1-D of one length, at least 3 points")
        h = np.diff(x)
        if not np.all(h > 0):
            raise ValueError("spline: x must be strictly increasing")
        secant = np.diff(y) / h
        slopes = _node_slopes(x, h, secant, start, end)
        t = (slopes[:-1] + slopes[1:] - 2 * secant) / h
        # the piece on [x_i, x_i+1]: c0·s³ + c1·s² + c2·s + c3 with s = x − x_i
        self._c = (t / h, (secant - slopes[:-1]) / h - t, slopes[:-1], y[:-1])
        self.x = x

    def __call__(self, points: np.ndarray | float, nu: int = 0) -> np.ndarray:
        """The spline (nu = 0) or its first derivative (nu = 1) at `points`."""
        p = np.asarray(points, dtype=float)
        x = self.x
        i = np.clip(np.searchsorted(x, p, side="right") - 1, 0, x.size - 2)
        s = p - x[i]
        c0, c1, c2, c3 = (c[i] for c in self._c)
        if nu == 0:
            out: np.ndarray = c3 + c2 * s + c1 * (s * s) + c0 * (s * s * s)
        elif nu == 1:
            out = c2 + c1 * s * 2.0 + c0 * (s * s) * 3.0
        else:
            raise ValueError(f"spline: derivative order {nu} not supported (0 or 1)")
        return out


def _node_slopes(x: np.ndarray, h: np.ndarray, secant: np.ndarray, start: Boundary, end: Boundary) -> np.ndarray:
    """The first derivative at every node: continuity of the second derivative inside, the
    boundary conditions at the ends (sub-, main and super-diagonal, right-hand side)."""
    n = x.size
    if n == 3 and start == end == "not-a-knot":
        # both conditions are the same one: the parabola through the three points
        A = np.array([[1.0, 1.0, 0.0], [h[1], 2 * (h[0] + h[1]), h[0]], [0.0, 1.0, 1.0]])
        b = np.array([2 * secant[0], 3 * (h[0] * secant[1] + h[1] * secant[0]), 2 * secant[1]])
        out: np.ndarray = np.linalg.solve(A, b)
        return out
    diag = np.empty(n)
    upper = np.empty(n - 1)
    lower = np.empty(n - 1)
    rhs = np.empty(n)
    diag[1:-1] = 2 * (h[:-1] + h[1:])
    upper[1:] = h[:-1]
    lower[:-1] = h[1:]
    rhs[1:-1] = 3 * (h[1:] * secant[:-1] + h[:-1] * secant[1:])
    if start == "not-a-knot":
        d = x[2] - x[0]
        diag[0], upper[0] = h[1], d
        rhs[0] = ((h[0] + 2 * d) * h[1] * secant[0] + h[0] ** 2 * secant[1]) / d
    elif isinstance(start, tuple) and start[0] == 1:
        diag[0], upper[0], rhs[0] = 1.0, 0.0, start[1]
    else:
        raise ValueError(f"spline: unsupported start condition {start!r}")
    if end == "not-a-knot":
        d = x[-1] - x[-3]
        diag[-1], lower[-1] = h[-2], d
        rhs[-1] = (h[-1] ** 2 * secant[-2] + (2 * d + h[-1]) * h[-2] * secant[-1]) / d
    elif isinstance(end, tuple) and end[0] == 1:
        diag[-1], lower[-1], rhs[-1] = 1.0, 0.0, end[1]
    else:
        raise ValueError(f"spline: unsupported end condition {end!r}")
    return _tridiagonal_solve(lower.tolist(), diag.tolist(), upper.tolist(), rhs.tolist())


def _tridiagonal_solve(lo: list[float], d: list[float], up: list[float], b: list[float]) -> np.ndarray:
    """Solve the tridiagonal system (sub-diagonal `lo`, diagonal `d`, super-diagonal `up`) by
    elimination with row interchanges where the sub-diagonal entry is the larger, one row
    at a time (a second super-diagonal `up2` fills in at an interchange), then back
    substitution; scalar floats, so every operation rounds as LAPACK's `dgtsv` rounds."""
    n = len(d)
    up2 = [0.0] * n
    for i in range(n - 1):
        if abs(d[i]) >= abs(lo[i]):
            if d[i] == 0.0:
                raise np.linalg.LinAlgError("spline: singular system")
            f = lo[i] / d[i]
            d[i + 1] = d[i + 1] - f * up[i]
            b[i + 1] = b[i + 1] - f * b[i]
        else:  # swap rows i and i+1
            f = d[i] / lo[i]
            d[i] = lo[i]
            below = d[i + 1]
            d[i + 1] = up[i] - f * below
            if i < n - 2:
                up2[i] = up[i + 1]
                up[i + 1] = -f * up2[i]
            up[i] = below
            bi = b[i]
            b[i] = b[i + 1]
            b[i + 1] = bi - f * b[i + 1]
    if d[n - 1] == 0.0:
        raise np.linalg.LinAlgError("spline: singular system")
    b[n - 1] = b[n - 1] / d[n - 1]
    b[n - 2] = (b[n - 2] - up[n - 2] * b[n - 1]) / d[n - 2]
    for i in range(n - 3, -1, -1):
        b[i] = (b[i] - up[i] * b[i + 1] - up2[i] * b[i + 2]) / d[i]
    return np.array(b)
