"""The arm's return to the start pose on the Pinocchio sim (friction and noise on): the sum
of the commands is the robot servo's own target (read from the simulator), the return leaves
that target and the joints at the start pose so the arm stays there (where a proportional
return, stopped at the same tolerance, creeps away), its commands within the announced
return speed; on a robot whose target is not that sum the plain approach takes over."""

from __future__ import annotations

import anyio
import numpy as np
import pytest

pytest.importorskip("pinocchio")

from urtune.engine.arm_loop import ArmLoop, ArmTrace  # noqa: E402
from urtune.engine.arm_motion import (  # noqa: E402
    RETURN_ACCEL, RETURN_TOL, commanded_travel, measure_baselines, return_all, return_speeds, travel_all)
from urtune.spec import TuneSpec  # noqa: E402
from urtune_sim import SimDriver  # noqa: E402

AWAY = np.array([0.04, 0.04, 0.04, 0.04, -0.04, 0.04])  # the pattern the identification leaves the arm in


async def _away(d, payload_rest: float = 0.5) -> ArmLoop:
    sess = ArmLoop(d, [TuneSpec(joint=j) for j in range(1, 7)], None)
    await sess.first()
    await measure_baselines(sess)
    await travel_all(sess, np.zeros(6), AWAY, 1.5, "away", 0.2)  # about 0.065 rad out
    await travel_all(sess, AWAY, np.zeros(6), payload_rest, "stop", 0.2)
    return sess


async def _hold(d, sess, seconds: float) -> np.ndarray:
    await travel_all(sess, np.zeros(6), np.zeros(6), seconds, "hold", sess.ts)
    return np.array(d.core.q) - np.array(sess.q0)


@pytest.mark.parametrize("payload, rate", [(0.0, 500.0), (10.0, 125.0)])
def test_the_return_leaves_the_arm_and_its_target_at_the_start_pose(payload, rate):
    async def main():
        async with SimDriver(payload=payload, rate=rate) as d:
            target0 = np.array(d.core.q_t)
            sess = await _away(d)
            sum_ok = commanded_travel(sess) == pytest.approx(np.array(d.core.q_t) - target0, abs=1e-9)
            await return_all(sess)
            tr = sess.arm_traces["return"]
            end = np.array(d.core.q) - np.array(sess.q0)
            later = await _hold(d, sess, 3.0)
            target = np.array(d.core.q_t) - target0  # the servo's filters drained of the last commands
            return sum_ok, tr, end, target, later, return_speeds(sess), sess.ts

    sum_ok, tr, end, target, later, vmax, ts = anyio.run(main)
    assert sum_ok  # the commands' sum is the servo's target travel (the simulator's own state)
    assert np.max(np.abs(end)) < RETURN_TOL and np.max(np.abs(target)) < RETURN_TOL
    assert np.max(np.abs(later)) < 2.5 * RETURN_TOL  # left alone it stays (measured ≤ 0.36 mrad)
    assert len(tr.t) * ts < 3.5  # measured 2.3–3.0 s from 0.065 rad
    u = np.array(tr.u)
    assert np.all(np.abs(u) <= vmax[None, :] + 1e-12) and vmax == pytest.approx(0.09)  # the envelope's return speed
    assert np.max(np.abs(np.diff(u, axis=0))) <= RETURN_ACCEL * ts + 1e-12


def test_a_proportional_return_stopped_at_the_tolerance_creeps_away():
    """Why the return sets the target: u = −3·(q − q0) until every joint is within RETURN_TOL
    leaves the servo's target elsewhere, and the sim's wrists creep on after it."""
    async def main():
        async with SimDriver() as d:
            sess = await _away(d)
            trace = sess.enter_arm("proportional")
            q0 = np.array(sess.q0)
            for _ in range(int(8.0 / sess.ts)):
                e = np.array(d.core.q) - q0
                if np.max(np.abs(e)) < RETURN_TOL:
                    break
                await sess.cycle_all(np.clip(-3.0 * e, -0.09, 0.09), np.zeros(6), trace, sess.measured_all(sess.state))
            return await _hold(d, sess, 3.0)

    assert np.max(np.abs(anyio.run(main))) > 2.5 * RETURN_TOL  # measured 0.5–2.5 mrad


def test_a_robot_whose_target_is_not_the_commands_sum_gets_the_plain_return():
    """A record that says the robot ran 0.05 rad more than it did (as a robot whose target does
    not integrate its commands would): the lead law stalls, the plain one brings the arm back."""
    async def main():
        async with SimDriver() as d:
            sess = await _away(d)
            ghost = sess.arm_traces["ghost"] = ArmTrace()
            for _ in range(int(round(0.05 / (0.04 * sess.ts)))):
                ghost.u.append((0.04,) * 6)
            events: list[str] = []
            sess.emit = lambda kind, message="", **data: events.append(message)  # type: ignore[method-assign]
            await return_all(sess)
            return events, np.array(d.core.q) - np.array(sess.q0)

    events, end = anyio.run(main)
    assert any("stalled" in e for e in events)
    assert np.max(np.abs(end)) < RETURN_TOL
