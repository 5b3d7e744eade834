"""Human summaries of results for the terminal, written for someone who does not know KC.

A tune's summary says, in this order: the verdict in one line; the PID to run, with units,
its form, period, filter and setpoint weights; where and how that PID runs; the validation
against the robot's own controller; then the technical details of the measurement and the
design, each with a few words of what it means. Numbers are rounded to what is significant
(the measured ones to their error bounds); the JSON keeps every digit.
"""

from __future__ import annotations

import math
from typing import Any

from urtune.app.margin_text import margin_text, margins_line
from urtune.calibration import AUTO_MS_FACTOR, MARGIN_TOLERANCE, SURPLUS
from urtune.messages import complex_value
from urtune.spec import applied_limits
from urtune.results import PidResult, TuneResult, Validation

__all__ = ["format_tune", "format_kc", "format_validation", "sig", "complex_text"]

#: How the PID is wired, for every summary that shows one.
PID_FORM = "u = Kp·(b·r − y) + (Kp/Ti)·∫(r − y)dt + Kp·Td·d(c·r − y)/dt, the derivative filtered by Td/N"


# -- numbers ------------------------------------------------------------------------------

def sig(x: Any, n: int = 3) -> str:
    """`x` to `n` significant digits, plain (0.0963, 18.3, 1.77) unless very small or large."""
    if x is None:
        return "-"
    x = float(x)
    if not math.isfinite(x):
        return str(x)
    if x == 0:
        return "0"
    mag = math.floor(math.log10(abs(x)))
    r = round(x, n - 1 - mag)
    if r != 0 and math.floor(math.log10(abs(r))) != mag:  # 0.09999 → 0.10, not 0.100
        mag = math.floor(math.log10(abs(r)))
    if -4 <= mag < 6:
        text = f"{round(x, n - 1 - mag):.{max(n - 1 - mag, 0)}f}"
        return "0" if float(text) == 0 else text
    return f"{x:.{n - 1}e}"


def _digits(rel: float | None, default: int = 3) -> int:
    """Significant digits a relative error bound leaves: 20 % → 2, 5 % → 3, 0.1 % → 4 (at most 5)."""
    if rel is None or not math.isfinite(rel) or rel <= 0:
        return default
    return max(2, min(5, 1 + math.ceil(-math.log10(rel))))


def complex_text(z: Any, digits: int = 3) -> str:
    """A complex number ({re, im}, a results.Complex or a number) with `digits` significant digits of its modulus on both parts."""
    value = complex_value(z)
    if value is None:
        return "-"
    re_, im = value.real, value.imag
    mod = math.hypot(re_, im)
    if mod == 0 or not math.isfinite(mod):
        return f"{re_:+g}{im:+g}j"
    decimals = digits - 1 - math.floor(math.log10(mod))
    if decimals <= 6:
        d = max(decimals, 0)
        parts = [round(v, d) for v in (re_, im)]
        parts = [0.0 if v == 0 else v for v in parts]  # no "-0.000"
        return f"{parts[0]:+.{d}f}{parts[1]:+.{d}f}j"
    return f"{re_:+.{digits - 1}e}{im:+.{digits - 1}e}j"


def _pct(x: float | None) -> str:
    if x is None:
        return "-"
    if abs(x) < 0.0005:
        return "< 0.1 %"
    return f"{x * 100:.0f} %" if x >= 0.095 else f"{x * 100:.1f} %"


def _pm(x: float | None) -> str:
    text = _pct(x)
    return text if text.startswith(("<", "-")) else f"±{text}"


def _overshoot(x: float | None) -> str:
    if x is None:
        return "-"
    return f"{x:.0f} %" if abs(x) >= 9.5 else f"{x:.1f} %"


def _fixed(x: float | None, resolution: float) -> str:
    """`x` to a fixed absolute resolution (float noise below it prints as 0)."""
    if x is None:
        return "-"
    decimals = max(0, -math.floor(math.log10(resolution)))
    v = round(float(x), decimals)
    return "0" if v == 0 else f"{v:.{decimals}f}"


def _seconds(t: float | None) -> str:
    if t is None:
        return "-"
    return f"{t * 1000:.3g} ms" if t < 0.1 else f"{sig(t, 3)} s"


# -- the parts of a summary ---------------------------------------------------------------

