"""Step-response metrics: overshoot, rise and settling time, IAE and final error, read the
same way from a measured step, a predicted one and the sim's truth."""

from __future__ import annotations

import numpy as np

__all__ = ["step_metrics"]


#: Width of the moving average the overshoot is read from, s (noise, not the response's peak).
PEAK_SMOOTHING = 0.015


def step_metrics(t: np.ndarray, y: np.ndarray, step: float, noise: float) -> dict[str, float | None]:
    """Overshoot (%) and IAE (rad) of the response smoothed over 15 ms (a centred moving
    average: the raw record's maximum reads about three noise standard deviations high and
    its IAE adds the noise's own |σ|·T), rise time 10→90 % (s), settling time into a
    max(2 %, 3σ) band (s), and the final error, of a response y to a reference step at t[0]."""
    if y.size < 3 or step == 0:
        return {"overshoot_pct": None, "rise_time": None, "settling_time": None, "iae": None, "final_error": None}
    tt = t - t[0]
    ts = float(tt[1] - tt[0])
    yn = y / step
    smooth = _centred_mean(yn, max(int(round(PEAK_SMOOTHING / ts)) // 2, 0))
    peak = float(np.max(smooth))
    over = max(peak - 1.0, 0.0) * 100.0

    def cross(level: float) -> float | None:
        idx = np.flatnonzero(yn >= level)
        return float(tt[idx[0]]) if idx.size else None

    t10, t90 = cross(0.1), cross(0.9)
    rise = (t90 - t10) if (t10 is not None and t90 is not None) else None
    band = max(0.02, 3 * noise / abs(step))
    outside = np.flatnonzero(np.abs(yn - 1.0) > band)
    settle: float | None
    if outside.size == 0:
        settle = 0.0
    elif outside[-1] == yn.size - 1:
        settle = None  # never settled inside the window
    else:
        settle = float(tt[outside[-1] + 1])
    iae = float(np.sum(np.abs(1.0 - smooth)) * ts * abs(step))
    tail = max(int(0.2 * y.size), 1)
    final = float(step - np.mean(y[-tail:]))
    return {"overshoot_pct": over, "rise_time": rise, "settling_time": settle, "iae": iae,
            "final_error": final, "band_pct": band * 100.0}




def _centred_mean(x: np.ndarray, half: int) -> np.ndarray:
    """Moving average over x[k−half … k+half], the window shortened at the ends."""
    if half <= 0 or x.size < 2 * half + 1:
        return x.astype(float)
    c = np.concatenate([[0.0], np.cumsum(x, dtype=float)])
    k = np.arange(x.size)
    lo, hi = np.maximum(k - half, 0), np.minimum(k + half + 1, x.size)
    out: np.ndarray = (c[hi] - c[lo]) / (hi - lo)
    return out
