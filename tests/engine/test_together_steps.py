"""Validation together, on real drivers: on the lti plant (six independent joints) each
joint's together step is the plant's own step response and the cross-talk is zero; on the
simulated arm the together steps (chained in mirrored pairs) agree with an independent
simulation of the simulator's linear model closed by the same PIDs, and each step starts
settled (the same steps with long settles agree); the arm never leaves its excursion limit;
the robot time is the plan's; a real robot does not run a set predicted to fail."""

from __future__ import annotations

import anyio
import numpy as np
import pytest
from scipy import signal

from urtune.engine.arm_motion import measure_baselines, return_all
from urtune.engine.arm_loop import ArmLoop
from urtune.engine.together_steps import crosstalk, pair_extent, planned_phases, planned_seconds, together_steps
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
        # the first joint's from rest; the others' after their own PIDs' step, whose tail (τ = 50 ms)
        # has had T/2 + 0.3 s to die out: e^(−12)
        assert row["default"]["iae"] == pytest.approx(want["iae"], rel=1e-9 if row["joint"] == 2 else 1e-5)
        assert row["default"]["overshoot_pct"] == pytest.approx(want["overshoot_pct"], abs=1e-6)
        # no coupling: only the previous joint's step still decaying (τ = 50 ms, 0.3 s of rest after it)
        assert row["default"]["crosstalk"] < 1e-4 and row["pid"]["crosstalk"] < 1e-4
        assert row["pid"]["iae"] < row["default"]["iae"]  # DC gain 2: the PID's integral wins
    assert out["travelling"] == [0.0, 0.0, 0.0] and out["beats_default"] == sum(r["beats_default"] for r in out["joints"])
    # the robot time is the plan's
    run_time = sum(sec for name, sec in ((p["phase"], p["seconds"]) for p in sess.robot_time()["phases"])
                   if name.startswith("together_"))
    assert run_time == pytest.approx(planned_seconds(3, DURATION, travelling=False), abs=3 * ts)


