"""The simulator's configuration: every parameter, with its default, unit and range."""

from __future__ import annotations

import math
from typing import Literal, Optional

from pydantic import Field, ValidationInfo, field_validator, model_validator

from urtune.engine.driver import DriverConfig

from .params import MODELS

__all__ = ["SimConfig", "POSES", "parse_pose"]

#: Named start poses (degrees): the paper's two test configurations.
POSES: dict[str, tuple[float, ...]] = {
    "paper1": (-80.0, -45.0, -50.0, -80.0, 260.0, -90.0),
    "paper2": (35.0, -102.0, -75.0, 90.0, -120.0, 110.0),
}


def parse_pose(value: str | list | tuple) -> tuple[float, ...]:
    """A pose name ("paper1", "paper2") or six joint angles in degrees → degrees."""
    if isinstance(value, (list, tuple)):
        parts = [str(v) for v in value]
    else:
        text = str(value).strip()
        if text.lower() in POSES:
            return POSES[text.lower()]
        parts = [p for p in text.replace(";", ",").split(",") if p.strip()]
    try:
        deg = tuple(float(p) for p in parts)
    except ValueError:
        raise ValueError(f"expected 'paper1', 'paper2' or six angles in degrees 'q1,...,q6', got {value!r}") from None
    if len(deg) != 6:
        raise ValueError(f"expected six joint angles in degrees, got {len(deg)}")
    if not all(math.isfinite(x) and -360.0 <= x <= 360.0 for x in deg):
        raise ValueError("joint angles must be finite and within [-360, 360] degrees")
    return deg


SixFloats = Optional[list[float]]

#: Physical range of each per-joint drivetrain option: (low, high, unit).
PER_JOINT_RANGES: dict[str, tuple[float, float, str]] = {
    "gear_ratio": (1.0, 1000.0, ""),
    "motor_inertia": (1e-6, 1e-2, "kg·m²"),
    "viscous": (0.0, 200.0, "N·m·s/rad"),
    "coulomb_torque": (0.0, 200.0, "N·m"),
    "torque_limit": (1.0, 5000.0, "N·m"),
}


class SimConfig(DriverConfig):
    """Pinocchio UR simulator options (`-o KEY=VALUE`). Lists are per joint, base first."""

    model: Literal[tuple(sorted(MODELS))] = Field("ur10", description="arm: ur3, ur5, ur10 (CB3) or ur3e, ur5e, ur10e")  # type: ignore[valid-type]
    rate: float = Field(500.0, ge=50.0, le=2000.0, description="controller rate, Hz (500 e-Series, 125 CB3)")
    pose: str = Field("paper1", description="start pose: paper1, paper2 or 'q1,...,q6' in degrees")
    payload: float = Field(0.0, ge=0.0, le=20.0, description="payload mass at the tool flange, kg")
    payload_com: float = Field(0.0, ge=0.0, le=0.5, description="payload centre of mass along the flange z axis, m")
    noise_std: float = Field(1e-3, ge=0.0, le=1.0, description="std of the measured joint velocity noise, rad/s (0 disables)")
    coulomb: float = Field(1.0, ge=0.0, le=10.0, description="scale of the Coulomb friction (0 disables)")
    coulomb_velocity: float = Field(0.005, gt=0.0, le=1.0, description="tanh smoothing velocity of Coulomb friction, rad/s")
    realtime: bool = Field(False, description="pace the simulation to the wall clock instead of virtual time")
    seed: int = Field(0, ge=0, description="seed of the measurement noise")
    latency: int = Field(1, ge=0, le=10, description="command latency of the robot's controller, cycles")
    stall_rate: float = Field(0.0, ge=0.0, le=10.0, description="client pauses per second of driver time (seeded, Poisson): "
                              "during each the robot runs the last command that arrived, as a real-time robot does when "
                              "its client pauses (0: never)")
    stall_ms: float = Field(100.0, gt=0.0, le=1000.0, description="length of each client pause, ms")
    command_filter: float = Field(30.0, ge=0.0, le=2000.0, description="corner of the controller's 2nd-order speed-command smoothing, "
                                                                       "rad/s (0 disables)")
    accel_limit: float = Field(40.0, gt=0.0, le=1000.0, description="joint acceleration limit of the speed command, rad/s²")
    servo_bandwidth: float = Field(20.0, gt=0.0, le=200.0, description="natural frequency of the robot's joint servo, rad/s")
    servo_damping: float = Field(0.5, gt=0.0, le=5.0, description="damping ratio of the robot's joint servo")
    friction_comp: float = Field(0.8, ge=0.0, le=1.5, description="fraction of the Coulomb friction the controller compensates (from the "
                                                                  "joint speed)")
    gravity_comp: float = Field(1.0, ge=0.0, le=1.5, description="gravity compensation of the robot's controller, fraction of the model's")
    encoder_bits: int = Field(18, ge=0, le=32, description="motor encoder resolution, bits per motor turn (0: no quantisation)")
    gear_ratio: SixFloats = Field(None, description="gear ratio per joint (default: model table, 101)")
    motor_inertia: SixFloats = Field(None, description="motor rotor inertia per joint, kg·m² motor side (default: model table)")
    viscous: SixFloats = Field(None, description="viscous friction per joint, N·m·s/rad (default: model table)")
    coulomb_torque: SixFloats = Field(None, description="Coulomb friction per joint, N·m (default: model table)")
    torque_limit: SixFloats = Field(None, description="joint torque limits, N·m (default: model table)")

    @field_validator("pose")
    @classmethod
    def _check_pose(cls, value: str) -> str:
        parse_pose(value)
        return value

    @field_validator("gear_ratio", "motor_inertia", "viscous", "coulomb_torque", "torque_limit")
    @classmethod
    def _six_in_range(cls, value: list[float] | None, info: ValidationInfo) -> list[float] | None:
        if value is None:
            return None
        if len(value) != 6:
            raise ValueError(f"expected 6 values (one per joint), got {len(value)}")
        lo, hi, unit = PER_JOINT_RANGES[info.field_name]
        bad = [f"joint {i + 1}: {v:g}" for i, v in enumerate(value) if not (math.isfinite(v) and lo <= v <= hi)]
        if bad:
            raise ValueError(f"each value must be within {lo:g} ≤ {info.field_name} ≤ {hi:g} {unit} ({', '.join(bad)})")
        return value

    @model_validator(mode="after")
    def _drivetrain_resolvable(self) -> "SimConfig":
        """The viscous time constant of every joint's drivetrain, (G²·Jm)/b, must span a few
        samples, or the simulated joint is not the physical one (and the integration diverges)."""
        p = MODELS[self.model]
        ts = 1.0 / self.rate
        for i in range(6):
            g = (self.gear_ratio or p.gear_ratio)[i]
            jm = (self.motor_inertia or p.motor_inertia)[i]
            b = (self.viscous or p.viscous)[i]
            if b > 0 and g * g * jm / b < 2 * ts:
                raise ValueError(
                    f"joint {i + 1}: drivetrain time constant gear_ratio²·motor_inertia/viscous = {g * g * jm / b:.3g} s "
                    f"is shorter than two samples ({2 * ts:.3g} s at {self.rate:g} Hz): lower viscous, or raise "
                    "motor_inertia, gear_ratio or rate")
        return self

    @property
    def pose_deg(self) -> tuple[float, ...]:
        """The start pose in degrees."""
        return parse_pose(self.pose)