def _verdict_line(r: TuneResult) -> list[str]:
    v = r.verdict
    head = f"joint {r.joint} ({r.joint_name}) on {r.driver.name}"
    if v.accepted:
        beats = v.beats_default
        tail = ("; the PID tracks better than the robot's own controller" if beats
                else "; but it does not beat the robot's own controller's step: keep the default unless you need the margins"
                if beats is False else "")
        caveats = []
        if v.not_certified:
            caveats.append(f"MARGINS NOT CERTIFIED — {v.not_certified.split(': ', 1)[-1]}")
        if v.not_validated:
            caveats.append(f"NOT VALIDATED ON THE ARM — {v.not_validated.split(': ', 1)[-1]}")
        if caveats:
            return [f"{head}: ACCEPTED on the measured data, " + "; ".join(caveats)]
        return [f"{head}: ACCEPTED — every check on the measured data passed{tail}"]
    lines = [f"{head}: REJECTED — do not use this PID as it is:"]
    lines += [f"  - {why}" for why in v.reasons]
    return lines


def _spec_line(r: TuneResult) -> list[str]:
    """What was asked, what the design aimed at, and what the verdict accepts (its limits as
    applied: 95 % of the asked margins, raised by the error bound of P; Ms within its factor)."""
    checks = r.verdict.checks
    gm_c, pm_c, ms_c = (checks.get(k) for k in ("predicted_gm", "predicted_pm", "predicted_ms"))
    pid = r.pid
    if pid is None or gm_c is None or pm_c is None:
        return []
    gm, pm = r.spec.gm, r.spec.pm
    if r.omega_choice is not None:
        gap = pid.R - abs(pid.Cc - 1.0)
        ms_design = f", Ms ≤ {AUTO_MS_FACTOR / gap:.2f}" if gap > 0 else ""
        aim = (f"designed for GM {gm:g}, PM {pm:g}° (with {round((SURPLUS - 1) * 100):g} % to spare on the"
               f" measured picture: GM ≥ {SURPLUS * gm:.3g}, PM ≥ {SURPLUS * pm:.3g}°{ms_design})")
    else:
        aim = f"designed for GM {gm:g}, PM {pm:g}° at the given ω̄ (KC puts the loop on the circle of exactly these)"
    ms = f", Ms ≤ {ms_c.limit:.3g}" if ms_c is not None else ""
    return [f"  margins: {aim}, accepted down to GM {gm_c.limit:.3g}, PM {pm_c.limit:.4g}°{ms}"
            f" (the verdict's limits: {MARGIN_TOLERANCE * 100:g} % of the asked margins, and never within the prediction's"
            " own error of instability)"]


def _gain_lines(kp: float, ti: float, td: float, ki: float, kd: float, n: int, *, velocity: bool = True) -> list[str]:
    """Kp, Ti, Td with units and their parallel-form equivalents."""
    kp_unit = ", (rad/s) of command per (rad/s) of velocity error" if velocity else " (the output per unit of error)"
    ki_unit = ": (rad/s) per rad of integrated error" if velocity else ""
    kd_unit = ": (rad/s) per (rad/s²)" if velocity else ""
    return [
        f"  Kp = {sig(kp, n):<10} proportional gain{kp_unit}",
        f"  Ti = {sig(ti, n) + ' s':<10} integral time    (parallel form: Ki = Kp/Ti = {sig(ki, n)} 1/s{ki_unit})",
        f"  Td = {sig(td, n) + ' s':<10} derivative time  (parallel form: Kd = Kp·Td = {sig(kd, n)} s{kd_unit})",
    ]


def _filter_text(td: float, n: float, ts: float) -> str:
    """The derivative filter as it runs at Ts: its time constant Td/N, and when that is
    shorter than one sample, that it is (the discrete filter, backward Euler, is then a pole
    at z = Td/(Td + N·Ts) below 0.5: it smooths the derivative over less than a sample)."""
    tau = td / n
    text = f"derivative filter time constant Td/N = {_seconds(tau)}"
    if td > 0 and tau < ts:
        pole = td / (td + n * ts)
        text += (f", shorter than one sample (Ts = {_seconds(ts)}): as it runs, the filter is a pole at z = {pole:.2g},"
                 " smoothing the derivative over less than a sample")
    return text