def _linear_sequence(lin, joints, gains, v0, ts, limits, rest=0.0):
    """The simulator's linear model (x⁺ = A x + B u, y = C x, from rest) run through the same
    commands the engine sends, chained — from rest the first joint's robot's own step, then for
    each other joint its pair: to each joint's direction (towards its start position when 0.01
    rad off, else the last pair's) and settle, every PID closed for its step, every joint
    reversed and settle, the robot's own step; last the first joint's PIDs' step on its robot's
    own step's mirror (a step not settled in its window: the next settle STEP_REST longer) —
    with the engine's limits: an independent simulation of what the engine ran (`rest`: that
    much longer at the travel velocity after every step). Returns per stepped joint {mode:
    (metrics, cross-talk)}."""
    n = len(joints)
    speed = np.abs(np.asarray(v0, float))
    du = np.array([lim["acceleration"] for lim in limits]) * ts
    vmax = np.array([lim["velocity"] for lim in limits])
    n1 = int(round(DURATION / ts))
    state = {"x": np.zeros(lin.A.shape[0]), "prev": np.zeros(n), "v": np.zeros(n), "extra": 0.0}

    def cycle(u):
        u = np.clip(np.clip(u, -vmax, vmax), state["prev"] - du, state["prev"] + du)
        state["prev"] = u
        full = np.zeros(6)
        full[joints] = u
        state["x"] = lin.A @ state["x"] + lin.B @ full
        return u

    def travel(b):
        a = state["v"]
        nr = int(round((TRAVEL_RAMP if not np.any(a) else 2 * TRAVEL_RAMP) / ts))
        for k in range(1, nr + 1):
            cycle(a + (b - a) * 0.5 * (1 - np.cos(np.pi * k / nr)))
        for _ in range(int(round((STEP_SETTLE + state["extra"]) / ts))):
            cycle(b)
        state["v"], state["extra"] = b, 0.0

    def step(pids, stepped):
        vt = state["v"]
        sign = -1.0 if vt[stepped] < 0 else 1.0
        ys = []
        if pids:
            y0 = lin.C[joints] @ state["x"] - vt
            for p, y in zip(pids, y0):
                p.reset(0.0, float(y), reference=0.0)
        for _ in range(n1):
            y = lin.C[joints] @ state["x"] - vt
            ref = np.zeros(n)
            ref[stepped] = sign * STEP
            dev = ref if pids is None else np.array([p.update(ref[i], y[i]) for i, p in enumerate(pids)])
            sent = cycle(vt + dev)
            if pids:
                for i, p in enumerate(pids):
                    p.track(sent[i] - vt[i])
            ys.append(y)
        ys = np.asarray(ys)
        m = step_metrics(np.arange(n1) * ts, sign * ys[:, stepped], STEP, 0.0)
        state["extra"] = STEP_REST if m["settling_time"] is None else 0.0
        for _ in range(int(round(rest / ts))):
            cycle(vt)
        return m, crosstalk(ys, stepped, STEP, ts)[0]

    def toward(pair):
        q = state["x"][joints]  # the linear model's first six states are the positions
        return np.where(q > 0.01, -1.0, np.where(q < -0.01, 1.0, pair))

    out = [dict() for _ in range(n)]
    head = toward(np.ones(n))
    travel(head * speed)
    out[0]["default"] = step(None, 0)
    pair = head
    for stepped in range(1, n):
        pair = toward(pair)
        travel(pair * speed)
        out[stepped]["pid"] = step(_pids(gains, ts, limits), stepped)
        travel(-pair * speed)
        out[stepped]["default"] = step(None, stepped)
    travel(-head * speed)
    out[0]["pid"] = step(_pids(gains, ts, limits), 0)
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
    linear = _linear_sequence(lin, joints, gains, [0.04] * 3, sess.ts, sess.arm_limits)
    for row, pair in zip(out["joints"], linear):
        for mode in ("default", "pid"):
            m, x = pair[mode]
            got = row[mode]
            assert got["iae"] == pytest.approx(m["iae"], rel=0.02), (row["joint"], mode)
            assert got["overshoot_pct"] == pytest.approx(m["overshoot_pct"], abs=0.6), (row["joint"], mode)
            assert got["crosstalk"] == pytest.approx(x, rel=0.03, abs=0.005), (row["joint"], mode)
    # the coupling is real: the shoulder's step moves the elbow by a good part of the step
    assert out["joints"][0]["default"]["crosstalk"] > 0.2
    # one chain, as planned: no stop before the last step, every PIDs' step on its robot's own
    # step's mirrored leg (each joint's travel reversed), the robot time the plan's
    names = [p["phase"] for p in sess.robot_time()["phases"]]
    together = [p for p in sess.robot_time()["phases"] if p["phase"].startswith("together_")]
    plan = planned_phases(sess.joints, DURATION, travelling=True)
    assert [p["phase"] for p in together] == [n for n, _ in plan]
    metrics = {f"together_{mode}_j{r['joint']}": r[mode] for r in out["joints"] for mode in ("default", "pid")}
    want = [d + (STEP_REST if k and not name.startswith("together_stop")
                 and metrics.get(together[k - 1]["phase"], {}).get("settling_time", 0) is None else 0)
            for k, (name, d) in enumerate(plan)]  # a step that did not settle in its window: STEP_REST more after it
    assert [p["seconds"] for p in together] == pytest.approx(want, abs=1e-9)
    assert sum(d for _, d in plan) == pytest.approx(planned_seconds(3, DURATION, travelling=True))
    assert [n for n in names if n.startswith("together_stop")] == [together[-1]["phase"]]

    def leg(name):  # the travel a step ran on: the last command of the leg's change of travel before it
        return np.array(sess.arm_traces[names[names.index(name) - 1]].u[-1])

    for j in (2, 3, 4):
        assert leg(f"together_pid_j{j}") == pytest.approx(-leg(f"together_default_j{j}"), abs=1e-3)
        assert np.all(np.abs(leg(f"together_default_j{j}")) == pytest.approx(0.04, abs=1e-3))


def test_each_step_starts_settled():
    """On the simulator's linear model, the chain's steps read as they do with 3 s more at the
    travel velocity after every step: what the previous step leaves has settled (a PIDs' step
    right after its own joint's robot's own step read its IAE 10 % low: why the pairs run the
    PIDs first)."""
    from urtune_sim import SimDriver
    from urtune_sim.truth import linear_core, linearise

    joints = [1, 2, 3]
    gains = [(1.35, 0.145, 0.018, 1.0), (1.28, 0.132, 0.016, 1.0), (1.83, 0.107, 0.0133, 0.7)]

    async def main():
        async with SimDriver() as d:
            return d.config, ArmLoop(d, [TuneSpec(joint=j + 1) for j in joints], None).arm_limits, d.info.period

    config, limits, ts = anyio.run(main)
    lin = linearise(linear_core(config, frictionless=True), np.deg2rad(np.array(config_pose(config))))
    chained = _linear_sequence(lin, joints, gains, [0.04] * 3, ts, limits)
    settled = _linear_sequence(lin, joints, gains, [0.04] * 3, ts, limits, rest=3.0)
    for got, want in zip(chained, settled):
        for mode in ("default", "pid"):
            (m, x), (m0, x0) = got[mode], want[mode]
            assert m["iae"] == pytest.approx(m0["iae"], rel=0.025), mode  # measured ≤ 1.7 %
            assert m["overshoot_pct"] == pytest.approx(m0["overshoot_pct"], abs=0.5), mode  # ≤ 0.32 points
            assert x == pytest.approx(x0, abs=0.03), mode  # ≤ 0.022


