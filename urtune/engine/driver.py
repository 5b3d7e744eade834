"""The driver contract: the one thing the engine knows about a robot.

A driver is an async context manager. Per controller cycle the engine calls
`state = await driver.read()` (the next measurement, in driver time) and then
`await driver.write(JointCommand(...))` (joint velocities for the next cycle). Virtual-time
drivers (sim, lti, replay) advance one period per `read()` using the last command written;
real drivers block in `read()` until the robot's next package arrives.

`async with driver:` connects, and on *every* exit (normal, error, cancellation, Ctrl-C)
commands the arm to stop, shielded from cancellation, before closing.
"""

from __future__ import annotations

import abc
import types
import typing
from typing import TYPE_CHECKING, Any, Callable, ClassVar, Mapping, Protocol, runtime_checkable

import anyio
import numpy as np
from pydantic import ConfigDict, ValidationError, model_validator

from urtune.errors import ConfigError, format_validation_error
from urtune.inputs import InputModel
from urtune.messages import DriverInfo, JointCommand, JointState

if TYPE_CHECKING:  # the engine's taps import this module
    from urtune.engine.taps import TapSet
    from urtune.results import TuneResult
    from urtune.spec import TuneSpec

__all__ = ["Driver", "DriverConfig", "RemoteTuner", "format_validation_error", "STOP_HOOKS"]

#: Called (no arguments) each time a driver's shielded stop on exit has run: the CLI's
#: interrupt watchdog counts its grace period from there.
STOP_HOOKS: list[Callable[[], None]] = []


def _is_sequence_type(annotation: Any) -> bool:
    origin = typing.get_origin(annotation)
    if origin in (list, tuple):
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_is_sequence_type(a) for a in typing.get_args(annotation))
    return annotation in (list, tuple)


