"""The experiment coroutine on the lti driver: exact end to end, safe on every fault."""

import math

import anyio
import numpy as np
import pytest

from urtune import ExperimentAborted, JointState, SafetyError, TuneSpec, tune
from urtune.errors import DriverError
from urtune.method.steps import step_metrics
from urtune_lti import LtiDriver

from conftest import DiscretePlant, rel
import anyio.lowlevel


def run(func):
    return anyio.run(func)


def test_tune_identifies_the_exact_plant_and_meets_the_margins():
    async def main():
        async with LtiDriver(num=[2.0], den=[0.05, 1.0], delay=0.01) as d:
            res = await tune(d, TuneSpec(joint="shoulder"))
            final_q = d.q.copy()
        return res, final_q

    r, final_q = run(main)
    truth = DiscretePlant([2.0], [0.05, 1.0], 1 / 500, 5)
    P, dP = (v[0] for v in truth.response(r.omega))
    ident = r.identification
    assert rel(complex(ident.P.re, ident.P.im), P) < 1e-6
    assert rel(complex(ident.dP.re, ident.dP.im), dP) < 1e-6
    assert r.joint == 2 and r.joint_name == "shoulder"
    # the designed loop, evaluated on the true plant, meets the phase margin it was designed for
    assert r.truth.pm_deg == pytest.approx(45.0, abs=3.0)
    assert r.truth.gm > 2.0
    # the PID tracks the step better than the plant alone (which has a DC gain of 2)
    v = r.validation
    assert v.pid.iae < 0.5 * v.default.iae
    assert abs(v.pid.final_error) < 0.01 * v.step
    # the arm ends where it started (the lti driver starts at q = 0)
    assert np.max(np.abs(final_q)) < 1e-3


def test_noisy_plant_still_close():
    async def main():
        async with LtiDriver(noise_std=0.001, seed=3) as d:
            return await tune(d, TuneSpec())

    r = run(main)
    truth = DiscretePlant([2.0], [0.05, 1.0], 1 / 500, 5)
    P, _ = (v[0] for v in truth.response(r.omega))
    ident = r.identification
    assert rel(complex(ident.P.re, ident.P.im), P) < 0.01


def test_refused_before_motion():
    async def main():
        async with LtiDriver() as d:
            with pytest.raises(SafetyError, match="excursion"):
                await tune(d, TuneSpec(step=0.5, step_duration=2.0))
            assert d.k == -1  # nothing was read or written

    run(main)


class FaultyLti(LtiDriver):
    """Reports a protective stop after `fault_at` cycles."""

    fault_at = 800

    async def read(self) -> JointState:
        s = await super().read()
        if self.k >= self.fault_at:
            return JointState(s.t, s.q, s.qd, s.effort, "running", "protective_stop")
        return s


class DroppingLti(LtiDriver):
    async def read(self) -> JointState:
        s = await super().read()
        if self.k >= 900:
            raise DriverError("connection lost")
        return s


@pytest.mark.parametrize("cls,match", [(FaultyLti, "protective_stop"), (DroppingLti, "connection lost")])
def test_fault_mid_experiment_stops_first_and_keeps_the_data(cls, match):
    stops = []

    class Watched(cls):
        async def stop(self):
            stops.append(self.k)
            await super().stop()

    async def main():
        async with Watched() as d:
            with pytest.raises(ExperimentAborted, match=match) as ei:
                await tune(d, TuneSpec())
            assert np.all(d.u == 0)
            return ei.value

    exc = run(main)
    assert exc.stopped and stops  # stopped by the engine (and again by the context manager)
    # every cycle up to the fault is kept, phase by phase
    kept = sum(len(r["t"]) for r in exc.partial["records"].values())
    assert kept >= cls.fault_at if hasattr(cls, "fault_at") else kept >= 900
    assert exc.partial["events"][-1]["kind"] == "abort"


def _abort_reason(driver_options, **spec):
    async def main():
        async with LtiDriver(**driver_options) as d:
            with pytest.raises(ExperimentAborted) as ei:
                await tune(d, TuneSpec(**spec))
            assert np.all(d.u == 0)  # stopped
            return ei.value

    exc = run(main)
    assert sum(len(r["t"]) for r in exc.partial["records"].values()) > 0
    return exc.reason


def test_test_gain_that_would_saturate_is_refused_before_motion():
    async def main():
        async with LtiDriver() as d:
            with pytest.raises(SafetyError, match="test command"):
                await tune(d, TuneSpec(test_gain=10.0))
            assert d.k == -1

    run(main)


def test_slowly_growing_oscillation_is_caught():
    # closed-loop pole at |z| = 1.0032: the oscillation grows ~60 % per test period (no survey
    # first: the survey's watchdog would have lowered the gain, see the next test)
    reason = _abort_reason(dict(delay=0.02), test_gain=2.3, amplitude=0.05, survey=False, omega=20.0)
    assert "growing oscillation" in reason and "lower --test-gain" in reason