def test_pair_extent_is_where_the_joints_go():
    """pair_extent against the positions a unit-gain plant (a command is its velocity, after a
    20 ms lag) reaches over a pair of legs run by the engine, from rest and from a travel."""
    from urtune.engine.arm_motion import travel_all
    from urtune.engine.together_steps import _Legs, _step

    async def main():
        async with LtiDriver(num=[1.0], den=[0.02, 1.0]) as d:
            sess = ArmLoop(d, [TuneSpec(joint=2), TuneSpec(joint=3)], None)
            await sess.first()
            await measure_baselines(sess)
            out = []
            for moving in (None, np.array([0.04, -0.04])):
                if moving is not None:
                    await travel_all(sess, [0.0, 0.0], moving, 0.5, "away", 0.2)
                legs = _Legs(sess, np.array([0.04, 0.04]), STEP, DURATION, moving)
                q0 = np.array([d.q[j] - sess.q0[j] for j in sess.joints])
                now = np.sign(moving) if moving is not None else np.zeros(2)
                first = legs._first(q0)
                want = pair_extent(q0, now, first, legs.speed, 0, STEP, DURATION)
                k = len(sess.phase_log)
                v = await legs.into_pair(0, f"p{len(out)}")
                await _step(sess, 0, "default", None, v, STEP, DURATION, f"d{len(out)}")
                v = await legs.into_mirror(f"m{len(out)}")
                await _step(sess, 0, "default", None, v, STEP, DURATION, f"e{len(out)}")
                await legs.stop(f"s{len(out)}")
                q = np.concatenate([np.array(sess.arm_traces[n].q) for n, _ in sess.phase_log[k:]])
                q = q - np.array([sess.q0[j] for j in sess.joints])
                out.append((want, np.max(np.abs(q), axis=0)))
            return out

    for want, got in anyio.run(main):
        assert got == pytest.approx(want, abs=0.004)  # the lag's 20 ms at 0.09 rad/s: ≤ 2 mrad, and the stop


def test_a_real_robot_stops_after_the_first_step_when_the_set_computed_meanwhile_fails():
    """The PIDs computed during the robot's own first step: predicted to fail together, the
    arm stops after that step (the robot's own controller's), and nothing else runs."""
    from robot_support import BridgedLti
    from urtune.engine.together_steps import together_steps_designing

    async def main():
        async with BridgedLti() as d:
            sess = ArmLoop(d, [TuneSpec(joint=2), TuneSpec(joint=3)], None)
            await sess.first()
            await measure_baselines(sess)
            pids = _pids([(0.4, 0.05, 0.006, 1.0)] * 2, sess.ts, sess.arm_limits)
            out, value = await together_steps_designing(sess, [0, 1], lambda: "designed", lambda _: (pids, False),
                                                        [0.04, 0.04], step=STEP, duration=DURATION)
            return out, value, [p["phase"] for p in sess.robot_time()["phases"]]

    out, value, phases = anyio.run(main)
    assert value == "designed" and "predicted together margins fail" in out["skipped"] and out["joints"] == []
    assert phases == ["pre_roll", "together_travel_j2", "together_default_j2", "together_stop_j2"]


@pytest.mark.realtime
def test_a_late_design_waits_at_rest():
    """On a real-time driver the design runs off the loop while the robot's own first step
    runs; when it takes longer, the arm ramps to rest and waits there (no excursion spent),
    then the chain goes on from rest and every step still runs."""
    import time

    from urtune.engine.together_steps import together_steps_designing
    from urtune_sim import SimDriver

    def slow():
        time.sleep(1.5)  # far beyond the first step's 0.6 s
        return "designed"

    async def main():
        async with SimDriver(realtime=True, noise_std=0.0) as d:
            sess = ArmLoop(d, [TuneSpec(joint=2), TuneSpec(joint=3)], None)
            await sess.first()
            await measure_baselines(sess)
            pids = _pids([(1.35, 0.145, 0.018, 1.0), (1.28, 0.132, 0.016, 1.0)], sess.ts, sess.arm_limits)
            out, value = await together_steps_designing(sess, [0, 1], slow, lambda _: (pids, True), [0.04, 0.04],
                                                        step=STEP, duration=DURATION)
            return out, value, sess

    out, value, sess = anyio.run(main)
    names = [p["phase"] for p in sess.robot_time()["phases"]]
    assert value == "designed" and [r["joint"] for r in out["joints"]] == [2, 3]
    assert names[:3] == ["pre_roll", "together_travel_j2", "together_default_j2"] and names[3] == "together_wait"
    wait = sess.arm_traces["together_wait"]
    assert len(wait.t) * sess.ts > 0.5  # it did wait
    u = np.array(wait.u)
    ramp = int(round(0.2 / sess.ts))
    assert np.all(u[ramp:] == 0.0)  # at rest after the ramp down
    q = np.array(wait.q)
    assert np.max(np.abs(q[-1] - q[ramp])) < 0.005  # and it stayed about where it stopped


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