def _form_lines(pid: PidResult, r: TuneResult) -> list[str]:
    ts = pid.period
    nf = pid.n_filter or r.spec.n_filter
    b, c = pid.b, pid.c
    why = pid.setpoint_weight.reason
    lines = [f"  b = {b:g}, c = {c:g}   setpoint weights on the proportional and the derivative term"
             + (f" ({why})" if why else "") + ("; c = 0: the derivative acts on the measurement only" if c == 0 else "")]
    if ts:
        lines.append(f"  Ts = {_seconds(ts)}  the period it was designed for and must run at ({1 / ts:g} Hz);"
                     f" N = {nf:g}: {_filter_text(pid.td, nf, ts)}")
    else:
        lines.append(f"  designed as the ideal continuous PID (no period); derivative filter N = {nf:g} when it runs")
    lines.append(f"  form: ISA, two degrees of freedom: {PID_FORM}; KC third condition {pid.rule}")
    return lines


def _where_lines(r: TuneResult, pid: PidResult) -> list[str]:
    j = r.joint - 1
    ts = pid.period or r.driver.period
    vlim = None
    try:
        vlim = applied_limits(r.spec.limits, r.driver.limits, j)["velocity"]
    except IndexError:
        pass
    lim = f", limited to ±{vlim:.3g} rad/s" if vlim else ""
    return [
        "where it runs: on the PC, as an outer velocity loop around the robot's own joint servo, every Ts"
        + (f" ({_seconds(ts)})" if ts else ""),
        f"  in:  the velocity reference r and the measured velocity y of joint {r.joint} ({r.joint_name}), rad/s",
        f"  out: the joint velocity command u, rad/s{lim}, sent as speedj over RTDE on a real UR"
        " (the driver's velocity command elsewhere)",
        "  UR's own servo gains cannot be changed: this PID wraps around them."
        " `urtune validate --pid RESULT.json` runs it again, at any pose.",
    ]


def _validation_lines(val: Validation, own: str = "robot's own") -> list[str]:
    step = float(val.step or 0.05)
    travel = val.travelling
    head = (f"validation: a {step:g} rad/s velocity step" + (f" while travelling at {travel:g} rad/s" if travel else "")
            + f", the {own} controller alone vs with the PID")
    rows = [head, f"  {'':<20}{own:>15}{'PID':>15}"]
    d, p = val.default, val.pid
    for key, label, fmt in (
        ("overshoot_pct", "overshoot", _overshoot),
        ("rise_time", "rise time 10–90 %", lambda x: "-" if x is None else f"{sig(x, 2)} s"),
        ("settling_time", "settling time", lambda x: "-" if x is None else f"{sig(x, 2)} s"),
        ("iae", "IAE", lambda x: "-" if x is None else f"{sig(x, 2)} rad"),
        ("final_error", "final error", lambda x: "-" if x is None else f"{_fixed(x, step / 100)} rad/s"),
    ):
        rows.append(f"  {label:<20}{fmt(getattr(d, key)):>15}{fmt(getattr(p, key)) if p else '(not run)':>15}")
    if val.skipped:
        rows.append(f"  {val.skipped}")
    return rows


