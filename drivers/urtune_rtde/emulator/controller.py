"""The emulated controller's state and its one-cycle step: registers, modes, the running
program (urtune's control program, executed for real), faults, and the RTDE output values."""

from __future__ import annotations

import logging
import math
import threading

import numpy as np
from dataclasses import dataclass, field
from typing import Any, Callable

from .. import script as S
from .. import secondary as sec
from ..variables import Version, controller_rate, outputs_for, inputs_for
from .backend import Backend, Snapshot

__all__ = ["Controller", "RobotMode", "SafetyMode", "RuntimeState", "JOINT_RUNNING"]

log = logging.getLogger("urtune.emulator")


class RobotMode:
    DISCONNECTED, CONFIRM_SAFETY, BOOTING, POWER_OFF, POWER_ON, IDLE, BACKDRIVE, RUNNING = range(8)


class SafetyMode:
    NORMAL, REDUCED, PROTECTIVE_STOP, RECOVERY, SAFEGUARD_STOP = 1, 2, 3, 4, 5
    SYSTEM_EMERGENCY_STOP, ROBOT_EMERGENCY_STOP, VIOLATION, FAULT = 6, 7, 8, 9


class RuntimeState:
    STOPPING, STOPPED, PLAYING, PAUSING, PAUSED, RESUMING = range(6)


JOINT_RUNNING = 253
PROTECTIVE_DECEL = 30.0  # rad/s², category-2 stop ramp of the emulated safety system


@dataclass
class _Program:
    params: S.ControlParams
    last_hb: int
    stale: int = 0
    stopping: int | None = None  # state register value to write once the arm is at rest
    decel: float = 0.0
    starting: int = 0  # cycles left before the program reports ACTIVE (slow start fault)


@dataclass
class Log:
    """What the emulator did, for tests and the terminal."""

    lines: list[str] = field(default_factory=list)

    def __call__(self, text: str) -> None:
        self.lines.append(text)
        del self.lines[:-1000]
        log.info(text)


