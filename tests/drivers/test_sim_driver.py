"""The simulator driver: contract, controller behaviour, and its truth against sine tests."""

from __future__ import annotations

import time

import anyio
import numpy as np
import pytest

pytest.importorskip("pinocchio")

from urtune.errors import ConfigError  # noqa: E402
from urtune.messages import UR_JOINT_NAMES, JointCommand  # noqa: E402
from urtune_sim import SimDriver  # noqa: E402
from urtune_sim.config import POSES  # noqa: E402


def run(coro):
    return anyio.run(coro)


async def drive(drv: SimDriver, commands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Feed commands[k] (6-vectors) after each read; return the measured q̇ and q per read."""
    ys, qs = [], []
    s = await drv.read()
    for u in commands:
        ys.append(s.qd)
        qs.append(s.q)
        await drv.write(JointCommand(s.t, tuple(float(x) for x in u)))
        s = await drv.read()
    return np.array(ys), np.array(qs)


def sine_fit(y: np.ndarray, omega_d: float, start: int) -> complex:
    """Least-squares a·sin + b·cos + c on y[start:] → a + jb (independent of the truth code)."""
    k = np.arange(start, y.size)
    X = np.column_stack([np.sin(omega_d * k), np.cos(omega_d * k), np.ones(k.size)])
    a, b, _ = np.linalg.lstsq(X, y[start:], rcond=None)[0]
    return complex(a, b)


def sine_response(joint: int, omega: float, *, amp: float = 0.02, periods: int = 40, offset: float = 0.0,
                  **opts) -> complex:
    """P at ω measured by an open-loop sine on the velocity command of `joint` (friction off
    unless asked; with `offset` the joint first settles travelling at that velocity)."""
    async def go():
        drv = SimDriver(**{"noise_std": 0.0, "coulomb": 0.0, **opts})
        async with drv:
            ts = drv.info.period
            lead = int(1.0 / ts) if offset else 0
            n = int(periods * 2 * np.pi / (omega * ts))
            u = np.zeros((lead + n, 6))
            u[:, joint] = offset
            u[lead:, joint] += amp * np.sin(omega * ts * np.arange(n))
            y, _ = await drive(drv, u)
            return sine_fit(y[lead:, joint] - offset, omega * ts, n // 2) / amp
    return run(go)


def truth(joint: int, omega, **opts):
    async def go():
        drv = SimDriver(**opts)
        async with drv:
            await drv.read()
            return await drv.true_response(joint, np.atleast_1d(omega))
    return run(go)


# -- configuration and contract -------------------------------------------------------
def test_bad_options_are_rejected_with_field_and_range():
    with pytest.raises(ConfigError, match=r"rate.*50"):
        SimDriver(rate=10)
    with pytest.raises(ConfigError, match="pose"):
        SimDriver(pose="1,2,3")
    with pytest.raises(ConfigError, match="noise_std"):
        SimDriver(noise_std=-1)
    with pytest.raises(ConfigError, match="unknown option"):
        SimDriver(bogus=1)
    with pytest.raises(ConfigError, match="viscous"):
        SimDriver(viscous="1,2")


def test_info_first_read_and_poses():
    async def go():
        drv = SimDriver(pose="paper2", rate=125)
        async with drv:
            info = drv.info
            assert info.joint_names == UR_JOINT_NAMES
            assert info.period == pytest.approx(1 / 125)
            assert info.has("truth") and info.has("virtual_time")
            s0 = await drv.read()
            assert s0.t == 0.0
            np.testing.assert_allclose(np.rad2deg(s0.q), POSES["paper2"], atol=1e-12)
            s1 = await drv.read()
            assert s1.t == pytest.approx(1 / 125)
            assert len(s1.effort) == 6
        assert SimDriver(realtime=True).config.realtime is True
    run(go)
    d = SimDriver(pose="10,20,30,40,50,60")
    assert d.config.pose_deg == (10.0, 20.0, 30.0, 40.0, 50.0, 60.0)


def test_holds_the_pose_at_rest_and_effort_is_gravity():
    async def go():
        drv = SimDriver(noise_std=0.0)
        async with drv:
            y, q = await drive(drv, np.zeros((500, 6)))
            s = await drv.read()
            np.testing.assert_allclose(q[-1], q[0], atol=1e-12)
            assert np.abs(y).max() == 0.0
            # joint 2 holds ≈ −54.6 N·m at the paper's first pose (model gravity)
            assert s.effort[1] == pytest.approx(-54.579, abs=0.01)
    run(go)


def test_imperfect_gravity_compensation_still_holds_the_pose_exactly():
    """With γ < 1 the servo carries the rest of the load: the held pose is still an exact
    equilibrium (target offset (1 − γ)·g/(M̂·Kp)), and the effort is the full gravity."""
    async def go():
        drv = SimDriver(noise_std=0.0, gravity_comp=0.9)
        async with drv:
            y, q = await drive(drv, np.zeros((500, 6)))
            s = await drv.read()
            np.testing.assert_allclose(q[-1], q[0], atol=1e-12)
            assert s.effort[1] == pytest.approx(-54.579, abs=0.01)
            core = drv.core
            assert core.q_t[1] - core.q[1] == pytest.approx(0.1 * -54.579 / (core.m_hat[1] * core.kp), rel=1e-4)
    run(go)


def test_default_controller_has_lag_and_overshoot():
    """A velocity step: overshoot and a rise time of some tens of ms (bandwidth 15–40 rad/s)."""
    async def go():
        drv = SimDriver(noise_std=0.0, coulomb=0.0)
        async with drv:
            u = np.zeros((1000, 6))
            u[:, 1] = 0.1
            y, _ = await drive(drv, u)
            return y[:, 1]
    y = run(go)
    assert 1.05 * 0.1 < y.max() < 1.4 * 0.1  # visible overshoot
    assert y[-1] == pytest.approx(0.1, rel=2e-3)
    rise = np.argmax(y >= 0.09) / 500.0
    assert 0.03 < rise < 0.15
    w = np.linspace(1, 200, 400)
    P, _ = truth(1, w, noise_std=0.0)
    bw = w[np.argmax(np.abs(P) < np.sqrt(0.5))]
    assert 15.0 <= bw <= 40.0
    P22, _ = truth(1, 22.0)
    assert -150.0 < np.angle(P22[0], deg=True) < -90.0  # clear phase lag at 22 rad/s


def test_acceleration_limit_and_stop():
    async def go():
        drv = SimDriver(noise_std=0.0, coulomb=0.0, accel_limit=2.0)
        async with drv:
            u = np.zeros((400, 6))
            u[:, 0] = 1.0
            y, _ = await drive(drv, u)
            # ramp at ≤ 2 rad/s²: after 0.25 s the reference is at 0.5 rad/s at most
            assert y[125, 0] < 0.55
            await drv.stop()
            for _ in range(600):
                s = await drv.read()
            assert abs(s.qd[0]) < 1e-3
    run(go)


def test_noise_is_seeded_and_has_the_configured_std():
    async def go(seed):
        drv = SimDriver(noise_std=0.01, seed=seed, coulomb=0.0)
        async with drv:
            y, _ = await drive(drv, np.zeros((3000, 6)))
            return y
    a, b, c = run(lambda: go(1)), run(lambda: go(1)), run(lambda: go(2))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a[1:, 3].std() == pytest.approx(0.01, rel=0.1)


def test_encoder_quantisation_steps_the_measured_velocity():
    async def go():
        drv = SimDriver(noise_std=0.0, coulomb=0.0, encoder_bits=8)
        async with drv:
            u = np.zeros((200, 6))
            u[:, 2] = 0.01
            y, _ = await drive(drv, u)
            return y[:, 2], drv.core.resolution[2] / drv.info.period
    y, quantum = run(go)
    ratio = y / quantum
    np.testing.assert_allclose(ratio, np.round(ratio), atol=1e-6)


def test_realtime_paces_to_the_wall_clock():
    async def go():
        drv = SimDriver(realtime=True, rate=500)
        async with drv:
            assert not drv.info.has("virtual_time")
            t0 = time.perf_counter()
            for _ in range(51):
                await drv.read()
            return time.perf_counter() - t0
    assert run(go) >= 0.095


# -- truth ---------------------------------------------------------------------------
@pytest.mark.parametrize("rate", [500.0, 125.0])
@pytest.mark.parametrize("joint", [1, 2])
def test_truth_matches_an_open_loop_sine_test(joint, rate):
    """Independent check: a small sine on the command, steady state fitted by least squares."""
    omega = 22.0
    measured = sine_response(joint, omega, rate=rate)
    P, _ = truth(joint, omega, rate=rate, coulomb=0.0)
    assert abs(measured - P[0]) / abs(P[0]) < 5e-3


@pytest.mark.parametrize("joint", [0, 1, 4])  # the elbow's plant changes with its own angle (2.5 %/0.1 rad)
def test_truth_is_the_plant_a_travelling_test_sees(joint):
    """With friction on, a joint travelling one way (its own friction a constant torque)
    while the others are held (their static friction stiff) answers a sine as the truth
    says — and not as the frictionless model does, for the coupled shoulder and elbow."""
    omega = 22.0
    measured = sine_response(joint, omega, amp=0.01, periods=10, offset=0.05, coulomb=1.0)
    P, _ = truth(joint, omega)
    P0, _ = truth(joint, omega, coulomb=0.0)
    assert abs(measured - P[0]) / abs(P[0]) < 0.02
    if joint == 1:
        assert abs(measured - P0[0]) / abs(P0[0]) > 0.08


def test_truth_slope_matches_sine_tests_at_neighbouring_frequencies():
    dw = 0.5
    slope = (sine_response(1, 22.0 + dw) - sine_response(1, 22.0 - dw)) / (2 * dw)
    _, dP = truth(1, 22.0, coulomb=0.0)
    assert abs(slope - dP[0]) / abs(dP[0]) < 0.03


def test_truth_derivative_is_the_derivative_of_the_truth():
    w = np.array([5.0, 22.0, 60.0])
    h = 1e-4
    P, dP = truth(2, w)
    Pp, _ = truth(2, w + h)
    Pm, _ = truth(2, w - h)
    np.testing.assert_allclose(dP, (Pp - Pm) / (2 * h), rtol=1e-5)


def test_truth_depends_on_pose_latency_and_payload():
    base, _ = truth(1, 22.0)
    folded, _ = truth(1, 22.0, pose="paper2")
    heavy, _ = truth(1, 22.0, payload=10.0)
    late, _ = truth(1, 22.0, latency=2)
    assert abs(folded[0] - base[0]) > 0.01
    assert abs(heavy[0] - base[0]) > 0.05  # the payload's inertia couples joints 2 and 3
    # one extra cycle of latency at 500 Hz: the phase drops by ωTs = 22·0.002 rad
    dphi = np.angle(late[0] / base[0])
    assert dphi == pytest.approx(-22.0 * 0.002, abs=1e-9)
    assert abs(late[0]) == pytest.approx(abs(base[0]), rel=1e-9)


def test_linear_model_is_stable_and_dc_gain_is_one():
    async def go():
        drv = SimDriver()
        async with drv:
            await drv.read()
            lin = drv.linear_model()
            P0, _ = await drv.true_response(1, [1e-6])
            return lin, P0[0]
    lin, p0 = run(go)
    assert np.abs(np.linalg.eigvals(lin.A)).max() <= 1.0 + 1e-9
    # the servo integrates the position error: a constant speed command is met exactly
    assert p0 == pytest.approx(1.0, abs=1e-4)
