"""A textbook plant as a driver: one discrete LTI system per joint, velocity in, velocity out.

Each joint is P(s) = num(s)/den(s)·e^{−s·delay} (continuous coefficients, highest power
first), discretised with a zero-order hold at `rate`; the delay is rounded to whole
samples. The command written after state k is held over [k, k+1]; the measurement at k+1
sees it (state space x⁺ = A·x + B·u, y⁺ = C·x⁺ + D·u), so the exact sampled response is
P(z) = z^{−d}·(C·(zI − A)⁻¹·B + D·z⁻¹), which `true_response` returns with dP/dω.
For tests, demos, and trying the method on a plant whose answer is known.
"""

from __future__ import annotations

import math
import time
from typing import Any

import anyio
import numpy as np
from pydantic import Field, ValidationInfo, field_validator, model_validator

from urtune.engine.driver import Driver, DriverConfig
from urtune.errors import DriverError
from urtune.messages import UR_JOINT_NAMES, DriverInfo, JointCommand, JointLimits, JointState

__all__ = ["LtiDriver", "LtiConfig"]

#: The plant must be a physical joint: bounded order, coefficients, pole speed and gain.
MAX_ORDER = 8
COEFF_MIN, COEFF_MAX = 1e-12, 1e12
MAX_POLE = 1e6  # rad/s
MAX_GAIN = 1e3


class LtiConfig(DriverConfig):
    """Options of the `lti` driver (`-o KEY=VALUE`)."""

    num: list[float] = Field(default_factory=lambda: [2.0], description="numerator coefficients, highest power first")
    den: list[float] = Field(default_factory=lambda: [0.05, 1.0], description="denominator coefficients, highest power first")
    delay: float = Field(0.01, ge=0.0, le=1.0, description="input delay, s (rounded to whole samples)")
    rate: float = Field(500.0, ge=10.0, le=10000.0, description="sample rate, Hz")
    noise_std: float = Field(0.0, ge=0.0, le=1.0, description="std of the measured velocity noise, rad/s")
    seed: int = Field(0, ge=0, description="seed of the noise generator")
    realtime: bool = Field(False, description="pace to the wall clock instead of virtual time")
    max_velocity: float = Field(3.15, gt=0, le=10.0, description="declared joint velocity limit, rad/s")
    max_acceleration: float = Field(40.0, gt=0, le=1000.0, description="declared joint acceleration limit, rad/s²")

    @field_validator("num", "den")
    @classmethod
    def _coefficients(cls, v: list[float], info: ValidationInfo) -> list[float]:
        if not 1 <= len(v) <= MAX_ORDER + 1:
            raise ValueError(f"expected 1 to {MAX_ORDER + 1} coefficients, got {len(v)}")
        bad = [c for c in v if c != 0 and not COEFF_MIN <= abs(c) <= COEFF_MAX]
        if bad:
            raise ValueError(f"each non-zero coefficient must be within {COEFF_MIN:g} ≤ |c| ≤ {COEFF_MAX:g} "
                             f"(got {bad[0]:g})")
        if info.field_name == "den" and v[0] == 0:
            raise ValueError("den: leading coefficient must be non-zero")
        return v

    @model_validator(mode="after")
    def _proper(self) -> "LtiConfig":
        num = np.trim_zeros(np.asarray(self.num, float), "f")
        if num.size == 0:
            raise ValueError("num: must not be all zeros")
        if num.size > len(self.den):
            raise ValueError(f"num has degree {num.size - 1} > den degree {len(self.den) - 1}: the plant must be proper")
        poles = np.roots(self.den)
        if not np.all(np.isfinite(poles)):
            raise ValueError("den: the poles cannot be computed (coefficients too far apart)")
        if np.any(poles.real > 1e-9):
            raise ValueError(f"den: unstable plant (poles {np.round(poles, 4).tolist()}); the sine test needs a stable loop")
        fastest = float(np.max(np.abs(poles))) if poles.size else 0.0
        if fastest > MAX_POLE:
            raise ValueError(f"den: a pole at {fastest:.3g} rad/s is beyond {MAX_POLE:g} rad/s: not a physical joint "
                             "(drop the fast pole: it is a static gain at any sample rate)")
        k = float(np.polyval(num, 0.0) / self.den[-1]) if self.den[-1] != 0 else math.inf
        if self.den[-1] != 0 and not abs(k) <= MAX_GAIN:
            raise ValueError(f"num/den: static gain {k:.3g} beyond ±{MAX_GAIN:g} (rad/s per rad/s)")
        return self