def _detail_lines(r: TuneResult) -> list[str]:
    ident, pid = r.identification, r.pid
    dg, eb = ident.diagnostics, ident.error_bound
    nP, ndP = _digits(eb.P_rel), _digits(eb.dP_rel)
    lines = ["details (how it was measured and designed):"]
    ch = r.omega_choice
    if ch:
        lines.append(f"  test frequency ω̄ = {sig(ch.omega, 3)} rad/s, chosen automatically: {ch.reason}")
    else:
        lines.append(f"  test frequency ω̄ = {ident.omega:g} rad/s, as given")
    A = dg.amplitude
    lines.append(f"  sine test: amplitude {sig(A, 2) if A else '-'} rad/s of velocity reference, test gain"
                 f" C = {ident.controller_gain:g} (the P controller that closes the loop during the test)")
    lines.append(f"  P(jω̄)  = {complex_text(ident.P, nP)} ± {_pct(eb.P_rel)}"
                 "   the joint's frequency response at ω̄: measured velocity per commanded velocity")
    lines.append(f"  dP/dω  = {complex_text(ident.dP, ndP)} s ± {_pct(eb.dP_rel)}"
                 "   how P changes with frequency (from the sine's start-up transient and the survey)")
    lines.append(f"  S(jω̄)  = {complex_text(ident.S, nP)}   the test loop's sensitivity 1/(1 + P·C):"
                 " tracking error per reference at ω̄")
    lines.append(f"  dS/dω  = {complex_text(ident.dS, ndP)} s   its slope, summed from the start-up transient")
    lines.append("  (± : error bounds meant to cover bias and noise with ≥ 90 % probability)")
    K, Ks = dg.transient_length, dg.transient_length_s
    lines.append(f"  transient: K = {K} samples ({sig(Ks, 2)} s)"
                 " of the sine's start summed for the slope, cut where it has died into the noise")
    floor = 1e-6 * float(A or 0.1)  # below this a "noise" is float rounding
    noise = float(dg.noise_std)
    lines.append(("  noise: none measurable" if noise < floor else f"  noise {sig(noise, 2)} rad/s rms")
                 + f"; bias {_fixed(dg.bias, max(noise / 10, floor))} rad/s"
                 " (the constant part of the error, fitted with the sine)")
    if pid:
        lines.append(f"  KC design: the loop L = P·C is placed on the circle round −1 whose points all have gain margin"
                     f" {pid.gm:g} and phase margin {pid.pm_deg:g}° (centre −{sig(pid.Cc, 3)}, radius {sig(pid.R, 3)}), at"
                     f" α = {pid.alpha_deg:.1f}° along it, L(jω̄) = {complex_text(pid.L, 3)}")
        mis = abs(float(pid.slope_mismatch_deg or 0.0))
        lines.append("  the loop is tangent to the circle there, as KC asks: "
                     + ("slope mismatch < 0.01°" if mis < 0.01 else f"slope mismatch {mis:.2f}° (limit 1°)"))
        pr = pid.predicted
        if pr:
            lines.append(f"  predicted with the PID as it runs, from the measured frequency picture: {margins_line(pr)}"
                         " (how much the loop amplifies disturbances at worst)")
        else:
            lines.append("  predicted margins: unknown (no survey measured the frequency picture): not certified —"
                         " a tune with the survey on certifies them")
        u = pid.uncertainty
        if u.kp_rel_std is not None:
            lines.append(f"  uncertainty of the PID: Kp {_pm(u.kp_rel_std)}, Ti {_pm(u.ti_rel_std)},"
                         f" Td {_pm(u.td_rel_std)} (1σ: redesigning from P and dP/dω within their error bounds, and an automatic"
                         " ω̄ a scan step either side)"
                         + (f"; {u.infeasible_fraction * 100:.0f} % of those had no design"
                            if u.infeasible_fraction else ""))
        for note in pid.notes:
            lines.append(f"  design note: {note}")
    t = r.truth
    if t and pid and (t.gm is not None or t.pm_deg is not None or t.no_crossing or t.unknown):
        lines.append(f"  true loop (from the driver's own model, for comparison only: the verdict never uses it):"
                     f" gain margin {margin_text(t, 'gm')}, phase margin {margin_text(t, 'pm_deg')},"
                     f" Ms {margin_text(t, 'ms', digits=3)}")
    if t:
        lines.append(f"  true identification error: P {_pct(t.P_rel_error)}, dP/dω {_pct(t.dP_rel_error)}")
    lines += _limits_lines(r)
    lines.append(f"  robot motion time {r.motion_time:.1f} s")
    env = r.envelope
    if env is not None:
        lines.append(f"  peak joint velocity {env.measured_velocity:.3g} rad/s measured, ≤ {env.peak_velocity:.3g} "
                     f"rad/s announced (the {env.fastest} command and the servo's overshoot; enforced)")
    for n in r.notes:
        lines.append(f"  note: {n}")
    return lines


def _limits_lines(r: TuneResult) -> list[str]:
    """The limits the run applied to the joint (`urtune.spec.applied_limits`: the tighter of
    the spec's and the driver's own, what the engine enforced), each saying whose it was."""
    j = r.joint - 1
    try:
        lim = applied_limits(r.spec.limits, r.driver.limits, j)
    except IndexError:
        return []
    sp, dr = r.spec.limits, r.driver.limits

    def whose(value: float, spec_value: float | None, driver_value: float | None, unit: str) -> str:
        if driver_value is None or (spec_value is not None and spec_value <= driver_value):
            other = f"; driver {driver_value:.3g}" if driver_value is not None and driver_value != spec_value else ""
            return f"{value:.3g} {unit} (spec{other})"
        return f"{value:.3g} {unit} (the driver's; spec {spec_value:.3g})" if spec_value is not None else \
            f"{value:.3g} {unit} (the driver's)"

    parts = [f"velocity ±{whose(lim['velocity'], sp.max_velocity, dr.velocity[j], 'rad/s')}",
             f"acceleration ±{whose(lim['acceleration'], sp.max_acceleration, dr.acceleration[j], 'rad/s²')}",
             f"excursion ±{lim['excursion']:.3g} rad from the start pose (spec)"]
    if math.isfinite(lim["effort"]):
        parts.append(f"effort ±{whose(lim['effort'], sp.max_effort, dr.effort[j] if dr.effort else None, 'N·m')}")
    return [f"  limits applied to joint {r.joint} (the tighter of the spec's and the driver's own; enforced while it "
            "moved): " + ", ".join(parts)]


