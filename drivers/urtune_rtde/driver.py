"""`RtdeDriver`: a real UR arm over RTDE (state in, joint velocities out) and the secondary
interface (robot state, and urtune's control program sent to the controller).

Connecting moves nothing: it negotiates RTDE, sets up the recipes, starts synchronisation
and reads the secondary interface (that is all `status` needs). The first `write()` arms
the driver: it checks that the robot is RUNNING with safety NORMAL, sends the control
program and waits until the program reports through its output registers that it is
active and follows the heartbeat; from the moment the program is sent, `stop()` stops it
(even if arming then fails: timed out, or a mode change while arming). While armed, `read()` reports a protective stop, a
safety event, a mode change, a program that stopped or stopped following the heartbeat as
a `JointState` with `fault` set (the engine aborts and stops); a lost connection or a
controller that goes silent raises `DriverError`.
"""

from __future__ import annotations

import gc
import math
import os
import time
from collections import deque
from typing import Any, ClassVar

import anyio
from pydantic import Field, ValidationInfo, field_validator

from urtune.engine.driver import Driver, DriverConfig
from urtune.errors import DriverError, SafetyError
from urtune.inputs import check_host
from urtune.messages import ROBOT_MODES, SAFETY_MODES, UR_JOINT_NAMES, DriverInfo, JointCommand, JointLimits, JointState

from . import script as S
from .client import RtdeClient
from .priority import normal_thread, raise_priority, realtime_thread, scheduling
from .secondary import SecondaryClient
from .variables import controller_rate

__all__ = ["RtdeDriver", "RtdeConfig", "RUNTIME_STATES", "robot_mode_name", "safety_mode_name", "quiet_blas",
           "quiet_gc", "raise_priority"]

RUNTIME_STATES = ("stopping", "stopped", "playing", "pausing", "paused", "resuming")
_RUNNING, _NORMAL, _REDUCED, _PLAYING = 7, 1, 2, 2
UR10_VELOCITY = (2.0944, 2.0944, 3.1416, 3.1416, 3.1416, 3.1416)  # 120, 120, 180 ×4 °/s
UR10_TORQUE = (330.0, 330.0, 150.0, 54.0, 54.0, 54.0)