class DriverConfig(InputModel):
    """Base of every driver's configuration: unknown keys are rejected, numbers must be
    finite and are never booleans (`InputModel`), and a list-valued field accepts a
    comma-separated string, so `-o den=0.05,1` works from the CLI."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, validate_assignment=True, frozen=False)

    @model_validator(mode="before")
    @classmethod
    def _split_comma_lists(cls, data: Any) -> Any:
        if not isinstance(data, Mapping):
            return data
        out = dict(data)
        for name, value in out.items():
            f = cls.model_fields.get(name)
            if f is not None and isinstance(value, str) and _is_sequence_type(f.annotation):
                out[name] = [v.strip() for v in value.split(",") if v.strip()]
        return out

    @classmethod
    def from_options(cls, options: Mapping[str, Any], *, driver: str = "") -> "DriverConfig":
        """Validate `-o KEY=VALUE` options; a bad key or value raises ConfigError naming it."""
        try:
            return cls.model_validate(dict(options))
        except ValidationError as exc:
            where = f"driver {driver!r} option " if driver else "option "
            raise ConfigError(format_validation_error(exc, prefix=where, model=cls)) from None


@runtime_checkable
class RemoteTuner(Protocol):
    """A driver that runs the whole tune at the edge, next to the robot (the zenoh driver
    of a real-time robot: a 500 Hz loop never crosses the network). `urtune tune` hands it
    the spec instead of driving the robot cycle by cycle (`Driver.remote_tuner`)."""

    async def tune_at_edge(self, spec: "TuneSpec", *, events: Callable[[Any], None] | None = None,
                           taps: "TapSet | None" = None,
                           on_abort: Callable[[dict[str, Any]], None] | None = None) -> "TuneResult":
        """Run `urtune.tune(spec)` where the robot is; the TuneResult, or the engine's error
        (`on_abort` receives the partial record the edge kept when the run is interrupted)."""
        ...


class Driver(abc.ABC):
    """Base class of every driver. Subclasses set `name` and `Config` and implement
    `connect`, `read`, `write`, `stop` and `close`; `info` is valid after `connect`. The
    optional members below have defaults that mean "not supported"; a wrapping driver
    (`TappedDriver`, the bridge's edge driver) forwards them to the driver it wraps."""

    name: ClassVar[str] = "driver"
    Config: ClassVar[type[DriverConfig]] = DriverConfig

    #: The taps watching this driver (a `TappedDriver` sets its own; the engine reports
    #: references, events and the result to them). None: nobody is watching.
    taps: "TapSet | None" = None

    def __init__(self, config: DriverConfig | Mapping[str, Any] | None = None, **options: Any) -> None:
        if config is None or isinstance(config, Mapping):
            config = self.Config.from_options({**dict(config or {}), **options}, driver=self.name)
        elif options:
            config = config.model_copy(update=options)
        self.config = config
        self._info: DriverInfo | None = None

    # -- the contract ---------------------------------------------------------------
    @property
    def info(self) -> DriverInfo:
        """Name, joints, sample period, limits and capabilities (after `connect`)."""
        if self._info is None:
            raise RuntimeError(f"driver {self.name!r}: info is available after connect()")
        return self._info

    @abc.abstractmethod
    async def connect(self) -> None:
        """Open the connection / build the model; must set `self._info`."""

    @abc.abstractmethod
    async def read(self) -> JointState:
        """The next joint state (one controller cycle after the previous one)."""

    @abc.abstractmethod
    async def write(self, command: JointCommand) -> None:
        """Joint-velocity command for the next cycle (rad/s, all joints)."""

    @abc.abstractmethod
    async def stop(self) -> None:
        """Command the arm to stop (zero velocity, decelerating within limits)."""

    async def close(self) -> None:  # noqa: B027  (optional: a driver with nothing to release keeps it)
        """Release the connection. Called after `stop` on every exit."""

    # -- optional capabilities -------------------------------------------------------
    async def true_response(self, joint: int, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact small-signal response P(e^{jωTs}) and dP/dω from the velocity command to
        the measured velocity of `joint` at the current pose (drivers with "truth")."""
        raise NotImplementedError(f"driver {self.name!r} does not know its true response")

    async def true_response_matrix(self, joints: typing.Sequence[int], omega: np.ndarray, *,
                                   frictionless: bool = False) -> np.ndarray:
        """Exact small-signal frequency-response matrix P(e^{jωTs}) of several joints, shape
        (len(omega), n, n), [k, i, m] from the velocity command of joints[m] to the measured
        velocity of joints[i]: with those joints travelling and the others held (the joint
        survey's conditions), or with every joint's friction out if `frictionless` (drivers
        with "truth" that know their coupling)."""
        raise NotImplementedError(f"driver {self.name!r} does not know its true response matrix")

    def suggested_spec(self) -> dict[str, Any] | None:
        """TuneSpec fields this driver recommends (the replay driver: the recorded spec)."""
        return None

    def check_ready(self) -> None:  # noqa: B027  (optional: a simulation is always ready)
        """Refuse to move unless the robot can take commands now (a real robot: its modes,
        its speed slider, no program of its own running): raise SafetyError("refusing to
        move: …", exit 2) naming each condition not met. The CLI calls it after connecting and
        before the confirmation, the engine again before its first command; nothing moves."""

    def recorded_cycles(self, phase: str, run: int, joint: int) -> int | None:
        """How many cycles a recorded session spent in joint `joint`'s `run`-th run (0-based)
        of `phase` (the replay driver), so that a hold which outlasted its plan in real time — the
        computation took longer — is replayed as long; None: nothing recorded (every other
        driver)."""
        return None

    def stats(self) -> dict[str, Any] | None:
        """The driver's own counters for the result's `timing.driver` (the RTDE driver:
        latency, missed cycles, packages); None: it keeps none."""
        return None

    def remote_tuner(self) -> RemoteTuner | None:
        """Who runs a tune of this robot at the edge (see `RemoteTuner`), or None to be
        driven cycle by cycle from here (every driver but a zenoh robot in real time)."""
        return None

    @classmethod
    async def expand(cls, config: DriverConfig) -> list[DriverConfig]:
        """One config per robot the config names. A fleet driver (zenoh with a wildcard
        `robot`) returns several and the CLI tunes them concurrently; most return [config]."""
        return [config]

    #: True for drivers that move real hardware (confirmation asked, recorded by default);
    #: None when only the connection tells (a bridged robot): then `info` carries the
    #: "real_robot" capability and the instance sets `real_robot` on connect.
    real_robot: ClassVar[bool | None] = False

    # -- context manager: stop always runs -----------------------------------------
    async def __aenter__(self) -> "Driver":
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        with anyio.CancelScope(shield=True):
            try:
                await self.stop()
            finally:
                for hook in list(STOP_HOOKS):
                    hook()
                await self.close()
