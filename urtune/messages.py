"""The message schema, defined once: what the engine, the MCAP recorder, the replay
driver and the zenoh bridge exchange.

Hot-path messages (`JointState`, `JointCommand`, `Reference`) are frozen slotted
dataclasses (cheap at 500 Hz); each has `to_json()` / `from_json()` and a JSON Schema
(`json_schema(cls)`) so a log or a bridge payload is self-describing. Floats survive the
JSON round trip exactly (Python's repr is shortest round-trip), which is what makes a
replay bit-identical.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, ClassVar, Literal, Mapping, cast, get_args

__all__ = [
    "JointState",
    "JointCommand",
    "Reference",
    "ExperimentEvent",
    "DriverInfo",
    "JointLimits",
    "MessageError",
    "json_schema",
    "result_json_schema",
    "load_object",
    "complex_json",
    "complex_value",
    "CHANNELS",
    "UR_JOINT_NAMES",
    "Capability",
    "CAPABILITIES",
    "ROBOT_MODES",
    "SAFETY_MODES",
]

UR_JOINT_NAMES: tuple[str, ...] = ("base", "shoulder", "elbow", "wrist1", "wrist2", "wrist3")

#: What a driver can declare about itself (`DriverInfo.capabilities`), a closed set:
#: "virtual_time" runs as fast as the engine asks, deterministic (a zenoh bridge serves it
#: lock-step); "truth" has `true_response` (the exact P and dP/dω, for comparison only);
#: "real_robot" moves real hardware (confirm first, record by default); "replay" answers
#: from a log; "linear" an exactly linear plant (no friction: the tests need no travel
#: offset); "sim" the Pinocchio simulator (informative: the engine does not branch on it).
Capability = Literal["virtual_time", "truth", "real_robot", "replay", "linear", "sim"]
CAPABILITIES: frozenset[str] = frozenset(get_args(Capability))

#: Robot modes a driver may report; only "running" allows motion.
ROBOT_MODES: tuple[str, ...] = (
    "disconnected", "confirm_safety", "booting", "power_off", "power_on", "idle",
    "backdrive", "running", "updating_firmware",
)
#: Safety modes a driver may report; only "normal" (and "reduced") allows motion.
SAFETY_MODES: tuple[str, ...] = (
    "normal", "reduced", "protective_stop", "recovery", "safeguard_stop",
    "system_emergency_stop", "robot_emergency_stop", "violation", "fault",
    "validate_joint_id", "undefined_safety_mode", "automatic_mode_safeguard_stop",
    "system_three_position_enabling_stop",
)


class MessageError(ValueError):
    """A payload that is not a valid message of the expected kind."""


def complex_json(z: complex | None) -> dict[str, float] | None:
    """A complex number as JSON, {"re", "im"} (the form of every complex in a result); None stays None."""
    if z is None:
        return None
    z = complex(z)
    return {"re": float(z.real), "im": float(z.imag)}


def complex_value(d: Any) -> complex | None:
    """The complex number of a JSON {"re", "im"} (or a plain number); None when absent or malformed."""
    if d is None or isinstance(d, bool):
        return None
    if isinstance(d, Mapping):
        try:
            return complex(float(d["re"]), float(d["im"]))
        except (KeyError, TypeError, ValueError):
            return None
    if isinstance(d, (int, float, complex)):
        return complex(d)
    re, im = getattr(d, "re", None), getattr(d, "im", None)  # a results.Complex
    return complex(re, im) if isinstance(re, (int, float)) and isinstance(im, (int, float)) else None


def _floats(name: str, value: Any, n: int | None = None) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)):
        raise MessageError(f"{name}: expected a list of numbers, got {type(value).__name__}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise MessageError(f"{name}: expected numbers, got {v!r}")
        f = float(v)
        if not math.isfinite(f):
            raise MessageError(f"{name}: non-finite value {v!r}")
        out.append(f)
    if n is not None and len(out) != n:
        raise MessageError(f"{name}: expected {n} values, got {len(out)}")
    return tuple(out)


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MessageError(f"{name}: expected a finite number, got {value!r}")
    return float(value)


def load_object(
    payload: bytes | str | Mapping[str, Any] | None, kind: str, error: type[Exception] = MessageError
) -> Mapping[str, Any]:
    """Parse a JSON object (or pass a mapping through); anything else raises `error` naming
    `kind`. Shared by the messages here and the zenoh bridge's own small payloads."""
    if isinstance(payload, Mapping):
        data = payload
    else:
        if not payload:
            raise error(f"{kind}: empty")
        try:
            data = json.loads(payload)
        except (ValueError, UnicodeDecodeError) as exc:
            raise error(f"{kind}: not JSON ({exc})") from None
    if not isinstance(data, Mapping):
        raise error(f"{kind}: expected a JSON object")
    return data


