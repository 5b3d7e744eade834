"""A tuning report a control engineer can read: PNG plots and HTML pages, from TuneResults.

`write_reports(results, directory)` writes one page per tuned joint and a top-level
`index.html` linking them (a `FailedRun` gets a row, no page); `write_report(result,
directory)` writes one joint's page. Both take `urtune.results.TuneResult`s (a saved
`--json` file re-reports without the robot once validated: `TuneResult.model_validate`).

Layout. One result: `DIR/index.html` is that joint's page, its plots beside it. Several:
`DIR/index.html` is an index (robot, joint, pose, verdict, gains, link) and each joint's
page is in `DIR/[robot/]joint<N>-<name>[-pose<k>]/index.html` (the pose suffix only when
one robot's joint was tuned at more than one pose).

Per joint: `bode.png` (the survey's tones with ±2 standard errors, the measured picture,
the identified P(jω̄) with its error bound, the truth where the driver has it, the PID and
the loop), `nyquist.png` (the forbidden circle, the loop from the picture and the truth with
frequency ticks, the loop point with its uncertainty disc and the tangent dL/dω with its
bound), `sine.png` (the sine test in time from its start), `steps.png` (the validation steps,
velocity and command, as deviations in the step's direction). The data behind each plot is
prepared by a public function (`bode_data`, `nyquist_data`, `sine_data`, `step_data`), so it
can be tested without images. Missing parts are left out, never an error. matplotlib is
imported only when a report is written.
"""

from __future__ import annotations

import html
import math
import re
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from urtune.app.export import ROS2_JOINT_NAMES
from urtune.app.failure import FailedRun
from urtune.messages import complex_value
from urtune.results import PidResult, TuneResult

__all__ = ["write_report", "write_reports", "bode_data", "nyquist_data", "sine_data", "step_data", "margin_marks",
           "bode_figure", "nyquist_figure", "sine_figure", "steps_figure", "controller_response", "fmt", "report_dir_names"]

#: The colour of each loop's curve and margin marks (the picture's: what the verdict judges).
_LOOP_COLORS = {"picture": "tab:red", "truth": "tab:purple"}



# -- reading the result ---------------------------------------------------------------------

def _num(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value)


def _margin_cells(m: Any) -> str:
    """GM, PM, Ms of a margins record as the summary words them (a GM without a phase crossover
    in the band stated as such, an unknown as 'unknown (why)'), HTML-escaped."""
    from urtune.app.margin_text import margin_text

    gm = fmt(m.gm) if m.gm is not None else html.escape(margin_text(m, "gm"))
    pm = fmt(m.pm_deg) if m.pm_deg is not None else html.escape(margin_text(m, "pm_deg"))
    ms = fmt(m.ms) if m.ms is not None else html.escape(margin_text(m, "ms"))
    said = (m.no_crossing or {}).get("gm") if m.gm is not None and getattr(m, "unmeasured_gain", None) else None
    if said:  # the certified GM is the survey's bound above the band, not a phase crossing
        gm += f" ({html.escape(said)}: 1/max|L| the survey cannot exclude above it)"
    return f"{gm}, {pm}, {ms}"


def fmt(value: Any, digits: int = 4) -> str:
    """A value for the page: numbers to `digits` significant digits (never float noise like
    0.571999999999937), complex as a ± bj, lists element-wise, text HTML-escaped."""
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, complex):
        return f"{fmt(value.real, digits)} {'+' if value.imag >= 0 else '−'} {fmt(abs(value.imag), digits)}j"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "∞" if value > 0 else "−∞"
        if math.isnan(value):
            return "—"
        return f"{value:.{digits}g}".replace("-", "−")
    if isinstance(value, Mapping) and set(value) == {"re", "im"}:
        return fmt(complex_value(value), digits)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(fmt(v, digits) for v in value) + "]"
    return html.escape(str(value))


def _pose_deg(result: TuneResult) -> list[float] | None:
    if result.start_pose:
        return [math.degrees(v) for v in result.start_pose]
    q = result.driver.extra.get("pose_deg")
    if isinstance(q, list) and q and all(_num(v) is not None for v in q):
        return [float(v) for v in q]
    return None


def _pose_text(result: TuneResult) -> str:
    q = _pose_deg(result)
    return "—" if q is None else "(" + ", ".join(f"{v:.0f}" for v in q) + ")°"


def _period(result: TuneResult) -> float | None:
    return (result.pid.period if result.pid else None) or result.driver.period


# -- frequency responses --------------------------------------------------------------------

