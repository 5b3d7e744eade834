"""Room on the excursion: nothing spends it waiting, nothing starts without it.

- `travel_while_waiting`: while a computation runs off the loop the joint keeps its travel
  velocity only as long as the room ahead still holds what follows (the decelerating ramp and
  `reserve`, the next phase's travel); then it decelerates and holds at rest until the
  computation is done, and ramps back up and settles (the phase resumes as planned).
- `ensure_room`: before a sine or a step, the room it needs in its direction of travel; when
  the joint has not got it (a phase ran long), it comes to rest, moves back to where it has,
  and ramps up and settles again.
- `after_abort`: where an aborted run left the joint, and the return to the start pose when
  that is safe (the robot in normal operation, nothing but a monitor's or the method's abort).
"""

from __future__ import annotations

import math
from typing import Callable

from urtune.engine.session import Abort, CycleLoop, Trace
from urtune.spec import STEP_REST, TRAVEL_RAMP, TuneSpec

__all__ = ["ROOM_FRACTION", "room_ahead", "LateTravel", "travel_while_waiting", "ensure_room", "after_abort", "where_left",
           "start_pose_text",
           "sine_need", "step_need",
           "RECOVERY_SPEED"]

#: The share of the excursion limit a plan may use: the rest is the monitor's margin.
ROOM_FRACTION = 0.9
#: The return after an abort, rad/s at most (slower than any test: the arm was just stopped).
RECOVERY_SPEED = 0.05
#: The start pose is reached when every joint is this close, rad.
AT_START = 2e-4


def _offset(sess: CycleLoop) -> float:
    assert sess.state is not None
    return sess.state.q[sess.j] - sess.q0[sess.j]


def sine_need(spec: TuneSpec, v: float, omega: float | None = None, amplitude: float | None = None) -> float:
    """The excursion the sine needs from its start (rad): its travel at v through the whole
    test and the ramp down, and its own swing (|T| ≤ 1: A/ω travelling, 2·A/ω at rest); the
    ω̄ not yet chosen: the longest test the choice may give."""
    w = omega if omega is not None else (float(spec.omega) if not spec.auto_omega else spec.auto_omega_min())
    A = spec.amplitude if amplitude is None else amplitude
    return abs(v) * (spec.sine_duration(w) + TRAVEL_RAMP / 2) + (1.0 if v else 2.0) * A / w


def step_need(spec: TuneSpec, v: float) -> float:
    """The excursion one validation step needs from its start (rad): travelling, the step in
    the travel direction and the rest after it; at rest, the step out and back."""
    if v:
        return abs(v) * (spec.step_duration + STEP_REST) + 1.1 * spec.step * spec.step_duration
    return 1.3 * spec.step * spec.step_duration


def room_ahead(sess: CycleLoop, v: float) -> float:
    """How far the joint under test may still travel in v's direction (rad, ≥ 0 unless it is
    already past the plan's share of the limit)."""
    side = 1.0 if v >= 0 else -1.0
    return ROOM_FRACTION * sess.limits["excursion"] - side * _offset(sess)


async def _ramp(sess: CycleLoop, baseline: float, trace: Trace, v_from: float, v_to: float, seconds: float) -> None:
    n = max(int(round(seconds / sess.ts)), 1)
    for k in range(1, n + 1):
        assert sess.state is not None
        v = v_from + (v_to - v_from) * 0.5 * (1 - math.cos(math.pi * k / n))
        await sess.cycle(v, 0.0, trace, sess.measured(sess.state, baseline + v))


async def _hold(sess: CycleLoop, baseline: float, trace: Trace, v: float, cycles: int = 1) -> None:
    for _ in range(cycles):
        assert sess.state is not None
        await sess.cycle(v, 0.0, trace, sess.measured(sess.state, baseline + v))


class LateTravel:
    """The motion while a late computation runs, cycle by cycle (`step`, which the caller
    repeats until the answer is in): travel on at v while the room ahead keeps `reserve`
    (rad: the travel of what follows once the joint is back at v and settled) plus the ramp
    down; past that, decelerate once and hold at rest. `resume` then ramps back to v and
    settles for `settle` s, if it had stopped."""

    def __init__(self, sess: CycleLoop, baseline: float, v: float, trace: Trace, reserve: float, settle: float) -> None:
        self.sess, self.baseline, self.v, self.trace = sess, baseline, v, trace
        self.reserve, self.settle = reserve, settle
        self.stopped = False

    async def step(self) -> None:
        sess, v = self.sess, self.v
        if self.stopped:
            await _hold(sess, self.baseline, self.trace, 0.0)
        elif v and room_ahead(sess, v) - abs(v) * (TRAVEL_RAMP + self.settle + sess.ts) < self.reserve:
            sess.emit("info", "the computation is late: holding the joint at rest so the excursion it has left "
                              "is kept for the test", offset=_offset(sess), room=room_ahead(sess, v))
            await _ramp(sess, self.baseline, self.trace, v, 0.0, TRAVEL_RAMP)
            self.stopped = True
        else:
            await _hold(sess, self.baseline, self.trace, v)

    async def resume(self) -> None:
        if self.stopped:
            await _ramp(self.sess, self.baseline, self.trace, 0.0, self.v, TRAVEL_RAMP)
            await _hold(self.sess, self.baseline, self.trace, self.v, int(round(self.settle / self.sess.ts)))