class Controller:
    """State of the emulated robot, stepped once per controller cycle by the ticker."""

    def __init__(self, backend: Backend, version: Version, *, serial: str = "urtune-emulator",
                 speed_slider: float = 1.0) -> None:
        self.backend = backend
        self.version = version
        self.rate = controller_rate(version)
        self.period = 1.0 / self.rate
        self.eseries = version[0] >= 5
        self.outputs = outputs_for(version)
        self.inputs = inputs_for(version)
        self.lock = threading.Lock()
        self.in_int = [0] * 48
        self.in_double = [0.0] * 48
        self.in_bits = [False] * 128
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self.out_bits = [False] * 128
        self.robot_mode = RobotMode.RUNNING
        self.safety_mode = SafetyMode.NORMAL
        self.runtime_state = RuntimeState.STOPPED
        if not 0.0 <= speed_slider <= 1.0:
            raise ValueError(f"speed slider must be in 0..1, got {speed_slider!r}")
        self.speed_slider = speed_slider  # the teach pendant's speed slider (target_speed_fraction)
        self.speed_slider_mask = 0
        # I/O as RTDE inputs set them: standard, configurable and tool digital outputs (with
        # their last mask and value), analog outputs (type bits: 1 = voltage) and their values
        self.digital_out = {"standard": 0, "configurable": 0, "tool": 0}
        self._dout_in: dict[str, list[int]] = {k: [0, 0] for k in self.digital_out}  # [mask, value]
        self.analog_out_types = 0
        self.analog_out = [0.0, 0.0]  # A or V, as the RTDE output reports them
        self._aout_in: dict[str, Any] = {"mask": 0, "type": 0, "0": 0.0, "1": 0.0}
        self.popup = False
        self.remote_control = True
        self.loaded_program: str | None = None
        self.urp_state = RuntimeState.STOPPED  # a loaded .urp program is acknowledged, never executed
        self.program: _Program | None = None
        self.cmd = (0.0,) * 6
        self.snap: Snapshot | None = None
        self.prev_qd = (0.0,) * 6
        self.qdd = (0.0,) * 6
        self.ticks = 0
        self.events: list[tuple[str, int]] = []  # (what, tick) of watchdog trips and program ends
        self.last_heartbeat_tick = 0
        self._cart: dict[str, Any] | None = None
        self._cart_tick = -1
        self.late_commands = 0  # cycles in which the program saw no new heartbeat
        self.inputs_arrived = threading.Event()
        self.log = Log()
        self.programs_received: list[str] = []
        self.serial = serial
        self.start_delay = 0  # fault: cycles the next control program takes to report ACTIVE
        self._slider_in = 1.0
        #: fault injection: output name -> (index or None, value) the controller reports instead
        self.corrupted: dict[str, tuple[int | None, Any]] = {}
        self.outbox: list[bytes] = []  # secondary-interface robot messages to send (key, text, exceptions)

    @property
    def reported_runtime_state(self) -> int:
        """The runtime state a real controller reports (RTDE `runtime_state`, the robot
        status bit, the secondary interface's program_running): urtune's program's, or else
        that of a pendant program played from the dashboard (reported, not executed)."""
        if self.program is not None or self.urp_state == RuntimeState.STOPPED:
            return int(self.runtime_state)
        return int(self.urp_state)

    @property
    def speed_scaling(self) -> float:
        """What scales speedj: the speed slider (the emulator has no trajectory limiter)."""
        return self.speed_slider

    # -- time ------------------------------------------------------------------------
    @property
    def timestamp(self) -> float:
        """Controller time, s (exact multiple of the period)."""
        return self.ticks * self.period

    async def start(self) -> None:
        self.snap = await self.backend.start()
        if abs(self.backend.period - self.period) > 1e-9:
            raise ValueError(f"backend period {self.backend.period} does not match the controller rate {self.rate:g} Hz")

    # -- programs --------------------------------------------------------------------
    def load_program(self, text: str) -> str:
        """A script arrived on the secondary interface: run urtune's, refuse the rest."""
        name = S.program_name(text)
        self.programs_received.append(text)
        with self.lock:
            params = S.parse(text)
            stop = S.parse_stop(text)
            if params is not None:
                if self.safety_mode != SafetyMode.NORMAL or self.robot_mode != RobotMode.RUNNING:
                    msg = f"program {name!r} not started: robot not in RUNNING/NORMAL"
                    self.log(msg)
                    return msg
                self.program = _Program(params, self.in_int[params.heartbeat_register], starting=self.start_delay)
                self.runtime_state = RuntimeState.PLAYING
                self.urp_state = RuntimeState.STOPPED  # a script sent to the controller replaces a playing program
                self._say_key("PROGRAM_XXX_STARTED", name)
                self._say_text("urtune: control program started")  # the program's textmsg
                if self.start_delay:
                    msg = (f"urtune control program {name!r} playing, reports active in {self.start_delay} cycles "
                           "(slow start fault)")
                    self.start_delay = 0
                else:
                    self.out_int[params.state_register] = S.STATE_ACTIVE
                    msg = f"urtune control program {name!r} started (registers {params.register}..)"
            elif stop is not None:
                reg, decel = stop
                if self.program is not None:
                    self._begin_stop(S.STATE_STOPPED, decel)
                else:
                    self.out_int[reg] = S.STATE_STOPPED
                msg = f"urtune stop program {name!r}: stopj({decel:g})"
            else:
                if self.program is not None:  # a new program replaces the running one
                    self._begin_stop(S.STATE_STOPPED, self.program.params.deceleration)
                msg = (f"program {name!r} ({len(text)} bytes) acknowledged and NOT executed: "
                       "this emulator only runs urtune's control program")
        self.log(msg)
        return msg

    def _us(self) -> int:
        return int(round(self.timestamp * 1e6))

    def _say_key(self, title: str, text: str) -> None:
        self.outbox.append(sec.encode_key_message(0, title, text, self._us()))

    def _say_text(self, text: str) -> None:
        self.outbox.append(sec.encode_text_message(text, self._us()))

    def take_outbox(self) -> list[bytes]:
        """The robot messages queued since the last call (the secondary server sends them)."""
        with self.lock:
            out, self.outbox = self.outbox, []
        return out

    def slow_start(self, cycles: int) -> None:
        """Fault: the next urtune control program plays but reports ACTIVE only after
        `cycles` controller cycles (a slow or loaded controller)."""
        with self.lock:
            self.start_delay = max(int(cycles), 0)
        self.log(f"fault armed: the next control program reports active after {self.start_delay} cycles")

    def _begin_stop(self, state: int, decel: float) -> None:
        p = self.program
        if p is not None and p.stopping is None:
            p.stopping, p.decel = state, decel

    # -- faults ----------------------------------------------------------------------
    def protective_stop(self) -> None:
        with self.lock:
            self.safety_mode = SafetyMode.PROTECTIVE_STOP
            if self.program is not None:
                self.program = None  # the safety system halts the program; registers keep values
            self.runtime_state = RuntimeState.STOPPED
        self.log("protective stop")

    def set_speed_slider(self, fraction: float) -> None:
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"speed slider must be in 0..1, got {fraction!r}")
        with self.lock:
            self.speed_slider = float(fraction)
        self.log(f"speed slider at {fraction * 100:g} %")

    def runtime_exception(self, line: int, column: int, text: str) -> None:
        """The running program raises a runtime exception: it stops at once (the arm with
        the safety system's ramp) and the message is queued for the secondary interface."""
        with self.lock:
            self.outbox.append(sec.encode_runtime_exception(int(line), int(column), str(text), self._us()))
            if self.program is not None:
                self.program = None
                self._say_key("PROGRAM_XXX_STOPPED", "urtune_control")
            self.runtime_state = RuntimeState.STOPPED
        self.log(f"runtime exception at line {line}, column {column}: {text}")

    def clear_faults(self) -> None:
        """Unlock a protective stop (and any mode change): RUNNING, NORMAL."""
        with self.lock:
            self.safety_mode = SafetyMode.NORMAL
            self.robot_mode = RobotMode.RUNNING
        self.log("faults cleared: robot running, safety normal")

    def set_modes(self, robot_mode: int | None = None, safety_mode: int | None = None) -> None:
        with self.lock:
            if robot_mode is not None:
                self.robot_mode = robot_mode
            if safety_mode is not None:
                self.safety_mode = safety_mode
            if (self.robot_mode != RobotMode.RUNNING or self.safety_mode not in (1, 2)) and self.program:
                self.program = None
                self.runtime_state = RuntimeState.STOPPED
        self.log(f"modes set: robot {self.robot_mode}, safety {self.safety_mode}")

    # -- one cycle -------------------------------------------------------------------
    def _command(self) -> tuple[float, ...]:
        """The velocity command of this cycle, from the program's semantics."""
        p = self.program
        dt = self.period
        if self.safety_mode not in (SafetyMode.NORMAL, SafetyMode.REDUCED) or self.robot_mode != RobotMode.RUNNING:
            return _ramp(self.cmd, PROTECTIVE_DECEL * dt)
        if p is None:
            return _ramp(self.cmd, PROTECTIVE_DECEL * dt)
        prm = p.params
        if p.stopping is None and p.starting > 0:  # still starting up: not yet in its loop
            p.starting -= 1
            if p.starting == 0:
                p.last_hb = self.in_int[prm.heartbeat_register]
                self.out_int[prm.state_register] = S.STATE_ACTIVE
                self.log("urtune control program reports active (after its slow start)")
            return _ramp(self.cmd, PROTECTIVE_DECEL * dt)
        if p.stopping is None:
            hb = self.in_int[prm.heartbeat_register]
            if hb == p.last_hb:
                p.stale += 1
                self.late_commands += 1
            else:
                p.stale, p.last_hb = 0, hb
                self.last_heartbeat_tick = self.ticks
            self.out_int[prm.echo_register] = hb
            if p.stale > prm.watchdog_cycles:
                self._begin_stop(S.STATE_WATCHDOG, prm.deceleration)
                self.events.append(("watchdog", self.ticks))
                self.log(f"heartbeat lost for {p.stale} cycles: stopj({prm.deceleration:g})")
            elif self.in_int[prm.mode_register] != S.MODE_RUN:
                self._begin_stop(S.STATE_STOPPED, prm.deceleration)
                self.log("stop requested through the mode register")
        if p.stopping is not None:
            cmd = _ramp(self.cmd, p.decel * dt)
            if not any(cmd):
                self.out_int[prm.state_register] = p.stopping
                self.program = None
                self.runtime_state = RuntimeState.STOPPED
                self.events.append(("program_ended", self.ticks))
                self._say_key("PROGRAM_XXX_STOPPED", "urtune_control")
                self.log("control program ended (arm stopped)")
            return cmd
        r = prm.register
        vmax = prm.max_velocity
        k = self.speed_scaling  # a real controller scales speedj by the speed slider
        return tuple(k * clamp(self.in_double[r + i], -vmax[i], vmax[i], nan=0.0) for i in range(6))

    async def tick(self) -> Snapshot:
        with self.lock:
            cmd = self._command()
        self.cmd = cmd
        snap = await self.backend.step(cmd)
        self.ticks += 1
        self.qdd = tuple((a - b) * self.rate for a, b in zip(snap.qd, self.prev_qd))
        self.prev_qd = snap.qd
        self.snap = snap
        return snap

    # -- Cartesian values (forward kinematics, computed at most once per cycle) ----------
    def cartesian(self) -> dict[str, Any]:
        """TCP pose and speed, elbow position and velocity of this cycle (DH base frame)."""
        if self._cart_tick == self.ticks and self._cart is not None:
            return self._cart
        from .kinematics import fk, model_for, rotvec

        drv = getattr(self.backend, "driver", None)
        model = model_for(str(getattr(getattr(drv, "config", None), "model", "") or ""), self.eseries)
        snap = self.snap
        assert snap is not None
        frames = fk(snap.q, model)
        T, E = frames[-1], frames[1]
        pos = (float(T[0, 3]), float(T[1, 3]), float(T[2, 3]))
        R = T[:3, :3]
        elbow = (float(E[0, 3]), float(E[1, 3]), float(E[2, 3]))
        prev = self._cart
        if prev is not None and self._cart_tick == self.ticks - 1:
            r = self.rate
            w = prev["R"] @ np.asarray(rotvec(prev["R"].T @ R)) * r  # angular velocity, base frame
            speed = tuple((a - b) * r for a, b in zip(pos, prev["pose"][:3])) + tuple(float(x) for x in w)
            evel = tuple((a - b) * r for a, b in zip(elbow, prev["elbow"]))
        else:
            speed, evel = (0.0,) * 6, (0.0,) * 3
        self._cart = {"pose": pos + rotvec(R), "R": R, "speed": speed, "elbow": elbow, "elbow_velocity": evel}
        self._cart_tick = self.ticks
        return self._cart

    # -- RTDE output values ------------------------------------------------------------
    def getter(self, name: str) -> Callable[[], Any]:
        """A function returning the current value of output `name` (type as served), or what
        `corrupted` says the controller reports instead."""
        plain = self._getter(name)

        def get() -> Any:
            if not self.corrupted or name not in self.corrupted:
                return plain()
            index, value = self.corrupted[name]
            if index is None:
                return value
            v = list(plain())
            v[index] = value
            return tuple(v)

        return get

    def _getter(self, name: str) -> Callable[[], Any]:
        g = _GETTERS.get(name)
        if g is not None:
            return lambda: g(self)
        for prefix, attr in (("output_int_register_", "out_int"), ("output_double_register_", "out_double"),
                             ("output_bit_register_", "out_bits"), ("input_int_register_", "in_int"),
                             ("input_double_register_", "in_double"), ("input_bit_register_", "in_bits")):
            if name.startswith(prefix):
                i = int(name[len(prefix):])
                arr = getattr(self, attr)
                return lambda: arr[i]
        t = self.outputs[name]
        const = _DEFAULTS.get(name, _ZERO[t])
        return lambda: const

    def set_inputs(self, names: tuple[str, ...], values: list[Any]) -> None:
        """Apply one input data package (atomically), as a real controller applies it:
        registers, digital outputs through their masks, analog outputs, the speed slider."""
        with self.lock:
            touched: set[str] = set()
            for n, v in zip(names, values):
                for prefix, arr in (("input_int_register_", self.in_int), ("input_double_register_", self.in_double),
                                    ("input_bit_register_", self.in_bits)):
                    if n.startswith(prefix):
                        arr[int(n[len(prefix):])] = v
                        break
                else:
                    self._set_io(n, v, touched)
            for group in touched & set(self.digital_out):
                mask, value = self._dout_in[group]
                self.digital_out[group] = (self.digital_out[group] & ~mask | value & mask) & 0xFF
            if "analog" in touched:
                a = self._aout_in
                for i in (0, 1):
                    if a["mask"] & (1 << i):
                        voltage = bool(a["type"] & (1 << i))
                        self.analog_out_types = self.analog_out_types & ~(1 << i) | (int(voltage) << i)
                        ratio = clamp(a[str(i)], 0.0, 1.0, nan=0.0)
                        # ratio of the range: 0-10 V, or 4-20 mA (reported in A)
                        self.analog_out[i] = 10.0 * ratio if voltage else 0.004 + 0.016 * ratio
            if "slider" in touched and self.speed_slider_mask & 1:
                self.speed_slider = clamp(self._slider_in, 0.0, 1.0, nan=0.0)  # NaN: the slowest, never NaN
        self.inputs_arrived.set()

    def _set_io(self, n: str, v: Any, touched: set[str]) -> None:
        if n in ("input_bit_registers0_to_31", "input_bit_registers32_to_63"):
            lo = 0 if n.endswith("0_to_31") else 32
            for i in range(32):
                self.in_bits[lo + i] = bool(v >> i & 1)
        elif n.endswith("_digital_output_mask") or n.endswith("_digital_output"):
            group = n.split("_", 1)[0]
            if group in self._dout_in:
                self._dout_in[group][0 if n.endswith("mask") else 1] = int(v)
                touched.add(group)
        elif n.startswith("standard_analog_output_"):
            self._aout_in[n.rsplit("_", 1)[1]] = v
            touched.add("analog")
        elif n == "speed_slider_mask":
            self.speed_slider_mask = int(v)
            touched.add("slider")
        elif n == "speed_slider_fraction":
            self._slider_in = float(v)
            touched.add("slider")

    def digital_output_bits(self) -> int:
        """actual_digital_output_bits: 0-7 standard, 8-15 configurable, 16-17 tool."""
        d = self.digital_out
        return d["standard"] | d["configurable"] << 8 | (d["tool"] & 3) << 16

    def analog_io_types(self) -> int:
        """Bits 0-3: analog input 0, 1, output 0, 1; 1 = voltage (inputs: voltage here)."""
        return 0b11 | self.analog_out_types << 2

    def robot_status_bits(self) -> int:
        return 1 | (2 if self.reported_runtime_state == RuntimeState.PLAYING else 0)

    def safety_status_bits(self) -> int:
        m = self.safety_mode
        return {1: 1, 2: 2, 3: 4 | 1024, 4: 8, 5: 16 | 1024, 6: 32 | 128 | 1024, 7: 64 | 128 | 1024,
                8: 256, 9: 512}.get(m, 0)


