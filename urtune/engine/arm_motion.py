"""The arm's motion between its tests, every tuned joint at once: the pre-roll at rest,
travel at per-joint velocities (raised-cosine ramps, then a settle with the robot's own
controller alone), a computation while the arm travels or holds (and, when it is late, a
wait at rest), the post-roll with the test loops holding zero, and the return to the start
pose. Each records an `ArmTrace`."""

from __future__ import annotations

import math
from typing import Any, Awaitable, Callable, Sequence, TypeVar

import numpy as np

from urtune.engine.arm_loop import ArmLoop, ArmTrace
from urtune.engine.offload import compute_while_moving
from urtune.spec import TRAVEL_RAMP

__all__ = ["measure_baselines", "travel_all", "compute_while", "LateRest", "compute_at_rest", "post_roll_all", "return_all",
           "return_speeds", "commanded_travel", "planned_return_seconds"]

T = TypeVar("T")


async def measure_baselines(sess: ArmLoop) -> tuple[np.ndarray, np.ndarray]:
    """The pre-roll at rest: every tuned joint's baseline velocity and noise."""
    trace = sess.enter_arm("pre_roll", "at rest: measuring every tuned joint's baseline and noise")
    assert sess.state is not None
    zeros = np.zeros(sess.n_tuned)
    rows = [sess.measured_all(sess.state)]
    for _ in range(max(int(round(sess.spec.pre_roll / sess.ts)), 2)):
        s = await sess.cycle_all(zeros, zeros, trace, rows[-1])
        rows.append(sess.measured_all(s))
    arr = np.asarray(rows)
    sess.baselines = arr.mean(axis=0)
    sess.noises = arr.std(axis=0)
    sess.noise = float(sess.noises.max())
    return sess.baselines.copy(), sess.noises.copy()


def _ramp(v_from: np.ndarray, v_to: np.ndarray, k: int, n: int) -> np.ndarray:
    out: np.ndarray = v_from + (v_to - v_from) * 0.5 * (1 - math.cos(math.pi * k / n))
    return out


async def travel_all(sess: ArmLoop, v_from: Sequence[float], v_to: Sequence[float], settle: float, name: str,
                     ramp: float, *, until: Callable[[], bool] | None = None) -> ArmTrace:
    """Ramp every tuned joint's command from v_from to v_to (raised cosine over `ramp` s),
    then hold v_to for `settle` s (and, with `until`, on until it says so): the robot's own
    controller alone, so a test that follows starts from its steady state."""
    a, b = np.asarray(v_from, dtype=float), np.asarray(v_to, dtype=float)
    trace = sess.enter_arm(name, "travel " + ", ".join(f"{x:+.3g}→{y:+.3g}" for x, y in zip(a, b)) + " rad/s")
    n_ramp = max(int(round(ramp / sess.ts)), 1)
    zeros = np.zeros(sess.n_tuned)
    for k in range(1, n_ramp + 1):
        assert sess.state is not None
        v = _ramp(a, b, k, n_ramp)
        await sess.cycle_all(v, zeros, trace, sess.measured_all(sess.state, v))
    for _ in range(int(round(settle / sess.ts))):
        assert sess.state is not None
        await sess.cycle_all(b, zeros, trace, sess.measured_all(sess.state, b))
    while until is not None and not until():
        assert sess.state is not None
        await sess.cycle_all(b, zeros, trace, sess.measured_all(sess.state, b))
    return trace


async def compute_while(sess: ArmLoop, compute: Callable[[], T], move: Callable[[Callable[[], bool]], Any],
                        late: Callable[[], Awaitable[None]] | None = None) -> T:
    """Run `compute` while `move` keeps the arm cycling (`move(done)` gets a `done` that is
    always true here: the motion is its planned length): inline first on virtual-time drivers
    (deterministic), off the loop on real-time ones (`urtune.engine.offload`); should the
    motion end before the answer, `late` runs cycle by cycle until it is in (default: the last
    command held — only where that spends no excursion; `LateRest` brings the arm to rest)."""
    async def planned() -> None:
        await move(lambda: True)

    async def more() -> None:  # the motion ended before the answer: keep its last command
        if late is not None:
            await late()
            return
        assert sess.state is not None
        trace = sess.arm_traces[sess.phase_log[-1][0]]
        await sess.cycle_all(sess.u_prev_all, np.zeros(sess.n_tuned), trace, sess.measured_all(sess.state))

    return await compute_while_moving(sess, compute, planned, more)


class LateRest:
    """A late computation's wait that spends no excursion (#18): called once per cycle, the
    first call ramps every tuned joint from its last command to rest (TRAVEL_RAMP, phase
    `name`), then it holds the arm at rest. `stopped` says whether it ran at all."""

    def __init__(self, sess: ArmLoop, name: str, message: str) -> None:
        self.sess, self.name, self.message = sess, name, message
        self.trace: ArmTrace | None = None

    @property
    def stopped(self) -> bool:
        return self.trace is not None

    async def __call__(self) -> None:
        sess = self.sess
        zeros = np.zeros(sess.n_tuned)
        if self.trace is None:
            start = sess.u_prev_all.copy()
            self.trace = sess.enter_arm(self.name, self.message)
            n = max(int(round(TRAVEL_RAMP / sess.ts)), 1)
            for k in range(1, n + 1):
                assert sess.state is not None
                await sess.cycle_all(_ramp(start, zeros, k, n), zeros, self.trace, sess.measured_all(sess.state))
            return
        assert sess.state is not None
        await sess.cycle_all(zeros, zeros, self.trace, sess.measured_all(sess.state))


