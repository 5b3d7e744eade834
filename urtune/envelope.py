"""The motion envelope: the peak velocity and acceleration a run may reach, phase by phase
(travel ramps, survey, sine, validation steps, the PID's own commands, the returns), worked
out once, before motion, by `motion_envelope` — what the confirmation announces, what
`TuneSpec.check_against` holds to the limits, and what the engine enforces while it runs
(commands clamped to `command_velocity`, a measured velocity beyond `peak_velocity` aborts).

Plain arithmetic on numbers (no spec, no driver): the contract's own, importable anywhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Envelope", "PhaseEnvelope", "motion_envelope", "SERVO_OVERSHOOT", "PID_RANGE", "SURVEY_PEAK",
           "RETURN_GAIN", "RETURN_MIN_SPEED", "exceeds"]

#: The robot's own velocity servo may overshoot a velocity command by this fraction (the
#: simulated UR10's step overshoots 12 %): the measured peak is bounded by (1 + this)·command.
SERVO_OVERSHOOT = 0.3
#: The PID's command during a validation step stays within ±PID_RANGE·step of the travel
#: velocity (its own output limits; anti-windup tracks what was sent): a velocity loop around
#: a unit-gain servo that needs more than three steps of command is not a sane design.
PID_RANGE = 3.0
#: Peak of the survey's multisine reference at the default amplitude, rad/s (scaled with it).
SURVEY_PEAK = 0.1
#: The return to the start pose: command −RETURN_GAIN·(q − q0), no faster than the travel
#: and a step of the robot's own controller, v0 + step (never below RETURN_MIN_SPEED, never
#: above half the velocity limit).
RETURN_GAIN = 2.0
RETURN_MIN_SPEED = 0.05
#: Where floats meet a limit (0.1 + 0.2 against 0.3): equal within this relative tolerance.
FLOAT_TOLERANCE = 1e-9
#: A sane loop's sensitivity bound, used for the closed-loop phases' commands (|C·e| ≤ 2·C·|w|);
#: the monitor aborts a run whose command would pass the announced peak.
SENSITIVITY_BOUND = 2.0


def exceeds(value: float, limit: float) -> bool:
    """value > limit beyond FLOAT_TOLERANCE (0.30000000000000004 does not exceed 0.3)."""
    return value > limit + FLOAT_TOLERANCE * max(abs(limit), 1e-300)


@dataclass(frozen=True)
class PhaseEnvelope:
    """One kind of phase: its peak commanded velocity and commanded acceleration."""

    command_velocity: float  # rad/s, |u| at most
    command_acceleration: float  # rad/s², |du/dt| at most
    what: str

    def to_dict(self) -> dict[str, Any]:
        return {"command_velocity": self.command_velocity, "command_acceleration": self.command_acceleration,
                "what": self.what}


@dataclass(frozen=True)
class Envelope:
    """What a run may do, announced before it moves and enforced while it runs."""

    phases: dict[str, PhaseEnvelope]
    velocity_limit: float
    acceleration_limit: float
    pid_range: float  # the PID's command range around the travel velocity, rad/s
    return_speed: float  # the returns' velocity cap, rad/s
    noise_allowance: float = field(default=0.0)  # set after the pre-roll: 6σ of the measured velocity

    @property
    def command_velocity(self) -> float:
        """The largest command any phase sends, rad/s (the engine clamps every command to it)."""
        return min(max(p.command_velocity for p in self.phases.values()), self.velocity_limit)

    @property
    def peak_velocity(self) -> float:
        """The announced peak joint velocity, rad/s: the largest command and the servo's
        overshoot on it, at most the velocity limit (any joint measured faster than this,
        beyond its noise, aborts the run: the figure holds because it is enforced)."""
        return min((1.0 + SERVO_OVERSHOOT) * self.command_velocity, self.velocity_limit)

    @property
    def planned_acceleration(self) -> float:
        """The largest commanded acceleration the phases plan, rad/s² (noise on a closed loop's
        command adds to it: the figure is the plan's, not a bound)."""
        return min(max(p.command_acceleration for p in self.phases.values()), self.acceleration_limit)

    @property
    def peak_acceleration(self) -> float:
        """The announced peak commanded acceleration, rad/s²: the acceleration limit, which the
        engine clamps every command to (a velocity step reaches it; a closed loop's command
        carries C·noise, whose rate no plan bounds)."""
        return self.acceleration_limit

    @property
    def fastest(self) -> str:
        """The phase whose command sets the peak."""
        return max(self.phases, key=lambda k: self.phases[k].command_velocity)

    def to_dict(self) -> dict[str, Any]:
        return {"peak_velocity": self.peak_velocity, "peak_acceleration": self.peak_acceleration,
                "planned_acceleration": self.planned_acceleration,
                "command_velocity": self.command_velocity, "pid_range": self.pid_range,
                "return_speed": self.return_speed, "fastest": self.fastest,
                "phases": {k: v.to_dict() for k, v in self.phases.items()}}


def motion_envelope(*, period: float, v0: float, amplitude: float, omega_max: float, test_gain: float,
                    step: float, velocity_limit: float, acceleration_limit: float, ramp: float,
                    sine: bool = True, survey: bool = True, steps: bool = True, pid: bool = True,
                    returns: bool = True) -> Envelope:
    """Every phase's peak commanded velocity and acceleration, for a run travelling at ±v0
    (0: at rest), with a sine of amplitude A up to ω̄ = omega_max, the survey, steps of
    `step` (the PID's within ±PID_RANGE·step), and the returns; which phases run is given.

    The commands: a travel ramp reaches v0 (raised cosine over `ramp`: slope π·Δv/(2·ramp));
    the closed-loop phases send v0 + C·e with |e| ≤ SENSITIVITY_BOUND·|w|; a step jumps by
    `step` (clipped to the acceleration limit); the PID stays within its range; a return is
    capped at the fastest other command. The measured peak is (1 + SERVO_OVERSHOOT) of the
    largest command (`Envelope.peak_velocity`)."""
    amax, vmax = acceleration_limit, velocity_limit

    def jump(dv: float) -> float:  # a step of the command, clipped to the acceleration limit
        return min(dv / period, amax) if dv > 0 else 0.0

    phases: dict[str, PhaseEnvelope] = {}
    if v0:
        phases["travel"] = PhaseEnvelope(v0, math.pi * v0 / (2 * ramp), "travel ramps at ±v0")
    if survey:
        peak = SURVEY_PEAK * min(amplitude / 0.1, 1.0)
        top = min(0.5 * math.pi / period, 201.1)  # the survey's highest tone (urtune.method.survey)
        phases["survey"] = PhaseEnvelope(v0 + SENSITIVITY_BOUND * test_gain * peak,
                                         SENSITIVITY_BOUND * test_gain * peak * top, "multisine survey, test gain C")
    if sine:
        phases["sine"] = PhaseEnvelope(v0 + SENSITIVITY_BOUND * test_gain * amplitude,
                                       SENSITIVITY_BOUND * test_gain * amplitude * omega_max, "closed-loop sine, C·e")
    # the post-roll's command −C·y, |y| ≤ A (|T| ≤ 1), is within the sine's v0 + 2·C·A
    pid_range = max(min(PID_RANGE * step, vmax - v0), step)  # never past the limit, never below one step
    if steps and step > 0:
        phases["default_step"] = PhaseEnvelope(v0 + step, jump(step), "the robot's own controller, a velocity step")
        if pid:
            phases["pid_step"] = PhaseEnvelope(v0 + pid_range, amax, f"the PID's command, within ±{pid_range:.3g} rad/s of the travel")
    # no faster than a step of the robot's own controller (or the travel): a return is no test
    others = max((p.command_velocity for k, p in phases.items() if k != "pid_step"), default=0.0)
    return_speed = min(max(min(others, v0 + step), v0, RETURN_MIN_SPEED), 0.5 * vmax)
    if returns:
        phases["return"] = PhaseEnvelope(return_speed, amax, f"return to the start pose at ≤ {return_speed:.3g} rad/s")
    if not phases:
        phases["rest"] = PhaseEnvelope(0.0, 0.0, "at rest")
    return Envelope(phases, vmax, amax, pid_range, return_speed)