def controller_response(pid: PidResult, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """C(jω) and dC/dω of the result's PID (feedback path): the discrete PID as it runs when
    the design was discrete (`pid.period`), the ideal one otherwise."""
    from urtune.method.pid import ideal_pid_response, pid_response

    w = np.asarray(omega, dtype=float)
    if pid.period:
        C, dC = pid_response(pid.kp, pid.ti, pid.td, w, period=pid.period, n_filter=pid.n_filter or 10.0)
    else:
        C, dC = ideal_pid_response(pid.kp, pid.ti, pid.td, w)
    return np.asarray(C, dtype=complex), np.asarray(dC, dtype=complex)


def _picture(result: TuneResult) -> Any:
    """The survey's FrequencyPicture, or None."""
    from urtune.method.survey import FrequencyPicture

    return FrequencyPicture.from_record(result.survey.picture if result.survey else None)


def bode_data(result: TuneResult) -> dict[str, Any]:
    """What bode.png draws: frequency grids (rad/s) and complex responses. Keys (each present
    only when the result has it): `tones` {omega, P, se}; `picture` {omega, P, C, L, band}; `truth`
    {omega, P, C, L} (true P = true L / C, the driver's truth being the loop with this PID);
    `point` {omega, P, P_rel} (the identified point and its error bound)."""
    out: dict[str, Any] = {}
    pid = result.pid
    ts = _period(result)
    pic = _picture(result)
    if pic is not None:
        out["tones"] = {"omega": pic.omega, "P": pic.P, "se": pic.se_P}
        top = 3 * float(pic.omega[-1])  # beyond the top tone: the picture's assumed roll-off, shaded
        if ts:
            top = min(top, 0.98 * math.pi / ts)
        entry_band = (float(pic.omega[0]), float(pic.omega[-1]))
        w = np.logspace(math.log10(max(float(pic.omega[0]) / 10, 1e-3)), math.log10(top), 400)
        P, _ = pic.response(w)
        entry: dict[str, Any] = {"omega": w, "P": np.asarray(P, dtype=complex), "band": entry_band}
        if pid:
            C = controller_response(pid, w)[0]
            entry["C"], entry["L"] = C, entry["P"] * C
        out["picture"] = entry
    truth = result.truth
    tw, lre, lim = (truth.omega, truth.L_re, truth.L_im) if truth else (None, None, None)
    if tw and lre is not None and lim is not None and len(tw) == len(lre) == len(lim):
        w = np.asarray(tw, dtype=float)
        L = np.asarray(lre, dtype=float) + 1j * np.asarray(lim, dtype=float)
        entry = {"omega": w, "L": L}
        if pid:
            C = controller_response(pid, w)[0]
            entry["C"], entry["P"] = C, L / C
        out["truth"] = entry
    ident = result.identification
    if ident.omega:
        out["point"] = {"omega": ident.omega, "P": ident.P.value, "P_rel": ident.error_bound.P_rel}
    marks = margin_marks(result)
    if marks:
        out["margins"] = marks
    return out


def margin_marks(result: TuneResult) -> dict[str, dict[str, float]]:
    """The crossovers and margins the plots mark, as the result holds them: `picture` (the
    margins predicted from the measured picture, those the verdict judges) and `truth` (the
    driver's true loop). Each has what is known of gm, w_gm (phase crossover, rad/s), pm_deg,
    w_pm (gain crossover, rad/s) — a margin without its frequency, or not finite, is left out —
    and for the picture `band_top`, the top of the measured band (a GM found above it is the
    survey's bound on the unmeasured part, not a measured crossing)."""
    out: dict[str, dict[str, float]] = {}
    sources = (("picture", result.pid.predicted if result.pid else None), ("truth", result.truth))
    for key, m in sources:
        if m is None:
            continue
        marks: dict[str, float] = {}
        for value, where, name in ((m.gm, m.w_gm, "gm"), (m.pm_deg, m.w_pm, "pm_deg")):
            v, w = _num(value), _num(where)
            if v is not None and w is not None and math.isfinite(v) and math.isfinite(w) and w > 0:
                marks[name], marks["w_gm" if name == "gm" else "w_pm"] = v, w
        band = getattr(m, "band", None)
        if marks and band and len(band) == 2 and _num(band[1]) is not None:
            marks["band_top"] = float(band[1])  # a predicted margin beyond it is the survey's bound
        if marks:
            out[key] = marks
    return out


def nyquist_data(result: TuneResult) -> dict[str, Any]:
    """What nyquist.png draws: `circle` (Cc, R); `point` {omega, L, radius} — the loop point
    and its uncertainty disc, radius P_rel·|L| (|ΔL| = |C|·|ΔP| ≤ P_rel·|P·C|); `tangent`
    {dL, dL_bound} — dL/dω = P·dC/dω + C·dP/dω and its bound |dC|·P_rel·|P| + |C|·dP_rel·|dP|;
    `curves` (from `bode_data`: the loop L(jω) from the picture and from the truth)."""
    pid, ident = result.pid, result.identification
    out: dict[str, Any] = {}
    if pid:
        out["circle"] = (pid.Cc, pid.R)
        P, dP, w0 = ident.P.value, ident.dP.value, ident.omega
        L = pid.L.value
        p_rel, dp_rel = ident.error_bound.P_rel, ident.error_bound.dP_rel
        out["point"] = {"omega": w0, "L": L, "radius": p_rel * abs(L)}
        if w0:
            cr = controller_response(pid, np.array([w0]))
            C, dC = complex(cr[0][0]), complex(cr[1][0])
            dL = pid.dL.value or (P * dC + C * dP)
            out["tangent"] = {"dL": dL, "dL_bound": abs(dC) * p_rel * abs(P) + abs(C) * dp_rel * abs(dP)}
    curves = {}
    bd = bode_data(result)
    for key in ("picture", "truth"):
        if key in bd and "L" in bd[key]:
            curves[key] = (bd[key]["omega"], bd[key]["L"])
    out["curves"] = curves
    if "margins" in bd:
        out["margins"] = bd["margins"]
    return out


def frequency_ticks(omega: np.ndarray, values: np.ndarray, lo: float | None = None, hi: float | None = None
                    ) -> list[tuple[float, complex]]:
    """Points of a curve at round frequencies (1, 2, 5 × 10^k rad/s within its grid), the
    value interpolated in log ω: the marks along a Nyquist curve."""
    w = np.asarray(omega, dtype=float)
    v = np.asarray(values, dtype=complex)
    if w.size < 2:
        return []
    lo = max(float(w[0]), lo or 0.0)
    hi = min(float(w[-1]), hi or math.inf)
    marks = []
    for k in range(-3, 6):
        for m in (1, 2, 5):
            x = m * 10.0**k
            if lo <= x <= hi:
                lw = np.log(w)
                re = np.interp(math.log(x), lw, v.real)
                im = np.interp(math.log(x), lw, v.imag)
                marks.append((x, complex(re, im)))
    return marks


# -- time records ---------------------------------------------------------------------------

def sine_data(result: TuneResult) -> dict[str, Any] | None:
    """The sine test in time from its first sample (s): t, w, y, u, e, e_tr (rad/s; w, y,
    e, e_tr as recorded, deviations from the operating point; u less the travel velocity,
    `u_offset`, read from u − C·e of the P test controller), and the steady-state window
    and transient length K from the identification's diagnostics, in the same time base.
    None without a record."""
    s = result.records.sine
    if s is None or not s.t:
        return None
    t = np.asarray(s.t, dtype=float)
    out: dict[str, Any] = {"t": t - t[0]}
    for key in ("w", "y", "u", "e", "e_tr"):
        v = getattr(s, key)
        if v:
            out[key] = np.asarray(v, dtype=float)[: t.size]
    dg = result.identification.diagnostics
    # the diagnostics count samples of the driver's period (a slim record's points are further apart)
    ts = _period(result) or (float(t[1] - t[0]) if t.size > 1 else 0.0)
    win = dg.window
    if len(win) == 2:
        out["window_s"] = (float(win[0]) * ts, float(win[1]) * ts)
    C = result.identification.controller_gain
    if "u" in out and "e" in out and C is not None and out["u"].size == out["e"].size:
        # u = v0 + C·e (the P test controller): the recorded command less the travel velocity
        out["u_offset"] = float(np.median(out["u"] - C * out["e"]))
        out["u"] = out["u"] - out["u_offset"]
    out["K_s"] = dg.transient_length * ts
    return out


def step_data(result: TuneResult) -> list[dict[str, Any]]:
    """The validation steps ("default", "pid"), each from its own start (s), as deviations
    in the step's direction (rad/s): reference w, response y and command u (the recorded
    command less the travel velocity), so the two overlay although the PID's step runs the
    other way. Each entry: name, label, t, w, y, u (when recorded), sign, metrics (the
    validation's StepMetrics, None without validation)."""
    steps = result.records.steps
    if steps is None:
        return []
    val = result.validation
    travelling = (val.travelling if val else None) or 0.0
    out = []
    for name in ("default", "pid"):
        rec = steps.get(name)
        if rec is None or not rec.t or not rec.y:
            continue
        t = np.asarray(rec.t, dtype=float)
        w = np.asarray(rec.w or [0.0] * t.size, dtype=float)
        nz = w[np.abs(w) > 0]
        sign = float(np.sign(nz[0])) if nz.size else 1.0
        item: dict[str, Any] = {
            "name": name, "label": "robot's own controller" if name == "default" else "tuned PID",
            "t": t - t[0], "w": sign * w, "y": sign * np.asarray(rec.y, dtype=float)[: t.size], "sign": sign,
            "metrics": getattr(val, name) if val else None,
        }
        if rec.u:
            item["u"] = sign * (np.asarray(rec.u, dtype=float)[: t.size] - sign * travelling)
        out.append(item)
    return out


# -- plots ----------------------------------------------------------------------------------

def _save(fig, path: Path) -> None:
    if not fig.get_layout_engine():
        fig.tight_layout()
    fig.savefig(path, dpi=90)
    import matplotlib.pyplot as plt

    plt.close(fig)


def _saved(figure: Any, plt: Any, result: TuneResult, path: Path) -> bool:
    """Draw with `figure(plt, result)` and save it at `path`; False when there is nothing to draw."""
    fig = figure(plt, result)
    if fig is None:
        return False
    _save(fig, path)
    return True


def _legend_above(ax: Any, ncol: int = 2) -> None:
    """The axes' legend above its plotting area, never over a trace (the figure makes room)."""
    ax.legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.01, 1.0, 0.1), mode="expand", ncol=ncol,
              borderaxespad=0.0, frameon=False)


