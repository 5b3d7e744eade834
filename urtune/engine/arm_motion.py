"""The arm's motion between its tests, every tuned joint at once: the pre-roll at rest,
travel at per-joint velocities (raised-cosine ramps, then a settle with the robot's own
controller alone), a computation while the arm travels or holds, the post-roll with the
test loops holding zero, and the return to the start pose. Each records an `ArmTrace`."""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence, TypeVar

import numpy as np

from urtune.engine.arm_loop import ArmLoop, ArmTrace
from urtune.engine.offload import compute_while_moving

__all__ = ["measure_baselines", "travel_all", "compute_while", "post_roll_all", "return_all"]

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


async def compute_while(sess: ArmLoop, compute: Callable[[], T], move: Callable[[Callable[[], bool]], Any]) -> T:
    """Run `compute` while `move` keeps the arm cycling (`move(done)` gets a `done` that is
    always true here: the motion is its planned length): inline first on virtual-time drivers
    (deterministic), off the loop on real-time ones (`urtune.engine.offload`), the last
    command held after the motion until the computation is done."""
    async def planned() -> None:
        await move(lambda: True)

    async def more() -> None:  # the motion ended before the answer: keep its last command
        assert sess.state is not None
        trace = sess.arm_traces[sess.phase_log[-1][0]]
        await sess.cycle_all(sess.u_prev_all, np.zeros(sess.n_tuned), trace, sess.measured_all(sess.state))

    return await compute_while_moving(sess, compute, planned, more)


async def post_roll_all(sess: ArmLoop) -> None:
    """Every test loop holding a zero reference at rest."""
    trace = sess.enter_arm("post_roll", "test controllers holding zero reference")
    gains = np.array([s.test_gain for s in sess.specs])
    zeros = np.zeros(sess.n_tuned)
    for _ in range(int(round(sess.spec.post_roll / sess.ts))):
        assert sess.state is not None
        y = sess.measured_all(sess.state)
        await sess.cycle_all(-gains * y, zeros, trace, y)


#: The return to the start pose: proportional gain (1/s), tolerance (rad), longest (s), and
#: the fastest command (rad/s): every joint returns at once, and a coupled joint moves with
#: the others too (on the sim's wrist 1, up to 3× what it is commanded).
RETURN_GAIN, RETURN_TOL, RETURN_LONGEST, RETURN_SPEED = 3.0, 2e-4, 8.0, 0.1


async def return_all(sess: ArmLoop, name: str = "return") -> None:
    """Back to the start pose, every tuned joint at once (at most RETURN_SPEED, and half its
    speed limit)."""
    trace = sess.enter_arm(name, "returning to the start pose")
    vmax = np.array([min(RETURN_SPEED, 0.5 * lim["velocity"]) for lim in sess.arm_limits])
    zeros = np.zeros(sess.n_tuned)
    q0 = np.array([sess.q0[j] for j in sess.joints])
    for _ in range(int(round(RETURN_LONGEST / sess.ts))):
        s = sess.state
        assert s is not None
        err = np.array([s.q[j] for j in sess.joints]) - q0
        y = sess.measured_all(s)
        if float(np.max(np.abs(err))) < RETURN_TOL and float(np.max(np.abs(y))) < 0.01:
            break
        await sess.cycle_all(np.clip(-RETURN_GAIN * err, -vmax, vmax), zeros, trace, y)
