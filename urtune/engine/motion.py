"""The arm's motion in the phases of an experiment: the pre-roll at rest, travel at a
velocity offset, the multisine survey, the closed-loop single sine (restarted in place when
late commands spoil its transient), the post-roll, holding still or reversing while a
computation runs, and the return to the start pose. Each runs cycle by cycle through the
`CycleLoop` (which monitors every cycle) and records its own trace.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, TypeVar

import numpy as np

from urtune.calibration import (MAX_SENSITIVITY, SURVEY_GROWING, SURVEY_GROWTH, SURVEY_GROWTH_FLOOR,
                                SURVEY_MAX_MOTION, SURVEY_RING_FLOOR, SURVEY_SOFT_SENSITIVITY)
from urtune.engine.offload import compute_while_moving
from urtune.engine.plan import RETURN_GAIN, RETURN_LONGEST, RETURN_TOL, iter_travel_velocities
from urtune.engine.room import LateTravel, sine_need
from urtune.engine.session import Abort, CycleLoop, Trace
from urtune.engine.watchdog import watchdog_for
from urtune.messages import complex_json
from urtune.method.survey import Multisine
from urtune.spec import TRAVEL_RAMP

__all__ = ["Baseline", "measure_baseline", "travel", "run_survey", "SurveyUnstable", "SurveyWatch", "sine_test", "post_roll", "compute_holding",
           "compute_travelling", "return_to_start"]

T = TypeVar("T")


@dataclass(frozen=True)
class Baseline:
    """The joint's velocity at rest before the test (what every measurement is taken
    relative to) and its noise, rad/s."""

    velocity: float
    noise: float

    def to_dict(self) -> dict[str, float]:
        return {"velocity": self.velocity, "noise_std": self.noise}


#: the pre-roll's first this many seconds give the noise that sets its watchdog's floor
PRE_ROLL_NOISE_TIME = 0.1

async def measure_baseline(sess: CycleLoop) -> Baseline:
    """The pre-roll at rest: the baseline velocity and noise (the monitor's noise allowance),
    under the oscillation watchdog (`watchdog_for`)."""
    trace = sess.enter("pre_roll", "at rest: measuring baseline and noise")
    assert sess.state is not None
    ys = [sess.state.qd[sess.j]]
    # a joint that oscillates (growing, or not decaying) while its own controller holds it
    # at rest is no baseline to test from (issue 21: the pre-roll's watchdog)
    # at rest (its noise, from the first PRE_ROLL_NOISE_TIME, sets the watchdog's floor)
    watchdog = None
    n_noise = max(int(round(PRE_ROLL_NOISE_TIME / sess.ts)), 8)
    for _ in range(max(int(round(sess.spec.pre_roll / sess.ts)), 2)):
        s = await sess.cycle(0.0, 0.0, trace, sess.state.qd[sess.j])
        ys.append(s.qd[sess.j])
        if watchdog is None and len(ys) >= n_noise:
            sess.noise = float(np.std(ys))
            watchdog = watchdog_for(sess, sess.spec.amplitude, "the joint at rest (its own controller holding it)")
        why = watchdog.update(s.qd[sess.j] - ys[0]) if watchdog is not None else None
        if why:
            raise Abort(f"{why}: nothing was tested; the robot's own controller does not hold the joint still")
    arr = np.asarray(ys)
    base, noise = float(np.mean(arr)), float(np.std(arr))
    sess.noise, sess.baseline = noise, base
    return Baseline(base, noise)


#: a sine whose first TRANSIENT_GUARD seconds (where the slope's transient sum lies) ran late
#: commands is started again, in place, at most SINE_RESTARTS times — when the excursion allows
TRANSIENT_GUARD = 1.0
SINE_RESTARTS = 2


class _LateTransient(Exception):
    """The sine's transient ran late commands: start it again (see TRANSIENT_GUARD)."""


def _restart_room(sess: CycleLoop, omega: float, A: float, n_total: int, v0: float) -> bool:
    """Whether a restart (the guard spent, a settle, the whole sine again, the ramp down)
    stays within 90 % of the excursion limit from where the joint is now."""
    if not v0:
        return True  # at rest the sine returns where it began
    assert sess.state is not None
    now = sess.state.q[sess.j] - sess.q0[sess.j]  # signed: the joint may be on the far side, coming back
    end = now + v0 * (TRANSIENT_GUARD + sess.spec.reverse_settle + n_total * sess.ts + TRAVEL_RAMP / 2)
    return max(abs(now), abs(end)) + 2 * A / omega <= 0.9 * sess.limits["excursion"]


async def sine_test(sess: CycleLoop, baseline: float, omega: float, A: float, periods: int, v0: float = 0.0,
                    gain: float | None = None) -> Trace:
    """The closed-loop single sine w = A·sin(Ω·n) with the P test controller, from the
    steady state at travel velocity v0 (0: at rest, the paper's test). On a real-time robot
    whose client paused inside the transient (late commands there leave the slope to the
    survey alone), the test loop is opened, the robot's own controller settles at v0, and
    the sine starts again — up to SINE_RESTARTS times, while the excursion allows."""
    n_total = int(round(periods * 2 * math.pi / (omega * sess.ts)))
    for attempt in range(SINE_RESTARTS + 1):
        guard = attempt < SINE_RESTARTS and _restart_room(sess, omega, A, n_total, v0)
        try:
            return await _one_sine(sess, baseline, omega, A, periods, v0, guard,
                                   sess.spec.test_gain if gain is None else gain)
        except _LateTransient as late:
            name = f"sine_late{attempt + 1}"
            sess.traces[name] = given_up = sess.traces.pop("sine")  # kept in the records
            sess.relabel(len(given_up.t), name)  # and so named in the timing
            sess.emit("info", f"late commands in the sine's transient ({late}): settling and starting it again",
                      attempt=attempt + 1)
            await travel(sess, baseline, v0, v0, sess.spec.reverse_settle, f"sine_restart{attempt + 1}", ramp=sess.ts)
    raise AssertionError("unreachable: the last attempt has no guard")


async def _one_sine(sess: CycleLoop, baseline: float, omega: float, A: float, periods: int, v0: float,
                    guard: bool, C: float) -> Trace:
    omega_d = omega * sess.ts
    n_total = int(round(periods * 2 * math.pi / omega_d))
    trace = sess.enter("sine", f"closed-loop sine: A={A:.3g} rad/s at {omega:.4g} rad/s, C={C:g}"
                       + (f", travelling at {v0:+.3g} rad/s" if v0 else ""), samples=n_total, periods=periods)
    n_guard = int(round(TRANSIENT_GUARD / sess.ts)) if guard else 0
    spp = 2 * math.pi / omega_d
    next_period = 1
    peaks: list[float] = []
    peak = 0.0
    limited_before = sess.limited
    e_max = MAX_SENSITIVITY * A
    for n in range(n_total):
        assert sess.state is not None
        w = A * math.sin(omega_d * n)
        y = sess.measured(sess.state, baseline + v0)
        e = w - y
        peak = max(peak, abs(e))
        if peak > e_max:
            raise Abort(
                f"the test loop amplifies the reference {peak / A:.1f}× (|e| {peak:.3g} rad/s > {MAX_SENSITIVITY:g}·A): "
                f"it is unstable or nearly so at test gain {C:g}; lower --test-gain"
            )
        trace.q.append(sess.state.q[sess.j])
        await sess.cycle(v0 + C * e, w, trace, y)
        if n < n_guard and trace.lag[-1]:
            raise _LateTransient(f"{n * sess.ts:.2f} s after its start")
        if sess.limited != limited_before:
            raise Abort(
                f"the test command C·e = {C * e:+.3g} rad/s hit the {sess.last_limit} limit, so u ≠ C·e and "
                f"the sine test would be invalid; lower --test-gain or --amplitude"
            )
        if n + 1 >= next_period * spp:
            peaks.append(peak)
            peak = 0.0
            # above the reference by half its amplitude and the noise's own peak (a period's
            # largest of ~100 noise samples reaches ≈ 3σ; a long noisy sine would otherwise see
            # three rising noise peaks by chance)
            if len(peaks) >= 3 and peaks[-1] > 1.5 * A + 6 * sess.noise and all(
                peaks[-k] > 1.15 * peaks[-k - 1] for k in range(1, 3)
            ):
                raise Abort(
                    f"growing oscillation: error peak rose {peaks[-3]:.3g} → {peaks[-1]:.3g} rad/s over 2 periods; "
                    f"the test loop is unstable at test gain {C:g} (lower --test-gain)"
                )
            sess.emit("progress", "", periods_done=next_period, periods=periods,
                      running_S=complex_json(_running_S(trace, spp, omega_d, A)))
            next_period += 1
    return trace


async def travel(sess: CycleLoop, baseline: float, v_from: float, v_to: float, settle: float, name: str,
                  ramp: float = TRAVEL_RAMP) -> Trace:
    """Ramp the commanded velocity from v_from to v_to (raised cosine over `ramp` s), then
    hold it for `settle` s: the robot's own controller alone, whose modes decay fast, so a
    test that follows starts from a steady state (the slope sums the test's transient
    alone; the test loop's slower mode is never excited by the ramp)."""
    trace = sess.enter(name, f"travel velocity {v_from:+.3g} → {v_to:+.3g} rad/s")
    for v in iter_travel_velocities(v_from, v_to, ramp, settle, sess.ts):
        assert sess.state is not None
        await sess.cycle(v, 0.0, trace, sess.measured(sess.state, baseline + v))
    return trace


class SurveyUnstable(Exception):
    """The survey's watchdog saw the test loop amplify or grow (see `SurveyWatch`): the
    survey is given up, the test loop opened, and it may run again at a lower test gain."""


@dataclass
class SurveyWatch:
    """The survey's growing-oscillation watchdog. The reference is periodic in the base
    period, so a stable loop's error is too, once the lead-in has faded in: the error's
    change over a whole number of base periods that is a whole number of samples (one at 500
    Hz, two at 125 Hz), d[n] = e[n] − e[n − N], is only noise. It
    trips (1) when |e| exceeds SURVEY_SOFT_SENSITIVITY × the reference's peak — a test loop
    that amplifies the reference that much has too little margin to be measured (a stable loop
    with Ms ≤ 2 never does) — or (2), from one lead-in and N samples on, when the rms of d over
    a quarter base period is above the noise floor and has grown by SURVEY_GROWTH in each of the
    last SURVEY_GROWING quarters, or is above half the reference's peak: a mode that is
    growing (or ringing far above the noise) is no steady state to fit."""

    base: int  # the lag d compares over, samples: whole base periods (0: none is a whole number of samples)
    peak: float  # the reference's peak, rad/s
    noise: float  # the pre-roll's noise std, rad/s
    motion_limit: float = 0.0  # |y| above this trips it (0: no such check), rad/s
    start: int = 0  # the first sample d is followed from (the lead-in and one lag later)
    _e: list[float] = field(default_factory=list)
    _sq: float = 0.0
    _rms: list[float] = field(default_factory=list)

    def update(self, n: int, e: float, velocity: float = 0.0) -> str | None:
        """One sample: the error e and the joint's velocity (absolute, rad/s); why, once tripped."""
        self._e.append(e)
        if self.motion_limit and abs(velocity) > self.motion_limit:
            return (f"the joint moves {abs(velocity):.3g} rad/s in the survey, more than {SURVEY_MAX_MOTION:.0%} of the "
                    "run's announced peak velocity: the test loop amplifies it (a resonance)")
        if abs(e) > SURVEY_SOFT_SENSITIVITY * self.peak:
            return (f"the test loop amplifies the survey's reference {abs(e) / self.peak:.1f}× "
                    f"(> {SURVEY_SOFT_SENSITIVITY:g}): too little stability margin to measure")
        if not self.base or n < self.start:
            return None
        d = e - self._e[n - self.base]
        self._sq += d * d
        quarter = max(self.base // 4, 1)
        if (n + 1) % quarter:
            return None
        rms = math.sqrt(self._sq / quarter)
        self._sq = 0.0
        self._rms.append(rms)
        floor = max(4.0 * math.sqrt(2.0) * self.noise, SURVEY_GROWTH_FLOOR * self.peak)
        r = self._rms
        if rms > 0.5 * self.peak:
            return (f"the survey's error changes by {rms:.3g} rad/s rms from one base period to the next "
                    "(more than half the reference's peak): the test loop is not in a steady state")
        if len(r) > SURVEY_GROWING and rms > floor and all(
                r[-k] > SURVEY_GROWTH * r[-k - 1] for k in range(1, SURVEY_GROWING + 1)):
            return (f"growing oscillation in the survey: the error's period-to-period change grew "
                    f"{r[-SURVEY_GROWING - 1]:.3g} → {rms:.3g} rad/s rms")
        return None

    def ringing(self) -> str | None:
        """At the survey's end: why its error is not yet periodic (a ringing test loop whose
        transient outlasts the lead-in; the fit would take it for noise), or None. The limit
        is the noise's own (4√2σ) or SURVEY_RING_FLOOR × the reference's peak (a noise-free
        record), the level the default noise adds anyway."""
        if not self._rms:
            return None
        rms = self._rms[-1]
        floor = max(4.0 * math.sqrt(2.0) * self.noise, SURVEY_RING_FLOOR * self.peak)
        if rms > floor:
            return (f"the test loop still rings at the survey's end: its error changes by {rms:.3g} rad/s rms from "
                    f"one base period to the next (noise allows {floor:.3g})")
        return None


def survey_lag(base_period: float, ts: float) -> int:
    """The smallest whole number of base periods that is a whole number of samples (one at
    500 Hz, two at 125 Hz, where 0.5 s is 62.5 samples), in samples; 0 when not within two."""
    for k in (1, 2):
        n = k * base_period / ts
        if abs(n - round(n)) < 1e-6:
            return int(round(n))
    return 0


async def run_survey(sess: CycleLoop, baseline: float, v0: float, ms: Multisine,
                     gain: float | None = None) -> tuple[Trace, str | None]:
    """The multisine frequency survey with the test controller of gain `gain` (the spec's
    by default; travelling at v0); the reference fades in over the lead-in base period, which
    the fit leaves out. Raises SurveyUnstable when the watchdog (`SurveyWatch`) trips; returns
    the trace and, when the test loop still rings at the end, why (`SurveyWatch.ringing`)."""
    C = sess.spec.test_gain if gain is None else gain
    n_total = int(round(ms.duration / sess.ts))
    peak = float(np.sum(ms.amplitude))
    ref_peak = ms.reference_peak(sess.ts)
    lag = survey_lag(ms.base_period, sess.ts)
    announced = min(sess.limits["velocity"], sess.envelope.peak_velocity)
    watch = SurveyWatch(lag, ref_peak, sess.noise, SURVEY_MAX_MOTION * announced,
                        int(math.ceil(ms.base_period / sess.ts - 1e-9)) + lag)
    trace = sess.enter("survey", f"frequency survey: {ms.omega.size} tones {ms.omega[0]:.3g}–{ms.omega[-1]:.3g} rad/s"
                       f", C={C:g}", samples=n_total, tones=ms.omega.size, test_gain=C)
    for n in range(n_total):
        assert sess.state is not None
        t = n * sess.ts
        fade = 0.5 * (1 - math.cos(math.pi * t / ms.base_period)) if t < ms.base_period else 1.0
        w = fade * ms.value(t)
        y = sess.measured(sess.state, baseline + v0)
        e = w - y
        if abs(e) > MAX_SENSITIVITY * peak:
            raise Abort(f"the test loop amplifies the reference (survey) {abs(e) / peak:.1f}× (> {MAX_SENSITIVITY:g}): "
                        f"it is unstable or nearly so at test gain {C:g}; lower --test-gain")
        why = watch.update(n, e, v0 + y)
        if why is not None:
            raise SurveyUnstable(f"{why} at test gain {C:g}, {t:.2f} s into the survey")
        limited = sess.limited
        await sess.cycle(v0 + C * e, w, trace, y)
        if sess.limited != limited and sess.last_limit == "velocity":  # u ≠ C·e: the fit would be wrong
            raise Abort(f"the survey's command C·e = {v0 + C * e:+.3g} rad/s hit the velocity limit of the run's "
                        f"motion envelope (|e| {abs(e):.3g} rad/s): the test loop amplifies the reference more than "
                        f"the announcement allows, it is unstable or nearly so at test gain {C:g}; lower --test-gain")
    return trace, watch.ringing()


def _running_S(trace: Trace, spp: float, omega_d: float, A: float) -> complex:
    """S over the last whole period (cheap estimate for the progress display)."""
    m = int(round(spp))
    if len(trace.w) < m:
        return complex(0.0)
    n = np.arange(len(trace.w) - m, len(trace.w))
    e = np.asarray(trace.w[-m:]) - np.asarray(trace.y[-m:])
    z = 2 / m * np.sum(e * np.exp(-1j * omega_d * n))
    return complex(1j * z / A)


async def post_roll(sess: CycleLoop, baseline: float, gain: float | None = None) -> None:
    trace = sess.enter("post_roll", "test controller holding zero reference")
    C = sess.spec.test_gain if gain is None else gain
    watchdog = watchdog_for(sess, sess.spec.amplitude, "the test loop at rest")
    for _ in range(int(round(sess.spec.post_roll / sess.ts))):
        assert sess.state is not None
        y = sess.measured(sess.state, baseline)
        await sess.cycle(-C * y, 0.0, trace, y)
        why = watchdog.update(-y)
        if why:
            raise Abort(f"{why}: unstable at test gain {C:g} (lower --test-gain)")


async def compute_holding(sess: CycleLoop, baseline: float, compute: Callable[[], T], *, phase: str = "design",
                          message: str = "identification and KC design; holding the arm still") -> T:
    """`compute()` while the arm holds still for `spec.design_hold` seconds (a fixed count:
    virtual-time runs stay deterministic), and longer on a real-time driver if the
    computation needs it (see `compute_while_moving`)."""
    run = sum(1 for name in sess.traces if name == phase or (name.startswith(phase) and name[len(phase):].isdigit()))
    trace = sess.enter(phase, message)
    n_hold = int(round(sess.spec.design_hold / sess.ts))
    if sess.info.has("virtual_time"):  # a replay holds as long as the recorded run did
        n_hold = sess.driver.recorded_cycles(phase, run, sess.j) or n_hold

    async def hold() -> None:
        assert sess.state is not None
        await sess.cycle(0.0, 0.0, trace, sess.measured(sess.state, baseline))

    async def planned() -> None:
        for _ in range(n_hold):
            await hold()

    return await compute_while_moving(sess, compute, planned, hold)


async def compute_travelling(sess: CycleLoop, baseline: float, v_from: float, v_to: float, compute: Callable[[], T],
                             name: str) -> T:
    """`compute()` while the travel reverses (ramp and `reverse_settle`, as `travel`), the
    settle extended at the new velocity on a real-time driver until the computation is done
    — only while the sine that follows keeps its room; then the joint holds at rest and, the
    answer in, ramps back and settles (`room.LateTravel`). A replay of the session sets
    `reverse_settle` to what was recorded."""
    traces: list[Trace] = []
    late: list[LateTravel] = []

    async def planned() -> None:
        traces.append(await travel(sess, baseline, v_from, v_to, sess.spec.reverse_settle, name, ramp=2 * TRAVEL_RAMP))

    async def more() -> None:
        if not late:
            late.append(LateTravel(sess, baseline, v_to, traces[0], sine_need(sess.spec, v_to), sess.spec.reverse_settle))
        await late[0].step()

    value = await compute_while_moving(sess, compute, planned, more)
    if late:
        await late[0].resume()
    return value


async def return_to_start(sess: CycleLoop, baseline: float) -> None:
    trace = sess.enter("return", "returning to the start pose")
    vmax = sess.envelope.return_speed  # announced: no faster than a step of the robot's own controller
    for _ in range(int(round(RETURN_LONGEST / sess.ts))):
        s = sess.state
        assert s is not None
        err = [s.q[i] - sess.q0[i] for i in range(sess.n)]
        if max(abs(e) for e in err) < RETURN_TOL and abs(s.qd[sess.j] - baseline) < 0.01:
            break
        hold = tuple(max(min(-RETURN_GAIN * e, vmax), -vmax) for e in err)
        await sess.cycle(hold[sess.j], 0.0, trace, sess.measured(s, baseline), hold=hold)