def _db(z: Any) -> Any:
    return 20 * np.log10(np.maximum(np.abs(z), 1e-300))


def _deg(z: Any) -> Any:
    return np.degrees(np.unwrap(np.angle(z)))


def _bode_margins(am: Any, ap: Any, d: Mapping[str, Any]) -> None:
    """Each loop's margins where they occur: the gain margin as a bar from |L| to 0 dB at the
    phase crossover, the phase margin as a bar from −180° to the loop's phase at the gain
    crossover (each crossover ringed on its reference line), labelled with the value."""
    curves = {"picture": d.get("picture"), "truth": d.get("truth")}
    names = {"picture": "picture", "truth": "true"}
    for key, m in d.get("margins", {}).items():
        color = _LOOP_COLORS[key]
        entry = curves.get(key)
        side: dict[str, Any] = {"xytext": (-5, 0), "ha": "right"} if key == "picture" else {"xytext": (5, 0), "ha": "left"}
        side["bbox"] = {"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8}  # legible over curves
        if "gm" in m:
            w, low = m["w_gm"], -20 * math.log10(m["gm"]) if m["gm"] > 0 else 0.0
            beyond = m.get("band_top") is not None and w > m["band_top"]
            bar, = am.plot([w, w], [low, 0.0], color=color, lw=2.2, solid_capstyle="butt",
                           label=f"GM {m['gm']:.3g} ({-low:.1f} dB) at {w:.3g} rad/s, {names[key]} loop"
                                 + (" (a bound: above the measured band)" if beyond else ""))
            bar.set_gid(f"gm:{key}")
            am.plot([w], [low], "v", color=color, ms=6)
            ap.plot([w], [-180.0], "o", mfc="none", color=color, ms=7)[0].set_gid(f"w_gm:{key}")
            am.annotate(f"GM {m['gm']:.3g}", (w, low / 2), textcoords="offset points", fontsize=7,
                        color=color, va="center", **side)
        if "pm_deg" in m:
            w, pm = m["w_pm"], m["pm_deg"]
            base = -180.0
            if entry is not None and "L" in entry:  # the −180° line the drawn (unwrapped) phase is measured from
                here = float(np.interp(math.log(w), np.log(entry["omega"]), _deg(entry["L"])))
                base = -180.0 + 360.0 * round((here - pm + 180.0) / 360.0)
            bar, = ap.plot([w, w], [base, base + pm], color=color, lw=2.2, solid_capstyle="butt",
                           label=f"PM {pm:.3g}° at {w:.3g} rad/s, {names[key]} loop")
            bar.set_gid(f"pm:{key}")
            ap.plot([w], [base + pm], "^", color=color, ms=6)
            am.plot([w], [0.0], "o", mfc="none", color=color, ms=7)[0].set_gid(f"w_pm:{key}")
            ap.annotate(f"PM {pm:.3g}°", (w, base + pm / 2), textcoords="offset points", fontsize=7,
                        color=color, va="center", **side)


def bode_figure(plt: Any, result: TuneResult) -> Any:
    """bode.png: plant P (true, picture, tones), the PID C, the loop L, the identified point,
    and each loop's gain and phase margin at its crossover (None: nothing to draw)."""
    d = bode_data(result)
    if not any(k in d for k in ("picture", "truth", "point")):
        return None
    fig, (am, ap) = plt.subplots(2, 1, figsize=(8, 8.5), sharex=True, layout="constrained")

    def deg_near(z, ref_deg):
        a = math.degrees(np.angle(z))
        return a + 360 * round((ref_deg - a) / 360)

    db, deg = _db, _deg
    pic, tru = d.get("picture"), d.get("truth")
    if tru and "P" in tru:
        am.semilogx(tru["omega"], db(tru["P"]), color="tab:blue", lw=1.4, label="P true (driver's model)")
        ap.semilogx(tru["omega"], deg(tru["P"]), color="tab:blue", lw=1.4)
    if pic:
        am.semilogx(pic["omega"], db(pic["P"]), color="tab:green", lw=1.2, ls="--", label="P measured picture (survey)")
        ap.semilogx(pic["omega"], deg(pic["P"]), color="tab:green", lw=1.2, ls="--")
    if "tones" in d:
        to = d["tones"]
        mag = np.abs(to["P"])
        lo = db(np.maximum(mag - 2 * to["se"], mag * 1e-3))
        hi = db(mag + 2 * to["se"])
        am.errorbar(to["omega"], db(to["P"]), yerr=[db(to["P"]) - lo, hi - db(to["P"])], fmt="s", ms=4,
                    color="tab:green", capsize=2, label="survey tones ±2 s.e. (noise only)")
        ref = deg(pic["P"]) if pic else None
        ph = [deg_near(z, float(np.interp(w, pic["omega"], ref)) if ref is not None else 0.0)
              for w, z in zip(to["omega"], to["P"])]
        dph = np.degrees(np.arcsin(np.clip(2 * to["se"] / np.maximum(mag, 1e-300), 0, 1)))
        ap.errorbar(to["omega"], ph, yerr=dph, fmt="s", ms=4, color="tab:green", capsize=2)
    src = tru if tru and "C" in tru else pic
    if src and "C" in src:
        am.semilogx(src["omega"], db(src["C"]), color="tab:orange", lw=1, ls=":", label="C PID (as it runs)")
        ap.semilogx(src["omega"], deg(src["C"]), color="tab:orange", lw=1, ls=":")
    for entry, label, color in ((tru, "L = P·C true", _LOOP_COLORS["truth"]),
                                (pic, "L = P·C from the picture", _LOOP_COLORS["picture"])):
        if entry and "L" in entry:
            am.semilogx(entry["omega"], db(entry["L"]), color=color, lw=1.1, alpha=0.85, label=label)
            ap.semilogx(entry["omega"], deg(entry["L"]), color=color, lw=1.1, alpha=0.85)
    if "point" in d:
        pt = d["point"]
        rel = pt["P_rel"]
        m0 = 20 * math.log10(abs(pt["P"]))
        ref_curve = tru.get("P") if tru and "P" in tru else (pic["P"] if pic else None)
        ref_w = tru["omega"] if tru and "P" in tru else (pic["omega"] if pic else None)
        refd = float(np.interp(pt["omega"], ref_w, deg(ref_curve))) if ref_curve is not None else 0.0
        p0 = deg_near(pt["P"], refd)
        if rel is not None and rel < 1:
            yerr_m = [[-20 * math.log10(1 - rel)], [20 * math.log10(1 + rel)]]
            am.errorbar([pt["omega"]], [m0], yerr=yerr_m, fmt="o", color="k", ms=6, capsize=4,
                        label=f"P(jω̄) identified ± error bound ({rel * 100:.1f} %)")
            ap.errorbar([pt["omega"]], [p0], yerr=[math.degrees(math.asin(rel))], fmt="o", color="k", ms=6, capsize=4)
        else:
            am.plot([pt["omega"]], [m0], "o", color="k", ms=6, label="P(jω̄) identified")
            ap.plot([pt["omega"]], [p0], "o", color="k", ms=6)
        for a in (am, ap):
            a.axvline(pt["omega"], color="0.5", lw=0.8, ls="--")
    if pic and pic["omega"][-1] > pic["band"][1]:
        for a in (am, ap):
            a.axvspan(pic["band"][1], pic["omega"][-1], color="0.85", alpha=0.35, lw=0)
        am.text(pic["band"][1] * 1.05, 0.02, "picture extrapolated", transform=am.get_xaxis_transform(), fontsize=7, color="0.35")
    _bode_margins(am, ap, d)
    am.axhline(0, color="0.4", lw=0.7)
    ap.axhline(-180, color="0.4", lw=0.7)
    am.set_ylabel("magnitude (dB)")
    ap.set_ylabel("phase (deg)")
    ap.set_xlabel("ω (rad/s)")
    fig.suptitle("Bode: plant P, PID C and loop L" + (f" (ω̄ = {fmt(d['point']['omega'], 3)} rad/s dashed)" if "point" in d else "")
                 + "; margins at the crossovers (ringed)")
    for a in (am, ap):
        a.grid(True, which="both", alpha=0.3)
    _legend_above(am)
    if any(line.get_label() and not line.get_label().startswith("_") for line in ap.lines):
        _legend_above(ap)
    return fig


def _plot_bode(plt, result: TuneResult, path: Path) -> bool:
    return _saved(bode_figure, plt, result, path)


#: The colour of each loop's curve and margin marks on the Nyquist plot.
_NYQUIST_COLORS = {"truth": "tab:blue", "picture": "tab:green"}


def _nyquist_margins(ax: Any, d: Mapping[str, Any]) -> None:
    """The unit circle, and each loop's margins: the phase margin as the arc of the unit circle
    from −1 to where the loop crosses it, the gain margin as the loop's crossing of the
    negative real axis at −1/GM."""
    marks = d.get("margins", {})
    th = np.linspace(0, 2 * math.pi, 361)
    ax.plot(np.cos(th), np.sin(th), color="0.55", lw=0.8, ls=(0, (4, 3)), label="|L| = 1")
    names = {"picture": "picture", "truth": "true"}
    for key, m in marks.items():
        color = _NYQUIST_COLORS[key]
        if "pm_deg" in m:
            pm = math.radians(m["pm_deg"])
            arc = np.linspace(math.pi, math.pi + pm, 60)  # from −1, turning towards the crossing
            ax.plot(np.cos(arc), np.sin(arc), color=color, lw=2.4, alpha=0.8,
                    label=f"PM {m['pm_deg']:.3g}° ({names[key]} loop, {m['w_pm']:.3g} rad/s)")[0].set_gid(f"pm:{key}")
            ax.plot([math.cos(math.pi + pm)], [math.sin(math.pi + pm)], "o", mfc="none", color=color, ms=8)
        if "gm" in m and m["gm"] > 0:
            x = -1.0 / m["gm"]
            beyond = m.get("band_top") is not None and m["w_gm"] > m["band_top"]
            ax.plot([x], [0.0], "D", mfc="none", color=color, ms=7, mew=1.5,
                    label=f"GM {m['gm']:.3g}: −1/GM ({names[key]} loop, {m['w_gm']:.3g} rad/s"
                          + (", a bound above the band)" if beyond else ")"))[0].set_gid(f"gm:{key}")


def nyquist_figure(plt: Any, result: TuneResult) -> Any:
    """nyquist.png: the forbidden circle, the loops with frequency ticks, the unit circle and
    the margins, the loop point with its disc and tangent; beside it, a zoom on the point."""
    d = nyquist_data(result)
    if not any(k in d for k in ("circle", "point")) and not d["curves"]:
        return None
    pt = d.get("point")
    zoom = bool(pt and pt["radius"])
    if zoom:
        fig, (ax, ins) = plt.subplots(1, 2, figsize=(11, 7), width_ratios=[2.2, 1], layout="constrained")
    else:
        fig, ax = plt.subplots(figsize=(7, 7.5), layout="constrained")
    cc, r = d.get("circle", (None, None))
    th = np.linspace(0, 2 * math.pi, 361)
    if cc is not None:
        ax.fill(-cc + r * np.cos(th), r * np.sin(th), color="tab:red", alpha=0.12,
                label=f"forbidden circle (centre −{cc:.3g}, R {r:.3g})")
        ax.plot(-cc + r * np.cos(th), r * np.sin(th), color="tab:red", lw=1)
    span = max(2.5, (cc or 0) + (r or 0) + 0.5)
    if pt:
        span = max(span, abs(pt["L"].real) + 0.6, abs(pt["L"].imag) + 0.6)
    xlim, ylim = (-span, span * 0.6), (-span, span * 0.6)
    styles = {"truth": (_NYQUIST_COLORS["truth"], "true loop L(jω)"),
              "picture": (_NYQUIST_COLORS["picture"], "loop from the measured picture")}
    for key, (w, L) in d["curves"].items():
        color, label = styles[key]
        ax.plot(L.real, L.imag, color=color, lw=1.4 if key == "truth" else 1.1, ls="-" if key == "truth" else "--", label=label)
        labelled: list[complex] = []
        for x, z in frequency_ticks(w, L):
            if xlim[0] < z.real < xlim[1] and ylim[0] < z.imag < ylim[1]:
                ax.plot([z.real], [z.imag], ".", color=color, ms=6)
                if all(abs(z - q) > 0.06 * span for q in labelled):
                    labelled.append(z)
                    ax.annotate(f"{x:g}", (z.real, z.imag), textcoords="offset points",
                                xytext=(4, 3 if key == "truth" else -9), fontsize=7, color=color)
    _nyquist_margins(ax, d)
    if pt:
        L = pt["L"]
        if pt["radius"]:
            ax.add_patch(plt.Circle((L.real, L.imag), pt["radius"], color="k", alpha=0.18, lw=0))
            ax.add_patch(plt.Circle((L.real, L.imag), pt["radius"], fill=False, color="k", lw=0.8, ls=":"))
        ax.plot([L.real], [L.imag], "o", color="k", ms=4,
                label=f"loop point at ω̄ = {fmt(pt['omega'], 3)} rad/s" + (" ± error bound (disc)" if pt["radius"] else ""))
    tg = d.get("tangent")
    if pt and tg and abs(tg["dL"]) > 0:
        dL, L = tg["dL"], pt["L"]
        length = 0.35 * span
        u = dL / abs(dL)
        a, b = L - u * length * 0.5, L + u * length
        ax.plot([a.real, b.real], [a.imag, b.imag], color="tab:orange", lw=1.6, label="tangent dL/dω (arrow: ω rising)")
        ax.annotate("", xy=(b.real, b.imag), xytext=(L.real, L.imag),
                    arrowprops={"arrowstyle": "->", "color": "tab:orange", "lw": 1.6})
        if tg["dL_bound"] is not None:
            half = math.asin(min(1.0, tg["dL_bound"] / abs(dL)))
            ang = math.atan2(dL.imag, dL.real)
            fan = np.linspace(ang - half, ang + half, 40)
            xs = np.concatenate([[L.real], L.real + length * np.cos(fan), [L.real]])
            ys = np.concatenate([[L.imag], L.imag + length * np.sin(fan), [L.imag]])
            ax.fill(xs, ys, color="tab:orange", alpha=0.15, lw=0, label=f"slope bound (±{math.degrees(half):.0f}°)")
    ax.plot([-1], [0], "x", color="tab:red", ms=9, mew=2, label="−1")
    if zoom:
        _nyquist_zoom(plt, ins, d, span)
    ax.axhline(0, color="0.6", lw=0.6)
    ax.axvline(0, color="0.6", lw=0.6)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xlabel("Re L")
    ax.set_ylabel("Im L")
    ax.set_title("Nyquist: loop with the designed PID (ticks: ω in rad/s)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.09), ncol=2, fontsize=7, frameon=False)
    return fig


def _plot_nyquist(plt, result: TuneResult, path: Path) -> bool:
    return _saved(nyquist_figure, plt, result, path)


def _nyquist_zoom(plt: Any, ins: Any, d: Mapping[str, Any], span: float) -> None:
    """A zoom on the loop point, in its own axes beside the plot (never over its ticks or
    curves): its uncertainty disc, the tangent and its slope bound, the curves through it
    (the disc is a few per cent of |L|, a dot at full scale)."""
    pt, tg = d["point"], d.get("tangent")
    L, rad = pt["L"], pt["radius"]
    h = max(3 * rad, 0.02 * span)
    for key, (_w, Lc) in d["curves"].items():
        ins.plot(Lc.real, Lc.imag, color=_NYQUIST_COLORS[key], lw=1.2, ls="-" if key == "truth" else "--")
    ins.add_patch(plt.Circle((L.real, L.imag), rad, color="k", alpha=0.18, lw=0))
    ins.add_patch(plt.Circle((L.real, L.imag), rad, fill=False, color="k", lw=0.8, ls=":"))
    ins.plot([L.real], [L.imag], "o", color="k", ms=3)
    if tg and abs(tg["dL"]) > 0:
        u = tg["dL"] / abs(tg["dL"])
        a, b = L - u * 2 * h, L + u * 2 * h
        ins.plot([a.real, b.real], [a.imag, b.imag], color="tab:orange", lw=1.2)
        if tg["dL_bound"] is not None:
            half = math.asin(min(1.0, tg["dL_bound"] / abs(tg["dL"])))
            ang = math.atan2(tg["dL"].imag, tg["dL"].real)
            for sgn in (-1, 1):
                e = L + 2 * h * complex(math.cos(ang + sgn * half), math.sin(ang + sgn * half))
                ins.plot([L.real, e.real], [L.imag, e.imag], color="tab:orange", lw=0.8, ls=":")
    ins.set_xlim(L.real - h, L.real + h)
    ins.set_ylim(L.imag - h, L.imag + h)
    ins.set_aspect("equal")
    from matplotlib.ticker import MaxNLocator

    for axis in (ins.xaxis, ins.yaxis):
        axis.set_major_locator(MaxNLocator(5))
    ins.tick_params(labelsize=7)
    ins.set_xlabel("Re L", fontsize=8)
    ins.set_ylabel("Im L", fontsize=8)
    ins.set_title(f"zoom on the loop point: disc radius {rad:.2g}", fontsize=8)
    ins.grid(True, alpha=0.3)


def sine_figure(plt: Any, result: TuneResult) -> Any:
    """sine.png: the sine test in time from its start — every trace a deviation from the
    travel (the travel velocity, as the command shows it, removed and named)."""
    s = sine_data(result)
    if s is None:
        return None
    t = s["t"]
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True, layout="constrained")
    travel = s.get("u_offset")
    removed = (" (travel removed)" if travel is not None and abs(travel) > 1e-9 else "")
    for key, label in (("w", "reference w"), ("y", "measured y" + removed), ("u", "command u" + removed)):
        if key in s:
            a1.plot(t[: s[key].size], s[key], lw=1, label=label)
    if travel is None:
        how = "velocities as recorded, relative to the baseline (and the travel, if the joint travelled)"
    elif abs(travel) > 1e-9:
        how = f"the travel velocity ({travel:+.3g} rad/s) removed: deviations from the travel"
    else:
        how = "the joint at rest (no travel velocity to remove)"
    fig.suptitle(f"closed-loop sine test, from its start (paper Figs. 12–14)\n{how}", fontsize=11)
    if "e" in s:
        a2.plot(t[: s["e"].size], s["e"], lw=1, color="tab:red", label="error e = w − y")
    if "e_tr" in s:
        a3.plot(t[: s["e_tr"].size], s["e_tr"], lw=1.2, color="tab:purple", label="transient e_tr = e − steady state − bias")
    if "window_s" in s:
        a2.axvspan(*s["window_s"], color="tab:green", alpha=0.08, label="steady-state fit window")
    if "K_s" in s:
        for a in (a2, a3):
            a.axvline(s["K_s"], color="tab:green", lw=1, ls="--", label=f"K = {s['K_s']:.3g} s (slope sum ends)")
    for a in (a1, a2, a3):
        a.grid(True, alpha=0.3)
        a.set_ylabel("rad/s")
        if a.lines:
            a.legend(fontsize=7, loc="upper right")
    a1.set_ylabel("rad/s" + (" from the travel" if travel else ""))
    a3.set_xlabel("time from the start of the sine (s)")
    a3.set_xlim(0, float(t[-1]) if t.size else 1)
    return fig


def _plot_sine(plt, result: TuneResult, path: Path) -> bool:
    return _saved(sine_figure, plt, result, path)


def steps_figure(plt: Any, result: TuneResult) -> Any:
    """steps.png: the validation steps, velocity and command, each controller's in the
    step's direction; the legends above the plots, over no trace."""
    steps = step_data(result)
    if not steps:
        return None
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True, layout="constrained")
    a1.plot(steps[0]["t"], steps[0]["w"], color="k", lw=1, ls="--", label="reference step")
    colors = {"default": "tab:gray", "pid": "tab:blue"}
    for s in steps:
        m = s["metrics"]
        extra = f" (overshoot {fmt(m.overshoot_pct, 3)} %, IAE {fmt(m.iae, 3)} rad)" if m else ""
        a1.plot(s["t"][: s["y"].size], s["y"], lw=1.3, color=colors[s["name"]], label=s["label"] + extra)
        if "u" in s:
            a2.plot(s["t"][: s["u"].size], s["u"], lw=1.1, color=colors[s["name"]], label=f"command u, {s['label']}")
    a1.set_ylabel("velocity deviation (rad/s)")
    a2.set_ylabel("command deviation (rad/s)")
    a2.set_xlabel("time from the start of each step (s)")
    fig.suptitle("validation steps in the step's direction (paper Figs. 19–22)")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
        if a.lines:
            _legend_above(a, ncol=1)
    return fig


