"""What moves the emulated arm: any virtual-time urtune driver (the Pinocchio simulator by
default), stepped one controller cycle per tick with the velocity command of that cycle."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Protocol

from urtune.engine.driver import Driver
from urtune.errors import ConfigError
from urtune.messages import JointCommand, JointState

__all__ = ["Backend", "Snapshot", "DriverBackend", "KinematicBackend", "make_backend"]


@dataclass(frozen=True, slots=True)
class Snapshot:
    """The arm after one cycle: time, positions, velocities, efforts (N·m), commands."""

    t: float
    q: tuple[float, ...]
    qd: tuple[float, ...]
    effort: tuple[float, ...]
    qd_cmd: tuple[float, ...]


class Backend(Protocol):
    """The small interface the emulator needs from a simulator."""

    period: float
    name: str

    async def start(self) -> Snapshot: ...
    async def step(self, qd_cmd: tuple[float, ...]) -> Snapshot: ...
    async def close(self) -> None: ...


class DriverBackend:
    """Steps a virtual-time urtune driver: write the command, read the next state."""

    def __init__(self, driver: Driver) -> None:
        self.driver = driver
        self.name = driver.name
        self.period = 0.0
        self._t = 0.0

    async def start(self) -> Snapshot:
        await self.driver.connect()
        info = self.driver.info
        if not info.has("virtual_time"):
            raise ConfigError(f"emulator backend {info.name!r} is not a virtual-time driver")
        self.period = info.period
        s = await self.driver.read()
        return self._snap(s, (0.0,) * len(s.q))

    async def step(self, qd_cmd: tuple[float, ...]) -> Snapshot:
        await self.driver.write(JointCommand(self._t, qd_cmd))
        return self._snap(await self.driver.read(), qd_cmd)

    def _snap(self, s: JointState, cmd: tuple[float, ...]) -> Snapshot:
        self._t = s.t
        n = len(s.q)
        return Snapshot(s.t, s.q, s.qd, s.effort if len(s.effort) == n else (0.0,) * n, cmd)

    async def close(self) -> None:
        try:
            await self.driver.stop()
        finally:
            await self.driver.close()


class KinematicBackend:
    """A cheap stand-in arm: each joint's velocity follows the command with a first-order
    lag (time constant `tau`) and one cycle of latency. For protocol tests that need no
    physics; the emulator uses the simulator unless asked otherwise."""

    name = "kinematic"

    def __init__(self, rate: float = 500.0, q0: tuple[float, ...] | None = None, tau: float = 0.02) -> None:
        self.period = 1.0 / rate
        self.q = list(q0 or tuple(math.radians(d) for d in (-80, -45, -50, -80, 260, -90)))
        self.qd = [0.0] * 6
        self._pending = (0.0,) * 6
        self._a = math.exp(-self.period / tau)
        self.k = 0

    async def start(self) -> Snapshot:
        return Snapshot(0.0, tuple(self.q), tuple(self.qd), (0.0,) * 6, (0.0,) * 6)

    async def step(self, qd_cmd: tuple[float, ...]) -> Snapshot:
        cmd, self._pending = self._pending, tuple(qd_cmd)
        a = self._a
        for i in range(6):
            self.qd[i] = a * self.qd[i] + (1.0 - a) * cmd[i]
            self.q[i] += self.qd[i] * self.period
        self.k += 1
        return Snapshot(self.k * self.period, tuple(self.q), tuple(self.qd), (0.0,) * 6, tuple(qd_cmd))

    async def close(self) -> None:
        return None


def make_backend(name: str, options: Mapping[str, Any], rate: float) -> Backend:
    """`sim` (default: the Pinocchio simulator at the controller rate) or `kinematic`."""
    if name == "kinematic":
        extra = set(options) - {"tau"}
        if extra:
            raise ConfigError(f"kinematic backend: unknown options {sorted(extra)}")
        return KinematicBackend(rate, tau=float(options.get("tau", 0.02)))
    from urtune.engine import registry

    cls = registry.load(registry.DRIVERS, name)
    if not (isinstance(cls, type) and issubclass(cls, Driver)):
        raise ConfigError(f"emulator backend {name!r} is not an urtune driver")
    opts = dict(options)
    fields = cls.Config.model_fields
    if "rate" in fields:
        opts.setdefault("rate", rate)
    if "realtime" in fields:
        opts["realtime"] = False  # the emulator paces itself
    return DriverBackend(cls(cls.Config.from_options(opts, driver=name)))