_load = load_object


_encode = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode


class _Json:
    """Shared JSON encoding for the message dataclasses (compact, NaN refused)."""

    KIND: ClassVar[str]

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = asdict(self)  # type: ignore[call-overload]
        return out

    def to_json(self) -> bytes:
        return _encode(self.to_dict()).encode()


@dataclass(frozen=True, slots=True)
class JointState(_Json):
    """One measurement of the arm, in driver time.

    `t` is the driver's clock (s): virtual time in sim and replay, the controller's
    timestamp on a real robot; never the engine's wall clock.

    `command_lag` is how many commands behind the robot ran in the cycle that produced this
    state: 0 when it applied the newest command written before it, 1 when that one came too
    late and the one before still ran, and so on (a real-time robot whose client paused; the
    control program's heartbeat echo says so). Lock-step drivers are never behind. It is
    left out of the JSON when 0, so such records stay as they were.
    """

    KIND: ClassVar[str] = "urtune.JointState"
    t: float
    q: tuple[float, ...]
    qd: tuple[float, ...]
    effort: tuple[float, ...] = ()
    robot_mode: str = "running"
    safety_mode: str = "normal"
    fault: str | None = None
    command_lag: int = 0

    def to_dict(self) -> dict[str, Any]:  # explicit: dataclasses.asdict is ~3× slower at 500 Hz
        d = {"t": self.t, "q": self.q, "qd": self.qd, "effort": self.effort, "robot_mode": self.robot_mode,
             "safety_mode": self.safety_mode, "fault": self.fault}
        if self.command_lag:
            d["command_lag"] = self.command_lag
        return d

    @property
    def ok(self) -> bool:
        """True when the robot reports it may move (running, normal/reduced, no fault)."""
        return (
            self.fault is None
            and self.robot_mode == "running"
            and self.safety_mode in ("normal", "reduced")
        )

    @classmethod
    def from_json(cls, payload: bytes | str | Mapping[str, Any]) -> "JointState":
        d = _load(payload, cls.KIND)
        try:
            q = _floats("q", d["q"])
            qd = _floats("qd", d["qd"], len(q))
            effort = _floats("effort", d.get("effort", ()))
            mode, safety, fault = d.get("robot_mode", "running"), d.get("safety_mode", "normal"), d.get("fault")
            if not isinstance(mode, str) or not isinstance(safety, str):
                raise MessageError("robot_mode/safety_mode: expected strings")
            if fault is not None and not isinstance(fault, str):
                raise MessageError("fault: expected a string or null")
            lag = d.get("command_lag", 0)
            if isinstance(lag, bool) or not isinstance(lag, int) or not 0 <= lag <= 1_000_000:
                raise MessageError("command_lag: expected an integer in 0..1000000")
            return cls(_number("t", d["t"]), q, qd, effort, mode, safety, fault, lag)
        except KeyError as exc:
            raise MessageError(f"{cls.KIND}: missing field {exc.args[0]!r}") from None


@dataclass(frozen=True, slots=True)
class JointCommand(_Json):
    """A joint-velocity command (rad/s) for every joint; joints not under test get 0.

    `t` is the time of the state this command answers, so a log pairs them exactly.
    """

    KIND: ClassVar[str] = "urtune.JointCommand"
    t: float
    qd: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"t": self.t, "qd": self.qd}

    @classmethod
    def from_json(cls, payload: bytes | str | Mapping[str, Any]) -> "JointCommand":
        d = _load(payload, cls.KIND)
        try:
            return cls(_number("t", d["t"]), _floats("qd", d["qd"]))
        except KeyError as exc:
            raise MessageError(f"{cls.KIND}: missing field {exc.args[0]!r}") from None


