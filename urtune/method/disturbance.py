"""Late commands as a known input, so a fit can take their effect out of a record.

A real-time robot whose client pauses keeps running the last command that arrived (each
state's `command_lag` says how many commands behind it ran). Over such a span the loop was
driven by d[n] = u[n − lag] − u[n] on top of the recorded command, and the record carries the
loop's response to d. That response is T·d — with the test controller the loop is linear, and
T (what turns a command deviation into a measured deviation, through the plant and the loop)
is smooth — so it is modelled with a few discrete Laguerre filters of d (Heuberger et al.'s
orthonormal basis): the fits add these as columns beside their sines and drop nothing.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

__all__ = ["command_deviation", "laguerre_columns", "fitted_columns", "POLES", "ORDER"]

#: candidate poles of the basis, rad/s (the test loop's dominant dynamics lie among them)
POLES = (8.0, 16.0, 32.0, 64.0)
#: Laguerre filters per pole: enough for a resonant 4th-order loop response at the right pole
ORDER = 8


def command_deviation(u: Sequence[float], lag: Sequence[int]) -> np.ndarray:
    """d[n] = u[n − lag[n]] − u[n]: how far the command the robot ran after cycle n was from
    the one recorded (0 on time). A lag reaching before the record uses its first command."""
    uu = np.asarray(u, dtype=float)
    if len(lag) == 0 or uu.size == 0:
        return np.zeros(uu.size)
    lg = np.zeros(uu.size, dtype=int)
    m = min(len(lag), uu.size)
    lg[:m] = np.asarray(lag[:m], dtype=int)
    idx = np.maximum(np.arange(uu.size) - lg, 0)
    out: np.ndarray = uu[idx] - uu
    return out


def laguerre_columns(d: np.ndarray, period: float, pole: float, order: int = ORDER) -> np.ndarray:
    """(N, order): d through the first `order` discrete Laguerre filters with the pole at
    `pole` rad/s, each from rest. The direct term is left out: a command reaches the
    measurement one cycle later at the earliest."""
    a = math.exp(-pole * period)
    x = _first_order(np.asarray(d, dtype=float).tolist(), 0.0, math.sqrt(1 - a * a), -a)
    cols = [x]
    for _ in range(order - 1):
        x = _first_order(x, -a, 1.0, -a)  # the all-pass (z⁻¹ − a)/(1 − a·z⁻¹)
        cols.append(x)
    return np.column_stack(cols)


def _first_order(x: list[float], b0: float, b1: float, a1: float) -> list[float]:
    """x through (b0 + b1·z⁻¹)/(1 + a1·z⁻¹) from rest, in transposed direct form II — the
    operations and their order of scipy's `lfilter`, so the two agree to the last bit, in
    plain floats (≈0.1 s for the whole basis of a long record: far less than importing
    scipy.signal, ≈0.9 s, in the design's child while the arm moves). The leading samples
    where x is 0 give 0 and are skipped."""
    out = [0.0] * len(x)
    start = next((i for i, v in enumerate(x) if v != 0.0), len(x))
    z = 0.0
    for n in range(start, len(x)):
        xn = x[n]
        y = z + b0 * xn
        z = xn * b1 - y * a1
        out[n] = y
    return out


def fitted_columns(d: np.ndarray, period: float, design: np.ndarray, target: np.ndarray,
                   rows: slice | np.ndarray) -> tuple[np.ndarray, float] | None:
    """The basis (columns over the whole record, pole in rad/s) that, added to a fit's
    `design` on its `target`, leaves the smallest residual, over the candidate poles; `rows`
    picks the fit's samples out of the record. None when nothing was late (d all zero)."""
    if not np.any(d):
        return None
    best: tuple[np.ndarray, float] | None = None
    best_r = math.inf
    for pole in POLES:
        if pole * period >= math.pi / 2:  # beyond what the sample rate can show
            continue
        cols = laguerre_columns(d, period, pole)
        X = np.column_stack([design, cols[rows]])
        coef, *_ = np.linalg.lstsq(X, target, rcond=None)
        r = target - X @ coef
        if float(np.dot(r, r)) < best_r:
            best, best_r = (cols, pole), float(np.dot(r, r))
    return best
