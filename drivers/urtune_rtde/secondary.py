"""The secondary client interface (port 30002): message codec and an async client.

A message is `int32 length | uint8 type | body` (big-endian, length counting the header).
urtune reads the version message (ROBOT_MESSAGE, sub-type VERSION), text, key and
runtime-exception messages, and the robot-state message (ROBOT_STATE, a list of
`int32 length | uint8 type | body` sub-packages: robot mode data, joint data, masterboard
data); every other message and sub-package is skipped by its length. Scripts are sent as plain text. Malformed input raises `RtdeProtocolError`; no length
field can make the reader buffer more than `MAX_MESSAGE` bytes.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Iterator

import anyio

from .protocol import RtdeProtocolError

__all__ = [
    "MessageType", "RobotMessageType", "SubPackage", "SecondaryReader", "RobotModeData",
    "JointData", "VersionMessage", "TextMessage", "SecondaryState", "SecondaryClient",
    "decode_message", "encode_robot_state", "encode_version_message", "encode_text_message",
    "encode_key_message", "encode_runtime_exception", "RuntimeException", "MAX_MESSAGE",
]

HEAD = struct.Struct(">iB")
MAX_MESSAGE = 1 << 16  # real robot-state messages are ~1.1-1.5 kB


class MessageType(IntEnum):
    ROBOT_STATE = 16
    ROBOT_MESSAGE = 20
    PROGRAM_STATE_MESSAGE = 25


class RobotMessageType(IntEnum):
    TEXT = 0
    PROGRAM_LABEL = 1
    POPUP = 2
    VERSION = 3
    SAFETY_MODE = 5
    ERROR_CODE = 6
    KEY = 7
    REQUEST_VALUE = 9
    RUNTIME_EXCEPTION = 10


class SubPackage(IntEnum):
    ROBOT_MODE_DATA = 0
    JOINT_DATA = 1
    TOOL_DATA = 2
    MASTERBOARD_DATA = 3
    CARTESIAN_INFO = 4
    KINEMATICS_INFO = 5
    CONFIGURATION_DATA = 6
    FORCE_MODE_DATA = 7
    ADDITIONAL_INFO = 8
    CALIBRATION_DATA = 9
    SAFETY_DATA = 10
    TOOL_COMM_INFO = 11
    TOOL_MODE_INFO = 12


# uint64 timestamp, 7 bools, robotMode, controlMode, targetSpeedFraction, speedScaling,
# targetSpeedFractionLimit (e-Series adds one reserved byte).
_MODE = struct.Struct(">Q???????BBddd")
_JOINT = struct.Struct(">dddffffB")
# digital in/out bits, 2 ranges, 2 analog in, 2 domains, 2 analog out, 4 floats, safetyMode.
_MB_PREFIX = struct.Struct(">iibbddbbddffffB")


@dataclass(frozen=True)
class RobotModeData:
    timestamp: int
    real_robot_connected: bool
    real_robot_enabled: bool
    power_on: bool
    emergency_stopped: bool
    protective_stopped: bool
    program_running: bool
    program_paused: bool
    robot_mode: int
    control_mode: int
    target_speed_fraction: float
    speed_scaling: float
    target_speed_fraction_limit: float


@dataclass(frozen=True)
class JointData:
    q: tuple[float, ...]
    q_target: tuple[float, ...]
    qd: tuple[float, ...]
    current: tuple[float, ...]
    voltage: tuple[float, ...]
    motor_temperature: tuple[float, ...]
    joint_mode: tuple[int, ...]


@dataclass(frozen=True)
class VersionMessage:
    project: str
    major: int
    minor: int
    bugfix: int
    build: int
    build_date: str

    @property
    def text(self) -> str:
        return f"{self.major}.{self.minor}.{self.bugfix}.{self.build}"


@dataclass(frozen=True)
class TextMessage:
    kind: int
    text: str
    code: int | None = None


@dataclass(frozen=True)
class RuntimeException:
    """A URScript runtime exception (robot message 10): the program stopped at line:column."""

    line: int
    column: int
    text: str

    def __str__(self) -> str:
        return f"line {self.line}, column {self.column}: {self.text}"


@dataclass(frozen=True)
class RobotState:
    mode: RobotModeData | None
    joints: JointData | None
    safety_mode: int | None
    skipped: tuple[int, ...] = ()


def _need(body: bytes, off: int, n: int, what: str) -> None:
    if off + n > len(body):
        raise RtdeProtocolError(f"secondary {what}: truncated ({len(body) - off} bytes, need {n})")


def _decode_robot_state(body: bytes) -> RobotState:
    off = 0
    mode = joints = None
    safety: int | None = None
    skipped: list[int] = []
    while off < len(body):
        _need(body, off, 5, "sub-package header")
        length, ptype = HEAD.unpack_from(body, off)
        if length < 5 or off + length > len(body):
            raise RtdeProtocolError(f"secondary sub-package {ptype}: length {length} outside the message")
        sub = body[off + 5 : off + length]
        if ptype == SubPackage.ROBOT_MODE_DATA:
            _need(sub, 0, _MODE.size, "robot mode data")
            mode = RobotModeData(*_MODE.unpack_from(sub))
        elif ptype == SubPackage.JOINT_DATA:
            _need(sub, 0, 6 * _JOINT.size, "joint data")
            rows = [_JOINT.unpack_from(sub, i * _JOINT.size) for i in range(6)]
            cols = list(zip(*rows))
            joints = JointData(cols[0], cols[1], cols[2], cols[3], cols[4], cols[5], cols[7])
        elif ptype == SubPackage.MASTERBOARD_DATA:
            _need(sub, 0, _MB_PREFIX.size, "masterboard data")
            safety = _MB_PREFIX.unpack_from(sub)[-1]
        else:
            skipped.append(ptype)
        off += length
    return RobotState(mode, joints, safety, tuple(skipped))


def _decode_robot_message(body: bytes) -> VersionMessage | TextMessage | RuntimeException | None:
    _need(body, 0, 10, "robot message")
    _ts, _source, kind = struct.unpack_from(">QbB", body)
    rest = body[10:]
    if kind == RobotMessageType.VERSION:
        _need(rest, 0, 1, "version message")
        n = struct.unpack_from(">b", rest)[0]
        if n < 0:
            raise RtdeProtocolError("secondary version message: negative project name length")
        _need(rest, 1, n + 10, "version message")
        project = rest[1 : 1 + n].decode("latin-1")
        major, minor, bugfix, build = struct.unpack_from(">BBii", rest, 1 + n)
        date = rest[1 + n + 10 :].decode("latin-1")
        return VersionMessage(project, major, minor, bugfix, build, date)
    if kind == RobotMessageType.TEXT:
        return TextMessage(kind, rest.decode("utf-8", "replace"))
    if kind == RobotMessageType.KEY:
        _need(rest, 0, 9, "key message")
        code, _arg, tlen = struct.unpack_from(">iiB", rest)
        _need(rest, 9, tlen, "key message")
        title = rest[9 : 9 + tlen].decode("utf-8", "replace")
        text = rest[9 + tlen :].decode("utf-8", "replace")
        return TextMessage(kind, f"{title}: {text}" if text else title, code)
    if kind == RobotMessageType.RUNTIME_EXCEPTION:
        _need(rest, 0, 8, "runtime exception message")
        line, column = struct.unpack_from(">ii", rest)
        return RuntimeException(line, column, rest[8:].decode("utf-8", "replace"))
    return None  # other robot messages are skipped


def decode_message(mtype: int, body: bytes) -> RobotState | VersionMessage | TextMessage | RuntimeException | None:
    """Decode one message; None for a message type urtune does not use (skipped)."""
    if mtype == MessageType.ROBOT_STATE:
        return _decode_robot_state(body)
    if mtype == MessageType.ROBOT_MESSAGE:
        return _decode_robot_message(body)
    return None


class SecondaryReader:
    """Splits the secondary byte stream into (type, body) messages; bounded memory."""

    def __init__(self, max_message: int = MAX_MESSAGE) -> None:
        self._buf = bytearray()
        self._max = max_message

    def feed(self, data: bytes) -> Iterator[tuple[int, bytes]]:
        self._buf += data
        buf = self._buf
        while len(buf) >= 5:
            length, mtype = HEAD.unpack_from(buf)
            if length < 5 or length > self._max:
                raise RtdeProtocolError(f"secondary message length {length} outside 5..{self._max}")
            if len(buf) < length:
                break
            body = bytes(buf[5:length])
            del buf[:length]
            yield mtype, body

    def eof(self) -> None:
        if self._buf:
            raise RtdeProtocolError(f"secondary connection closed inside a message ({len(self._buf)} bytes)")


# -- encoding (used by the emulator and by tests) ------------------------------------
def _msg(mtype: int, body: bytes) -> bytes:
    return HEAD.pack(5 + len(body), mtype) + body


def _sub(ptype: int, body: bytes) -> bytes:
    return HEAD.pack(5 + len(body), ptype) + body


def encode_version_message(project: str, major: int, minor: int, bugfix: int, build: int,
                           build_date: str = "01-01-2024, 00:00:00", timestamp: int = 0) -> bytes:
    p = project.encode("latin-1")[:127]
    body = struct.pack(">QbB", timestamp, -2, RobotMessageType.VERSION) + struct.pack(">b", len(p)) + p
    body += struct.pack(">BBii", major, minor, bugfix, build) + build_date.encode("latin-1")
    return _msg(MessageType.ROBOT_MESSAGE, body)


def encode_text_message(text: str, timestamp: int = 0) -> bytes:
    body = struct.pack(">QbB", timestamp, -2, RobotMessageType.TEXT) + text.encode("utf-8")
    return _msg(MessageType.ROBOT_MESSAGE, body)


def encode_key_message(code: int, title: str, text: str = "", timestamp: int = 0) -> bytes:
    t = title.encode("utf-8")[:255]
    body = struct.pack(">QbB", timestamp, -2, RobotMessageType.KEY) + struct.pack(">iiB", code, 0, len(t)) + t
    return _msg(MessageType.ROBOT_MESSAGE, body + text.encode("utf-8"))


def encode_runtime_exception(line: int, column: int, text: str, timestamp: int = 0) -> bytes:
    body = struct.pack(">QbB", timestamp, -3, RobotMessageType.RUNTIME_EXCEPTION) + struct.pack(">ii", line, column)
    return _msg(MessageType.ROBOT_MESSAGE, body + text.encode("utf-8"))


# The other robot-state sub-packages of a 5.x controller, in the order a real one sends
# them (Client Interface guide; a URSim 5.8 robot state is 1386 bytes). Their contents are
# what an idle arm reports; the emulator fills in pose, kinematics and I/O where it has them.
_TOOL = struct.Struct(">bbddfBffB")             # 32 bytes
_CARTESIAN = struct.Struct(">12d")              # pose + TCP offset, 96 bytes
_KINEMATICS = struct.Struct(">6I24dI")          # checksums, DH theta/a/d/alpha, status: 220 bytes
_CALIBRATION = struct.Struct(">6d")             # 48 bytes
_CONFIGURATION = struct.Struct(">12d12d5d24d4i")  # limits, speeds, defaults, DH, board/robot type: 440
_FORCE_MODE = struct.Struct(">7d")              # 56 bytes
_ADDITIONAL = struct.Struct(">BBBB")            # freedrive/teach button states: 4 bytes (5.x)
_SAFETY = struct.Struct(">IBB4d")               # UR-internal safety data: 38 bytes
_TOOL_COMM = struct.Struct(">?iiiff")           # 21 bytes
_TOOL_MODE = struct.Struct(">BBB")              # 3 bytes

#: UR10 (CB3 and e-Series share the arm geometry closely enough for the emulator) DH parameters
_DH_A = (0.0, -0.612, -0.5723, 0.0, 0.0, 0.0)
_DH_D = (0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922)
_DH_ALPHA = (1.570796327, 0.0, 0.0, 1.570796327, -1.570796327, 0.0)


def encode_robot_state(*, timestamp_us: int, robot_mode: int, safety_mode: int, q, q_target, qd,
                       current, joint_mode, power_on: bool = True, protective_stopped: bool = False,
                       emergency_stopped: bool = False, program_running: bool = False,
                       program_paused: bool = False, speed_scaling: float = 1.0,
                       target_speed_fraction: float = 1.0, eseries: bool = True,
                       extra_subpackages: bytes = b"", full: bool = False,
                       tcp_pose: tuple[float, ...] = (0.0,) * 6, digital_outputs: int = 0,
                       analog_outputs: tuple[float, float] = (0.0, 0.0)) -> bytes:
    """A ROBOT_STATE message: robot mode, joint and masterboard data (+ any extra); with
    `full`, every sub-package a real controller sends, at its real size and in its order."""
    mode = _MODE.pack(timestamp_us, True, True, power_on, emergency_stopped, protective_stopped,
                      program_running, program_paused, robot_mode, 0, target_speed_fraction, speed_scaling, 1.0)
    if eseries:
        mode += b"\x00"
    joints = b"".join(
        _JOINT.pack(q[i], q_target[i], qd[i], current[i], 48.0, 35.0, 0.0, joint_mode[i]) for i in range(6))
    mb = _MB_PREFIX.pack(0, digital_outputs & 0xFFFF, 0, 0, 0.0, 0.0, 0, 0, analog_outputs[0], analog_outputs[1],
                         35.0, 48.0, 1.0, 0.0, safety_mode)
    mb += struct.pack(">BbIBBB", 0, 0, 0, 0, 0, 0)  # reduced mode, no euromap, reserved, selectors
    if not full:
        body = (_sub(SubPackage.ROBOT_MODE_DATA, mode) + _sub(SubPackage.JOINT_DATA, joints)
                + extra_subpackages + _sub(SubPackage.MASTERBOARD_DATA, mb))
        return _msg(MessageType.ROBOT_STATE, body)
    S = SubPackage
    kin = _KINEMATICS.pack(*(0xFFFFFFFF,) * 6, *(0.0,) * 6, *_DH_A, *_DH_D, *_DH_ALPHA, 0)
    limits = [x for _ in range(6) for x in (-6.33, 6.33)]
    speeds = [x for v in (2.0944, 2.0944, 3.1416, 3.1416, 3.1416, 3.1416) for x in (v, 40.0)]
    config = _CONFIGURATION.pack(*limits, *speeds, 1.05, 1.4, 0.25, 1.2, 0.0, *_DH_A, *_DH_D, *_DH_ALPHA,
                                 *(0.0,) * 6, 3, 1 if eseries else 0, 3, 0)
    parts = [
        _sub(S.ROBOT_MODE_DATA, mode), _sub(S.JOINT_DATA, joints),
        _sub(S.CARTESIAN_INFO, _CARTESIAN.pack(*tcp_pose, *(0.0,) * 6)), _sub(S.KINEMATICS_INFO, kin),
        _sub(S.CALIBRATION_DATA, _CALIBRATION.pack(*(0.0,) * 6)), extra_subpackages,
        _sub(S.MASTERBOARD_DATA, mb),
        _sub(S.TOOL_DATA, _TOOL.pack(1, 1, 0.0, 0.0, 24.0, 0, 0.0, 35.0, 253)),
        _sub(S.CONFIGURATION_DATA, config), _sub(S.FORCE_MODE_DATA, _FORCE_MODE.pack(*(0.0,) * 7)),
        _sub(S.ADDITIONAL_INFO, _ADDITIONAL.pack(0, 0, 0, 0) if eseries else _ADDITIONAL.pack(0, 0, 0, 0)[:2]),
    ]
    if eseries:
        parts += [_sub(S.SAFETY_DATA, _SAFETY.pack(0, 1, 1, 0.0, 0.0, 0.0, 0.0)),
                  _sub(S.TOOL_COMM_INFO, _TOOL_COMM.pack(False, 115200, 0, 1, 1.5, 3.5)),
                  _sub(S.TOOL_MODE_INFO, _TOOL_MODE.pack(0, 0, 0))]
    return _msg(MessageType.ROBOT_STATE, b"".join(parts))


# -- the client -----------------------------------------------------------------------
@dataclass
class SecondaryState:
    """What the client has learnt so far from the secondary stream."""

    version: VersionMessage | None = None
    mode: RobotModeData | None = None
    joints: JointData | None = None
    safety_mode: int | None = None
    messages: list[TextMessage] = field(default_factory=list)
    runtime_exceptions: list[RuntimeException] = field(default_factory=list)
    received: int = 0
    last_time: float = 0.0
    error: str | None = None


class SecondaryClient:
    """Client of the secondary interface: keeps the newest robot state, sends scripts.

    The stream is read by a small thread of its own (10 Hz of 1.4 kB messages), so the
    client needs no task group held open across calls and never runs on the control loop."""

    def __init__(self, host: str, port: int = 30002, *, timeout: float = 2.0) -> None:
        self.host, self.port, self.timeout = host, port, timeout
        self.state = SecondaryState()
        self._sock: socket.socket | None = None
        self._reader = SecondaryReader()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    async def connect(self) -> None:
        try:
            with anyio.fail_after(self.timeout + 1.0):
                self._sock = await anyio.to_thread.run_sync(
                    lambda: socket.create_connection((self.host, self.port), timeout=self.timeout))
        except (OSError, TimeoutError) as exc:
            raise RtdeProtocolError(f"secondary interface {self.host}:{self.port}: cannot connect ({exc or 'timed out'})") from None
        self._sock.settimeout(0.2)

    def start(self) -> None:
        """Start reading messages in the background (until `aclose`)."""
        if self._sock is None:
            raise RtdeProtocolError("secondary interface: not connected")
        if self._thread is None:
            self._thread = threading.Thread(target=self._read_loop, name="urtune-secondary", daemon=True)
            self._thread.start()

    def _read_loop(self) -> None:
        sock = self._sock
        assert sock is not None
        try:
            while not self._stop.is_set():
                try:
                    data = sock.recv(65536)
                except socket.timeout:
                    continue
                except OSError:
                    data = b""
                if not data:
                    if not self._stop.is_set():
                        self.state.error = "secondary connection closed"
                        self._reader.eof()
                    return
                for mtype, body in self._reader.feed(data):
                    self._handle(decode_message(mtype, body))
        except RtdeProtocolError as exc:
            self.state.error = str(exc)

    async def run(self) -> None:
        """Read messages until the connection ends or the task is cancelled (task groups)."""
        self.start()
        try:
            while self._thread is not None and self._thread.is_alive():
                await anyio.sleep(0.01)
        finally:
            self._stop.set()

    def _handle(self, msg: RobotState | VersionMessage | TextMessage | RuntimeException | None) -> None:
        st = self.state
        if isinstance(msg, RobotState):
            st.mode = msg.mode or st.mode
            st.joints = msg.joints or st.joints
            st.safety_mode = msg.safety_mode if msg.safety_mode is not None else st.safety_mode
            st.received += 1
            st.last_time = time.monotonic()
        elif isinstance(msg, VersionMessage):
            st.version = msg
        elif isinstance(msg, TextMessage):
            st.messages.append(msg)
            del st.messages[:-100]
        elif isinstance(msg, RuntimeException):
            st.runtime_exceptions.append(msg)
            del st.runtime_exceptions[:-100]

    async def wait_for(self, predicate, timeout: float, what: str) -> None:
        """Wait until `predicate(state)` holds; RtdeProtocolError naming `what` after `timeout`."""
        with anyio.move_on_after(timeout):
            while not predicate(self.state):
                if self.state.error:
                    raise RtdeProtocolError(f"secondary interface: {self.state.error} while waiting for {what}")
                await anyio.sleep(0.002)
            return
        raise RtdeProtocolError(f"secondary interface: no {what} within {timeout:g} s")

    async def send_script(self, script: str) -> None:
        sock = self._sock
        if sock is None:
            raise RtdeProtocolError("secondary interface: not connected")
        try:
            await anyio.to_thread.run_sync(sock.sendall, script.encode("ascii"))
        except OSError as exc:
            raise RtdeProtocolError(f"secondary interface: cannot send the script ({exc or 'closed'})") from None

    async def aclose(self) -> None:
        self._stop.set()
        with anyio.CancelScope(shield=True):
            if self._thread is not None:
                await anyio.to_thread.run_sync(self._thread.join, 1.0)
                self._thread = None
            if self._sock is not None:
                try:
                    self._sock.close()
                except OSError:
                    pass
                self._sock = None