def clamp(x: Any, lo: float, hi: float, nan: float) -> float:
    """`x` within [lo, hi], as a controller takes an out-of-range input; a value that is no
    finite number (NaN, ±inf beyond the range included) is out of range too: NaN becomes `nan`."""
    try:
        f = float(x)
    except (TypeError, ValueError):
        return nan
    if f != f:  # NaN compares false with everything: min/max would let it through
        return nan
    return min(max(f, lo), hi)


def _ramp(cmd: tuple[float, ...], dv: float) -> tuple[float, ...]:
    return tuple(0.0 if abs(c) <= dv else c - math.copysign(dv, c) for c in cmd)


def _bits(bools: list[bool], lo: int) -> int:
    return sum(1 << i for i in range(32) if bools[lo + i])


_ZERO = {"BOOL": False, "UINT8": 0, "UINT32": 0, "UINT64": 0, "INT32": 0, "DOUBLE": 0.0,
         "VECTOR3D": (0.0,) * 3, "VECTOR6D": (0.0,) * 6, "VECTOR6INT32": (0,) * 6, "VECTOR6UINT32": (0,) * 6}
_DEFAULTS: dict[str, Any] = {
    "joint_temperatures": (32.0, 34.0, 33.5, 30.0, 29.5, 29.0),
    "actual_main_voltage": 48.0, "actual_robot_voltage": 48.0, "actual_robot_current": 1.2,
    "actual_joint_voltage": (47.5,) * 6, "actual_execution_time": 0.35,
    "actual_tool_accelerometer": (0.0, 0.0, 9.81),
    "tool_temperature": 30.0, "tool_output_voltage": 0, "io_current": 80.0,
    "joint_position_deviation_ratio": 0.0, "collision_detection_ratio": 0.0,
}


