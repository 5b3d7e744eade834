"""The phase plan of `tune` and `validate`, defined once: which phases run for a spec on a
driver, in order, and how long each is planned to take (robot time).

`tune` asks the plan which phases to run (`surveys`, `travels`, `validates`, `returns`) and
the progress display sums the planned lengths for its ETA, so the two cannot drift apart.
The lengths come from the spec's timeline (`urtune.spec`) and the constants below, which
the phases themselves run on. A light module: the CLI plans before anything is imported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator, Sequence

from urtune.messages import DriverInfo
from urtune.spec import STEP_REST, STEP_SETTLE, TRAVEL_RAMP, TRAVEL_SETTLE, TuneSpec

__all__ = ["TunePlan", "planned_phases", "planned_seconds", "travel_velocities", "iter_travel_velocities", "travel_direction", "RETURN_GAIN",
           "RETURN_TOL", "RETURN_LONGEST", "STEP_TAIL"]

#: The return to the start pose (`motion.return_to_start`): a P move (gain 1/s, all joints)
#: to within RETURN_TOL rad, for at most RETURN_LONGEST s.
RETURN_GAIN = 2.0
RETURN_TOL = 2e-4
RETURN_LONGEST = 8.0
#: At rest, the rest after a step test's profile before the next phase, s (`validation.step_test`).
STEP_TAIL = 0.3
#: Planned length of the last return (the validation steps end near the start pose), s;
#: at rest the arm barely moved: SHORT_RETURN.
FINAL_RETURN = 0.7
SHORT_RETURN = 0.1


def _return_seconds(offset_rad: float) -> float:
    """How long the return from `offset_rad` away takes: an exponential approach."""
    return math.log(max(abs(offset_rad), RETURN_TOL) / RETURN_TOL) / RETURN_GAIN


@dataclass(frozen=True)
class TunePlan:
    """The plan of one joint's run: the spec, the travel speed it uses on this driver (0:
    at rest) and whether only the validation steps run."""

    spec: TuneSpec
    info: DriverInfo
    validate_only: bool = False

    @property
    def speed(self) -> float:
        """The travel velocity's magnitude, rad/s (0: the paper's test at rest)."""
        return self.spec.travel_velocity(self.info)

    @property
    def travels(self) -> bool:
        return bool(self.speed)

    @property
    def surveys(self) -> bool:
        """The multisine survey runs (for the automatic ω̄ or the predicted margins)."""
        return not self.validate_only and (self.spec.survey or self.spec.auto_omega)

    @property
    def validates(self) -> bool:
        """The validation steps run (given a design)."""
        return self.spec.step > 0

    @property
    def returns(self) -> bool:
        """The arm returns to the start pose (before the steps and at the end)."""
        return self.spec.return_to_start

    def sine_seconds(self) -> float:
        """The sine's planned length (at ω̄ = 'auto' the spec's `sine_seconds` until it starts)."""
        spec = self.spec
        if not spec.auto_omega:
            return spec.sine_duration(float(spec.omega))
        return spec.sine_duration(spec.auto_omega_min()) if spec.periods is not None else spec.sine_seconds

    def phases(self) -> list[tuple[str, float]]:
        """The phases in order with their planned robot-time lengths, s."""
        spec, ramp = self.spec, TRAVEL_RAMP
        phases: list[tuple[str, float]] = [("pre_roll", spec.pre_roll)]
        if not self.validate_only:
            if self.surveys:
                phases += [("travel_out", ramp + TRAVEL_SETTLE), ("survey", spec.survey_seconds),
                           ("travel_back", 2 * ramp + spec.reverse_settle)]
            elif self.travels:
                phases.append(("travel_back", 2 * ramp + spec.reverse_settle))
            phases.append(("sine", self.sine_seconds()))
            if self.travels:
                phases.append(("travel_end", ramp))
            phases += [("post_roll", spec.post_roll), ("design", spec.design_hold)]
        if self.validates:
            if self.returns and not self.validate_only:
                end = spec.travel_plan(self.info.period, self.speed)["end"]
                phases.append(("return", _return_seconds(end) if self.travels else SHORT_RETURN))
            T = spec.step_duration
            if self.travels:
                phases += [("validate_travel", ramp + STEP_SETTLE), ("validate_default", T + STEP_REST),
                           ("validate_reverse", 2 * ramp + STEP_SETTLE), ("validate_pid", T + STEP_REST),
                           ("validate_stop", ramp)]
            else:
                phases += [("validate_default", 3 * T + STEP_TAIL), ("validate_pid", 3 * T + STEP_TAIL)]
        if self.returns:
            phases.append(("return", FINAL_RETURN if self.travels else SHORT_RETURN))
        return phases

    def seconds(self) -> float:
        """The planned robot time of the run, s."""
        return sum(d for _, d in self.phases())


def travel_velocities(v_from: float, v_to: float, ramp: float, settle: float, ts: float) -> list[float]:
    """The commanded velocity of each cycle of a travel (`motion.travel`): a raised-cosine
    ramp from v_from to v_to over `ramp` s, then v_to for `settle` s. What a log's reader
    needs to recover the measurement the engine recorded in that phase."""
    return list(iter_travel_velocities(v_from, v_to, ramp, settle, ts))


def iter_travel_velocities(v_from: float, v_to: float, ramp: float, settle: float, ts: float) -> Iterator[float]:
    """`travel_velocities` one cycle at a time (the travel's first command without the
    whole profile computed first)."""
    n_ramp = max(int(round(ramp / ts)), 1)
    for k in range(1, n_ramp + 1):
        yield v_from + (v_to - v_from) * 0.5 * (1 - math.cos(math.pi * k / n_ramp))
    for _ in range(int(round(settle / ts))):
        yield v_to


def travel_direction(info: DriverInfo, q0: Sequence[float], j: int) -> float:
    """The way the joint travels from its start position q0[j]: towards the side with more
    room to its position limits (+1 or −1; +1 when the driver declares none)."""
    lim = info.limits
    n = info.n_joints
    if not (len(lim.position_lower) == n and len(lim.position_upper) == n):
        return 1.0
    q = q0[j]
    return 1.0 if lim.position_upper[j] - q >= q - lim.position_lower[j] else -1.0


def planned_phases(spec: TuneSpec, info: DriverInfo, *, validate_only: bool = False) -> list[tuple[str, float]]:
    """The phases `urtune.tune` (or `urtune.validate`) runs for `spec` on this driver, in
    order, with their planned robot-time lengths in seconds."""
    return TunePlan(spec, info, validate_only).phases()


def planned_seconds(spec: TuneSpec, info: DriverInfo, *, validate_only: bool = False) -> float:
    """The planned robot time of one joint's run, s."""
    return TunePlan(spec, info, validate_only).seconds()