def test_a_nearly_unstable_test_loop_is_caught_in_the_survey_before_it_passes_the_announcement():
    # the survey's watchdog gives the survey up before its command passes the announced
    # envelope, and runs it again at a lower gain (issue 21); no command ever left the envelope
    async def main():
        async with LtiDriver(delay=0.02) as d:
            try:
                r = await tune(d, TuneSpec(test_gain=2.3, amplitude=0.05))
            except ExperimentAborted as exc:
                return None, exc
            return r, None

    r, exc = run(main)
    if exc is not None:
        assert "survey" in exc.reason and "lower --test-gain" in exc.reason
        return
    assert r.test_gain.surveys_given_up and r.test_gain.survey < 2.3
    env = r.envelope
    assert max(abs(u) for u in r.records.survey.u) <= env.command_velocity + 1e-12


def test_fast_instability_is_caught_by_the_sensitivity_bound():
    # (the survey's watchdog would lower the gain first; here the sine's own sensitivity bound)
    reason = _abort_reason(dict(delay=0.05), test_gain=2.4, amplitude=0.05, survey=False, omega=22.0,
                           limits=dict(max_velocity=3.0, max_acceleration=40.0, max_excursion=0.5))
    assert "amplifies the reference" in reason or "hit the velocity limit" in reason


def test_a_clipped_test_command_invalidates_the_test():
    # noise through a high test gain makes C·e jump faster than the acceleration limit allows
    reason = _abort_reason(dict(noise_std=0.02, seed=1), omega=22.0, survey=False, test_gain=2.0, amplitude=0.05)
    assert "hit the acceleration limit" in reason


class NaNLti(LtiDriver):
    async def read(self):
        s = await super().read()
        if self.k == 400:
            return JointState(s.t, s.q, (float("nan"),) * len(s.qd), s.effort)
        return s


def test_a_nan_measurement_aborts_before_any_nan_command():
    sent = []

    class Watched(NaNLti):
        async def write(self, command):
            sent.append(command.qd)
            await super().write(command)

    async def main():
        async with Watched() as d:
            with pytest.raises(ExperimentAborted, match="non-finite measurement") as ei:
                await tune(d, TuneSpec())
            return ei.value

    run(main)
    assert all(math.isfinite(v) for qd in sent for v in qd)


def test_position_limits_are_checked_before_motion():
    async def main():
        async with LtiDriver() as d:  # lti position limits are ±2π; start near the upper one
            d.q[:] = 2 * math.pi - 0.05
            with pytest.raises(SafetyError, match="position limits"):
                await tune(d, TuneSpec())

    run(main)


def test_cancellation_stops_the_arm():
    stops = []

    class Watched(LtiDriver):
        async def stop(self):
            stops.append(self.k)
            await super().stop()

        async def read(self):
            s = await super().read()
            await anyio.lowlevel.checkpoint()
            return s

    async def main():
        async with Watched() as d:
            with anyio.move_on_after(0.05):
                await tune(d, TuneSpec())
        return d

    d = run(main)
    assert stops and stops[0] > 0 and np.all(d.u == 0)


def test_step_metrics_on_a_known_first_order_response():
    ts, tau = 0.001, 0.1
    t = np.arange(0, 1.0, ts)
    y = 1 - np.exp(-t / tau)
    m = step_metrics(t, y, 1.0, 0.0)
    assert m["overshoot_pct"] == 0.0
    assert m["rise_time"] == pytest.approx(tau * math.log(9), abs=2 * ts)
    assert m["settling_time"] == pytest.approx(tau * math.log(50), abs=2 * ts)
    assert m["iae"] == pytest.approx(tau * (1 - math.exp(-10)), rel=0.01)


@pytest.mark.realtime
def test_real_time_driver_keeps_cycling_zero_commands_while_designing():
    """On a wall-clock-paced driver the design runs in a worker thread while the engine keeps
    commanding zero velocity (a real arm would otherwise keep its last speedj)."""

    async def main():
        async with LtiDriver(realtime=True) as d:
            return await tune(d, TuneSpec(omega=22.0, survey=False, periods=6, step=0.0, pre_roll=0.1, post_roll=0.1,
                                          design_hold=0.2, return_to_start=False))

    r = run(main)
    hold = r.records.design
    assert len(hold.u) >= int(0.2 * 500)
    assert all(u == 0.0 for u in hold.u)
    # cycles stayed one period apart: no gap while the design computed
    assert np.max(np.diff(hold.t)) == pytest.approx(0.002, rel=1e-6)
    truth = DiscretePlant([2.0], [0.05, 1.0], 1 / 500, 5)
    P, _ = (v[0] for v in truth.response(22.0))
    assert rel(complex(r.identification.P.re, r.identification.P.im), P) < 1e-6
