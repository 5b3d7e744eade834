"""Margins certified over what was measured: the loop L = P·C with P the survey's picture
inside the band its interpolation covers, and above it a bound on |L| from the survey's high
tones and a stated assumption — never an extrapolation taken as a measurement.

Inside the band [0, ω_p] (ω_p: the picture's top tone) GM, PM and Ms come from the
interpolated picture. Above ω_p, up to the Nyquist frequency, the phase is not known well
enough to find a crossover, so the loop is certified by its gain, |L(ω)| ≤ |C(ω)|·B(ω):

* at ω_p the picture's own |P| (the band's margins read it so: no jump at the band's edge);
* at each survey tone above ω_p, b_i = |P_i| + 2.5·se_i (what the tone can exclude), but not
  above the envelope E_i = RESONANCE_PEAK·min_j b_j·(ω_j/ω_i) over the tones below it — the
  stated assumption: the joint's |P| falls at least as 1/ω beyond a measured point and a
  resonance the survey cannot see (below a tone's noise) lifts it at most RESONANCE_PEAK —
  unless the tone itself shows more (|P_i| − 2.5·se_i > E_i: a resonance the assumption does
  not cover), where b_i is the tone's bound whatever the envelope;
* between two tones B is log-linear between their b (a resonance narrower than the tones'
  spacing, ×1.25, is not excluded); above the top tone B = the envelope.

The certified GM is the smaller of the band's and 1/max|L|, so GM = ∞ only when neither the
band nor the bound shows a limit; Ms likewise takes 1/(1 − max|L|).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from urtune.calibration import ENVELOPE_ROLL_OFF, RESONANCE_PEAK, TONE_BOUND_SIGMAS
from urtune.method.margins import Margins, loop_margins
from urtune.method.pid import pid_response
from urtune.method.survey import FrequencyPicture

__all__ = ["certified_margins", "certified_loop", "unmeasured_bound"]


def _tone_bounds(picture: FrequencyPicture) -> tuple[np.ndarray, np.ndarray, float]:
    """The tones from ω_p up (ω_p first, the picture's own top point) with their bounds b_i,
    and min_j b_j·ω_j^r (the envelope's anchor over all of them)."""
    top = picture.band[1]
    w = [float(top)]
    b = [float(abs(picture.P[-1]))]  # the picture's own top point, as the band's margins read it
    anchor = b[0] * top ** ENVELOPE_ROLL_OFF
    tones = picture.tones
    if tones is not None:
        for wi, Pi, si in sorted(zip(tones.omega, tones.P, tones.se_P), key=lambda x: x[0]):
            if wi <= top * (1 + 1e-9):
                continue
            upper = float(abs(Pi) + TONE_BOUND_SIGMAS * si)
            env = RESONANCE_PEAK * anchor / wi ** ENVELOPE_ROLL_OFF
            shows_more = abs(Pi) - TONE_BOUND_SIGMAS * si > env
            bi = upper if shows_more else min(upper, env)
            w.append(float(wi))
            b.append(bi)
            anchor = min(anchor, upper * wi ** ENVELOPE_ROLL_OFF)
    return np.asarray(w), np.asarray(b), anchor


def unmeasured_bound(picture: FrequencyPicture, omega: np.ndarray) -> np.ndarray:
    """B(ω): the bound on |P| above the picture's band (see the module's docstring)."""
    w = np.asarray(omega, dtype=float)
    wt, bt, anchor = _tone_bounds(picture)
    B = RESONANCE_PEAK * anchor / np.maximum(w, wt[-1]) ** ENVELOPE_ROLL_OFF  # above the top tone
    if wt.size > 1:  # between two tones: log-linear between their bounds
        between = np.exp(np.interp(np.log(np.clip(w, wt[0], wt[-1])), np.log(wt), np.log(bt)))
        B = np.where(w <= wt[-1], between, B)
    out: np.ndarray = np.where(w <= wt[0], bt[0], B)
    return out


def certified_margins(picture: FrequencyPicture, kp: float, ti: float, td: float, ts: float,
                      n_filter: float) -> Margins:
    """GM, PM, Ms of L = P·C (C the discrete PID) certified over the measured band, with the
    largest |L| the survey cannot exclude above it (`unmeasured_gain`, at `w_unmeasured`)."""
    def pid(w: np.ndarray) -> np.ndarray:
        C, _ = pid_response(kp, ti, td, w, period=ts, n_filter=n_filter)
        out: np.ndarray = np.asarray(C)
        return out

    return certified_loop(picture, pid, ts)


def certified_loop(picture: FrequencyPicture, controller: Callable[[np.ndarray], np.ndarray], ts: float) -> Margins:
    """`certified_margins` for any controller C(ω) that runs at Ts (e.g. pid_controller's form)."""
    lo, top = 0.3, picture.band[1]
    nyq = 0.999 * math.pi / ts
    w_in = np.logspace(math.log10(min(lo, top / 2)), math.log10(top), 900)
    P, _ = picture.response(w_in)
    C = controller(w_in)
    inside = loop_margins(w_in, P * C)
    g, w_g = 0.0, None
    if nyq > top:
        w_out = np.logspace(math.log10(top), math.log10(nyq), 400)[1:]
        Co = controller(w_out)
        L = np.abs(Co) * unmeasured_bound(picture, w_out)
        k = int(np.argmax(L))
        g, w_g = float(L[k]), float(w_out[k])
    gm, w_gm = inside.gm, inside.w_gm
    if g > 0 and 1 / g < gm:
        gm, w_gm = 1 / g, w_g
    ms, w_ms = inside.ms, inside.w_ms
    ms_out = 1 / (1 - g) if g < 1 else math.inf
    if ms_out > ms and w_g is not None:
        ms, w_ms = ms_out, w_g
    none, unknown = _statements(inside, g, w_g, top, nyq, ms)
    return Margins(gm, inside.pm_deg, ms, w_gm, inside.w_pm, w_ms,
                   band=(float(picture.omega[0]), float(top)), unmeasured_gain=g, w_unmeasured=w_g,
                   searched=(float(w_in[0]), float(top)), no_crossing=none, unknown=unknown)


def _statements(inside: Margins, g: float, w_g: float | None, top: float, nyq: float, ms: float
                ) -> tuple[dict[str, str], dict[str, str]]:
    """What the certified margins say where a crossing is missing: the band's GM without a
    phase crossover is stated as such (the certified GM is then the bound's 1/max|L| above
    the band, or infinite only when the band reaches Nyquist); a PM without a gain crossover
    in the band, or an Ms the bound leaves unbounded, is unknown."""
    none: dict[str, str] = {}
    unknown: dict[str, str] = dict(inside.unknown)
    if "gm" not in unknown and math.isinf(inside.gm):
        none["gm"] = (f"no phase crossover in the measured band up to {top:.3g} rad/s"
                      + (f" (the Nyquist frequency {nyq:.3g} rad/s)" if g == 0 else ""))
    if "pm_deg" not in unknown and math.isinf(inside.pm_deg):
        lo, _ = inside.searched or (math.nan, top)
        unknown["pm_deg"] = (f"no gain crossover in the measured band: |L| never crosses 1 in {lo:.3g}–{top:.3g} rad/s"
                             " (the crossover lies outside the band the survey measured)")
    if "ms" not in unknown and math.isinf(ms) and w_g is not None:
        unknown["ms"] = (f"unbounded: the survey cannot exclude |L| = {g:.3g} ≥ 1 at {w_g:.3g} rad/s above the "
                         "measured band")
    return none, unknown