def quiet_blas() -> None:
    """One BLAS thread in the real-time process: OpenBLAS's default pool spins on every core
    for a few ms after each call and competes with the 500 Hz loop (and costs ~30 % CPU)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # declared dependency; without it only the loop's margin suffers
        return
    threadpool_limits(limits=1, user_api="blas")


def quiet_gc() -> None:
    """Collect once now, then leave every object alive (the modules, numpy, the engine) out of
    the collector's later passes (`gc.freeze`): a full collection of them took ~25 ms — a
    dozen missed cycles at 500 Hz, at a moment nobody chooses — and the real-time Python
    clients that keep a loop on time do the same (the young generations, collected in µs,
    stay on). Nothing moves yet, so this first collection costs nothing but its time."""
    gc.collect()
    gc.freeze()


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def non_finite(v: list[Any]) -> str | None:
    """The first value of a data package the driver uses that is not a finite number (a
    broken encoder, a controller fault, a forged package), named; None when all are."""
    if not _finite(v[0]):
        return f"timestamp = {v[0]!r}"
    for name, i in (("actual_q", 1), ("actual_qd", 2)):
        for j, x in enumerate(v[i]):
            if not _finite(x):
                return f"{name}[{j}] = {x!r}"
    for name, i in (("speed_scaling", _SCALING), ("target_speed_fraction", _SLIDER)):
        if not _finite(v[i]):
            return f"{name} = {v[i]!r}"
    return None


def robot_mode_name(v: int) -> str:
    return ROBOT_MODES[v] if 0 <= v < len(ROBOT_MODES) else ("no_controller" if v == -1 else f"mode_{v}")


def safety_mode_name(v: int) -> str:
    return SAFETY_MODES[v - 1] if 1 <= v <= len(SAFETY_MODES) else f"safety_{v}"


class RtdeConfig(DriverConfig):
    """Connection and safety settings of the RTDE driver."""

    host: str = Field(..., min_length=1, description="controller address (the robot's IP)")
    rtde_port: int = Field(30004, ge=1, le=65535, description="RTDE port")
    secondary_port: int = Field(30002, ge=1, le=65535, description="secondary interface port")
    register_base: int = Field(24, ge=0, le=42, description="first RTDE register used (doubles register..+5, ints register..+1)")
    watchdog: float = Field(0.5, ge=0.008, le=5.0, description="robot side: stop the arm when the heartbeat stops for this long, s")
    package_timeout: float = Field(0.1, ge=0.004, le=5.0, description="driver side: no data package for this long is an error, s")
    resync_after: float = Field(0.25, ge=0.004, le=5.0, description="a command written this long after its state arrived (the client "
                                                                    "paused), s, makes the next read skip to the newest package (at most half the watchdog)")
    connect_timeout: float = Field(3.0, gt=0.0, le=60.0, description="time allowed to connect and set up, s")
    arm_timeout: float = Field(3.0, gt=0.0, le=60.0, description="time allowed for the control program to report active, s")
    acceleration: float = Field(40.0, gt=0.0, le=100.0, description="speedj acceleration, rad/s²")
    deceleration: float = Field(10.0, gt=0.0, le=100.0, description="stopj deceleration, rad/s²")
    max_velocity: list[float] = Field(list(UR10_VELOCITY), description="per-joint velocity limit, rad/s (6 values)")
    max_effort: list[float] = Field(list(UR10_TORQUE), description="per-joint torque limit, N·m (6 values)")
    model: str = Field("ur10", description="arm model reported in the driver info")
    nice: int = Field(-10, ge=-20, le=19, description="niceness of the real-time loop while connected "
                                                      "(a higher priority is taken only where the OS permits it)")
    realtime_priority: int = Field(10, ge=0, le=99, description="SCHED_FIFO priority of the real-time loop's thread while "
                                   "connected, where the OS permits (0: off); threads and processes it starts run at normal priority")

    @field_validator("host")
    @classmethod
    def _host(cls, v: str) -> str:
        return check_host(v)

    @field_validator("max_velocity", "max_effort")
    @classmethod
    def _six_positive(cls, v: list[float], info: ValidationInfo) -> list[float]:
        hi = 10.0 if info.field_name == "max_velocity" else 5000.0  # rad/s; N·m: beyond any UR joint
        if len(v) != 6 or not all(math.isfinite(x) and 0 < x <= hi for x in v):
            raise ValueError(f"expected 6 numbers, each 0 < value ≤ {hi:g}")
        return v


OUTPUTS = ("timestamp", "actual_q", "actual_qd", "actual_current", "target_qd", "robot_mode",
           "safety_mode", "runtime_state", "joint_mode", "speed_scaling", "target_speed_fraction")
# indexes into a package: speed scaling, speed slider, the program's state and echo registers
_SCALING, _SLIDER, _STATE, _ECHO, _MODE_IN = 9, 10, 11, 12, 13


class RtdeDriver(Driver):
    """A Universal Robots arm over RTDE + the secondary interface (moves real hardware)."""

    name: ClassVar[str] = "rtde"
    Config: ClassVar[type[DriverConfig]] = RtdeConfig
    real_robot: ClassVar[bool] = True

    def __init__(self, config: Any = None, **options: Any) -> None:
        super().__init__(config, **options)
        self.cfg: RtdeConfig = self.config  # type: ignore[assignment]
        self.rtde: RtdeClient | None = None
        self.secondary: SecondaryClient | None = None
        self._armed = False
        self._program_sent = False  # a control program may be running (sent, not known ended)
        self._hb = 1
        self._t0: float | None = None
        self._last: list[Any] | None = None
        self._t_arrival = 0.0
        self._period = 0.002
        self._in = None
        self._torque = False
        self.latencies: deque[float] = deque(maxlen=200_000)
        self.missed = 0
        self.missed_in_resync = 0
        self.missed_while_arming = 0
        self.resyncs = 0
        self._resync_next = False
        self.max_write_gap = 0.0  # longest pause between two commands while armed, s
        self._t_write = 0.0
        self.packages = 0
        self.faults: list[str] = []
        self._scaling = self._slider = 1.0
        self._good_q: tuple[float, ...] = ()
        self._good_qd: tuple[float, ...] = ()
        self._nice_before: int | None = None
        self._nice = 0
        self._fifo = False
        self._exc_seen = 0
        self._script = ""

    # -- connection ------------------------------------------------------------------
    async def connect(self) -> None:
        quiet_blas()
        quiet_gc()
        self._nice_before, self._nice = raise_priority(self.cfg.nice)
        self._fifo = realtime_thread(self.cfg.realtime_priority, inherit=False)
        c = self.cfg
        self.rtde = RtdeClient(c.host, c.rtde_port, timeout=c.connect_timeout)
        self.secondary = SecondaryClient(c.host, c.secondary_port, timeout=c.connect_timeout)
        try:
            await self._connect()
        except BaseException:
            with anyio.CancelScope(shield=True):
                await self.close()
            raise

    async def _connect(self) -> None:
        c = self.cfg
        rtde, sec = self.rtde, self.secondary
        assert rtde is not None and sec is not None
        await rtde.connect()
        version = await rtde.negotiate()
        rate = controller_rate(version)
        self._period = 1.0 / rate
        r = c.register_base
        self._torque = version[0] >= 5 and version[:2] >= (5, 23)
        # the program's state and echo registers, and the mode register as the controller holds it
        outputs = list(OUTPUTS) + [f"output_int_register_{r}", f"output_int_register_{r + 1}",
                                   f"input_int_register_{r + 1}"]
        if self._torque:
            outputs.append("actual_current_as_torque")
        await rtde.setup_outputs(outputs, rate)
        self._in = await rtde.setup_inputs(
            [f"input_double_register_{r + i}" for i in range(6)]
            + [f"input_int_register_{r}", f"input_int_register_{r + 1}"])
        await rtde.start()
        # registers: zero velocity, mode STOP, until the program is armed
        await rtde.send_inputs(self._in, [0.0] * 6 + [self._hb, S.MODE_STOP])
        await sec.connect()
        sec.start()
        await sec.wait_for(lambda st: st.version is not None and st.mode is not None, c.connect_timeout,
                           "version message and robot state")
        rtde.deadline = c.connect_timeout  # the first package: the controller may take a moment
        try:
            self._last = await rtde.receive()
        except TimeoutError:
            raise DriverError(f"RTDE: no data package within {c.connect_timeout:g} s of starting synchronisation") from None
        rtde.deadline = c.package_timeout
        if not _finite(self._last[0]):
            raise DriverError(f"RTDE: the controller sent a non-finite timestamp ({self._last[0]!r}); nothing was moved")
        self._t_arrival = time.perf_counter()
        self._t0 = self._last[0]
        v = ".".join(str(x) for x in version)
        self._info = DriverInfo(
            name=self.name, joint_names=UR_JOINT_NAMES, period=self._period,
            limits=JointLimits(tuple(c.max_velocity), (c.acceleration,) * 6, tuple(c.max_effort),
                               (-2 * math.pi,) * 6, (2 * math.pi,) * 6),
            capabilities=("real_robot",), model=c.model,
            extra=self._extra(v),
        )

    def _extra(self, version: str) -> dict[str, Any]:
        assert self._last is not None and self.secondary is not None
        st = self.secondary.state
        last = self._last
        return {
            "host": self.cfg.host,
            "controller_version": version,
            "controller_rate_hz": 1.0 / self._period,
            "robot_mode": robot_mode_name(last[5]),
            "safety_mode": safety_mode_name(last[6]),
            "runtime_state": RUNTIME_STATES[last[7]] if 0 <= last[7] < 6 else str(last[7]),
            "speed_scaling": last[_SCALING] if _finite(last[_SCALING]) else None,  # a NaN is no JSON number
            "speed_slider": last[_SLIDER] if _finite(last[_SLIDER]) else None,
            "secondary_version": st.version.text if st.version else None,
            "power_on": st.mode.power_on if st.mode else None,
            "effort": "joint torque, N·m" if self._torque else "not reported (controller < 5.23)",
            "process_niceness": self._nice,
            "loop_scheduling": scheduling(),
        }

    async def close(self) -> None:
        if self._fifo:
            normal_thread()
            self._fifo = False
        if self._nice_before is not None:
            try:
                os.setpriority(os.PRIO_PROCESS, 0, self._nice_before)
            except OSError:
                pass
            self._nice_before = None
        self._armed = False
        self._program_sent = False
        with anyio.CancelScope(shield=True):
            for x in (self.rtde, self.secondary):
                if x is not None:
                    await x.aclose()

    # -- the cycle -------------------------------------------------------------------
    async def _receive(self, newest: bool = False) -> list[Any]:
        rtde = self.rtde
        if rtde is None or rtde.sock is None:
            raise DriverError("RTDE: not connected")
        try:
            vals = await rtde.receive(newest=newest)  # waits at most the package timeout (rtde.deadline)
        except TimeoutError:
            # a package (or the end of the connection) just after the deadline: a moment's grace
            # before calling the controller silent
            vals = rtde.receive_waiting(newest=newest, wait=min(self.cfg.package_timeout, 0.02))
            if vals is None:
                raise DriverError(f"RTDE: no data package from the controller for "
                                  f"{rtde.deadline * 1000:.0f} ms (connection stalled or lost)") from None
        if not _finite(vals[0]):  # the clock every record is timed by: nothing sensible follows
            raise DriverError(f"RTDE: the controller sent a non-finite timestamp ({vals[0]!r})")
        self._t_arrival = time.perf_counter()
        prev = self._last
        if prev is not None:
            self.missed += max(int(round((vals[0] - prev[0]) / self._period)) - 1, 0)
        self.packages += 1
        self._last = vals
        return vals

    def _state(self, v: list[Any]) -> JointState:
        fault = None
        bad = non_finite(v)
        q, qd, effort = tuple(v[1]), tuple(v[2]), tuple(v[-1]) if self._torque else ()
        if bad is not None:
            # a fault whatever the state (the engine refuses to start, or aborts and stops); the
            # record keeps finite numbers (the last good ones), the fault names the bad value
            fault = f"non-finite value from the controller ({bad}): refusing to move"
            q, qd, effort = (self._sanitised(x, good) for x, good in ((q, self._good_q), (qd, self._good_qd), (effort, ())))
        else:
            self._good_q, self._good_qd = q, qd
            if any(not _finite(x) for x in effort):
                effort = self._sanitised(effort, ())
        if fault is None and self._armed:
            fault = self._fault(v)
        if fault is not None and self._armed:
            self.faults.append(fault)
        assert self._t0 is not None
        # the program echoes the heartbeat of the command it ran this cycle: how many of our
        # commands it ran behind (0 on time; more when ours came after its cycle)
        lag = max(self._hb - int(v[_ECHO]), 0) if self._armed else 0
        return JointState(v[0] - self._t0, q, qd, effort, robot_mode_name(v[5]), safety_mode_name(v[6]), fault, lag)

    @staticmethod
    def _sanitised(values: tuple[Any, ...], good: tuple[float, ...]) -> tuple[float, ...]:
        """`values` with each non-finite entry replaced by the last good one (0 without one)."""
        return tuple(float(x) if _finite(x) else (good[i] if i < len(good) else 0.0) for i, x in enumerate(values))

    def _fault(self, v: list[Any]) -> str | None:
        if v[6] not in (_NORMAL, _REDUCED):
            return f"safety event: {safety_mode_name(v[6])}"
        if v[5] != _RUNNING:
            return f"robot mode changed to {robot_mode_name(v[5])}"
        state, echo = v[_STATE], v[_ECHO]
        if v[7] != _PLAYING or state != S.STATE_ACTIVE:
            why = {S.STATE_WATCHDOG: "its heartbeat watchdog fired", S.STATE_STOPPED: "stop requested"}.get(state, "")
            return (f"control program stopped (runtime state {RUNTIME_STATES[v[7]] if 0 <= v[7] < 6 else v[7]}"
                    + (f", {why}" if why else "") + ")")
        if self._hb - echo > self._wd_cycles():
            return f"control program lost the heartbeat (it saw {echo}, sent {self._hb})"
        if v[_SCALING] != self._scaling or v[_SLIDER] != self._slider:
            return (f"speed scaling changed during the run (speed slider {v[_SLIDER] * 100:g} %, scaling "
                    f"{v[_SCALING] * 100:g} %): the identified gain would be off by that factor")
        sec = self.secondary
        if sec is not None:
            exc = self._new_exception()
            if exc:
                return exc
            if sec.state.error:
                return f"secondary interface lost ({sec.state.error})"
        return None

    def _new_exception(self) -> str | None:
        """A runtime exception the controller reported since arming, naming the script line."""
        sec = self.secondary
        if sec is None or len(sec.state.runtime_exceptions) <= self._exc_seen:
            return None
        e = sec.state.runtime_exceptions[-1]
        lines = self._script.splitlines()
        code = f" ({lines[e.line - 1].strip()!r})" if 0 < e.line <= len(lines) else ""
        return (f"the controller stopped the control program with a runtime exception at script line {e.line}"
                f"{code}, column {e.column}: {e.text}")

    def _wd_cycles(self) -> int:
        return max(2, int(math.ceil(self.cfg.watchdog / self._period)))

    async def read(self) -> JointState:
        if not self._armed or self._resync_next:
            # idle (status, before the first command, after a stop) or the client paused
            # (resync_after): the newest state, not a replay of the backlog
            resync = self._resync_next
            self.resyncs += resync
            self._resync_next = False
            missed = self.missed
            v = await self._receive(newest=True)
            if resync:  # the cycles skipped to catch up are missed: they were never answered
                self.missed_in_resync += self.missed - missed
            else:
                self.missed = missed
            return await self._explained(self._state(v))
        return await self._explained(self._state(await self._receive()))

    async def _explained(self, s: JointState) -> JointState:
        """A program that stopped may have stopped on a runtime exception, which arrives on the
        secondary interface (another socket, maybe a little later): wait briefly for it."""
        if s.fault is None or not s.fault.startswith("control program stopped") or self.secondary is None:
            return s
        try:
            await self.secondary.wait_for(lambda st: len(st.runtime_exceptions) > self._exc_seen, 0.1,
                                          "a runtime exception")
        except DriverError:
            return s
        fault = self._new_exception() or s.fault
        self.faults[-1:] = [fault]
        return JointState(s.t, s.q, s.qd, s.effort, s.robot_mode, s.safety_mode, fault, s.command_lag)

    async def write(self, command: JointCommand) -> None:
        qd = command.qd
        if len(qd) != 6:
            raise DriverError(f"command has {len(qd)} joint velocities, expected 6")
        vmax = self.cfg.max_velocity
        out = []
        for i, x in enumerate(qd):
            if not math.isfinite(x):
                raise DriverError(f"joint {i + 1}: non-finite velocity command {x!r}")
            out.append(min(max(x, -vmax[i]), vmax[i]))
        if not self._armed:
            await self._arm()
        self._hb += 1
        assert self.rtde is not None and self._in is not None
        await self.rtde.send_inputs(self._in, out + [self._hb, S.MODE_RUN])
        now = time.perf_counter()
        lat = now - self._t_arrival
        self.latencies.append(lat)
        if lat > min(self.cfg.resync_after, self.cfg.watchdog / 2):
            # a pause this long (or long enough for the program's watchdog to matter): start
            # again from the newest state rather than answer a backlog
            self._resync_next = True
        if self._t_write:
            self.max_write_gap = max(self.max_write_gap, now - self._t_write)
        self._t_write = now

    # -- arming and stopping -----------------------------------------------------------
    def check_ready(self) -> None:
        """Before anything moves (the CLI: before the confirmation): refuse unless robot mode
        RUNNING, safety mode NORMAL, the speed slider and scaling at 100 % and no program of
        the robot's own running — SafetyError "refusing to move: …" (exit 2), nothing sent."""
        problems = self.readiness_problems()
        if problems:
            raise SafetyError("refusing to move: " + "; ".join(problems) + "; nothing was moved or sent")

    def _check_still_ready(self) -> None:
        """While arming (after the checks passed): a condition lost now is a runtime failure."""
        problems = self.readiness_problems()
        if problems:
            raise DriverError("refusing to move: " + "; ".join(problems))

    def readiness_problems(self) -> list[str]:
        """Each condition for motion not met, in words (from the newest RTDE package and the
        secondary interface's robot state)."""
        v = self._last
        if v is None:
            raise DriverError("not connected")
        problems = []
        bad = non_finite(v)
        if bad is not None:
            problems.append(f"the controller reports a non-finite value ({bad})")
        if v[5] != _RUNNING:
            problems.append(f"robot mode is {robot_mode_name(v[5])} (must be running: power on and release the brakes)")
        if v[6] != _NORMAL:
            problems.append(f"safety mode is {safety_mode_name(v[6])} (must be normal)")
        if not v[_SLIDER] >= 1.0:  # written so that a NaN refuses too
            problems.append(f"the teach pendant's speed slider is at {v[_SLIDER] * 100:g} % (must be 100 %: speedj "
                            "would be scaled and the identified gain with it)")
        elif not v[_SCALING] >= 1.0:
            problems.append(f"speed scaling is {v[_SCALING] * 100:g} % (must be 100 %: the trajectory limiter or a "
                            "reduced mode slows speedj)")
        if not self._program_sent and 2 <= v[7] < len(RUNTIME_STATES):  # playing, pausing, paused, resuming
            problems.append(f"a program of the robot's own is {RUNTIME_STATES[v[7]]} (runtime state): stop it on the "
                            "teach pendant first (urtune's control program would replace it)")
        sec = self.secondary.state if self.secondary else None
        if sec is not None and sec.error:
            problems.append(f"secondary interface: {sec.error}")
        if sec is not None and sec.mode is not None:
            if not sec.mode.power_on:
                problems.append("the arm is not powered on (secondary interface)")
            if sec.mode.protective_stopped or sec.mode.emergency_stopped:
                problems.append("the arm is protective- or emergency-stopped (secondary interface)")
        return problems

    def control_params(self) -> S.ControlParams:
        c = self.cfg
        return S.ControlParams(register=c.register_base, period=self._period, acceleration=c.acceleration,
                               deceleration=c.deceleration, watchdog_cycles=self._wd_cycles(),
                               max_velocity=tuple(c.max_velocity))

    async def _arm(self) -> None:
        """Send the control program and wait until it runs and follows the heartbeat."""
        self._check_still_ready()
        assert self.rtde is not None and self.secondary is not None and self._in is not None
        missed = self.missed  # packages dropped while arming do not count as missed cycles
        script = S.render(self.control_params())
        self._script = script
        self._exc_seen = len(self.secondary.state.runtime_exceptions)
        self._scaling, self._slider = self._last[_SCALING], self._last[_SLIDER]  # type: ignore[index]
        # race-free: zero velocity, a fresh heartbeat and mode RUN are in the registers before
        # the program exists, so its first cycle reads RUN (a STOP there would end it at once)
        self._hb += 1
        hb_sent = self._hb
        await self.rtde.send_inputs(self._in, [0.0] * 6 + [self._hb, S.MODE_RUN])
        deadline = time.monotonic() + self.cfg.arm_timeout
        while True:  # the controller applies inputs asynchronously: wait until it holds RUN
            v = await self._receive(newest=True)
            if v[_MODE_IN] == S.MODE_RUN:
                break
            if time.monotonic() > deadline:
                raise DriverError(f"the controller did not take the RUN mode word within {self.cfg.arm_timeout:g} s "
                                  f"(input_int_register_{self.cfg.register_base + 1} reads {v[_MODE_IN]}); "
                                  "nothing was sent")
        self._program_sent = True  # from here on a program may run: stop() must stop it
        await self.secondary.send_script(script)
        while True:
            v = await self._receive(newest=True)
            if v[_STATE] == S.STATE_ACTIVE and v[7] == _PLAYING and v[_ECHO] >= hb_sent:
                break
            exc = self._new_exception()
            if exc:
                raise DriverError(exc)
            if v[6] != _NORMAL or v[5] != _RUNNING:
                self._check_still_ready()
            self._hb += 1
            await self.rtde.send_inputs(self._in, [0.0] * 6 + [self._hb, S.MODE_RUN])
            if time.monotonic() > deadline:
                msgs = [m.text for m in self.secondary.state.messages[-3:]]
                raise DriverError(
                    f"the control program did not report active within {self.cfg.arm_timeout:g} s "
                    f"(state register {v[_STATE]}, runtime state {v[7]}); controller said: {msgs or 'nothing'}")
        self._armed = True
        self.missed_while_arming += self.missed - missed  # kept in `missed` too: never answered
        self._t_write = 0.0

    async def stop(self) -> None:
        """Command zero velocity and STOP; wait for the program to end (arm at rest).
        Also when arming failed after the program was sent (it may run unconfirmed).
        If RTDE is gone, send a stopj program on the secondary interface instead."""
        if not (self._armed or self._program_sent):
            return
        confirmed = self._armed
        self._armed = False
        rtde, sec = self.rtde, self.secondary
        errors = []
        if rtde is not None and rtde.sock is not None and self._in is not None:
            try:
                await rtde.send_inputs(self._in, [0.0] * 6 + [self._hb, S.MODE_STOP])
                with anyio.fail_after(self._stop_wait()):
                    while True:
                        v = await self._receive()
                        # an unconfirmed program has ended only when the controller stops playing
                        if v[7] != _PLAYING or (confirmed and v[_STATE] != S.STATE_ACTIVE):
                            self._program_sent = False
                            return
            except Exception as exc:  # whatever failed (a lost socket, a garbled package): stopj next
                errors.append(f"RTDE: {exc or 'timed out waiting for the program to stop'}")
        if sec is not None and errors and not sec.state.error:
            # RTDE failed: if the controller went away, the secondary reader sees its end
            # within a moment; a script "sent" into a dead socket is not a delivered stop
            try:
                await sec.wait_for(lambda st: st.error is not None, 0.05, "the connection state")
            except DriverError:
                pass
        if sec is not None and not sec.state.error:
            try:
                await sec.send_script(S.render_stop(self.cfg.register_base, self.cfg.deceleration))
                self._program_sent = False
                return
            except Exception as exc:
                errors.append(str(exc))
        elif sec is not None:
            errors.append(f"secondary interface: {sec.state.error}")
        self._program_sent = False  # said once: a second stop() (the context manager's) has nothing to add
        raise DriverError("connection to the controller lost, the stop command could not be delivered ("
                          + "; ".join(errors) + "); the controller's own watchdog stops the arm "
                          f"{self.cfg.watchdog:g} s after the last heartbeat")

    def _stop_wait(self) -> float:
        """How long the program may take to bring the arm to rest, s: from the last measured
        speed, or the velocity limit when that is not a finite number."""
        speeds = self._last[2] if self._last else ()
        vmax = max((abs(x) for x in speeds if _finite(x)), default=0.0)
        if not all(_finite(x) for x in speeds):
            vmax = max(vmax, *self.cfg.max_velocity)
        return vmax / self.cfg.deceleration + 1.0

    # -- statistics ------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Latency (package arrival → command written), missed cycles (including those skipped
        after a client pause and while arming), packages, the controller's messages."""
        import numpy as np

        lat = np.asarray(self.latencies) * 1e3
        out: dict[str, Any] = {"packages": self.packages, "missed_cycles": self.missed,
                               "missed_in_resync": self.missed_in_resync,
                               "missed_while_arming": self.missed_while_arming,
                               "late_cycles": self.rtde.late if self.rtde else 0,
                               "max_command_gap_ms": self.max_write_gap * 1e3, "resyncs": self.resyncs}
        sec = self.secondary.state if self.secondary else None
        if sec is not None:
            out["controller_messages"] = [m.text for m in sec.messages[-20:]]
            out["runtime_exceptions"] = [str(e) for e in sec.runtime_exceptions[-5:]]
        if lat.size:
            out.update(latency_ms_p50=float(np.median(lat)), latency_ms_p99=float(np.percentile(lat, 99)),
                       latency_ms_max=float(lat.max()))
        return out
