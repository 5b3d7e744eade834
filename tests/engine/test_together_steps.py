"""Validation together, on real drivers: on the lti plant (six independent joints) each
joint's together step is the plant's own step response and the cross-talk is zero; on the
simulated arm the together steps agree with an independent simulation of the simulator's
linear model closed by the same PIDs; a real robot does not run a set predicted to fail."""

from __future__ import annotations

import anyio
import numpy as np
import pytest
from scipy import signal

from urtune.engine.arm_motion import measure_baselines, return_all
from urtune.engine.arm_loop import ArmLoop
from urtune.engine.together_steps import crosstalk, planned_seconds, together_steps
from urtune.method.pid import PID
from urtune.method.steps import step_metrics
from urtune.spec import STEP_REST, STEP_SETTLE, TRAVEL_RAMP, TuneSpec
from urtune_lti import LtiDriver

STEP, DURATION = 0.05, 0.6


def _pids(gains, ts, limits):
    return [PID(kp, ti, td, ts, 10.0, -lim["velocity"], lim["velocity"], b=b) for (kp, ti, td, b), lim in zip(gains, limits)]


async def _run(driver, joints, gains, v0, holds=True):
    sess = ArmLoop(driver, [TuneSpec(joint=j + 1) for j in joints], None)
    await sess.first()
    await measure_baselines(sess)
    out = await together_steps(sess, _pids(gains, sess.ts, sess.arm_limits), v0, step=STEP, duration=DURATION,
                               holds=holds)
    await return_all(sess)
    return out, sess


def test_lti_decoupled_steps_are_the_plants_own_and_without_crosstalk():
    gains = [(0.4, 0.05, 0.00625, 1.0), (0.5, 0.06, 0.0075, 1.0), (0.3, 0.04, 0.005, 1.0)]

    async def main():
        async with LtiDriver(num=[2.0], den=[0.05, 1.0], delay=0.01) as d:
            return await _run(d, [1, 2, 4], gains, [0.0, 0.0, 0.0])

    out, sess = anyio.run(main)
    ts = sess.ts
    # the robot's own controller's step: the ZOH plant's step response, delay 5 samples, by scipy
    n1 = int(round(DURATION / ts))
    # (the command ramps over two cycles: the acceleration limit, 20 rad/s² · Ts = 0.04 rad/s per cycle)
    num, den, _ = signal.cont2discrete(([2.0], [0.05, 1.0]), ts, method="zoh")
    u = np.minimum(0.04 * (np.arange(n1) + 1), STEP)
    _, y = signal.dlsim((np.trim_zeros(np.ravel(num), "f"), den, ts), u)
    y = np.concatenate([np.zeros(5), y.ravel()])[:n1]  # the delay: 5 samples
    assert [j["joint"] for j in out["joints"]] == [2, 3, 5]
    for row in out["joints"]:
        t = np.asarray(sess.arm_traces[f"together_default_j{row['joint']}"].t[:n1])  # the driver's own clock
        want = step_metrics(t, y, STEP, 0.0)
        assert row["default"]["iae"] == pytest.approx(want["iae"], rel=1e-9)
        assert row["default"]["overshoot_pct"] == pytest.approx(want["overshoot_pct"], abs=1e-6)
        # no coupling: only the previous joint's step still decaying (τ = 50 ms, 0.3 s of rest after it)
        assert row["default"]["crosstalk"] < 1e-4 and row["pid"]["crosstalk"] < 1e-4
        assert row["pid"]["iae"] < row["default"]["iae"]  # DC gain 2: the PID's integral wins
    assert out["travelling"] == [0.0, 0.0, 0.0] and out["beats_default"] == sum(r["beats_default"] for r in out["joints"])
    # the robot time is the plan's
    run_time = sum(sec for name, sec in ((p["phase"], p["seconds"]) for p in sess.robot_time()["phases"])
                   if name.startswith("together_"))
    assert run_time == pytest.approx(planned_seconds(3, DURATION, travelling=False), abs=3 * ts)