def _plot_steps(plt, result: TuneResult, path: Path) -> bool:
    return _saved(steps_figure, plt, result, path)


# -- HTML -----------------------------------------------------------------------------------

_CSS = ("body{font-family:sans-serif;max-width:1000px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:left}"
        "th{background:#f3f3f3}img{max-width:100%}figure{margin:1.5em 0}.ok{color:#137333}.bad{color:#b3261e}"
        "td.n{text-align:right;font-variant-numeric:tabular-nums}")

#: Units of the identification diagnostics (samples unless said).
_DIAG_UNITS = {
    "start": "sample", "stop": "sample", "window": "samples", "window_s": "s", "transient_length": "samples",
    "transient_length_s": "s", "bias": "rad/s", "noise_std": "rad/s", "se_P": "", "se_dP": "s",
    "se_S": "", "se_dS": "s", "dP_transient": "s", "se_dP_transient": "s", "dP_survey": "s",
    "se_dP_survey": "s", "amplitude": "rad/s", "period": "s",
}


def _rows(rows: Sequence[tuple[str, str]]) -> str:
    return "".join(f"<tr><td>{k}</td><td>{v}</td></tr>" for k, v in rows)


def _verdict_html(result: TuneResult) -> str:
    v = result.verdict
    ok = v.accepted
    head = f'<p class="{"ok" if ok else "bad"}"><b>Verdict: {"ACCEPTED" if ok else "REJECTED"}</b>'
    if v.beats_default is not None:
        head += " — " + ("tracks better than the robot's own controller" if v.beats_default
                         else "does not beat the robot's own controller (keep the default unless these margins are wanted)")
    head += "</p>"
    if v.reasons:
        head += "<ul>" + "".join(f"<li>{html.escape(r)}</li>" for r in v.reasons) + "</ul>"
    body = ""
    for name, c in v.checks.items():
        mark = '<span class="ok">pass</span>' if c.passed else '<span class="bad">FAIL</span>'
        body += (f"<tr><td>{html.escape(name)}</td><td>{fmt(c.what)}</td><td class=n>{fmt(c.value)}</td>"
                 f"<td class=n>{fmt(c.limit)}</td><td>{mark}</td></tr>")
    if body:
        head += ("<table><tr><th>check</th><th>what (unit)</th><th>value</th><th>limit</th><th>result</th></tr>"
                 f"{body}</table>")
    return "<h2>Verdict</h2>" + head


