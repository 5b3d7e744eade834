"""Predictions from the measured frequency picture: the designed loop's margins, its step
response against the robot's own controller, the setpoint weight b, and the automatic
test frequency. Everything here uses measured data only (the survey and the sine test),
so it works the same on a real robot as on the simulator."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from urtune.calibration import (AUTO_MS_FACTOR, AUTO_OMEGA_MIN, IAE_FLAT, OMEGA_SCAN_RATIO, ANCHOR_LEAD, SURPLUS, TIE, WEIGHT_IAE_RATIO, WEIGHT_OVERSHOOT_ABOVE,
                                WEIGHT_OVERSHOOT_FLOOR, WEIGHT_OVERSHOOT_MARGIN)
from urtune.errors import DesignError
from urtune.method.margins import Margins
from urtune.method.pid import PID, pid_response
from urtune.method.survey import FrequencyPicture
from urtune.method.steps import step_metrics

__all__ = ["predicted_margins", "predict_steps", "simulate_steps", "choose_setpoint_weight", "choose_weights",
           "choose_omega", "OmegaChoice", "scan_grid", "phase_anchor"]


def predicted_margins(picture: FrequencyPicture, kp: float, ti: float, td: float, ts: float, n_filter: float) -> Margins:
    """GM, PM and Ms of the loop L = P·C with P the measured picture and C the discrete PID,
    certified over the measured band (`urtune.method.certify`: above it, a bound on |L|)."""
    from urtune.method.certify import certified_margins

    return certified_margins(picture, kp, ti, td, ts, n_filter)


def setpoint_path(kp: float, ti: float, td: float, omega: np.ndarray, ts: float, n_filter: float,
                  b: float, c: float = 0.0) -> np.ndarray:
    """C_r(e^{jωTs}) of the PID's reference path (setpoint weights b, c)."""
    from urtune.method.pid import setpoint_response

    return np.asarray(setpoint_response(kp, ti, td, omega, period=ts, n_filter=n_filter, b=b, c=c))