def _linear_sequence(lin, joints, gains, v0, ts, limits, traces):
    """The simulator's linear model (x⁺ = A x + B u, y = C x, from rest) run through the same
    commands the engine sends, joint after joint — ramp to ±v0 (each joint towards its start
    position) and settle, the robot's own step, reverse and settle, every PID closed for the
    PIDs' step, ramp to rest — with the engine's limits: an independent simulation of what the
    engine ran, each travel held as long as the engine held it (`traces`: the engine's, by phase;
    it holds until every joint has settled). Returns per stepped joint {mode: (metrics, cross-talk)}."""
    n = len(joints)
    v = np.asarray(v0, float)
    du = np.array([lim["acceleration"] for lim in limits]) * ts
    vmax = np.array([lim["velocity"] for lim in limits])
    n1, n_rest = int(round(DURATION / ts)), int(round(STEP_REST / ts))
    state = {"x": np.zeros(lin.A.shape[0]), "prev": np.zeros(n)}

    def cycle(u):
        y = lin.C[joints] @ state["x"]
        u = np.clip(np.clip(u, -vmax, vmax), state["prev"] - du, state["prev"] + du)
        state["prev"] = u
        full = np.zeros(6)
        full[joints] = u
        state["x"] = lin.A @ state["x"] + lin.B @ full
        return y, u

    def travel(a, b, ramp, settle, phase=None):
        nr = int(round(ramp / ts))
        for k in range(1, nr + 1):
            cycle(a + (b - a) * 0.5 * (1 - np.cos(np.pi * k / nr)))
        held = int(round(settle / ts)) if phase is None else len(traces[phase]) - nr
        assert held >= int(round(settle / ts))
        for _ in range(held):
            cycle(b)

    def step(vt, pids, stepped):
        sign = -1.0 if vt[stepped] < 0 else 1.0
        ys = []
        if pids:
            y0 = lin.C[joints] @ state["x"] - vt
            for p, y in zip(pids, y0):
                p.reset(0.0, float(y), reference=0.0)
        for k in range(n1 + n_rest):
            y = lin.C[joints] @ state["x"] - vt
            ref = np.zeros(n)
            ref[stepped] = sign * STEP if k < n1 else 0.0
            dev = ref if pids is None else np.array([p.update(ref[i], y[i]) for i, p in enumerate(pids)])
            _, sent = cycle(vt + dev)
            if pids:
                for i, p in enumerate(pids):
                    p.track(sent[i] - vt[i])
            ys.append(y)
        ys = np.asarray(ys)[:n1]
        return step_metrics(np.arange(n1) * ts, sign * ys[:, stepped], STEP, 0.0), crosstalk(ys, stepped, STEP, ts)[0]

    out = []
    for stepped in range(n):
        q = state["x"][joints]  # the linear model's first six states are the positions
        vp = np.where(q > 0.01, -1.0, np.where(q < -0.01, 1.0, 1.0)) * np.abs(v)  # back to the start, if 0.01 rad off
        travel(np.zeros(n), vp, TRAVEL_RAMP, STEP_SETTLE, f"together_travel_j{joints[stepped] + 1}")
        pair = {"default": step(vp, None, stepped)}
        travel(vp, -vp, 2 * TRAVEL_RAMP, STEP_SETTLE, f"together_reverse_j{joints[stepped] + 1}")
        pair["pid"] = step(-vp, _pids(gains, ts, limits), stepped)
        travel(-vp, np.zeros(n), TRAVEL_RAMP, 0.0)
        out.append(pair)
    return out


def test_sim_together_steps_agree_with_the_linear_model():
    from urtune_sim import SimDriver
    from urtune_sim.truth import linear_core, linearise

    joints = [1, 2, 3]  # shoulder, elbow, wrist1: strongly coupled at the paper's pose
    gains = [(1.35, 0.145, 0.018, 1.0), (1.28, 0.132, 0.016, 1.0), (1.83, 0.107, 0.0133, 0.7)]
    opts = dict(noise_std=0.0, encoder_bits=0, coulomb=0.0)

    async def main():
        async with SimDriver(**opts) as d:
            out, sess = await _run(d, joints, gains, [0.04, 0.04, 0.04])
            return out, sess, d.config

    out, sess, config = anyio.run(main)
    lin = linearise(linear_core(config, frictionless=True), np.deg2rad(np.array(config_pose(config))))
    linear = _linear_sequence(lin, joints, gains, [0.04] * 3, sess.ts, sess.arm_limits, sess.arm_traces)
    for row, pair in zip(out["joints"], linear):
        for mode in ("default", "pid"):
            m, x = pair[mode]
            got = row[mode]
            assert got["iae"] == pytest.approx(m["iae"], rel=0.02), (row["joint"], mode)
            assert got["overshoot_pct"] == pytest.approx(m["overshoot_pct"], abs=0.6), (row["joint"], mode)
            assert got["crosstalk"] == pytest.approx(x, rel=0.03, abs=0.005), (row["joint"], mode)
    # the coupling is real: the shoulder's step moves the elbow by a good part of the step
    assert out["joints"][0]["default"]["crosstalk"] > 0.2


def config_pose(config):
    from urtune_sim.config import parse_pose

    return parse_pose(config.pose)


