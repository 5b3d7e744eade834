"""Nothing spends excursion waiting (issue 18, item 3): a late computation holds the joint at
rest within the room the sine needs, the phase resumes, every step starts with room for all
of it, and an aborted run says where it left the joint and returns it when that is safe.
Positions are read from the driver's own joint states, not from the engine's summaries."""

import time

import anyio
import numpy as np
import pytest

import urtune.engine.experiment as experiment
from urtune import ExperimentAborted, JointState, TuneSpec, tune
from urtune.engine.room import ROOM_FRACTION, step_need
from urtune.engine.session import CycleLoop
from urtune.engine.validation import step_test
from urtune_lti import LtiDriver


class Watched(LtiDriver):
    """Keeps every joint state it produced (the truth the test reads)."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.states: list[JointState] = []

    async def read(self):
        s = await super().read()
        self.states.append(s)
        return s


@pytest.mark.slow
def test_a_late_survey_fit_holds_the_joint_at_rest_and_the_sine_still_has_its_room(monkeypatch):
    """A paced lti run travelling at 0.04 rad/s whose survey fit takes 4 s longer: before,
    the joint travelled on for all of it (0.16 rad: past the 0.15 rad limit, abort); now it
    decelerates, holds, resumes, and the whole run stays inside 90 % of the limit."""
    fit = experiment.fit_survey

    def late_fit(*a, **kw):
        time.sleep(4.0)
        return fit(*a, **kw)

    monkeypatch.setattr(experiment, "fit_survey", late_fit)

    async def main():
        async with Watched(realtime=True, num=[1.0]) as d:  # a unit-gain servo: it travels as commanded
            res = await tune(d, TuneSpec(offset=0.04, omega=30.0, step=0.0))
            return res, d.states

    res, states = anyio.run(main)
    q = np.array([s.q[1] for s in states]) - states[0].q[1]
    assert np.max(np.abs(q)) <= ROOM_FRACTION * 0.15 + 1e-3
    back = res.records.model_extra.get("travel_back") or res.records.travel_back
    u = np.asarray(back.u)
    at_rest = np.flatnonzero(u == 0.0)
    assert at_rest.size * 0.002 > 1.0  # it held still while the fit ran late (after travelling what room allowed)
    assert any("computation is late" in e.message for e in res.events)
    assert u[-1] == pytest.approx(-0.04)  # and the phase resumed at the travel velocity before the sine
    assert res.verdict.accepted


def _session(driver, spec):
    sess = CycleLoop(driver, spec, None)
    return sess


def test_a_step_without_room_is_moved_back_first():
    """The joint 0.1 rad out, travelling on: the step needs 0.11 rad ahead, it has 0.035; it
    comes to rest, moves back, ramps up again, then steps — never past 90 % of the limit."""
    spec = TuneSpec(offset=0.04)

    async def main():
        async with Watched(num=[1.0]) as d:
            sess = _session(d, spec)
            await sess.first()
            trace = sess.enter("travel_out")
            while sess.state.q[1] < 0.1:
                await sess.cycle(0.04, 0.0, trace, 0.0)
            metrics = await step_test(sess, "default", None, 0.0, 0.04)
            return sess, metrics, d.states

    sess, metrics, states = anyio.run(main)
    assert "reposition" in sess.traces
    q = np.array([s.q[1] for s in states])
    assert q.max() <= ROOM_FRACTION * 0.15 + 1e-3
    start = len(states) - len(sess.traces["validate_default"].t) - 1
    assert ROOM_FRACTION * 0.15 - q[start] >= step_need(spec, 0.04) - 1e-3
    assert metrics["settling_time"] is not None


class SpikyLti(LtiDriver):
    """A measured velocity beyond the announced peak on joint 2 at cycle `at` (a monitor abort),
    or a protective stop from then on (`fault`)."""

    at = 1500
    fault = False

    async def read(self):
        s = await super().read()
        if self.k == self.at and not self.fault:
            return JointState(s.t, s.q, (s.qd[0], 0.4, *s.qd[2:]), s.effort)
        if self.k >= self.at and self.fault:
            return JointState(s.t, s.q, s.qd, s.effort, "running", "protective_stop")
        return s


@pytest.mark.parametrize("fault", [False, True])
def test_an_aborted_run_says_where_it_left_the_joint_and_returns_it_when_safe(fault):
    async def main():
        async with SpikyLti(num=[1.0]) as d:
            d.fault = fault
            with pytest.raises(ExperimentAborted) as ei:
                await tune(d, TuneSpec(offset=0.04, omega=30.0))
            return ei.value, d.q.copy()

    exc, q = anyio.run(main)
    if not fault:
        assert "beyond the announced peak" in exc.reason
        assert "returned to the start pose" in exc.reason and "was at joint 2" in exc.reason
        assert abs(q[1]) < 1e-3
        assert "return_after_abort" in exc.partial["records"]
    else:
        assert "protective_stop" in exc.reason
        assert "left at joint 2" in exc.reason and "not returned" in exc.reason
        assert abs(q[1]) > 1e-3
        # and where to bring it back to: the start pose, in degrees (the lti's: all zero)
        assert "the start pose was (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)°: move the arm back there before the next run" in exc.reason
