"""Test support for the MCAP/replay/analyze tests: a small virtual-time plant driver and a
closed-loop sine session run through the real Tap/TappedDriver path.

The plant is an independent truth: a ZOH-discretised first-order lag with a delay of a
whole number of samples, G(s) = K e^{-sL} / (tau s + 1), from velocity command to
measured velocity, built here with scipy (not with any urtune code).
"""

from __future__ import annotations

import json
import math
from typing import Any, ClassVar

import anyio
import numpy as np
from scipy import signal

from urtune.engine.driver import Driver, DriverConfig
from urtune.messages import (
    DriverInfo,
    ExperimentEvent,
    JointCommand,
    JointLimits,
    JointState,
    Reference,
)
from urtune.engine.taps import TapSet, TappedDriver


class LoopConfig(DriverConfig):
    gain: float = 2.0
    tau: float = 0.05
    delay_steps: int = 4
    period: float = 0.002
    noise_std: float = 0.0
    seed: int = 1
    realtime: bool = False


class LoopDriver(Driver):
    """Six joints, each a discrete first-order-plus-delay velocity loop; virtual time."""

    name: ClassVar[str] = "loop"
    Config: ClassVar[type[DriverConfig]] = LoopConfig

    async def connect(self) -> None:
        c: LoopConfig = self.config  # type: ignore[assignment]
        num, den, _ = signal.cont2discrete(([c.gain], [c.tau, 1.0]), c.period, method="zoh")
        self.b = np.asarray(num).ravel()
        self.a = np.asarray(den).ravel()
        n = 6
        self._info = DriverInfo(
            name="loop", joint_names=("base", "shoulder", "elbow", "wrist1", "wrist2", "wrist3"),
            period=c.period,
            limits=JointLimits((3.0,) * n, (40.0,) * n, (300.0,) * n, (-6.3,) * n, (6.3,) * n),
            capabilities=("virtual_time",), model="fopdt", extra={"gain": c.gain, "tau": c.tau},
        )
        self.k = 0
        self.q = np.zeros(n)
        self.y = np.zeros(n)  # measured velocity (noise-free)
        self.u_hist = [np.zeros(n) for _ in range(c.delay_steps + 2)]
        self.cmd = np.zeros(n)
        self.rng = np.random.default_rng(c.seed)
        self._t0: float | None = None

    def frequency_response(self, omega: float) -> complex:
        """Exact discrete response P(e^{jωTs}) of the plant including its delay."""
        c: LoopConfig = self.config  # type: ignore[assignment]
        z = np.exp(1j * omega * c.period)
        return complex(np.polyval(self.b, z) / np.polyval(self.a, z) * z ** (-c.delay_steps))

    async def read(self) -> JointState:
        c: LoopConfig = self.config  # type: ignore[assignment]
        if self.k > 0:
            self.u_hist.insert(0, self.cmd.copy())
            self.u_hist.pop()
            # y[k] = -a1 y[k-1] + b1 u[k-1-d]  (b0 == 0 for a ZOH first order)
            u_d = self.u_hist[c.delay_steps]
            self.y = -self.a[1] * self.y + self.b[1] * u_d
            self.q = self.q + c.period * self.y
        if c.realtime:
            now = anyio.current_time()
            if self._t0 is None:
                self._t0 = now
            await anyio.sleep(max(0.0, self._t0 + self.k * c.period - now))
        t = self.k * c.period
        self.k += 1
        noise = self.rng.normal(0.0, c.noise_std, 6) if c.noise_std else np.zeros(6)
        return JointState(t, tuple(self.q.tolist()), tuple((self.y + noise).tolist()), (0.0,) * 6)

    async def write(self, command: JointCommand) -> None:
        self.cmd = np.asarray(command.qd, dtype=float)

    async def stop(self) -> None:
        self.cmd = np.zeros(6)


SPEC = {"joint": 2, "omega": 22.0, "amplitude": 0.1, "periods": 10, "test_gain": 2.0}