def _summary_rows(result: TuneResult) -> list[tuple[str, str]]:
    ident, pid = result.identification, result.pid
    j = result.joint
    ros = ROS2_JOINT_NAMES[j - 1] if 1 <= j <= 6 else None
    eb, dg = ident.error_bound, ident.diagnostics
    rows = [
        ("robot", fmt(result.robot) if result.robot else "—"),
        ("driver", fmt(result.driver.name)),
        ("joint", f"{fmt(j)} ({fmt(result.joint_name)}; UR ROS 2: {fmt(ros)})"),
        ("start pose", _pose_text(result)),
        ("sample period Ts (s)", fmt(_period(result))),
        ("test frequency ω̄ (rad/s)", fmt(ident.omega)),
        ("test gain C", fmt(ident.controller_gain)),
        ("sine amplitude A (rad/s)", fmt(dg.amplitude)),
        ("S(jω̄)", fmt(complex_value(ident.S))),
        ("dS/dω (s)", fmt(complex_value(ident.dS))),
        ("P(jω̄) identified", f"{fmt(ident.P.value)} (± {fmt(dg.se_P, 2)} s.e.)"),
        ("dP/dω identified (s)", f"{fmt(ident.dP.value)} (± {fmt(dg.se_dP, 2)} s.e.)"),
        ("error bound, bias + noise, ≥ 90 % (%)", f"P ± {fmt(eb.P_rel * 100, 3)}, dP/dω ± {fmt(eb.dP_rel * 100, 3)}"),
    ]
    if pid:
        rows += [
            ("PID (ISA) Kp, Ti (s), Td (s)", f"{fmt(pid.kp)}, {fmt(pid.ti)}, {fmt(pid.td)}"),
            ("parallel Ki (1/s), Kd (s)", f"{fmt(pid.ki)}, {fmt(pid.kd)}"),
            ("derivative filter N, setpoint weights b, c", f"{fmt(pid.n_filter)}, {fmt(pid.b)}, {fmt(pid.c)}"),
            ("third condition", fmt(pid.rule)),
            ("α (deg)", fmt(pid.alpha_deg)),
            ("loop point L(jω̄)", fmt(pid.L.value)),
            ("slope mismatch (deg)", fmt(pid.slope_mismatch_deg)),
            ("specification GM, PM (deg)", f"{fmt(pid.gm)}, {fmt(pid.pm_deg)}"),
        ]
        limits = [result.verdict.checks.get(k) for k in ("predicted_gm", "predicted_pm", "predicted_ms")]
        if all(c is not None for c in limits):
            rows.append(("accepted down to GM, PM (deg), Ms at most (the verdict's limits)",
                         ", ".join(fmt(c.limit) for c in limits if c is not None)))
        pr = pid.predicted
        if pr:
            rows.append(("predicted from the measured picture: GM, PM (deg), Ms", _margin_cells(pr)))
        else:
            rows.append(("predicted margins", "unknown (no survey measured the frequency picture): not certified"))
        if pid.setpoint_weight.reason:
            rows.append(("setpoint weight b: why", fmt(pid.setpoint_weight.reason)))
    else:
        rows.append(("PID", "no design"))
    truth = result.truth
    if truth:
        rows.append(("true P(jω̄), dP/dω (s) (driver's model)", f"{fmt(truth.P.value)}, {fmt(truth.dP.value)}"))
        rows.append(("true identification error P, dP/dω (%)",
                     f"{fmt(truth.P_rel_error * 100, 3)}, {fmt((truth.dP_rel_error or 0) * 100, 3)}"
                     " (for comparison only: the verdict never uses the truth)"))
        if truth.gm is not None or truth.pm_deg is not None or truth.no_crossing or truth.unknown:
            rows.append(("true GM, PM (deg), Ms", _margin_cells(truth)))
    oc = result.omega_choice
    if oc and oc.reason:
        rows.append(("ω̄ chosen", fmt(oc.reason)))
    rows.append(("robot motion time (s)", fmt(result.motion_time, 3)))
    return rows