@dataclass(frozen=True, slots=True)
class Reference(_Json):
    """The reference the engine is tracking on the joint under test, and the phase."""

    KIND: ClassVar[str] = "urtune.Reference"
    t: float
    joint: int
    value: float
    phase: str

    def to_dict(self) -> dict[str, Any]:
        return {"t": self.t, "joint": self.joint, "value": self.value, "phase": self.phase}

    @classmethod
    def from_json(cls, payload: bytes | str | Mapping[str, Any]) -> "Reference":
        d = _load(payload, cls.KIND)
        try:
            return cls(_number("t", d["t"]), int(d["joint"]), _number("value", d["value"]), str(d["phase"]))
        except KeyError as exc:
            raise MessageError(f"{cls.KIND}: missing field {exc.args[0]!r}") from None


@dataclass(frozen=True, slots=True)
class ExperimentEvent(_Json):
    """A phase change, progress note or abort, with its reason and any numbers."""

    KIND: ClassVar[str] = "urtune.ExperimentEvent"
    t: float
    kind: str  # "phase" | "progress" | "abort" | "info" | "warning" | "result"
    phase: str
    message: str = ""
    data: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_json(cls, payload: bytes | str | Mapping[str, Any]) -> "ExperimentEvent":
        d = _load(payload, cls.KIND)
        try:
            data = d.get("data", {})
            if not isinstance(data, Mapping):
                raise MessageError("data: expected an object")
            return cls(_number("t", d["t"]), str(d["kind"]), str(d["phase"]), str(d.get("message", "")), dict(data))
        except KeyError as exc:
            raise MessageError(f"{cls.KIND}: missing field {exc.args[0]!r}") from None


@dataclass(frozen=True, slots=True)
class JointLimits(_Json):
    """Per-joint hard limits a driver declares (SI units); the engine never exceeds them."""

    KIND: ClassVar[str] = "urtune.JointLimits"
    velocity: tuple[float, ...]
    acceleration: tuple[float, ...]
    effort: tuple[float, ...]
    position_lower: tuple[float, ...]
    position_upper: tuple[float, ...]

    @classmethod
    def from_json(cls, payload: bytes | str | Mapping[str, Any]) -> "JointLimits":
        d = _load(payload, cls.KIND)
        try:
            return cls(*(_floats(f.name, d[f.name]) for f in fields(cls)))
        except KeyError as exc:
            raise MessageError(f"{cls.KIND}: missing field {exc.args[0]!r}") from None


@dataclass(frozen=True, slots=True)
class DriverInfo(_Json):
    """What a driver is: name, joints, sample period, limits and capabilities.

    Capabilities are a closed set (`Capability`, `CAPABILITIES`): an unknown one is a
    `MessageError` when the info is built, so a typo never silently turns a feature off.
    """

    KIND: ClassVar[str] = "urtune.DriverInfo"
    name: str
    joint_names: tuple[str, ...]
    period: float
    limits: JointLimits
    capabilities: tuple[Capability, ...] = ()
    model: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def __post_init__(self) -> None:
        unknown = [c for c in self.capabilities if c not in CAPABILITIES]
        if unknown:
            raise MessageError(f"capabilities: unknown {', '.join(map(repr, unknown))}; "
                               f"allowed: {', '.join(sorted(CAPABILITIES))}")

    def has(self, capability: Capability) -> bool:
        """Whether the driver declared `capability` (one of `CAPABILITIES`)."""
        if capability not in CAPABILITIES:
            raise ValueError(f"unknown capability {capability!r}; allowed: {', '.join(sorted(CAPABILITIES))}")
        return capability in self.capabilities

    @classmethod
    def from_json(cls, payload: bytes | str | Mapping[str, Any]) -> "DriverInfo":
        d = _load(payload, cls.KIND)
        try:
            names = d["joint_names"]
            caps = d.get("capabilities", ())
            if not isinstance(names, (list, tuple)) or not all(isinstance(n, str) for n in names):
                raise MessageError("joint_names: expected a list of strings")
            if not isinstance(caps, (list, tuple)) or not all(isinstance(c, str) for c in caps):
                raise MessageError("capabilities: expected a list of strings")
            extra = d.get("extra", {})
            if not isinstance(extra, Mapping):
                raise MessageError("extra: expected an object")
            return cls(
                str(d["name"]), tuple(names), _number("period", d["period"]),
                JointLimits.from_json(d["limits"]), cast("tuple[Capability, ...]", tuple(caps)), str(d.get("model", "")), dict(extra),
            )
        except KeyError as exc:
            raise MessageError(f"{cls.KIND}: missing field {exc.args[0]!r}") from None