async def sine_session(driver: Driver, spec: dict[str, Any] = SPEC, *, pre: int = 50,
                       post: int = 100, events: TapSet | None = None) -> dict[str, Any]:
    """A closed-loop velocity sine test like the engine's: P control u = C (w - y) on one
    joint, zero on the others; reports references, events and a result to `events`."""
    j = int(spec["joint"]) - 1
    omega, amp, gain = float(spec["omega"]), float(spec["amplitude"]), float(spec["test_gain"])
    tap = events or TapSet()
    async with driver:
        ts = driver.info.period
        n_sine = int(round(spec["periods"] * 2 * math.pi / omega / ts))
        tap.event(ExperimentEvent(0.0, "info", "spec", "spec", {"spec": dict(spec)}))
        t_rec, w_rec, e_rec = [], [], []
        for k in range(pre + n_sine + post):
            st = await driver.read()
            phase = "pre" if k < pre else ("sine" if k < pre + n_sine else "post")
            if k in (0, pre, pre + n_sine):
                tap.event(ExperimentEvent(st.t, "phase", phase))
            w = amp * math.sin(omega * (k - pre) * ts) if phase == "sine" else 0.0
            e = w - st.qd[j]
            tap.reference(Reference(st.t, j, w, phase))
            u = [0.0] * driver.info.n_joints
            u[j] = gain * e
            await driver.write(JointCommand(st.t, tuple(u)))
            if phase == "sine":
                t_rec.append(st.t)
                w_rec.append(w)
                e_rec.append(e)
        result = {"joint": j, "omega": omega, "n": len(e_rec),
                  "sum_e": math.fsum(e_rec), "e_last": e_rec[-1],
                  "sum_e2": sum(x * x for x in e_rec)}
        tap.result(result)
        return result


def record(path: Any, driver: Driver, spec: dict[str, Any] = SPEC, **kw: Any) -> dict[str, Any]:
    """Run `sine_session` with an McapRecorder tap, the way the CLI wires it."""
    from urtune_mcap import McapRecorder

    taps = TapSet([McapRecorder(path)])
    tapped = TappedDriver(driver, taps, {"command": "tune", "driver": driver.name})
    result = anyio.run(lambda: sine_session(tapped, spec, events=taps, **kw))
    assert not taps.errors, taps.errors
    return result


def canonical(doc: Any) -> str:
    return json.dumps(doc, sort_keys=True, separators=(",", ":"))


# -- rosbag2 sine tests (what a ROS 2 UR setup would record) ------------------------------

ROS_NAMES_SORTED = ("elbow_joint", "shoulder_lift_joint", "shoulder_pan_joint",
                    "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
ROS_CONTROLLER_ORDER = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
                        "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
JOINT_STATE_DEF = """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
MULTIARRAY_DEF = """std_msgs/MultiArrayLayout layout
float64[] data
================================================================================
MSG: std_msgs/MultiArrayLayout
MultiArrayDimension[] dim
uint32 data_offset
================================================================================
MSG: std_msgs/MultiArrayDimension
string label
uint32 size
uint32 stride
"""


def write_rosbag(path: Any, y: np.ndarray, u: np.ndarray, *, joint: str = "shoulder_lift_joint",
                 period: float = 0.002, t0_ns: int = 1_700_000_000_000_000_000, jitter_ns: int = 200_000,
                 seed: int = 3, command_topic: str = "/forward_velocity_controller/commands") -> None:
    """A rosbag2 MCAP: /joint_states (JointState, sorted names) at k·Ts and, a little
    later each cycle, the velocity command (Float64MultiArray, controller order)."""
    from mcap_ros2.writer import Writer

    rng = np.random.default_rng(seed)
    js = ROS_NAMES_SORTED.index(joint)
    jc = ROS_CONTROLLER_ORDER.index(joint)
    with open(path, "wb") as fh:
        w = Writer(fh)
        s_js = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE_DEF)
        s_cmd = w.register_msgdef("std_msgs/msg/Float64MultiArray", MULTIARRAY_DEF)
        s_str = w.register_msgdef("std_msgs/msg/String", "string data")
        q = 0.0
        for k in range(len(y)):
            stamp = t0_ns + int(round(k * period * 1e9))
            vel = [0.0] * 6
            vel[js] = float(y[k])
            q += period * float(y[k])
            pos = [0.0] * 6
            pos[js] = q
            w.write_message("/joint_states", s_js, {
                "header": {"stamp": {"sec": stamp // 1_000_000_000, "nanosec": stamp % 1_000_000_000},
                           "frame_id": ""},
                "name": list(ROS_NAMES_SORTED), "position": pos, "velocity": vel, "effort": [0.0] * 6,
            }, log_time=stamp + 50_000, publish_time=stamp)
            data = [0.0] * 6
            data[jc] = float(u[k])
            t_cmd = stamp + 300_000 + int(rng.integers(0, jitter_ns + 1))
            w.write_message(command_topic, s_cmd, {"layout": {"dim": [], "data_offset": 0}, "data": data},
                            log_time=t_cmd, publish_time=t_cmd)
            if k % 250 == 0:
                w.write_message("/rosout_text", s_str, {"data": f"cycle {k}"}, log_time=stamp, publish_time=stamp)
        w.finish()