def _noise_html(result: TuneResult) -> str:
    if result.pid is None:
        return ""
    u = result.pid.uncertainty

    def pct(v: float | None) -> str:
        return fmt(None if v is None else v * 100, 2)

    rows = [("Kp (%)", pct(u.kp_rel_std)), ("Ti (%)", pct(u.ti_rel_std)), ("Td (%)", pct(u.td_rel_std)),
            ("perturbed points with no acceptable design (%)", pct(u.infeasible_fraction)),
            ("Monte Carlo samples", fmt(u.samples))]
    return ("<h2>Noise sensitivity</h2><p>Relative standard deviation (1σ) of the PID over KC designs from P and "
            f"dP/dω perturbed by their standard errors.</p><table>{_rows(rows)}</table>")


def _validation_html(result: TuneResult) -> str:
    val = result.validation
    if val is None:
        return ""
    steps = {n: m for n, m in (("default", val.default), ("pid", val.pid)) if m is not None}
    metrics = [("overshoot_pct", "overshoot (%)"), ("rise_time", "rise time 10–90 % (s)"),
               ("settling_time", "settling time (s)"), ("iae", "IAE (rad)"), ("final_error", "final error (rad/s)"),
               ("band_pct", "settling band (%)")]
    label = {"default": "robot's own controller", "pid": "tuned PID"}
    head = "".join(f"<th>{label[n]}</th>" for n in steps)
    body = "".join(
        f"<tr><td>{text}</td>" + "".join(f"<td class=n>{fmt(getattr(m, key))}</td>" for m in steps.values()) + "</tr>"
        for key, text in metrics
    )
    intro = f"<p>Velocity step {fmt(val.step)} rad/s" + (f", travelling at {fmt(val.travelling)} rad/s" if val.travelling else "") + ".</p>"
    skipped = f"<p class=bad>{html.escape(val.skipped)}</p>" if val.skipped else ""
    return f"<h2>Validation (step tests)</h2>{intro}{skipped}<table><tr><th>metric</th>{head}</tr>{body}</table>"


