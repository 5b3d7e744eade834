"""The announcement is an upper bound (issue 18, item 4): the peak velocity and commanded
acceleration announced before motion hold for every phase — returns and the PID's commands
included — as read from the driver's own joint states and commands, over a grid of options
and, by hypothesis, over random specs and PIDs; a run that would pass them aborts."""

import math

import anyio
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from urtune import ExperimentAborted, TuneSpec, tune
from urtune.errors import IdentificationError
from urtune.engine.experiment import validate
from urtune.engine.session import VELOCITY_RESOLUTION
from urtune.envelope import PID_RANGE, SERVO_OVERSHOOT, exceeds, motion_envelope
from urtune_sim import SimDriver


def test_the_default_envelope_by_hand():
    """v0 0.04, A 0.1, C 0.5, step 0.05: the sine and survey send ≤ v0 + 2·C·A = 0.14, the
    PID ≤ v0 + 3·step = 0.19, the return ≤ v0 + step = 0.09; measured ≤ 1.3·0.19."""
    env = motion_envelope(period=0.002, v0=0.04, amplitude=0.1, omega_max=80.0, test_gain=0.5, step=0.05,
                          velocity_limit=0.5, acceleration_limit=20.0, ramp=0.2)
    assert env.phases["sine"].command_velocity == pytest.approx(0.14)
    assert env.phases["survey"].command_velocity == pytest.approx(0.14)
    assert env.pid_range == pytest.approx(PID_RANGE * 0.05)
    assert env.return_speed == pytest.approx(0.09)
    assert env.command_velocity == pytest.approx(0.19) and env.fastest == "pid_step"
    assert env.peak_velocity == pytest.approx((1 + SERVO_OVERSHOOT) * 0.19)
    assert env.phases["travel"].command_acceleration == pytest.approx(math.pi * 0.04 / 0.4)
    assert env.peak_acceleration == 20.0 and env.planned_acceleration == 20.0  # a velocity step jumps: the limit
    at_limit = motion_envelope(period=0.002, v0=0.04, amplitude=0.1, omega_max=80.0, test_gain=0.5, step=0.2,
                               velocity_limit=0.5, acceleration_limit=20.0, ramp=0.2)
    assert at_limit.pid_range == pytest.approx(0.46) and at_limit.peak_velocity == 0.5  # never past the limit


def test_floats_meet_with_a_tolerance():
    assert not exceeds(0.30000000000000004, 0.3) and exceeds(0.3001, 0.3)
    TuneSpec(step=0.2, limits={"max_excursion": 0.3}).check_against(_info())  # 0.1 + 0.2 is not > 0.3


def _info():
    from urtune.spec import _plain_info

    return _plain_info(0.002, 1)


class Watched(SimDriver):
    """The sim, keeping every joint state and command (the truth the announcement is held to)."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.qd: list[tuple[float, ...]] = []
        self.u: list[tuple[float, ...]] = []

    async def read(self):
        s = await super().read()
        self.qd.append(s.qd)
        return s

    async def write(self, command):
        self.u.append(command.qd)
        await super().write(command)


def _held(d: Watched, env, noise: float, j: int, aborted: bool) -> dict[str, float]:
    qd = np.abs(np.asarray(d.qd))
    u = np.asarray(d.u)
    ts = d.info.period
    if aborted:  # the state that tripped the monitor is the one past the bound
        qd = qd[:-1]
    return {"peak": float(qd.max()), "bound": env.peak_velocity + 6 * noise + VELOCITY_RESOLUTION,
            "command": float(np.abs(u[:, j]).max()), "command_rate": float(np.abs(np.diff(u[:, j])).max() / ts)}


GRID = [
    ("default tune", {}, {}),
    ("--offset 0.08 --max-excursion 0.3", {"offset": 0.08, "limits": {"max_excursion": 0.3}}, {}),
    ("-o payload=10 -o payload_com=0.2", {}, {"payload": 10.0, "payload_com": 0.2}),
]


@pytest.mark.parametrize("name,spec,options", GRID, ids=[g[0] for g in GRID])
def test_no_recorded_velocity_or_command_exceeds_the_announced_peak(name, spec, options):
    """The issue's cases (announced 0.14, measured 0.26 / 0.26 / 0.21 before): every joint,
    every cycle, the returns included."""
    s = TuneSpec(**spec)

    async def main():
        async with Watched(**options) as d:
            res = await tune(d, s)
            return d, res

    d, res = anyio.run(main)
    env = s.envelope(d.info)
    got = _held(d, env, res.baseline.noise_std, s.joint_index, aborted=False)
    assert got["peak"] <= got["bound"], (name, got)
    assert got["command"] <= env.command_velocity + 1e-12
    assert got["command_rate"] <= env.peak_acceleration * (1 + 1e-9)
    assert got["peak"] > 0.5 * env.command_velocity  # a bound, not a wild guess: the run gets near it


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kp=st.floats(0.3, 60.0), ti=st.floats(0.01, 1.0), td=st.floats(0.0, 0.05), b=st.floats(0.0, 1.0),
       step=st.floats(0.01, 0.1), offset=st.sampled_from([0.0, 0.02, 0.04]), joint=st.sampled_from([2, 3]))
def test_property_random_pids_and_specs_never_pass_the_announced_peak(kp, ti, td, b, step, offset, joint):
    """validate with any PID and spec: every recorded joint velocity is within the announced
    peak (or the run was aborted at the first state past it), every command within the
    command envelope and its acceleration."""
    s = TuneSpec(step=step, offset=offset, joint=joint, limits={"max_excursion": 0.3})

    async def main():
        async with Watched() as d:
            try:
                res = await validate(d, s, {"kp": kp, "ti": ti, "td": td, "b": b, "c": 0.0})
                return d, res["baseline"]["noise_std"], None, res
            except (ExperimentAborted, IdentificationError) as exc:  # (a survey at rest may find too few tones)
                return d, None, exc, None

    d, noise, exc, res = anyio.run(main)
    env = s.envelope(d.info, validate_only=True, survey=True)
    past = isinstance(exc, ExperimentAborted) and "beyond the announced peak" in exc.reason
    got = _held(d, env, noise if noise is not None else 0.002, s.joint_index, aborted=past)
    assert got["peak"] <= got["bound"], got
    assert got["command"] <= env.command_velocity + 1e-12
    assert got["command_rate"] <= env.peak_acceleration * (1 + 1e-9)
    if res is not None:
        assert res["envelope"]["measured_velocity"] <= got["bound"]
