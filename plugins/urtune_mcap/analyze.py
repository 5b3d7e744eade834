"""Offline analysis of a recorded sine test: identify P, dP/dω and design the KC PID
without re-running the experiment.

Two sources:

* an urtune session log: joint, ω̄, test gain and the design settings come from the
  recorded spec, the reference from the reference channel, the measurement from the
  joint states (each can be overridden);
* a rosbag2 MCAP file (profile "ros2"): `sensor_msgs/msg/JointState` for the measured
  joint velocity and a `std_msgs/msg/Float64MultiArray` velocity command (a forward
  velocity controller). Samples are paired per command (the latest measurement stamped
  at or before each command) on the command's nominal grid. With a P test controller
  u = C·(w − y) the reference is rebuilt as w = u/C + y; C, ω̄, the amplitude and the
  start of the sine are found from the data unless given. When the command itself is
  the sine (C ≈ 0 from the data, or `open_loop=True`), the open-loop test is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from urtune.engine.plan import travel_direction, travel_velocities
from urtune.errors import ConfigError, IdentificationError
from urtune.messages import UR_JOINT_NAMES
from urtune.method.pipeline import SineTest

__all__ = ["SineRecord", "from_session_log", "from_rosbag", "analyze_record", "analyze_path", "load_record", "ROS_UR_JOINTS"]

#: Joint names of the ROS 2 UR driver, in the order of its forward velocity controller.
ROS_UR_JOINTS = (
    "shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
    "wrist_1_joint", "wrist_2_joint", "wrist_3_joint",
)


@dataclass
class SineRecord:
    """One joint's sine test on a uniform grid, ready for identification."""

    source: str  # "urtune log" | "rosbag2"
    joint: str
    t: np.ndarray
    reference: np.ndarray  # w (closed loop) or the input u (open loop)
    measurement: np.ndarray  # y, measured joint velocity
    omega: float
    test_gain: float | None  # None: open-loop test
    amplitude: float
    start: int  # index of the sine's first sample
    spec: dict[str, Any] = field(default_factory=dict)  # the recorded TuneSpec (a ROS 2 bag: none, tune's defaults)
    notes: list[str] = field(default_factory=list)  # how each quantity was found
    drift: bool = False  # the joint travelled through the test (urtune's velocity offset)
    at: int | None = None  # where P is read: the sample where the joint passed its start pose
    complete: bool = True  # False: the window is shorter than the recorded spec planned
    step_limits: tuple[float, float] | None = None  # the engine's velocity and acceleration limits (urtune logs)
    late: np.ndarray | None = None  # per sample: the command the robot ran minus the recorded one (urtune logs)
    survey: Any = None  # the survey before the sine, as its fit reads it (urtune.method.pipeline.SurveyTest)
    resurveys: tuple[Any, ...] = ()  # the surveys tune repeated after the sine (an uncertain margin), as their fit reads them
    sample_period: float | None = None  # the controller's period as the driver declared it (urtune logs)

    @property
    def period(self) -> float:
        """The sample period: the driver's (urtune logs: the engine designed with it), else the grid's step."""
        return self.sample_period if self.sample_period is not None else float(self.t[1] - self.t[0])


# -- sine detection ------------------------------------------------------------------------

def _fit_at(x: np.ndarray, omega_d: float) -> tuple[np.ndarray, float]:
    n = np.arange(x.size, dtype=float)
    X = np.column_stack([np.sin(omega_d * n), np.cos(omega_d * n), np.ones_like(n)])
    coef, *_ = np.linalg.lstsq(X, x, rcond=None)
    r = x - X @ coef
    return coef, float(r @ r)


def estimate_frequency(x: np.ndarray, period: float) -> float:
    """ω̄ (rad/s) of the dominant sine in `x`: FFT peak, refined by least squares."""
    from scipy.optimize import minimize_scalar

    x = np.asarray(x, dtype=float) - float(np.mean(x))
    if x.size < 16 or not np.any(x):
        raise IdentificationError("too few samples or no signal to find the test frequency in")
    nfft = 1 << int(math.ceil(math.log2(x.size * 8)))
    spec = np.abs(np.fft.rfft(x * np.hanning(x.size), nfft))
    spec[0] = 0.0
    k = int(np.argmax(spec))
    w0 = 2 * math.pi * k / nfft  # rad/sample
    dw = 2 * math.pi / nfft * 2
    res = minimize_scalar(lambda w: _fit_at(x, w)[1], bounds=(max(w0 - dw, 1e-6), min(w0 + dw, math.pi - 1e-6)),
                          method="bounded", options={"xatol": 1e-12})
    w = float(res.x)
    # polish: the IEEE-1057 four-parameter fit (Gauss-Newton in ω), to machine precision
    n = np.arange(x.size, dtype=float)
    for _ in range(8):
        s_, c_ = np.sin(w * n), np.cos(w * n)
        coef, *_ = np.linalg.lstsq(np.column_stack([s_, c_, np.ones_like(n)]), x, rcond=None)
        J = n * (coef[0] * c_ - coef[1] * s_)
        coef4, *_ = np.linalg.lstsq(np.column_stack([s_, c_, np.ones_like(n), J]), x, rcond=None)
        step = float(coef4[3])
        if not math.isfinite(step) or abs(step) > dw:
            break
        w += step
        if abs(step) < 1e-15 * max(w, 1e-300):
            break
    return w / period