def _fft_grid(duration: float, ts: float) -> tuple[int, np.ndarray]:
    """FFT length (a power of two over ≥ 8× the step's duration) and its frequencies, rad/s."""
    n = 1 << int(math.ceil(math.log2(max(8.0 * duration / ts, 1024))))
    return n, 2 * math.pi * np.arange(n // 2 + 1) / (n * ts)


def _step_from_response(H: np.ndarray, n: int) -> np.ndarray:
    h = np.fft.irfft(H, n)
    return np.cumsum(h)


def predict_steps(picture: FrequencyPicture, kp: float, ti: float, td: float, ts: float, n_filter: float,
                  duration: float, b_values: np.ndarray, c: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted unit-step responses over `duration`: the robot's own controller (y = P·w)
    and the PID loop for each b (y = P·C_r/(1 + P·C)·w), by inverse FFT of the measured
    picture. Returns (t, y_default, y_pid[b]).

    C_r = Kp·(b + I + c·D) is affine in b, and so is the step: y_b = y_0 + b·y_1, two inverse
    FFTs for any number of b (equal to one per b within ~1e-16 relative)."""
    n, w = _fft_grid(duration, ts)
    P, _ = picture.response(w)
    C = np.empty_like(P)
    C[1:], _ = pid_response(kp, ti, td, w[1:], period=ts, n_filter=n_filter)
    m = int(round(duration / ts))
    t = np.arange(m) * ts
    y_def = _step_from_response(P, n)[:m]
    loop = P[1:] / (1 + P[1:] * C[1:])
    T0 = np.empty_like(P)
    T0[1:] = loop * setpoint_path(kp, ti, td, w[1:], ts, n_filter, 0.0, c)
    T0[0] = 1.0  # integral action: no static error
    T1 = np.empty_like(P)
    T1[1:] = loop * kp
    T1[0] = 0.0
    y0, y1 = _step_from_response(T0, n)[:m], _step_from_response(T1, n)[:m]
    ys = y0[None, :] + np.asarray(b_values, dtype=float)[:, None] * y1[None, :]
    return t, y_def, ys


def choose_setpoint_weight(picture: FrequencyPicture, kp: float, ti: float, td: float, ts: float, n_filter: float,
                           duration: float) -> dict[str, Any]:
    """b ∈ [0, 1] (c = 0) from the predicted steps: the lowest IAE with less overshoot than
    the robot's own controller when that is still clearly faster, else the lowest IAE within
    3 points of its overshoot. b shapes only the response to the reference, so the margins
    stay as designed."""
    bs = np.round(np.linspace(0.0, 1.0, 21), 3)
    t, y_def, ys = predict_steps(picture, kp, ti, td, ts, n_filter, duration, bs)
    m_def = step_metrics(t, y_def, 1.0, 0.0)
    rows = [step_metrics(t, y, 1.0, 0.0) for y in ys]
    k, why = _pick(rows, m_def, [(float(b), 0.0) for b in bs])
    return {"b": float(bs[k]), "c": 0.0, "reason": why,
            "predicted": {"default": m_def, "pid": rows[k], "pid_b1": rows[-1]}}


def scan_band(band: tuple[float, float], omega_min: float, ts: float) -> tuple[float, float]:
    """The automatic ω̄'s range on a picture measured over `band`: from the band's bottom (at
    least `omega_min`) to its top / 1.5 (a design needs the picture above ω̄) and 0.2·π/Ts."""
    lo, hi = band
    return max(lo, omega_min), min(hi / 1.5, 0.2 * math.pi / ts)


def limited_step(m: int, u_limit: float, du_limit: float) -> np.ndarray:
    """The robot's own controller's command for a unit reference step over m cycles: the step
    through the engine's velocity (`u_limit`) and per-cycle change (`du_limit`) limits."""
    u0 = np.zeros(m)
    prev = 0.0
    for k in range(m):
        v = min(max(1.0, -u_limit), u_limit)
        u0[k] = prev = min(max(v, prev - du_limit), prev + du_limit)
    return u0


def simulate_steps(picture: FrequencyPicture, kp: float, ti: float, td: float, ts: float, n_filter: float,
                   duration: float, weights: list[tuple[float, float]], u_limit: float, du_limit: float
                   ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Unit-step responses as they will run: the plant is the picture's impulse response (by
    inverse FFT), the PID is `urtune.PID`'s arithmetic with each (b, c), and the command
    passes the engine's velocity and acceleration limits (the PID tracks what was sent). The
    robot's own controller gets the limited reference. Returns (t, y_default, [y_pid per (b, c)]).

    All the PIDs advance together as vectors, cycle by cycle (`PIDBank`: the same operations
    in the same order as `PID.update` and `PID.track`, so each is what `PID` computes); only
    the plant's convolution sums in another order (a matrix-vector product instead of one dot
    product per PID: ~1e-16 relative, below the weight rule's `TIE`)."""
    n, w = _fft_grid(duration, ts)
    P, _ = picture.response(w)
    h = np.fft.irfft(P, n)
    m = int(round(duration / ts))
    hr = h[1:m + 1][::-1].copy()  # strictly causal: y[k] = Σ_{i≥1} h[i]·u[k−i]
    t = np.arange(m) * ts

    # the robot's own controller: the limited unit step
    u0 = limited_step(m, u_limit, du_limit)
    y_def = np.array([float(np.dot(hr[m - k:], u0[:k])) if k else 0.0 for k in range(m)])

    for b, c in weights:  # PID's own range check of the weights
        PID(kp, ti, td, ts, n_filter, -u_limit, u_limit, b=b, c=c)
    bank = PIDBank([(kp, ti, td)] * len(weights), weights, ts, n_filter, u_limit)
    U = np.zeros((m, len(weights)))  # the commands sent, a row per cycle
    Y = np.zeros((m, len(weights)))
    prev_v = np.zeros(len(weights))
    for k in range(m):
        y = hr[m - k:] @ U[:k] if k else np.zeros(len(weights))
        Y[k] = y
        want = bank.update(y)
        v = np.minimum(np.maximum(want, -u_limit), u_limit)
        v = np.minimum(np.maximum(v, prev_v - du_limit), prev_v + du_limit)
        bank.track(v)
        U[k] = prev_v = v
    return t, y_def, list(Y.T)


class PIDBank:
    """Many `urtune.method.pid.PID`s, each with its own gains (Kp, Ti, Td) and (b, c), output
    limits ±`u_limit`, started at rest, following a unit reference step: `update` and `track`
    are `PID.update` and `PID.track` with the state as vectors (the same operations, in order;
    the gains exactly as `PID` derives them)."""

    def __init__(self, gains: Sequence[tuple[float, float, float]], weights: Sequence[tuple[float, float]],
                 ts: float, n_filter: float, u_limit: float) -> None:
        pids = {g: PID(g[0], g[1], g[2], ts, n_filter, -u_limit, u_limit) for g in set(map(tuple, gains))}
        rows = [pids[tuple(g)] for g in gains]
        self.kp = np.array([p.kp for p in rows])
        self.ki_ts = np.array([p._ki_ts for p in rows])
        self.beta = np.array([p._beta for p in rows])
        self.gd = np.array([p._gd for p in rows])
        self.track_gain = np.array([p._track_gain for p in rows])
        self.b = np.array([b for b, _ in weights], dtype=float)
        self.c = np.array([c for _, c in weights], dtype=float)
        self.u_max, self.u_min = u_limit, -u_limit
        size = len(rows)
        self.integral = np.zeros(size)
        self.output = np.zeros(size)
        self.derivative = np.zeros(size)
        self.y_prev: np.ndarray | None = None

    def update(self, y: np.ndarray, r: float = 1.0) -> np.ndarray:
        e = r - y
        if self.y_prev is not None:
            # (c·r − y) − (c·r_prev − y_prev) with r_prev = r; for c = 0 this is −(y − y_prev)
            # to the last bit, PID's derivative-on-measurement branch (none without a D term)
            dv = (self.c * r - y) - (self.c * r - self.y_prev)
            self.derivative = np.where(self.gd != 0, self.beta * self.derivative + self.gd * dv, self.derivative)
        self.y_prev = y
        p = self.kp * (self.b * r - y)  # = Kp·e exactly for b = 1
        integral = self.integral + self.ki_ts * e
        u = p + integral + self.derivative
        hi, lo = u > self.u_max, u < self.u_min
        u = np.where(hi, self.u_max, np.where(lo, self.u_min, u))
        self.integral = np.where((hi & (integral > self.integral)) | (lo & (integral < self.integral)), self.integral,
                                 integral)
        self.output = u
        return u

    def track(self, applied: np.ndarray) -> None:
        diff = applied - self.output
        moved = (diff != 0) & (self.ki_ts != 0)  # a PID without integral action tracks nothing
        self.integral = np.where(moved, self.integral + diff * self.track_gain, self.integral)
        self.output = np.where(moved, applied, self.output)


def choose_weights(picture: FrequencyPicture, kp: float, ti: float, td: float, ts: float, n_filter: float,
                   duration: float, step: float, v_limit: float, a_limit: float) -> dict[str, Any]:
    """Setpoint weights (b, c) from steps simulated as they will run (`simulate_steps`, the
    validation's step size and the engine's limits, in units of the step): the lowest IAE
    with less overshoot than the robot's own controller when that is still clearly faster,
    else the lowest IAE within 3 points of its overshoot, else the least overshoot; a tie
    (within `TIE`) goes to the smallest c, then the largest b. b and c shape only the response
    to the reference, so the margins stay as designed."""
    grid = [(round(b, 2), c) for c in (0.0, 0.25, 0.5, 0.75, 1.0) for b in np.linspace(0.0, 1.0, 21)]
    s = max(step, 1e-3)
    t, y_def, ys = simulate_steps(picture, kp, ti, td, ts, n_filter, duration, grid, v_limit / s, a_limit * ts / s)
    m_def = step_metrics(t, y_def, 1.0, 0.0)
    rows = [step_metrics(t, y, 1.0, 0.0) for y in ys]
    k, why = _pick(rows, m_def, grid)
    b, c = grid[k]
    return {"b": float(b), "c": float(c), "reason": why, "predicted": {"default": m_def, "pid": rows[k]}}


def simplest_weights(candidates: list[int], grid: list[tuple[float, float]], value: Callable[[int], float]) -> int:
    """The candidate with the least `value`; among those within `TIE` of it (a tie), the
    simplest weights: the smallest c (no derivative of the reference), then the largest b."""
    best = min(value(i) for i in candidates)
    tied = [i for i in candidates if value(i) <= best + TIE * max(abs(best), 1e-12)]
    return min(tied, key=lambda i: (grid[i][1], -grid[i][0]))


def _pick(rows: list[dict[str, Any]], m_def: dict[str, Any], grid: list[tuple[float, float]]) -> tuple[int, str]:
    """The row the weight rule picks (see `choose_weights`) and why; near-equal rows are
    decided by `simplest_weights`, never by the last bit of the arithmetic."""
    own = m_def["overshoot_pct"] or 0.0
    iae_def = m_def["iae"] or math.inf
    # a margin below the robot's own: the measured step reads a little above the predicted one
    tiers = ((max(own - WEIGHT_OVERSHOOT_MARGIN, WEIGHT_OVERSHOOT_FLOOR), WEIGHT_IAE_RATIO * iae_def,
              f"overshoot below the robot's own, IAE at most {WEIGHT_IAE_RATIO * 100:.0f} % of its"),
             (own + WEIGHT_OVERSHOOT_ABOVE, math.inf, f"overshoot at most {WEIGHT_OVERSHOOT_ABOVE:g} points above the robot's own"))
    for os_lim, iae_lim, what in tiers:
        ok = [i for i, r in enumerate(rows) if r["iae"] is not None and (r["overshoot_pct"] or 0.0) <= os_lim + TIE
              and r["iae"] <= iae_lim * (1 + TIE)]
        if ok:
            return simplest_weights(ok, grid, lambda i: rows[i]["iae"]), f"lowest predicted IAE with {what}"
    k = simplest_weights(list(range(len(rows))), grid, lambda i: rows[i]["overshoot_pct"] or 0.0)
    return k, f"no weights keep the overshoot within {WEIGHT_OVERSHOOT_ABOVE:g} points of the robot's own; the least overshoot"


@dataclass(frozen=True)
class OmegaChoice:
    """The automatic test frequency and how it was chosen."""

    omega: float
    reason: str
    candidates: list[dict[str, Any]]
    anchor: float | None = None  # the phase anchor the rule preferred (`phase_anchor`)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"omega": self.omega, "reason": self.reason, "candidates": self.candidates}
        if self.anchor is not None:
            out["anchor"] = self.anchor
        return out


def scan_grid(wmin: float, wmax: float) -> np.ndarray:
    """The automatic ω̄'s scan points in [wmin, wmax]: a fixed geometric grid AUTO_OMEGA_MIN·r^k
    (r = OMEGA_SCAN_RATIO), the same points whatever band the survey's noise leaves, so two
    runs of one joint compare the same candidates."""
    r = math.log(OMEGA_SCAN_RATIO)
    k0 = math.ceil(math.log(wmin / AUTO_OMEGA_MIN) / r - 1e-9)
    k1 = math.floor(math.log(wmax / AUTO_OMEGA_MIN) / r + 1e-9)
    grid: np.ndarray = AUTO_OMEGA_MIN * np.exp(r * np.arange(k0, k1 + 1))
    return grid


def phase_anchor(picture: FrequencyPicture, pm: float, wmin: float, wmax: float) -> float | None:
    """The frequency where the measured phase of P first reaches −180° + PM − ANCHOR_LEAD: a
    PID adding no phase there and crossing over there would have the asked phase margin less
    the lead (the classical phase-margin frequency, moved by ANCHOR_LEAD). The picture's phase is measured to a fraction of a
    degree and falls several degrees per scan step, so this point barely moves run to run.
    None when the phase does not reach it inside [wmin, wmax]."""
    w = np.geomspace(wmin, wmax, 400)
    P, _ = picture.response(w)
    ph = np.degrees(np.unwrap(np.angle(P)))
    target = -180.0 + pm - ANCHOR_LEAD
    below = np.nonzero(ph <= target)[0]
    if below.size == 0:
        return None
    k = int(below[0])
    if k == 0:
        return float(w[0])
    f = (ph[k - 1] - target) / (ph[k - 1] - ph[k])
    return float(math.exp(math.log(w[k - 1]) + f * (math.log(w[k]) - math.log(w[k - 1]))))


def choose_omega(picture: FrequencyPicture, design: Callable[[complex, complex, float], Any], ts: float,
                 n_filter: float, gm: float, pm: float, duration: float, *,
                 omega_min: float = 1.0, screen: Callable[[complex, complex, float], Any] | None = None) -> OmegaChoice:
    """Scan ω̄ over the survey's band (`scan_grid`): KC-design from the picture's P and dP/dω
    at each, predict the loop's margins and step response. The candidates are those whose
    design (as it will run) meets the margins with SURPLUS and whose neighbours do too; among
    them the flat region, a predicted IAE within IAE_FLAT of the lowest (the prediction's own
    run-to-run spread: IAE alone cannot rank them); in it, the candidate nearest the phase
    anchor (`phase_anchor`), and the anchor itself when both its neighbours are in the flat
    region and its design meets the margins. `screen` (e.g. the ideal-PID design, faster)
    evaluates the scan; `design` then confirms the choice, nearest first."""
    from urtune.method.verdict import _circle_ms

    wmin, wmax = scan_band(picture.band, omega_min, ts)
    if wmin >= wmax:
        return OmegaChoice(float(wmax), f"nothing to scan: the lowest allowed frequency {wmin:.3g} rad/s is above the "
                           f"highest {wmax:.3g} rad/s the survey supports (fewer --periods, or a larger --amplitude)", [])
    grid = scan_grid(wmin, wmax)
    if grid.size < 3:  # a range narrower than two steps of the fixed grid: its ends and middle
        grid = np.geomspace(wmin, wmax, 3)
    ms_lim = AUTO_MS_FACTOR * _circle_ms(gm, pm)

    def evaluate(w: float, how: Callable[[complex, complex, float], Any]) -> dict[str, Any]:
        P, dP = picture.response(w)
        row: dict[str, Any] = {"omega": float(w)}
        try:
            d = how(complex(P), complex(dP), float(w))
            if not (d.kp > 0 and d.ti > 0 and d.td >= 0 and math.isfinite(d.kp * d.ti * d.td)):
                raise DesignError(f"degenerate PID (Kp {d.kp:.3g}, Ti {d.ti:.3g}, Td {d.td:.3g})")
        except (DesignError, ArithmeticError) as exc:
            row["infeasible"] = str(exc)[:120]
            return row
        m = predicted_margins(picture, d.kp, d.ti, d.td, ts, n_filter)
        gm_v = m.gm if math.isfinite(m.gm) else 1e9
        if not (math.isfinite(m.pm_deg) and math.isfinite(m.ms)):  # an unknown margin: never a choice
            row.update(kp=d.kp, ti=d.ti, td=d.td, gm=float(gm_v), pm_deg=None, ms=None, shortfall=1.0)
            return row
        pm_v = m.pm_deg
        row.update(kp=d.kp, ti=d.ti, td=d.td, gm=float(gm_v), pm_deg=float(pm_v), ms=float(m.ms),
                   shortfall=float(max(1 - gm_v / gm, 1 - pm_v / pm, m.ms / ms_lim - 1, 0.0)))
        if row["shortfall"] <= 0.0:
            sw = choose_setpoint_weight(picture, d.kp, d.ti, d.td, ts, n_filter, duration)
            row.update(b=sw["b"], iae=sw["predicted"]["pid"]["iae"], overshoot_pct=sw["predicted"]["pid"]["overshoot_pct"])
        return row

    def meets(r: dict[str, Any]) -> bool:
        return (r.get("shortfall", 1.0) <= 0.0 and r.get("iae") is not None
                and r["gm"] >= SURPLUS * gm and r["pm_deg"] >= SURPLUS * pm)

    first = screen or design
    cands = [evaluate(float(w), first) for w in grid]
    ok = [meets(r) for r in cands]
    # not at the edge of the feasible band: the sine test's P and dP/dω differ a little from
    # the picture's, so a choice needs a 2 % surplus on the margins and neighbours on both
    # sides that meet the specification too
    inner = [ok[i] and (i == 0 or ok[i - 1]) and (i == len(ok) - 1 or ok[i + 1]) for i in range(len(ok))]
    good = [i for i in range(len(cands)) if inner[i]]
    if good:
        lowest = min(cands[i]["iae"] for i in good)
        flat = [i for i in good if cands[i]["iae"] <= lowest * (1 + IAE_FLAT)]
        anchor = phase_anchor(picture, pm, float(grid[0]), float(grid[-1]))
        ref = anchor if anchor is not None else float(grid[-1])
        order = sorted(flat, key=lambda i: (abs(math.log(cands[i]["omega"] / ref)), cands[i]["omega"]))
        how = (f"{len(good)} of {len(cands)} scanned frequencies meet GM {gm:g}, PM {pm:g}° (with 2 % to spare, "
               f"neighbours too) and Ms ≤ {ms_lim:.2f} on the measured picture; {len(flat)} of them predict an IAE within "
               f"{IAE_FLAT * 100:.0f} % of the lowest")
        where = (f"the phase of P reaches {-180 + pm - ANCHOR_LEAD:g}° at {anchor:.3g} rad/s" if anchor is not None
                 else f"the phase of P does not reach {-180 + pm - ANCHOR_LEAD:g}° below {grid[-1]:.3g} rad/s")
        extra: list[dict[str, Any]] = []  # the anchor's own row, when evaluated

        def listed() -> list[dict[str, Any]]:
            return sorted(cands + extra, key=lambda r: r["omega"])

        # the anchor itself when it lies between two neighbouring candidates of the flat region
        if anchor is not None:
            k = int(np.searchsorted(grid, anchor))
            if 0 < k < len(grid) and k - 1 in flat and k in flat:
                row = evaluate(anchor, design)
                row["anchor"] = True
                extra.append(row)
                if meets(row):
                    row["confirmed"] = True
                    return OmegaChoice(float(anchor), f"{how}; {where}, inside that region: ω̄ is that frequency",
                                       listed(), anchor)
        for i in order:  # confirm with the design as it will run, nearest the anchor first
            r = cands[i]
            if screen is not None:
                row = evaluate(r["omega"], design)
                r["confirmed"] = row.get("shortfall", 1.0) <= 0.0 and row.get("iae") is not None
                if not r["confirmed"]:
                    continue
            return OmegaChoice(float(r["omega"]), f"{how}; {where}: ω̄ is the one of that region nearest it", listed(),
                               anchor)
    scored = [r for r in cands if "shortfall" in r]
    if not scored:  # the sine test still measures the middle of the band; its verdict will say why
        mid = float(math.sqrt(wmin * wmax))
        return OmegaChoice(mid, f"no test frequency in {wmin:.3g}–{wmax:.3g} rad/s gives a feasible KC design on the "
                           "measured picture (relax the margins or change the third condition)", cands)
    near = min(scored, key=lambda r: r["shortfall"])
    reason = (f"no scanned frequency meets GM {gm:g}, PM {pm:g}° and Ms ≤ {ms_lim:.2f} on the measured picture; "
              f"closest: {near['shortfall'] * 100:.0f} % short")
    return OmegaChoice(float(near["omega"]), reason, cands)