def _notes_html(result: TuneResult) -> str:
    notes = [n for n in result.notes if n]
    notes += [f"design: {n}" for n in (result.pid.notes if result.pid else []) if n]
    if not notes:
        return ""
    return "<h2>Notes</h2><ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>"


def _diag_html(result: TuneResult) -> str:
    """Every diagnostic the identification recorded, with its unit, then the error bound's terms."""
    rows = []
    for k, v in result.identification.diagnostics.model_dump(mode="json").items():
        unit = _DIAG_UNITS.get(k)
        name = f"{html.escape(str(k))} ({unit})" if unit else html.escape(str(k))
        rows.append((name, fmt(v)))
    terms = result.identification.error_bound_terms.model_dump(mode="json")
    rows += [(f"error bound term {html.escape(str(k))} (relative)", fmt(v)) for k, v in terms.items()]
    return f"<h2>Identification diagnostics</h2><table>{_rows(rows)}</table>"


def _title(result: TuneResult) -> str:
    robot = f"{result.robot} " if result.robot else ""
    return f"urtune report — {robot}joint {fmt(result.joint)} ({fmt(result.joint_name)})"


def write_report(result: TuneResult, directory: str | Path, *, up: str | None = None) -> Path:
    """Write one joint's plots and index.html; returns index.html.
    `up`: a link back to the top-level index, when there is one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    images = []
    for name, fn, caption in (
        ("bode.png", _plot_bode, "Bode: measured picture and tones, identified point with its error bound, truth, PID and loop"),
        ("nyquist.png", _plot_nyquist, "Nyquist: forbidden circle, loop with frequency ticks, loop point with its uncertainty disc and "
                                       "tangent"),
        ("sine.png", _plot_sine, "Closed-loop sine test: w, y, u, e and the transient, from the sine's start"),
        ("steps.png", _plot_steps, "Validation steps: velocity and command, robot's own controller vs tuned PID"),
    ):
        (out / name).unlink(missing_ok=True)  # a stale plot from an earlier report never shows
        if fn(plt, result, out / name):
            images.append((name, caption))
    figs = "".join(
        f'<figure><img src="{n}" alt="{html.escape(c)}"><figcaption>{html.escape(c)}</figcaption></figure>'
        for n, c in images
    )
    title = _title(result)
    back = f'<p><a href="{html.escape(up)}">← all joints</a></p>' if up else ""
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title><style>{_CSS}</style></head><body>
{back}<h1>{title}</h1>
{_verdict_html(result)}
<h2>Summary</h2><table>{_rows(_summary_rows(result))}</table>
{_validation_html(result)}
{_noise_html(result)}
{_notes_html(result)}
{figs}
{_diag_html(result)}
</body></html>
"""
    index = out / "index.html"
    index.write_text(page, encoding="utf-8")
    return index


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("._") or "robot"