def _core(a: int, b: int, spp: float) -> tuple[int, int]:
    """The middle of an active run [a, b]: start and end transients trimmed off."""
    trim = int(max(0.1 * (b - a), spp))
    if b - a - 2 * trim < 2 * spp:
        trim = max(int((b - a - 2 * spp) / 2), 0)
    return a + trim, b - trim


def _active(x: np.ndarray, frac: float = 0.05) -> tuple[int, int]:
    scale = float(np.max(np.abs(x)))
    idx = np.flatnonzero(np.abs(x) > frac * scale)
    if scale == 0 or idx.size == 0:
        raise IdentificationError("no sine found: the signal is zero")
    return int(idx[0]), int(idx[-1])


def locate_sine(x: np.ndarray, omega_d: float, *, start: int | None = None,
                amplitude: float | None = None) -> tuple[int, int, float]:
    """(start, stop, amplitude) of x ≈ A·sin(Ω·(k − start)) from rest: the zero-phase
    sample nearest the onset, the end where the fit stops explaining x, and A."""
    a, b = _active(x)
    seg = x[a:b + 1]
    coef, _ = _fit_at(seg, omega_d)
    s, c = coef[0], coef[1]  # x ≈ s sin(Ω m) + c cos(Ω m), m = k − a
    amp = math.hypot(s, c) if amplitude is None else float(amplitude)
    if start is None:
        phi = math.atan2(c, s)  # x ≈ A sin(Ω m + φ) → zero phase at m = −φ/Ω (mod period)
        spp = 2 * math.pi / omega_d
        m0 = (-phi / omega_d) % spp
        if m0 > spp / 2:
            m0 -= spp
        start = max(a + int(round(m0)), 0)
    # the stop: where x stops following the sine (search around the last active sample)
    spp_i = max(int(round(2 * math.pi / omega_d)), 4)
    best, stop = math.inf, b + 1
    hi = min(x.size, b + 1 + spp_i)
    win = x[start:hi]
    for cand in range(max(b - 1, start + 1), min(b + 1 + spp_i // 2, x.size) + 1):
        n = np.arange(win.size, dtype=float)
        model = np.where(n < cand - start, amp * np.sin(omega_d * n), 0.0)
        err = float(np.sum((win - model) ** 2))
        if err < best - 1e-15 * (1 + best):
            best, stop = err, cand
    return start, stop, amp


def _synth(n: int, omega_d: float, start: int, stop: int, amp: float) -> np.ndarray:
    k = np.arange(n, dtype=float)
    w = amp * np.sin(omega_d * (k - start))
    w[: start] = 0.0
    w[stop:] = 0.0
    return w


# -- urtune session logs -------------------------------------------------------------------

def _joint_index(joint: str | int | None, names: tuple[str, ...]) -> int | None:
    if joint is None:
        return None
    text = str(joint).strip()
    if text.isdigit():
        i = int(text) - 1
        if not 0 <= i < len(names):
            raise ConfigError(f"--joint {text}: the paper's 1-based joint number must be 1..{len(names)}")
        return i
    for cand in (names, UR_JOINT_NAMES, ROS_UR_JOINTS):
        if text in cand:
            return cand.index(text)
    raise ConfigError(f"--joint {text!r}: not a joint of this log ({', '.join(names)}) nor a number 1..{len(names)}")


def _check_spacing(path: Any, t: np.ndarray, phase: str, unmatched: int) -> None:
    """The sine window must be on the controller's uniform grid: name the gaps if not."""
    dt = np.diff(t)
    ts = float(np.median(dt))
    bad = np.flatnonzero(np.abs(dt - ts) > 1e-6 * ts + 1e-12)
    if bad.size == 0:
        return
    shown = ", ".join(f"samples {k}→{k + 1} (t = {t[k]:.4f} → {t[k + 1]:.4f} s, {dt[k] / ts:.3g} periods)"
                      for k in bad[:3])
    more = f" and {bad.size - 3} more" if bad.size > 3 else ""
    why = (f"; {unmatched} reference(s) had no recorded joint state" if unmatched
           else "; the controller's data packages for those cycles were missed (a loaded host or network)")
    raise ConfigError(
        f"{path}: the {phase!r} window is not equally spaced ({ts * 1e3:.4g} ms period): {shown}{more}{why}. "
        "A frequency response cannot be estimated across a gap: re-run the test on an unloaded machine "
        "(the driver's missed-cycle count in the session's stats says whether it was clean), "
        "or, for a truncated file, run `urtune log recover` first"
    )


def _finite_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def _planned_samples(log: Any, phase: str, t0: float, spec: dict[str, Any], omega: float | None,
                     period: float) -> tuple[int, str] | None:
    """How many sine samples the run starting at `t0` planned: the engine's own count in
    that phase's event (`data.samples`; the last such event at or before t0, so each joint
    of a multi-joint session has its own), else periods·2π/(ω̄·Ts) from a spec with
    numbers; None when unknown."""
    event = None
    for ev in log.events:
        if ev.kind == "phase" and ev.phase == phase and ev.t <= t0 + 1e-9:
            event = ev
    if event is not None:
        n, periods = event.data.get("samples"), event.data.get("periods")
        if isinstance(n, int) and not isinstance(n, bool) and n > 0:
            return n, (f"{periods:g} periods" if isinstance(periods, (int, float)) else "the plan")
    try:
        periods, w = float(spec["periods"]), float(spec["omega"] if omega is None else omega)
    except (KeyError, TypeError, ValueError):
        return None
    if not (math.isfinite(periods) and math.isfinite(w) and periods > 0 and w > 0):
        return None
    return int(round(periods * 2 * math.pi / (w * period))), f"{periods:g} periods"


def _check_complete(log: Any, phase: str, t0: float, spec: dict[str, Any], n: int, period: float, allow: bool,
                    notes: list[str]) -> bool:
    """Whether the sine window (from `t0`) is as long as the run planned; a shorter one (a
    killed, aborted or recovered run) is refused unless `allow`, then flagged in `notes`."""
    plan = _planned_samples(log, phase, t0, spec, None, period)
    if plan is None:
        return True  # no plan recorded: nothing to compare with
    planned, what_planned = plan
    if n >= planned - 1:
        return True
    what = (f"the sine window holds {n} samples of the {planned} ({what_planned}) the run planned: "
            "the test was cut short (killed, aborted, or a recovered log)")
    if not allow:
        raise ConfigError(f"{log.path}: {what}; pass --allow-incomplete to analyse it anyway")
    notes.append(f"INCOMPLETE TEST: {what}; analysed anyway (--allow-incomplete)")
    return False


def from_session_log(log: Any, *, joint: str | int | None = None, omega: float | None = None,
                     test_gain: float | None = None, allow_incomplete: bool = False) -> SineRecord:
    """The sine test of an urtune log (`urtune_mcap.log.SessionLog`), all read from the log:
    the engine's own inputs rebuilt cycle by cycle (`loop.phase_runs`) — the baseline from
    the pre-roll, the measurement relative to it and to the travel velocity, the late
    commands, the survey before the sine — so the pipeline sees what `tune` saw. A sine
    window shorter than the recorded spec planned is refused unless `allow_incomplete`."""
    from .loop import phase_runs

    info = log.driver_info
    names = info.joint_names
    notes: list[str] = []
    if not log.references:
        raise ConfigError(f"{log.path}: the log has no reference channel data: no sine test recorded")
    j, spec = _joint_and_spec(log, joint, names, notes)
    runs = phase_runs(log, j)
    if not runs:
        raise ConfigError(f"{log.path}: no reference recorded for joint {names[j]}")
    k_sine = _sine_run(runs)
    sine = runs[k_sine]
    k_pre = next((k for k in range(k_sine - 1, -1, -1) if runs[k].phase == "pre_roll"), None)
    before = runs[(k_pre + 1 if k_pre is not None else 0):k_sine]
    if len(sine.t) < 8:
        raise ConfigError(f"{log.path}: too few reference samples matched to joint states ({len(sine.t)})")
    _check_spacing(log.path, np.asarray(sine.t), sine.phase, sine.unmatched)
    complete = _check_complete(log, sine.phase, sine.t[0], spec, len(sine.t), info.period, allow_incomplete, notes)
    notes.append(f"sine window: phase {sine.phase!r}, {len(sine.t)} samples from t = {sine.t[0]:.4f} s"
                 + (f" (the last of {sum(r.phase == sine.phase for r in runs)}: late commands restarted it)"
                    if sum(r.phase == sine.phase for r in runs) > 1 else ""))
    pre = runs[k_pre] if k_pre is not None else None
    baseline = _baseline(pre)
    q0 = pre.q0 if pre is not None else tuple(log.states[0].q)
    tuned = _tune_spec(spec)
    # the engine travels (a velocity offset) when its spec says so on this driver; a log of
    # another writer (no travel phase) is taken at rest
    reversed_ = any(r.phase == "travel_back" for r in before)
    v0 = tuned.travel_velocity(info) * travel_direction(info, q0, j) if reversed_ and tuned is not None else 0.0
    travelled = bool(v0)
    sine_v = -v0  # the sine runs travelling back
    y_a = np.asarray(sine.relative(baseline + sine_v))
    t_a, w_a = np.asarray(sine.t), np.asarray(sine.w)
    period = info.period
    omega = _test_omega(log, j, spec, sine.t[0], w_a, period, omega, notes)
    survey_gain, sine_gain = _recorded_gains(log, sine.t[0])
    if test_gain is None and sine_gain is not None:
        test_gain = sine_gain
        notes.append(f"test gain C = {test_gain:g} as the run chose it (its 'test gain' event)")
    if test_gain is None:
        if "test_gain" in spec:
            test_gain = float(spec["test_gain"])
            notes.append(f"test gain C = {test_gain:g} from the recorded spec")
        else:
            raise ConfigError(f"{log.path}: no test gain recorded: give --test-gain")
    start, _, amp = locate_sine(w_a, omega * period)
    test = SineTest.from_loop(sine.t, sine.w, y_a, sine.u, sine.lag, sine.q, q0[j], omega, test_gain, travelled)
    if travelled:
        notes.append(f"the joint travelled through the test at {sine_v:+.3g} rad/s: drift fit, P at the start pose")
    late = int(np.count_nonzero(test.late)) if test.late is not None else 0
    if late:
        notes.append(f"{late} sine samples ran a late command: their response is modelled out, as tune does")
    gain = survey_gain if survey_gain is not None else test_gain
    planned = _recorded_multisine(log, sine.t[0])
    survey = _survey(before, baseline, v0, tuned, period, gain, notes, planned) if tuned is not None else None
    resurveys = _resurveys(runs[k_sine + 1:], baseline, v0, tuned, period, gain, notes, planned) if survey is not None else ()
    lim = _step_limits(spec, info)
    return SineRecord("urtune log", names[j], t_a, w_a, y_a, float(omega), float(test_gain), amp, start,
                      spec, notes, drift=travelled, at=test.at, complete=complete, step_limits=lim, late=test.late,
                      survey=survey, resurveys=resurveys, sample_period=period)


def _joint_and_spec(log: Any, joint: str | int | None, names: tuple[str, ...],
                    notes: list[str]) -> tuple[int, dict[str, Any]]:
    """The joint to analyse (given, else the recorded spec's, else the first referenced) and
    its recorded spec (a multi-joint session records one per joint)."""
    j = _joint_index(joint, names)
    spec = log.spec or {}
    if j is not None:
        for cand in log.specs:
            try:
                if "joint" in cand and _joint_index(cand["joint"], names) == j:
                    return j, cand
            except ConfigError:
                continue
        return j, spec
    if "joint" in spec:
        j = _joint_index(spec["joint"], names)
        assert j is not None
        notes.append(f"joint {names[j]} from the recorded spec")
        return j, spec
    j = log.references[0].joint
    notes.append(f"joint {names[j]} from the reference channel")
    return j, spec


def _sine_run(runs: list[Any]) -> int:
    """The run the engine identified from: the last 'sine' (a sine restarted after late
    commands in its transient is identified from its last attempt), else the first run whose
    phase names a sine or a test."""
    k = next((k for k in range(len(runs) - 1, -1, -1) if runs[k].phase.lower() == "sine"), None)
    if k is not None:
        return k
    return next((k for k, r in enumerate(runs) if "sine" in r.phase.lower() or "test" in r.phase.lower()), 0)


def _baseline(pre: Any) -> float:
    """The velocity baseline the engine subtracted: the mean of the pre-roll's states and
    the state after them, as the engine averaged (0 without a pre-roll)."""
    if pre is None or not pre.qd:
        return 0.0
    ys = list(pre.qd) + ([pre.next_qd] if pre.next_qd is not None else [])
    return float(np.mean(np.asarray(ys)))


def _tune_spec(spec: dict[str, Any]) -> Any:
    """The recorded spec as a TuneSpec (None when it is not one: a log not written by tune)."""
    from urtune.spec import load_spec

    try:
        return load_spec(spec)
    except ConfigError:
        return None


def _recorded_gains(log: Any, t0: float) -> tuple[float | None, float | None]:
    """The test gains the run's survey and sine ran at (its last 'test gain' event before the
    sine; (None, None) for a log without one)."""
    found: tuple[float | None, float | None] = (None, None)
    for ev in log.events:
        if ev.kind == "info" and ev.message == "test gain" and ev.t <= t0 and _finite_number(ev.data.get("sine")) \
                and _finite_number(ev.data.get("survey")):
            found = (float(ev.data["survey"]), float(ev.data["sine"]))
    return found


def _recorded_multisine(log: Any, t0: float) -> Any:
    """The multisine the run planned for its noise (its last 'survey plan' event before the
    sine: a noisy joint's survey is not the spec's), or None (the spec's survey)."""
    from urtune.method.survey import Multisine

    found = None
    for ev in log.events:
        if ev.kind == "info" and ev.message == "survey plan" and ev.t <= t0 and isinstance(ev.data.get("multisine"), dict):
            try:
                found = Multisine.from_dict(ev.data["multisine"])
            except (KeyError, TypeError, ValueError):
                found = None
    return found


def _test_omega(log: Any, j: int, spec: dict[str, Any], t0: float, w: np.ndarray, period: float,
                omega: float | None, notes: list[str]) -> float:
    """ω̄: given, else the recorded spec's, else the one the run chose (its 'omega' event or
    its result), else found from the reference."""
    if omega is not None:
        return float(omega)
    if _finite_number(spec.get("omega")):
        notes.append(f"ω̄ = {float(spec['omega']):g} rad/s from the recorded spec")
        return float(spec["omega"])
    chosen = None
    for ev in log.events:  # the choice this joint's run announced before its sine
        if ev.kind == "info" and ev.message == "omega" and ev.t <= t0 and _finite_number(ev.data.get("omega")):
            chosen = float(ev.data["omega"])
    if chosen is None:
        chosen = next((r.get("omega") for r in reversed(log.results) if isinstance(r, dict)
                       and r.get("joint") == j + 1 and _finite_number(r.get("omega"))), None)
    if chosen is not None:
        notes.append(f"ω̄ = {chosen:g} rad/s as the run chose it (the spec said 'auto')")
        return float(chosen)
    found = estimate_frequency(w[w != 0] if np.count_nonzero(w) > 16 else w, period)
    notes.append(f"ω̄ = {found:.6g} rad/s found from the reference")
    return found


def _survey(before: list[Any], baseline: float, v0: float, spec: Any, period: float, test_gain: float,
            notes: list[str], planned: Any = None) -> Any:
    """The survey the run made before its sine, as its fit reads it (None when there was
    none, or it is not whole): the slope is then combined with the survey's, as tune does."""
    from urtune.method.pipeline import SurveyTest, survey_multisine
    from urtune.spec import TRAVEL_RAMP, TRAVEL_SETTLE

    k = next((k for k in range(len(before) - 1, -1, -1) if before[k].phase == "survey"), None)
    # the travel out before it (surveys given up by their watchdog and their settles between)
    k_out = next((i for i in range(k - 1, -1, -1) if before[i].phase == "travel_out"), None) if k else None
    if k is None or k_out is None or any(r.phase != "survey" and not r.phase.startswith(("survey_unstable", "survey_settle"))
                                         for r in before[k_out + 1:k]):
        return None
    survey, settle = before[k], before[k_out]
    ms = planned if planned is not None else survey_multisine(spec, period, test_gain)
    speeds = travel_velocities(0.0, v0, TRAVEL_RAMP, TRAVEL_SETTLE, period)
    if len(survey.t) != int(round(ms.duration / period)) or len(settle.t) != len(speeds) or survey.unmatched:
        notes.append("the survey in the log is not whole: the slope is the transient's alone")
        return None
    settle_y = settle.relative([baseline + v for v in speeds])
    notes.append("the survey refitted from the log: its slope combined with the transient's, as tune does"
                 + (" (the multisine the run planned for its noise)" if planned is not None else ""))
    return SurveyTest.from_loop(settle.u, settle_y, survey.t, survey.w, survey.relative(baseline + v0), survey.u,
                                survey.lag, v0, ms, test_gain)


def _resurveys(after: list[Any], baseline: float, v0: float, spec: Any, period: float, test_gain: float,
               notes: list[str], planned: Any = None) -> tuple[Any, ...]:
    """The surveys tune repeated after its sine because a predicted margin was uncertain
    (`urtune.engine.experiment.measure_again`: each a 'resurvey_out' travel, then a 'survey'),
    as their fit reads them; tune averaged their pictures with the first one's. A repeat that
    is not whole ends the list (tune used none after it)."""
    from urtune.method.pipeline import SurveyTest, survey_multisine
    from urtune.spec import TRAVEL_RAMP, TRAVEL_SETTLE

    out: list[Any] = []
    ms = planned if planned is not None else survey_multisine(spec, period, test_gain)  # the first survey's, as tune
    speeds = travel_velocities(0.0, v0, TRAVEL_RAMP, TRAVEL_SETTLE, period)
    for k in range(len(after) - 1):
        settle, survey = after[k], after[k + 1]
        if settle.phase != "resurvey_out" or survey.phase != "survey":
            continue
        if len(survey.t) != int(round(ms.duration / period)) or len(settle.t) != len(speeds) or survey.unmatched:
            notes.append("a repeated survey in the log is not whole: left out, as tune left it out")
            break
        settle_y = settle.relative([baseline + v for v in speeds])
        out.append(SurveyTest.from_loop(settle.u, settle_y, survey.t, survey.w, survey.relative(baseline + v0), survey.u,
                                        survey.lag, v0, ms, test_gain))
    if out:
        notes.append(f"{len(out)} repeated survey{'s' if len(out) > 1 else ''} after the sine (an uncertain predicted "
                     "margin) refitted and averaged with the first, as tune did")
    return tuple(out)


def _step_limits(spec: dict[str, Any], info: Any) -> tuple[float, float] | None:
    """The velocity and acceleration limits the engine ran the recorded spec under (None
    when the recorded spec is not a valid one)."""
    from urtune.spec import load_spec

    try:
        lim = load_spec(spec).effective_limits(info)
    except ConfigError:
        return None
    return lim["velocity"], lim["acceleration"]


# -- rosbag2 -------------------------------------------------------------------------------

def _ros_messages(path: Path, topics: set[str]) -> tuple[dict[str, list[tuple[int, Any]]], dict[str, str], str]:
    from mcap_ros2.decoder import DecoderFactory
    from mcap.records import Channel, Message, Schema

    from .scan import open_scan

    s = open_scan(path, allow_incomplete=True)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    decoders: dict[int, Any] = {}
    factory = DecoderFactory()
    out: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
    types: dict[str, str] = {}
    for rec in s.records:
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
            sch = schemas.get(rec.schema_id)
            types[rec.topic] = sch.name if sch else ""
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None or ch.topic not in topics:
                continue
            dec = decoders.get(ch.id)
            if dec is None:
                sch = schemas.get(ch.schema_id)
                try:
                    dec = factory.decoder_for(ch.message_encoding, sch)
                except Exception as exc:  # a damaged message definition
                    raise ConfigError(f"{path}: topic {ch.topic}: bad message definition ({exc})") from None
                if dec is None:
                    raise ConfigError(f"{path}: topic {ch.topic}: cannot decode encoding {ch.message_encoding!r}")
                decoders[ch.id] = dec
            try:
                out[ch.topic].append((rec.log_time, dec(rec.data)))
            except Exception as exc:  # CDR decoding of a damaged message
                raise ConfigError(f"{path}: topic {ch.topic}: message cannot be decoded ({exc})") from None
    note = "" if s.ok else f"the bag is incomplete ({s.problem}); using what is intact"
    return out, types, note


def from_rosbag(path: str | Path, *, state_topic: str = "/joint_states",
                command_topic: str = "/forward_velocity_controller/commands", joint: str | int | None = None,
                command_index: int | None = None, omega: float | None = None, test_gain: float | None = None,
                amplitude: float | None = None, start: float | None = None,
                open_loop: bool = False) -> SineRecord:
    """The sine test of a rosbag2 MCAP: measurement from JointState, command from a
    Float64MultiArray; whatever is not given is found from the data (see `notes`)."""
    p = Path(path)
    msgs, types, note = _ros_messages(p, {state_topic, command_topic})
    notes = [note] if note else []
    for topic, want in ((state_topic, "sensor_msgs/msg/JointState"), (command_topic, "std_msgs/msg/Float64MultiArray")):
        if topic not in types:
            have = ", ".join(f"{t} ({ty})" for t, ty in sorted(types.items())) or "none"
            raise ConfigError(f"{p}: no topic {topic!r} in the bag (topics: {have})")
        if types[topic] != want:
            raise ConfigError(f"{p}: topic {topic!r} is {types[topic] or 'untyped'}, expected {want}")
        if not msgs[topic]:
            raise ConfigError(f"{p}: topic {topic!r} has no messages")
    states, cmds = msgs[state_topic], msgs[command_topic]
    names = tuple(states[0][1].name)
    if joint is None:
        raise ConfigError(f"{p}: give --joint (one of {', '.join(names)})")
    jtext = str(joint)
    if jtext in names:
        js = names.index(jtext)
    else:
        ji = _joint_index(jtext, ROS_UR_JOINTS)
        assert ji is not None
        if ROS_UR_JOINTS[ji] not in names:
            raise ConfigError(f"--joint {jtext!r}: not in the JointState names ({', '.join(names)})")
        js = names.index(ROS_UR_JOINTS[ji])
    jname = names[js]
    if command_index is None:
        if jname not in ROS_UR_JOINTS:
            raise ConfigError(f"joint {jname!r} is not a UR joint name: give --command-index (its position in the command array)")
        command_index = ROS_UR_JOINTS.index(jname)
        notes.append(f"command index {command_index} ({jname} in UR controller order)")
    # measurement: (stamp ns, velocity)
    st_t, st_v = [], []
    for log_ns, m in states:
        if tuple(m.name) != names:
            try:
                k = list(m.name).index(jname)
            except ValueError:
                continue
        else:
            k = js
        stamp = int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec)
        if len(m.velocity) <= k:
            raise ConfigError(f"{p}: {state_topic} has no velocity for {jname}")
        st_t.append(stamp if stamp > 0 else log_ns)
        st_v.append(float(m.velocity[k]))
    order = np.argsort(np.asarray(st_t), kind="stable")
    st_t_a = np.asarray(st_t, dtype=np.int64)[order]
    st_v_a = np.asarray(st_v)[order]
    c_t = np.asarray([ns for ns, _ in cmds], dtype=np.int64)
    try:
        u = np.asarray([float(m.data[command_index]) for _, m in cmds])
    except IndexError:
        raise ConfigError(f"{p}: {command_topic} has fewer than {command_index + 1} values per message") from None
    # pair each command with the latest measurement stamped at or before it
    idx = np.searchsorted(st_t_a, c_t, side="right") - 1
    ok = idx >= 0
    c_t, u, y, m_t = c_t[ok], u[ok], st_v_a[idx[ok]], st_t_a[idx[ok]]
    if c_t.size < 32:
        raise ConfigError(f"{p}: only {c_t.size} commands could be paired with a measurement")
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
        raise ConfigError(f"{p}: the command or the measured velocity of {jname} has NaN/infinite samples")
    # the controller's clock: the measurement stamps of the paired samples
    period = float(np.median(np.diff(m_t))) * 1e-9
    if not period > 0:
        raise ConfigError(f"{p}: measurement timestamps do not advance")
    repeats = int(np.count_nonzero(np.diff(m_t) == 0))
    jitter = float(np.max(np.abs(np.diff(c_t) * 1e-9 - period)))
    notes.append(f"sample period {period * 1e3:.6g} ms from the measurement stamps "
                 f"(command jitter up to {jitter * 1e3:.3g} ms"
                 + (f", {repeats} commands reused a measurement" if repeats else "") + ")")
    t = np.arange(c_t.size) * period
    a, b = _active(u)
    if test_gain is None and not open_loop:
        # no test gain: only an open-loop test (the command is the sine itself) can be read
        om = omega if omega is not None else estimate_frequency(u[a:b + 1], period)
        ca, cb = _core(a, b, 2 * math.pi / (om * period))
        om = omega if omega is not None else estimate_frequency(u[ca:cb + 1], period)
        _, resid = _fit_at(u[a:b + 1], om * period)
        if resid > 1e-6 * float(np.sum(u[a:b + 1] ** 2)):
            raise ConfigError(
                f"{p}: the command on {command_topic} is not a plain sine, so this is a closed-loop "
                "test: give --test-gain C (the P gain of the test controller u = C·(w − y))"
            )
        open_loop = True
        notes.append("the command is the sine itself: open-loop test (no --test-gain)")
    x_src = u if open_loop else u / float(test_gain) + y  # the input sine / the rebuilt reference
    if not open_loop:
        notes.append(f"reference rebuilt as w = u/C + y with C = {test_gain:g}")
        a, b = _active(x_src)
    if omega is None:  # rough from the whole active run, then exact from its steady middle
        omega = estimate_frequency(x_src[a:b + 1], period)
        ca, cb = _core(a, b, 2 * math.pi / (omega * period))
        omega = estimate_frequency(x_src[ca:cb + 1], period)
        notes.append(f"ω̄ = {omega:.8g} rad/s found from the data")
    omega_d = omega * period
    start_i = None if start is None else int(round(start / period))
    k0, k1, amp = locate_sine(x_src, omega_d, start=start_i, amplitude=amplitude)
    if open_loop:
        test_gain = None
    notes.append(f"sine: amplitude {amp:.6g}, start t = {k0 * period:.4f} s, {(k1 - k0) * omega_d / (2 * math.pi):.3g} periods")
    x = _synth(t.size, omega_d, k0, k1, amp)
    return SineRecord("rosbag2", jname, t, x, y, float(omega), test_gain, amp, k0, {}, notes)


# -- analysis ------------------------------------------------------------------------------

def analyze_record(rec: SineRecord, *, gm: float | None = None, pm: float | None = None) -> dict[str, Any]:
    """Identify P and dP/dω from the record and design the KC PID with the one design
    pipeline `tune` runs (`urtune.method.pipeline`): the record's spec (a ROS 2 bag: tune's
    defaults), `gm`/`pm` overriding it; a JSON-ready dict."""
    from urtune.engine.experiment import one_blas_thread
    from urtune.method.pipeline import StepLimits

    spec = _design_spec(rec, gm, pm)
    lim = spec.limits
    limits = StepLimits(*rec.step_limits) if rec.step_limits else StepLimits(lim.max_velocity, lim.max_acceleration)
    with one_blas_thread():  # as tune runs: the surveys' least squares to the last bit
        outcome = _design(rec, spec, limits)
    out: dict[str, Any] = {
        "source": rec.source,
        "joint": rec.joint,
        "omega": rec.omega,
        "test_gain": rec.test_gain,
        "amplitude": rec.amplitude,
        "period": rec.period,
        "start_s": float(rec.t[min(rec.start, rec.t.size - 1)]),  # driver time of the sine start
        "notes": list(rec.notes),
        "complete": rec.complete,
        "design": {"gm": spec.gm, "pm": spec.pm, "third_condition": spec.third_condition,
                   "ti_ratio": spec.ti_ratio, "discrete_design": spec.discrete_design, "n_filter": spec.n_filter},
        "identification": outcome.identification(),
        "pid": outcome.pid,
    }
    if outcome.error is not None:
        out["design_error"] = outcome.error
    return out


def _design(rec: SineRecord, spec: Any, limits: Any) -> Any:
    """The pipeline's outcome on the record: open loop without a test gain; closed loop with
    the survey's picture — averaged with the surveys tune repeated after the sine, as tune
    did (a repeat whose fit or average fails ends them)."""
    from urtune.method.identify import identify_open_loop
    from urtune.method.pipeline import design_from_point, design_pipeline, fit_survey
    from urtune.method.repeat import average_pictures

    try:
        if rec.test_gain is None:
            fp = identify_open_loop(rec.t, rec.reference, rec.measurement, rec.omega)
            return design_from_point(spec, fp, rec.period, None, limits)
        sine = SineTest(rec.t, rec.reference, rec.reference - rec.measurement, rec.omega, rec.test_gain,
                        drift=rec.drift, at=rec.at if rec.drift else None, late=rec.late)
        picture = None
        if rec.survey is not None:
            pictures = [fit_survey(rec.survey)]
            picture = pictures[0]
            for again in rec.resurveys:
                try:
                    new = fit_survey(again)
                    picture = average_pictures([*pictures, new])
                except IdentificationError:
                    break
                pictures.append(new)
        return design_pipeline(spec, sine, rec.period, picture, limits)
    except IdentificationError as exc:
        raise ConfigError(f"identification failed: {exc}") from None


def _design_spec(rec: SineRecord, gm: float | None, pm: float | None) -> Any:
    """The TuneSpec the design runs on: the recorded one (an urtune log) or tune's defaults
    (a ROS 2 bag), with `gm`/`pm` given on the command line taking its place."""
    from urtune.spec import load_spec

    data = dict(rec.spec)
    if gm is not None:
        data["gm"] = gm
    if pm is not None:
        data["pm"] = pm
    return load_spec(data)


def load_record(path: str | Path, **options: Any) -> SineRecord:
    """The SineRecord of an urtune log or a rosbag2 MCAP file (told apart by the profile)."""
    try:
        return _load_record(path, **options)
    except IdentificationError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    except (np.linalg.LinAlgError, FloatingPointError, ZeroDivisionError) as exc:  # degenerate data
        raise ConfigError(f"{path}: the recorded sine cannot be analysed ({exc})") from None


def _load_record(path: str | Path, **options: Any) -> SineRecord:
    from .log import SessionLog
    from .recorder import LOG_PROFILE
    from .scan import open_scan

    p = Path(path)
    s = open_scan(p, allow_incomplete=True)
    assert s.header is not None
    if s.header.profile == LOG_PROFILE:
        if not s.ok:
            raise ConfigError(f"{p}: {s.problem}; run `urtune log recover {p}` first")
        log = SessionLog.from_scan(s)
        for key in ("state_topic", "command_topic", "command_index", "amplitude", "start", "open_loop"):
            if options.get(key) not in (None, False):
                raise ConfigError(f"--{key.replace('_', '-')} applies to ROS 2 bags, not to urtune logs")
        rec = from_session_log(log, joint=options.get("joint"), omega=options.get("omega"),
                               test_gain=options.get("test_gain"),
                               allow_incomplete=bool(options.get("allow_incomplete")))
    else:
        del s
        clean = {k: v for k, v in options.items() if v is not None and k != "allow_incomplete"}
        rec = from_rosbag(p, **clean)
    return rec


def analyze_path(path: str | Path, **options: Any) -> dict[str, Any]:
    """Analyse an urtune log or a rosbag2 MCAP file: identification and KC design."""
    gm, pm = options.pop("gm", None), options.pop("pm", None)
    return analyze_record(load_record(path, **options), gm=gm, pm=pm)