_NUM_LIST = {"type": "array", "items": {"type": "number"}}
_SCHEMAS: dict[type, dict[str, Any]] = {
    JointState: {
        "type": "object",
        "required": ["t", "q", "qd"],
        "properties": {
            "t": {"type": "number", "description": "driver time, s"},
            "q": {**_NUM_LIST, "description": "joint positions, rad"},
            "qd": {**_NUM_LIST, "description": "joint velocities, rad/s"},
            "effort": {**_NUM_LIST, "description": "joint torques N·m (or currents A)"},
            "robot_mode": {"type": "string", "enum": list(ROBOT_MODES)},
            "safety_mode": {"type": "string", "enum": list(SAFETY_MODES)},
            "fault": {"type": ["string", "null"]},
            "command_lag": {"type": "integer", "minimum": 0, "maximum": 1000000,
                            "description": "commands the robot ran behind in this cycle (0, left out: none)"},
        },
    },
    JointCommand: {
        "type": "object",
        "required": ["t", "qd"],
        "properties": {
            "t": {"type": "number", "description": "time of the state answered, s"},
            "qd": {**_NUM_LIST, "description": "joint velocity command, rad/s"},
        },
    },
    Reference: {
        "type": "object",
        "required": ["t", "joint", "value", "phase"],
        "properties": {
            "t": {"type": "number"},
            "joint": {"type": "integer", "description": "0-based joint index"},
            "value": {"type": "number", "description": "reference velocity, rad/s"},
            "phase": {"type": "string"},
        },
    },
    ExperimentEvent: {
        "type": "object",
        "required": ["t", "kind", "phase"],
        "properties": {
            "t": {"type": "number"},
            "kind": {"type": "string", "enum": ["phase", "progress", "abort", "info", "warning", "result"]},
            "phase": {"type": "string"},
            "message": {"type": "string"},
            "data": {"type": "object"},
        },
    },
}
_SCHEMAS[JointLimits] = {
    "type": "object",
    "required": [f.name for f in fields(JointLimits)],
    "properties": {f.name: _NUM_LIST for f in fields(JointLimits)},
}
_SCHEMAS[DriverInfo] = {
    "type": "object",
    "required": ["name", "joint_names", "period", "limits"],
    "properties": {
        "name": {"type": "string"},
        "joint_names": {"type": "array", "items": {"type": "string"}},
        "period": {"type": "number", "description": "sample period, s"},
        "limits": _SCHEMAS[JointLimits],
        "capabilities": {"type": "array", "items": {"type": "string", "enum": sorted(CAPABILITIES)}},
        "model": {"type": "string"},
        "extra": {"type": "object"},
    },
}


def result_json_schema() -> dict[str, Any]:
    """The JSON Schema of a TuneResult (the result channel of logs and bridges), generated
    from the pydantic model itself so it cannot drift from what `tune` returns."""
    from urtune.results import TuneResult  # pydantic only; imported when a schema is wanted

    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **TuneResult.model_json_schema(),
            "title": "urtune.TuneResult"}


def json_schema(cls: type) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of one message kind, titled with its KIND."""
    schema = dict(_SCHEMAS[cls])
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": cls.KIND, **schema}  # type: ignore[attr-defined]


#: Standard channel (topic) names shared by the MCAP logs and the zenoh bridge (as
#: key suffixes). The result channel carries a `TuneResult` JSON document.
CHANNELS: dict[str, str] = {
    "state": "/urtune/joint_state",
    "command": "/urtune/command",
    "reference": "/urtune/reference",
    "event": "/urtune/event",
    "result": "/urtune/result",
}