_GETTERS: dict[str, Callable[[Controller], Any]] = {
    "timestamp": lambda c: c.timestamp,
    "actual_q": lambda c: c.snap.q,
    "actual_qd": lambda c: c.snap.qd,
    "target_q": lambda c: c.snap.q,
    "target_qd": lambda c: c.snap.qd_cmd,
    "target_qdd": lambda c: c.qdd,
    "actual_current": lambda c: tuple(e / 10.0 for e in c.snap.effort),  # ~0.1 A per N·m
    "target_current": lambda c: tuple(e / 10.0 for e in c.snap.effort),
    "joint_control_output": lambda c: tuple(e / 10.0 for e in c.snap.effort),
    "actual_current_window": lambda c: (0.5,) * 6,
    "target_moment": lambda c: c.snap.effort,
    "actual_current_as_torque": lambda c: c.snap.effort,
    "actual_TCP_pose": lambda c: c.cartesian()["pose"],
    "target_TCP_pose": lambda c: c.cartesian()["pose"],
    "actual_TCP_speed": lambda c: c.cartesian()["speed"],
    "target_TCP_speed": lambda c: c.cartesian()["speed"],
    "elbow_position": lambda c: c.cartesian()["elbow"],
    "elbow_velocity": lambda c: c.cartesian()["elbow_velocity"],
    "robot_mode": lambda c: c.robot_mode,
    "safety_mode": lambda c: c.safety_mode,
    "safety_status": lambda c: c.safety_mode,
    "runtime_state": lambda c: c.reported_runtime_state,
    "joint_mode": lambda c: (JOINT_RUNNING,) * 6,
    "speed_scaling": lambda c: c.speed_scaling,
    "target_speed_fraction": lambda c: c.speed_slider,
    "actual_digital_output_bits": lambda c: c.digital_output_bits(),
    "actual_configurable_digital_output_bits": lambda c: c.digital_out["configurable"],
    "standard_analog_output0": lambda c: c.analog_out[0],
    "standard_analog_output1": lambda c: c.analog_out[1],
    "analog_io_types": lambda c: c.analog_io_types(),
    "robot_status_bits": lambda c: c.robot_status_bits(),
    "safety_status_bits": lambda c: c.safety_status_bits(),
    "output_bit_registers0_to_31": lambda c: _bits(c.out_bits, 0),
    "output_bit_registers32_to_63": lambda c: _bits(c.out_bits, 32),
    "input_bit_registers0_to_31": lambda c: _bits(c.in_bits, 0),
    "input_bit_registers32_to_63": lambda c: _bits(c.in_bits, 32),
}