class LtiDriver(Driver):
    """Six identical discrete LTI joints; deterministic in virtual time, or paced."""

    name = "lti"
    Config = LtiConfig

    def __init__(self, config: LtiConfig | dict[str, Any] | None = None, **options: Any) -> None:
        super().__init__(config, **options)
        self.config: LtiConfig

    async def connect(self) -> None:
        from scipy.signal import cont2discrete, tf2ss

        cfg = self.config
        self.ts = 1.0 / cfg.rate
        a, b, c, d, _ = cont2discrete(tf2ss(cfg.num, cfg.den), self.ts, method="zoh")
        self.A, self.B, self.C, self.D = (np.asarray(m, float) for m in (a, b, c, d))
        self.d = int(round(cfg.delay / self.ts))
        n = len(UR_JOINT_NAMES)
        self.x = np.zeros((self.A.shape[0], n))
        self.y = np.zeros(n)
        self.q = np.zeros(n)
        self.fifo = [np.zeros(n) for _ in range(self.d)]
        self.u = np.zeros(n)
        self.k = -1
        self.rng = np.random.default_rng(cfg.seed)
        self._t0 = time.monotonic()
        caps = ("truth", "linear") if cfg.realtime else ("virtual_time", "truth", "linear")
        self._info = DriverInfo(
            name="lti",
            joint_names=UR_JOINT_NAMES,
            period=self.ts,
            limits=JointLimits(
                velocity=(cfg.max_velocity,) * n, acceleration=(cfg.max_acceleration,) * n, effort=(),
                position_lower=(-2 * math.pi,) * n, position_upper=(2 * math.pi,) * n,
            ),
            capabilities=caps,
            model=f"P(s) = {cfg.num}/{cfg.den}·e^(-{cfg.delay}s), ZOH at {cfg.rate:g} Hz, delay {self.d} samples",
            extra={"num": list(cfg.num), "den": list(cfg.den), "delay_samples": self.d, "noise_std": cfg.noise_std},
        )

    def _measure(self) -> JointState:
        qd = self.y + (self.rng.standard_normal(self.y.size) * self.config.noise_std if self.config.noise_std else 0.0)
        return JointState(self.k * self.ts, tuple(self.q.tolist()), tuple(np.asarray(qd, float).tolist()), ())

    async def read(self) -> JointState:
        if self.k >= 0:
            u = self.u
            if self.d:
                self.fifo.append(u)
                u = self.fifo.pop(0)
            self.q = self.q + self.ts * self.y  # position integrates the velocity held over the step
            self.x = self.A @ self.x + self.B @ u[None, :]
            self.y = (self.C @ self.x + self.D @ u[None, :])[0]
        self.k += 1
        if self.config.realtime:
            due = self._t0 + self.k * self.ts
            delay = due - time.monotonic()
            await anyio.sleep(max(delay, 0.0))  # a behind-schedule loop still yields (Ctrl-C, cancellation)
        return self._measure()

    async def write(self, command: JointCommand) -> None:
        if len(command.qd) != self.y.size:
            raise DriverError(f"command has {len(command.qd)} joints, the lti driver has {self.y.size}")
        self.u = np.asarray(command.qd, float)

    async def stop(self) -> None:
        if hasattr(self, "u"):
            self.u = np.zeros_like(self.u)

    async def true_response_matrix(self, joints: Any, omega: np.ndarray, *, frictionless: bool = False) -> np.ndarray:
        """The joints are independent copies of one plant: P on the diagonal, 0 elsewhere
        (`frictionless` changes nothing: the plant is linear)."""
        idx = [int(j) for j in joints]
        if not idx or len(set(idx)) != len(idx) or not all(0 <= j < self.y.size for j in idx):
            raise ValueError(f"joints must be distinct indices 0..{self.y.size - 1}, got {list(joints)}")
        P, _ = await self.true_response(idx[0], omega)
        return P[:, None, None] * np.eye(len(idx))[None, :, :]

    async def true_response(self, joint: int, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = np.atleast_1d(np.asarray(omega, float))
        z = np.exp(1j * w * self.ts)
        n = self.A.shape[0]
        I = np.eye(n)
        P = np.empty(w.size, complex)
        dP = np.empty(w.size, complex)
        c, b, dd = self.C[0], self.B[:, 0], self.D[0, 0]
        for i, zi in enumerate(z):
            R = np.linalg.solve(zi * I - self.A, b) if n else np.zeros(0)
            core = (c @ R if n else 0.0) + dd / zi
            dcore = (-(c @ np.linalg.solve(zi * I - self.A, R)) if n else 0.0) - dd / zi**2
            zd = zi ** (-self.d)
            P[i] = zd * core
            dPdz = -self.d * zi ** (-self.d - 1) * core + zd * dcore
            dP[i] = dPdz * 1j * self.ts * zi
        return P, dP