def test_a_real_robot_does_not_run_a_set_predicted_to_fail():
    from robot_support import MOVED, BridgedLti

    async def main():
        async with BridgedLti() as d:
            assert d.info.has("real_robot")
            sess = ArmLoop(d, [TuneSpec(joint=2), TuneSpec(joint=3)], None)
            await sess.first()
            before = len(MOVED)
            out = await together_steps(sess, _pids([(0.4, 0.05, 0.006, 1.0)] * 2, sess.ts, sess.arm_limits),
                                       [0.04, 0.04], step=STEP, duration=DURATION, holds=False)
            return out, len(MOVED) - before, sess

    out, moved, sess = anyio.run(main)
    assert "skipped" in out and "predicted together margins fail" in out["skipped"] and out["joints"] == []
    assert moved == 0 and sess.robot_time()["cycles"] == 0


def test_one_pid_and_velocity_per_joint():
    async def main():
        async with LtiDriver() as d:
            sess = ArmLoop(d, [TuneSpec(joint=2), TuneSpec(joint=3)], None)
            await sess.first()
            with pytest.raises(ValueError, match="one PID"):
                await together_steps(sess, [], [0.0, 0.0], step=STEP, duration=DURATION, holds=True)

    anyio.run(main)


def test_the_arm_returns_first_when_a_pair_would_leave_the_excursion_limit():
    """Started 0.14 rad from the start pose (beyond 0.9 of the 0.15 rad limit), the arm goes
    back to the start pose before the first pair, and no joint ever leaves the limit."""
    from urtune.engine.arm_motion import travel_all

    async def main():
        async with LtiDriver(num=[1.0]) as d:  # unit static gain: a command is the velocity
            sess = ArmLoop(d, [TuneSpec(joint=2), TuneSpec(joint=3)], None)
            await sess.first()
            await measure_baselines(sess)
            await travel_all(sess, [0.0, 0.0], [0.175, 0.175], 0.6, "away", 0.2)
            await travel_all(sess, [0.175, 0.175], [0.0, 0.0], 0.0, "stop", 0.2)
            start = max(abs(d.q[j]) for j in (1, 2))
            pids = _pids([(0.4, 0.05, 0.006, 1.0)] * 2, sess.ts, sess.arm_limits)
            out = await together_steps(sess, pids, [0.04, 0.04], step=STEP, duration=DURATION, holds=True)
            peak = max(max(abs(row[k]) for row in tr.q) for name, tr in sess.arm_traces.items()
                       if name.startswith("together_") for k in range(2))
            return out, start, peak, [p["phase"] for p in sess.robot_time()["phases"]]

    out, start, peak, phases = anyio.run(main)
    assert start > 0.9 * 0.15 and len(out["joints"]) == 2
    assert phases.index("together_return_j2") < phases.index("together_travel_j2")
    assert "together_return_j3" not in phases  # after the return every pair fits
    assert peak < 0.15


def test_each_step_starts_from_a_settled_travel():
    """With the simulator's Coulomb friction (the default), a wrist held at rest by it takes
    longer than STEP_SETTLE to reach its travel velocity: the travel holds until every joint
    has settled, so the robot's own together step of each wrist is the frictionless linear
    model's own step (within 5 % IAE; at STEP_SETTLE alone it read up to 20 % high)."""
    from urtune_sim import SimDriver

    from urtune.engine.together_steps import STEADY_MAX
    from urtune.method.together_predict import StepBatch, StepMatrix

    joints = [3, 4, 5]
    gains = [(1.73, 0.098, 0.0122, 0.75), (1.73, 0.096, 0.012, 0.6), (2.06, 0.12, 0.015, 0.75)]

    class Truth:
        band = (12.6, 124.0)

        def __init__(self, d):
            self.d = d

        def response(self, w):
            return np.asarray(self.d.true_response_matrix_sync(joints, w, frictionless=True))

    async def main():
        async with SimDriver(noise_std=0.0) as d:
            out, sess = await _run(d, joints, gains, [0.04] * 3)
            batch = StepBatch(StepMatrix(Truth(d)), period=sess.ts, n_filter=10.0, duration=DURATION, step=STEP,
                              v_limit=sess.arm_limits[0]["velocity"], a_limit=sess.arm_limits[0]["acceleration"])
            return out, sess, batch

    out, sess, batch = anyio.run(main)
    held = []
    for k, row in enumerate(out["joints"]):
        want = step_metrics(batch.t, batch.own(k), 1.0, 0.0)["iae"] * STEP
        assert row["default"]["iae"] == pytest.approx(want, rel=0.05), row["joint"]
        for phase in (f"together_travel_j{row['joint']}", f"together_reverse_j{row['joint']}"):
            ramp = TRAVEL_RAMP if "travel" in phase else 2 * TRAVEL_RAMP
            held.append(len(sess.arm_traces[phase]) * sess.ts - ramp - STEP_SETTLE)
    assert max(held) > 0.02 and max(held) <= STEADY_MAX + 1e-9  # some held longer, none beyond the cap
