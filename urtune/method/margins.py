"""Stability margins of a loop from its frequency response on a grid: gain margin,
phase margin and peak sensitivity Ms (used for the sim's "true" margins).

A margin that is not a number is never left bare: `no_crossing` says where no crossing was
found (a fact about the frequencies searched: "no phase crossover in 12.6–119 rad/s"), and
`unknown` why a margin is not known at all (NaN, a crossover outside the band). JSON has no
infinity, so both ride beside the null they explain; the verdict never passes an unknown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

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
    #: the frequencies the crossings were searched over (rad/s), and the statements of the
    #: crossings not found there / the margins not known, by name ('gm', 'pm_deg', 'ms')
    searched: tuple[float, float] | None = None
    no_crossing: Mapping[str, str] = field(default_factory=dict)
    unknown: Mapping[str, str] = field(default_factory=dict)

    def statements(self) -> tuple[dict[str, str], dict[str, str]]:
        """(no_crossing, unknown) as the JSON carries them: a NaN margin is unknown (with the
        producer's reason, or that the band cannot certify it), and a finite one only keeps a
        no-crossing statement that explains it (a certified GM read from the bound above the band)."""
        none = dict(self.no_crossing)
        unknown = dict(self.unknown)
        lo, hi = self.searched or (math.nan, math.nan)
        for name in ("gm", "pm_deg", "ms"):
            x = getattr(self, name)
            if math.isnan(x) and name not in unknown:
                unknown[name] = (f"not certified over the band searched, {lo:.3g}–{hi:.3g} rad/s: the loop gain is not "
                                 "below 1 at its top or not above 1 at its bottom, so the crossover may lie outside it"
                                 if name == "pm_deg" else "not a number on the picture")
            if name in unknown:
                none.pop(name, None)
        return none, unknown

    def to_dict(self) -> dict[str, object]:
        def f(x: float | None) -> float | None:
            return None if x is None or not math.isfinite(x) else float(x)
        out: dict[str, object] = {
            "gm": f(self.gm), "pm_deg": f(self.pm_deg), "ms": f(self.ms),
            "w_gm": f(self.w_gm), "w_pm": f(self.w_pm), "w_ms": f(self.w_ms)}
        if self.band is not None:
            out.update(band=[float(self.band[0]), float(self.band[1])], unmeasured_gain=f(self.unmeasured_gain),
                       w_unmeasured=f(self.w_unmeasured))
        none, unknown = self.statements()
        if none:
            out["no_crossing"] = none
        if unknown:
            out["unknown"] = unknown
        return out


def _w(x: float) -> str:
    """A frequency in a statement: 3 significant digits, whole numbers above 1000."""
    return f"{x:.0f}" if x >= 1000 else f"{x:.3g}"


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
    lo, hi = float(w[0]), float(w[-1])
    none: dict[str, str] = {}
    unknown: dict[str, str] = {}
    if not np.all(np.isfinite(L)):
        unknown.update(gm="the loop's response is not finite on the grid", pm_deg="the loop's response is not finite on "
                       "the grid", ms="the loop's response is not finite on the grid")
        gm = pm = ms = math.nan
    else:
        if math.isinf(gm):
            none["gm"] = f"no phase crossover in {_w(lo)}–{_w(hi)} rad/s"
        if math.isinf(pm):
            none["pm_deg"] = (f"no gain crossover (|L| = 1) in {_w(lo)}–{_w(hi)} rad/s: |L| = {abs(L[0]):.2g} at "
                              f"{_w(lo)} rad/s, {abs(L[-1]):.2g} at {_w(hi)} rad/s")
    return Margins(gm, pm, ms, w_gm, w_pm, w_ms, searched=(lo, hi), no_crossing=none, unknown=unknown)