async def compute_at_rest(sess: ArmLoop, compute: Callable[[], T], name: str, message: str) -> T:
    """`compute` with the arm at rest: inline on a virtual-time driver (no cycle at all), off
    the loop on a real-time one, the arm held at rest (phase `name`) until it is done."""
    async def still(done: Callable[[], bool]) -> None:
        return None

    return await compute_while(sess, compute, still, LateRest(sess, name, message))


async def post_roll_all(sess: ArmLoop) -> None:
    """Every test loop holding a zero reference at rest."""
    trace = sess.enter_arm("post_roll", "test controllers holding zero reference")
    gains = np.array([s.test_gain for s in sess.specs])
    zeros = np.zeros(sess.n_tuned)
    for _ in range(int(round(sess.spec.post_roll / sess.ts))):
        assert sess.state is not None
        y = sess.measured_all(sess.state)
        await sess.cycle_all(-gains * y, zeros, trace, y)


#: The return to the start pose: tolerance (rad), longest (s) and the fastest command (rad/s);
#: every joint returns at once, and a coupled joint moves with the others too (on the sim's
#: wrist 1, up to 3× what it is commanded).
RETURN_TOL, RETURN_LONGEST, RETURN_SPEED = 2e-4, 10.0, 0.1
#: The return's law (`return_all`): how fast the robot's target follows the one the return
#: sets (1/s), how far past the start pose that target leads the joint (LEAD·offset), and, as
#: the fallback, the plain proportional gain (1/s). LEAD_GAIN·LEAD is the law's gain on the
#: offset while the joint moves (5/s; 8/s shook the sim's coupled wrist 1 past the announced
#: peak velocity at 10 kg and 125 Hz, 6/s did not).
LEAD_GAIN, LEAD, RETURN_GAIN = 2.5, 2.0, 3.0
#: The return's commands change by at most this, rad/s² (every joint setting off at once at the
#: speed cap shakes a coupled wrist up to 2.5× that cap).
RETURN_ACCEL = 1.0
#: The lead law gives way to the plain one when it has not brought the arm back in this long,
#: s (it takes 2–3.5 s on the sim: a robot whose target does not follow the commands' integral
#: stalls it short of the start pose).
LEAD_LONGEST = 5.0


#: The return's planned length beyond its travel at the speed cap, s: the approach's last few
#: mrad (measured on the sim from 0.065 rad: 2.4–2.8 s in all, every pose, 0 and 10 kg, 500
#: and 125 Hz).
RETURN_SETTLE = 1.9


def planned_return_seconds(offset: float, speed: float) -> float:
    """The planned length of `return_all` from `offset` rad (the farthest joint) at `speed`."""
    return abs(offset) / speed + RETURN_SETTLE


def return_speeds(sess: ArmLoop) -> np.ndarray:
    """Each tuned joint's return speed cap: RETURN_SPEED, at most half its velocity limit and
    the return speed its run's envelope announces (`urtune.envelope`)."""
    return np.array([min(RETURN_SPEED, 0.5 * lim["velocity"], spec.envelope(sess.info).return_speed)
                     for lim, spec in zip(sess.arm_limits, sess.specs)])


def commanded_travel(sess: ArmLoop) -> np.ndarray:
    """How far every command the robot ran so far takes each tuned joint's target (rad): the
    sum of the commands, each as the robot ran it (a late cycle ran the one before)."""
    total = np.zeros(sess.n_tuned)
    for tr in sess.arm_traces.values():
        if len(tr.u):
            total += (tr.array("u") + tr.deviation()).sum(axis=0) * sess.ts
    return total


async def return_all(sess: ArmLoop, name: str = "return") -> None:
    """Back to the start pose, every tuned joint at once, each command within the joint's
    return speed (`return_speeds`), until every joint is within RETURN_TOL and at rest.

    The robot's controller integrates the velocity commands into a target that the joint
    follows, behind it by what its friction holds back (the sim's wrists creep the last few
    mrad at a second's time constant, and a proportional return hunts there for seconds and
    then creeps on past its tolerance). The law sets that target instead: S, the commands'
    integral since the start (the target's travel), is driven to (1 − LEAD)·e, e the joint's
    offset, i.e. the target leads the joint past the start pose by (LEAD − 1)·e and comes back
    to it as e does, so the joint ends at rest where its target is. Should the offset stall (a
    robot whose target is not that integral: LEAD_LONGEST), the plain proportional approach
    takes over."""
    trace = sess.enter_arm(name, "returning to the start pose")
    vmax = return_speeds(sess)
    zeros = np.zeros(sess.n_tuned)
    q0 = np.array([sess.q0[j] for j in sess.joints])
    target = commanded_travel(sess)
    lead = True
    stall = int(round(LEAD_LONGEST / sess.ts))
    for k in range(int(round(RETURN_LONGEST / sess.ts))):
        s = sess.state
        assert s is not None
        err = np.array([s.q[j] for j in sess.joints]) - q0
        y = sess.measured_all(s)
        worst = float(np.max(np.abs(err)))
        settled = not lead or float(np.max(np.abs(target))) < RETURN_TOL  # where the joints will rest
        if worst < RETURN_TOL and settled and float(np.max(np.abs(y))) < 0.01:
            break
        if lead and k >= stall:
            lead = False
            sess.emit("info", "the return's lead law stalled: the plain proportional approach takes over",
                      offset=err.tolist())
        u = -LEAD_GAIN * (target - (1.0 - LEAD) * err) if lead else -RETURN_GAIN * err
        du = RETURN_ACCEL * sess.ts
        u = np.clip(np.clip(u, sess.u_prev_all - du, sess.u_prev_all + du), -vmax, vmax)
        await sess.cycle_all(u, zeros, trace, y)
        target += sess.u_prev_all * sess.ts