def _given(z: dict[str, float]) -> str:
    """A complex number the user gave, echoed as given (to 6 digits)."""
    return f"{z['re']:+.6g}{z['im']:+.6g}j"


def _deg(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f}°"


# -- the summaries ------------------------------------------------------------------------

def format_tune(r: TuneResult, label: str = "") -> str:
    """The terminal summary of one TuneResult: verdict, PID, where it runs, validation,
    then the technical details."""
    pid = r.pid
    lines = [*_verdict_line(r), *_spec_line(r)]
    if pid:
        lines += ["", f"the tuned PID for joint {r.joint} ({r.joint_name}):"]
        lines += _gain_lines(pid.kp, pid.ti, pid.td, pid.ki, pid.kd, 3) + _form_lines(pid, r)
        lines += [""] + _where_lines(r, pid)
    else:
        lines.append("  no PID was designed (see the reasons above)")
    if r.validation:
        lines += [""] + _validation_lines(r.validation)
    lines += [""] + _detail_lines(r)
    return "\n".join(f"{label}{x}" if x else x for x in lines)


def format_kc(d: dict[str, Any]) -> str:
    """Summary of a stand-alone KC design (the point is given exactly: 4 digits)."""
    pid = d["pid"]
    ts = pid.get("period")
    how = (f"the discrete PID that runs at Ts = {_seconds(ts)} with derivative filter N = {pid.get('n_filter'):g}" if ts
           else "the ideal continuous PID")
    mis = abs(float(pid.get("slope_mismatch_deg") or 0.0))
    return "\n".join([
        f"KC design at ω̄ = {d['omega']:g} rad/s from P(jω̄) = {_given(d['P'])}, dP/dω = {_given(d['dP'])} s;"
        f" {how}, ISA form, third condition {pid.get('rule', '-')}:",
        *_gain_lines(pid["kp"], pid["ti"], pid["td"], pid["ki"], pid["kd"], 4, velocity=False),
        f"  the loop L = P·C sits on the circle round −1 of gain margin {pid['gm']:g} and phase margin {pid['pm_deg']:g}°"
        f" (centre −{sig(pid['Cc'], 5)}, radius {sig(pid['R'], 5)}) at α = {pid['alpha_deg']:.1f}°,"
        f" L(jω̄) = {complex_text(pid['L'], 4)}, tangent to it ("
        + ("slope mismatch < 0.01°)" if mis < 0.01 else f"slope mismatch {mis:.2f}°)"),
    ])


def format_validation(r: dict[str, Any]) -> str:
    """Summary of `urtune validate`: the PID run and the step tests."""
    p = r["pid"]
    head = (f"joint {r['joint']}: PID Kp = {sig(p['kp'], 3)} (rad/s)/(rad/s), Ti = {sig(p['ti'], 3)} s,"
            f" Td = {sig(p['td'], 3)} s, b = {p.get('b', 1):g}, c = {p.get('c', 0):g}"
            f" (ISA form{', derivative on the measurement' if not p.get('c') else ''},"
            f" at Ts = {_seconds(r['driver']['period'])})")
    lines = [head]
    v = r.get("verdict") or {}
    gate = r.get("gate") or {}
    if v:
        lines.append(f"verdict: {'ACCEPTED' if v.get('accepted') else 'REJECTED — do not use this PID as it is'}")
        lines += [f"  - {why}" for why in v.get("reasons", [])]
    if gate:
        lines.append(f"source: {gate.get('source', '?')}")
        pm = r.get("predicted") or {}
        if pm:
            lines.append(f"predicted from {gate.get('picture', '?')}: {margins_line(pm)}")
    if r.get("validation"):
        lines += _validation_lines(Validation.model_validate(r["validation"]))
    lines += [f"  note: {n}" for n in r.get("notes", [])]
    return "\n".join(lines)