def _failed_pose_deg(r: FailedRun) -> list[float] | None:
    """The start pose a failed run's partial record holds (degrees), if any."""
    q = r.record.get("start_pose")
    if isinstance(q, list) and q and all(_num(v) is not None for v in q):
        return [math.degrees(float(v)) for v in q]
    driver = r.record.get("driver")
    q = driver.get("extra", {}).get("pose_deg") if isinstance(driver, dict) and isinstance(driver.get("extra"), dict) else None
    if isinstance(q, list) and q and all(_num(v) is not None for v in q):
        return [float(v) for v in q]
    return None


def _any_pose_deg(r: TuneResult | FailedRun) -> list[float] | None:
    return _pose_deg(r) if isinstance(r, TuneResult) else _failed_pose_deg(r)


def _any_pose_text(r: TuneResult | FailedRun) -> str:
    q = _any_pose_deg(r)
    return "—" if q is None else "(" + ", ".join(f"{v:.0f}" for v in q) + ")°"


def report_dir_names(results: Sequence[TuneResult | FailedRun]) -> list[str]:
    """The relative directory of each result's page in a multi-result report:
    `[robot/]joint<N>-<name>`, with `-pose<k>` when one robot's joint appears at more than
    one pose (k counts that joint's poses in order), and `-<i>` for any remaining clash."""
    keys = []
    for r in results:
        robot = "/".join(_slug(p) for p in str(r.robot or "").split("/") if p)
        base = f"joint{r.joint}" + (f"-{_slug(str(r.joint_name))}" if r.joint_name else "")
        pose = tuple(round(v, 3) for v in (_any_pose_deg(r) or []))
        keys.append((robot, base, pose))
    names, seen = [], set()
    for i, (robot, base, pose) in enumerate(keys):
        poses = list(dict.fromkeys(p for rb, b, p in keys if rb == robot and b == base))
        name = base + (f"-pose{poses.index(pose) + 1}" if len(poses) > 1 else "")
        full = f"{robot}/{name}" if robot else name
        if full in seen:
            full = f"{full}-{i}"
        seen.add(full)
        names.append(full)
    return names


def _index_row(r: TuneResult | FailedRun, link: str) -> str:
    """One row of the multi-result index: a TuneResult's gains and verdict, or a failed run's reason."""
    if isinstance(r, TuneResult):
        verdict = '<span class="ok">accepted</span>' if r.verdict.accepted else '<span class="bad">rejected</span>'
        omega: float | None = r.omega
        pid, val = r.pid, r.validation
        gains = [fmt(getattr(pid, k)) if pid else "—" for k in ("kp", "ti", "td", "b")]
        iae = [fmt(m.iae) if m else "—" for m in ((val.pid, val.default) if val else (None, None))]
    else:
        verdict = f'<span class="bad">aborted: {html.escape(str(r.aborted))}</span>' if r.aborted else "—"
        omega, gains, iae = _num(r.record.get("omega")), ["—"] * 4, ["—", "—"]
    return (f"<tr><td>{fmt(r.robot) if r.robot else '—'}</td><td>{fmt(r.joint)} ({fmt(r.joint_name)})</td>"
            f"<td>{_any_pose_text(r)}</td><td class=n>{fmt(omega)}</td>"
            + "".join(f"<td class=n>{g}</td>" for g in gains)
            + f"<td class=n>{iae[0]} / {iae[1]}</td><td>{verdict}</td><td>{link}</td></tr>")


def write_reports(results: Sequence[TuneResult | FailedRun], directory: str | Path) -> Path:
    """Write the report of every result and return the top-level index.html. One result:
    its page is DIR/index.html. Several: DIR/index.html links each joint's page, written to
    the subdirectory `report_dir_names` gives. A FailedRun (a failed robot, an aborted
    joint's partial record) gets no page but a row saying so."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    if len(results) == 1 and isinstance(results[0], TuneResult):
        return write_report(results[0], out)
    rows = []
    for r, name in zip(results, report_dir_names(results)):
        link = "—"
        if isinstance(r, TuneResult):
            depth = name.count("/") + 1
            joint_page = write_report(r, out / name, up="../" * depth + "index.html")
            link = f'<a href="{html.escape(joint_page.relative_to(out).as_posix())}">report</a>'
        rows.append(_index_row(r, link))
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>urtune report</title><style>{_CSS}</style></head><body>
<h1>urtune report — {len(results)} joint{'s' if len(results) != 1 else ''}</h1>
<table><tr><th>robot</th><th>joint</th><th>start pose</th><th>ω̄ (rad/s)</th><th>Kp</th><th>Ti (s)</th><th>Td (s)</th>
<th>b</th><th>IAE PID / default (rad)</th><th>verdict</th><th>page</th></tr>
{''.join(rows)}</table>
</body></html>
"""
    index = out / "index.html"
    index.write_text(page, encoding="utf-8")
    return index