async def travel_while_waiting(sess: CycleLoop, baseline: float, v: float, done: Callable[[], bool], trace: Trace,
                               reserve: float, settle: float) -> bool:
    """`LateTravel` until `done()`, then its resume; returns whether it had to stop."""
    late = LateTravel(sess, baseline, v, trace, reserve, settle)
    while not done():
        await late.step()
    await late.resume()
    return late.stopped


async def ensure_room(sess: CycleLoop, baseline: float, v: float, need: float, what: str, settle: float) -> None:
    """Before `what` (travelling at v, settled; 0: at rest): if the room ahead is short of
    `need` (rad), come to rest, move back to where it is not (at the envelope's return
    speed), and ramp up to v and settle again. Abort when the excursion limit cannot hold it
    at all."""
    if room_ahead(sess, v if v else 1.0) >= need and (v or room_ahead(sess, -1.0) >= need):
        return
    lim = ROOM_FRACTION * sess.limits["excursion"]
    approach = abs(v) * (TRAVEL_RAMP / 2 + settle)
    if v:
        side = 1.0 if v > 0 else -1.0
        target = side * (lim - need - approach)  # as far back as the far side allows
        target = max(min(target, lim), -lim)
    else:
        target = 0.0
    if (lim - (1.0 if v >= 0 else -1.0) * target) < need - 1e-12 or abs(target) > lim:
        raise Abort(f"no room for {what}: it needs {need:.3g} rad of the {sess.limits['excursion']:g} rad excursion "
                    f"limit; raise --max-excursion or shorten the test")
    trace = sess.enter("reposition", f"not enough room left for {what}: moving back to {target:+.3g} rad from the "
                                     "start pose first", need=need, room=room_ahead(sess, v if v else 1.0))
    if v:
        await _ramp(sess, baseline, trace, v, 0.0, TRAVEL_RAMP)
    await _move_to(sess, baseline, trace, target, sess.envelope.return_speed)
    if v:
        await _ramp(sess, baseline, trace, 0.0, v, TRAVEL_RAMP)
        await _hold(sess, baseline, trace, v, int(round(settle / sess.ts)))


async def _move_to(sess: CycleLoop, baseline: float, trace: Trace, target: float, speed: float,
                   seconds: float = 8.0) -> None:
    """Every joint back to its start position, the joint under test to `target` from it (a
    proportional approach, capped at `speed`)."""
    gain = 2.0
    for _ in range(int(round(seconds / sess.ts))):
        s = sess.state
        assert s is not None
        err = [s.q[i] - sess.q0[i] - (target if i == sess.j else 0.0) for i in range(sess.n)]
        if max(abs(e) for e in err) < AT_START and abs(s.qd[sess.j] - baseline) < 0.01:
            return
        hold = tuple(max(min(-gain * e, speed), -speed) for e in err)
        await sess.cycle(hold[sess.j], 0.0, trace, sess.measured(s, baseline), hold=hold)


def start_pose_text(sess: CycleLoop) -> str:
    """'the start pose was (−80.0, −45.0, …)°: move the arm back there before the next run,
    which would otherwise start from where it is' — for an arm not returned after an abort."""
    if not sess.q0:
        return ""
    deg = ", ".join(f"{math.degrees(q):.1f}" for q in sess.q0)
    return (f"; the start pose was ({deg})°: move the arm back there before the next run, which would otherwise "
            "start from where it is")


def where_left(sess: CycleLoop) -> str:
    """'joint 2 left +0.150 rad from its start pose' (the joints that moved), or ''."""
    s = sess.state
    if s is None or not sess.q0:
        return ""
    moved = [(i, s.q[i] - sess.q0[i]) for i in range(sess.n) if abs(s.q[i] - sess.q0[i]) >= 1e-3]
    if not moved:
        return ""
    return ", ".join(f"joint {i + 1} {d:+.3f} rad" for i, d in moved) + " from the start pose"


async def after_abort(sess: CycleLoop, baseline: float, exc: BaseException, stopped: bool) -> str:
    """After the stop of an aborted run: return the joints to the start pose when it is safe
    (the stop was delivered, the robot is in normal operation and its measurements finite, the
    abort was the monitor's or the method's — never an interrupt or a lost connection), at
    RECOVERY_SPEED, monitored; say where they were left otherwise. The text joins the reason."""
    left = where_left(sess)
    if not left:
        return ""
    s = sess.state
    safe = (stopped and s is not None and s.ok and math.isfinite(sum(s.q) + sum(s.qd))
            and type(exc).__name__ in ("Abort", "IdentificationError", "DesignError")
            and "non-finite" not in str(exc) and "outside its position limits" not in str(exc))
    if not safe:
        return (f"; left at {left} (not returned: {'the stop was not delivered' if not stopped else 'not safe to move'})"
                + start_pose_text(sess))
    try:
        with sess.recovering():
            trace = sess.enter("return_after_abort", f"the arm was left at {left}: returning it at ≤ "
                                                     f"{RECOVERY_SPEED:g} rad/s")
            await _move_to(sess, baseline, trace, 0.0, min(RECOVERY_SPEED, sess.envelope.return_speed), seconds=20.0)
        await sess.stop()
    except Exception as err:  # the return failed: stop again, say where the arm is
        await sess.stop()
        return f"; left at {where_left(sess)} (the return after the abort failed: {err})" + start_pose_text(sess)
    rest = where_left(sess)
    return (f"; was at {left}, returned to the start pose" if not rest
            else f"; returned part of the way, left at {rest}" + start_pose_text(sess))
