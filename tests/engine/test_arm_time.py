"""A default six-joint tune on the Pinocchio sim (noise and friction on) with the together
stage, as `urtune tune --joint 1,2,3,4,5,6` runs it: its robot time is the cycles the
driver itself stepped, within the issue's 40 s; the identification flows into the together
steps without a return, within the excursion limit all along (read from the recorded joint
states); one return at the end, after which the arm stays at the start pose; the plan the
progress display shows is what ran."""

from __future__ import annotations

import anyio
import numpy as np
import pytest

pytest.importorskip("pinocchio")
pytestmark = pytest.mark.slow  # one whole six-joint tune with its together stage (~40 s of CPU)

from urtune.engine.arm import planned_arm_phases, tune_arm  # noqa: E402
from urtune.engine.arm_motion import RETURN_TOL  # noqa: E402
from urtune.engine.together_stage import together_stage  # noqa: E402
from urtune.messages import JointCommand  # noqa: E402
from urtune.spec import STEP_REST, TuneSpec  # noqa: E402
from urtune_sim import SimDriver  # noqa: E402

LIMIT = 0.15  # the default excursion limit, rad


@pytest.fixture(scope="module")
def arm():
    """The tune, the driver's own step count over it, the plan, and where the arm is 2 s after
    (zero commands: the robot's servo left alone)."""
    async def go():
        async with SimDriver() as d:
            specs = [TuneSpec(joint=j) for j in range(1, 7)]
            plan = planned_arm_phases(specs, d.info)
            k0 = d.core.k
            res = await tune_arm(d, specs, together=together_stage)
            stepped = d.core.k - k0
            q0 = np.array(res[0].start_pose)
            end = np.array((await d.read()).q)
            for _ in range(int(2.0 / d.info.period)):
                await d.write(JointCommand(0.0, (0.0,) * 6))
                s = await d.read()
            return res, stepped, plan, q0, end, np.array(s.q)
    return anyio.run(go)


def test_robot_time_is_every_cycle_the_driver_ran_and_within_40_s(arm):
    res, stepped, _, _, _, _ = arm
    a = res[0].arm
    period = res[0].driver.period
    assert a.robot_time.cycles == stepped  # the sim's own count of the periods it simulated
    assert a.robot_time.total == pytest.approx(stepped * period)
    assert sum(p.seconds for p in a.robot_time.phases) == pytest.approx(a.robot_time.total)
    assert a.robot_time.total <= 40.0  # measured 39.2 s (docs/benchmarks.md: 39.0–39.5 s over the grid)
    for r in res:
        assert r.motion_time == a.robot_time.total
    assert len(a.model_dump(mode="json")["validation"]["joints"]) >= 2  # the together validation is in it


def test_no_return_before_the_together_steps_and_one_at_the_end(arm):
    res, _, _, q0, _, _ = arm
    a = res[0].arm
    names = [p.phase for p in a.robot_time.phases]
    first = names.index("together_travel_j1")
    assert names[first - 1] == "arm_sines_2"  # straight on from the sines' travel
    assert not any(n in ("return", "design", "together_design", "post_roll") or n.startswith("together_return_j")
                   for n in names)  # no hold, no return before the end
    assert names[-1] == "together_return" and names.count("together_return") == 1
    # the together steps began away from the start pose (where the identification left the arm)
    start = np.array(a.records["together_travel_j1"]["q"][0]) - q0
    assert np.max(np.abs(start)) > 0.03


def test_the_arm_stays_within_the_excursion_limit_through_the_together_steps(arm):
    res, _, _, q0, _, _ = arm
    a = res[0].arm
    for name, tr in a.records.items():
        q = np.array(tr["q"])
        if q.size:
            assert np.max(np.abs(q - q0)) < 0.9 * LIMIT, name
    together = np.concatenate([np.array(tr["q"]) for name, tr in a.records.items() if name.startswith("together_")])
    assert np.min(together.max(axis=0) - together.min(axis=0)) > 0.09  # every joint's legs span the room they use


def test_the_arm_ends_at_the_start_pose_and_stays_there(arm):
    _, _, _, q0, end, later = arm
    assert np.max(np.abs(end - q0)) < RETURN_TOL
    # its target is there too: left alone for 2 s the servo does not creep it away
    # (a proportional return left the sim's wrists 0.4–2.5 mrad off after such a wait)
    assert np.max(np.abs(later - q0)) < 2.5 * RETURN_TOL


def test_the_plan_is_what_ran(arm):
    res, _, plan, _, _, _ = arm
    ran = [(p.phase, p.seconds) for p in res[0].arm.robot_time.phases]
    names = [n.removesuffix("_2") for n, _ in ran]  # a phase entered twice: its second trace numbered
    assert names == [n for n, _ in plan]
    rows = res[0].arm.model_dump(mode="json")["validation"]["joints"]
    unsettled = {f"together_{m}_j{r['joint']}" for r in rows for m in ("default", "pid") if r[m]["settling_time"] is None}
    for k, ((name, sec), (_, want)) in enumerate(zip(ran, plan)):
        if name == "together_return":
            continue
        if ran[k - 1][0] in unsettled and not name.startswith("together_stop"):
            want += STEP_REST  # the noise kept a step out of its band to the window's end: a longer settle after it
        assert sec == pytest.approx(want, abs=1e-6), name
    got, planned = sum(s for _, s in ran), sum(s for _, s in plan)
    assert got == pytest.approx(planned + STEP_REST * len(unsettled), abs=0.5)  # and the return's its estimate
