"""`SimDriver`: the Pinocchio UR simulator behind the urtune driver contract."""

from __future__ import annotations

import math
import time
from typing import Any, ClassVar, Sequence

import anyio
import numpy as np

from urtune.engine.driver import Driver
from urtune.errors import DriverError
from urtune.messages import UR_JOINT_NAMES, DriverInfo, JointCommand, JointLimits, JointState

from .config import SimConfig
from .core import SimCore

__all__ = ["SimDriver"]


class SimDriver(Driver):
    """A simulated UR arm (default UR10) with its own speed controller, in virtual time."""

    name: ClassVar[str] = "sim"
    Config: ClassVar[type[SimConfig]] = SimConfig
    config: SimConfig

    def __init__(self, config: Any = None, **options: Any) -> None:
        super().__init__(config, **options)
        self.core: SimCore | None = None
        self._first = True
        self._t0_wall = 0.0
        self._lin_cache: dict = {}
        self._lag = 0  # commands written during the current client pause (the robot runs the older one)
        self._stall: tuple[float, float] = (math.inf, math.inf)
        self._stall_rng: np.random.Generator | None = None

    # -- contract ------------------------------------------------------------------
    async def connect(self) -> None:
        """Build the model and put the arm at rest at the start pose."""
        core = SimCore(self.config)
        self.core = core
        self._first = True
        self._realtime = bool(self.config.realtime)
        self._lag = 0
        self._stall_rng = None
        self._stall = (math.inf, math.inf)
        if self.config.stall_rate > 0:  # its own stream: the noise realisation stays the seed's
            self._stall_rng = np.random.default_rng([self.config.seed, 0x57A11])
            self._stall = self._next_stall(0.0)
        p = core.params
        limits = JointLimits(
            velocity=tuple(core.velocity_limit.tolist()),
            acceleration=(float(self.config.accel_limit),) * 6,
            effort=tuple(core.torque_limit.tolist()),
            position_lower=(-2 * np.pi,) * 6,
            position_upper=(2 * np.pi,) * 6,
        )
        caps = ["truth", "sim"] + ([] if self.config.realtime else ["virtual_time"])
        self._info = DriverInfo(
            name=self.name, joint_names=UR_JOINT_NAMES, period=core.ts, limits=limits,
            capabilities=tuple(caps), model=p.name,
            extra={"series": p.series, "pose_deg": list(self.config.pose_deg), "source": p.source,
                   "latency_cycles": self.config.latency, "servo_bandwidth": self.config.servo_bandwidth},
        )

    def _state(self) -> JointState:
        c = self.core
        return JointState(c.k * c.ts, tuple(c.q.tolist()), tuple(c.y.tolist()), tuple(c.tau.tolist()),
                          command_lag=self._lag)

    def _next_stall(self, after: float) -> tuple[float, float]:
        """The next client pause (start, end) in driver time, s."""
        assert self._stall_rng is not None
        start = after + float(self._stall_rng.exponential(1.0 / self.config.stall_rate))
        return start, start + self.config.stall_ms / 1000.0

    def _stalled(self, t: float) -> bool:
        """Whether the command written for the cycle after `t` arrives too late."""
        while t >= self._stall[1]:
            self._stall = self._next_stall(self._stall[1])
        return t >= self._stall[0]

    async def read(self) -> JointState:
        """The next state: the first call returns t=0 unmoved, later calls step one period."""
        c = self.core
        if c is None:
            raise DriverError("sim: read() before connect()")
        if self._first:
            self._first = False
            self._t0_wall = time.perf_counter()
            return self._state()
        c.step()
        if self._realtime:
            delay = self._t0_wall + c.k * c.ts - time.perf_counter()
            await anyio.sleep(max(delay, 0.0))  # a behind-schedule loop still yields (Ctrl-C, cancellation)
        return self._state()

    async def write(self, command: JointCommand) -> None:
        """Joint velocities (rad/s) for the next cycle, clipped to the joint speed limits."""
        c = self.core
        if c is None:
            raise DriverError("sim: write() before connect()")
        qd = command.qd
        if len(qd) != 6:
            raise DriverError(f"sim: expected 6 joint velocities, got {len(qd)}")
        if self._stall_rng is not None and self._stalled(c.k * c.ts):
            self._lag += 1  # arrives after its cycle: the robot keeps running the older command
            return
        self._lag = 0
        c.cmd = qd

    async def stop(self) -> None:
        """Command zero velocity: the controller decelerates within its acceleration limit."""
        if self.core is not None:
            self.core.set_command((0.0,) * 6)

    async def close(self) -> None:
        """Nothing to release; the model stays for inspection."""

    # -- truth ---------------------------------------------------------------------
    def linear_model(self, q: np.ndarray | None = None, joint: int | Sequence[int] | None = None, *,
                     frictionless: bool = False):
        """The linearised sampled closed model at pose q (default: the current pose) as a
        test of `joint` sees it — or of several joints travelling together: their friction
        out, the held joints' in (see truth.py); every joint's out if `frictionless`."""
        from .truth import linear_core, linearise

        if self.core is None:
            raise DriverError("sim: true_response needs connect() first")
        q = self.core.q.copy() if q is None else np.asarray(q, dtype=float)
        moving = None if frictionless or joint is None else (
            (int(joint),) if isinstance(joint, (int, np.integer)) else tuple(sorted({int(j) for j in joint})))
        key = (moving, tuple(q.tolist()))
        cached = self._lin_cache.get(key)
        if cached is not None:
            return cached
        if len(self._lin_cache) > 16:
            self._lin_cache.clear()
        lin = self._lin_cache[key] = linearise(linear_core(self.config, moving, frictionless=moving is None), q)
        return lin

    def true_response_sync(self, joint: int, omega) -> tuple[np.ndarray, np.ndarray]:
        """P(e^{jωTs}) and dP/dω (complex arrays) from the velocity command of `joint`
        (0-based) to its measured velocity, at the current pose."""
        if not 0 <= int(joint) < 6:
            raise ValueError(f"joint index must be 0..5, got {joint}")
        return self.linear_model(joint=int(joint)).response(int(joint), omega)

    async def true_response(self, joint: int, omega) -> tuple[np.ndarray, np.ndarray]:
        """Exact small-signal response of the sampled closed model (see `truth.py`)."""
        return self.true_response_sync(joint, omega)

    def true_response_matrix_sync(self, joints: Sequence[int], omega, *, frictionless: bool = False) -> np.ndarray:
        """P(e^{jωTs}) from the velocity commands of `joints` (0-based) to their measured
        velocities at the current pose, shape (len(omega), n, n) ([k, i, m]: command of
        joints[m] → velocity of joints[i]): the tuned joints travelling (their friction out),
        the others held (theirs kept), or every joint's friction out if `frictionless`."""
        idx = [int(j) for j in joints]
        if not idx or len(set(idx)) != len(idx) or not all(0 <= j < 6 for j in idx):
            raise ValueError(f"joints must be distinct indices 0..5, got {list(joints)}")
        return self.linear_model(joint=idx, frictionless=frictionless).response_matrix(omega, idx)

    async def true_response_matrix(self, joints: Sequence[int], omega, *, frictionless: bool = False) -> np.ndarray:
        """The small-signal frequency-response matrix of the tuned joints (see the sync form)."""
        return self.true_response_matrix_sync(joints, omega, frictionless=frictionless)
