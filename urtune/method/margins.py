"""Stability margins of a loop from its frequency response on a grid: gain margin,
phase margin and peak sensitivity Ms (used for the sim's "true" margins)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Margins", "loop_margins"]


@dataclass(frozen=True)
class Margins:
    """GM (×, inf when the phase never crosses −180°), PM (degrees, inf when |L| never
    crosses 1), Ms = max |1/(1+L)|, and the frequencies where they occur."""

    gm: float
    pm_deg: float
    ms: float
    w_gm: float | None
    w_pm: float | None
    w_ms: float
    #: certified from a measured picture (urtune/method/certify.py): the band the crossings were
    #: searched over (rad/s), the largest loop gain the survey cannot exclude above it and where
    band: tuple[float, float] | None = None
    unmeasured_gain: float | None = None
    w_unmeasured: float | None = None

    def to_dict(self) -> dict[str, float | None | list[float]]:
        def f(x: float | None) -> float | None:
            return None if x is None or not math.isfinite(x) else float(x)
        out: dict[str, float | None | list[float]] = {
            "gm": f(self.gm), "pm_deg": f(self.pm_deg), "ms": f(self.ms),
            "w_gm": f(self.w_gm), "w_pm": f(self.w_pm), "w_ms": f(self.w_ms)}
        if self.band is not None:
            out.update(band=[float(self.band[0]), float(self.band[1])], unmeasured_gain=f(self.unmeasured_gain),
                       w_unmeasured=f(self.w_unmeasured))
        return out


def loop_margins(omega: np.ndarray, L: np.ndarray) -> Margins:
    """Margins of L(jω) sampled on an increasing grid (linear interpolation between points)."""
    w = np.asarray(omega, dtype=float)
    L = np.asarray(L, dtype=complex)
    S = 1 / (1 + L)
    k = int(np.argmax(np.abs(S)))
    ms, w_ms = float(np.abs(S[k])), float(w[k])
    # phase crossings of −180°: Im L changes sign while Re L < 0
    gm, w_gm = math.inf, None
    im = L.imag
    for i in np.flatnonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0):
        f = im[i] / (im[i] - im[i + 1])
        re = L.real[i] + f * (L.real[i + 1] - L.real[i])
        if re < 0 and 1 / -re < gm:
            gm, w_gm = 1 / -re, float(w[i] + f * (w[i + 1] - w[i]))
    # gain crossings |L| = 1
    pm, w_pm = math.inf, None
    mag = np.abs(L) - 1
    for i in np.flatnonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0):
        f = mag[i] / (mag[i] - mag[i + 1])
        Li = L[i] + f * (L[i + 1] - L[i])
        margin = 180.0 + math.degrees(math.atan2(Li.imag, Li.real))
        margin = (margin + 180.0) % 360.0 - 180.0
        if abs(margin) < abs(pm):
            pm, w_pm = margin, float(w[i] + f * (w[i + 1] - w[i]))
    return Margins(gm, pm, ms, w_gm, w_pm, w_ms)
