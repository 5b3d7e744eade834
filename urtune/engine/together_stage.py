"""The together stage of an arm tune (`tune_arm(..., together=together_stage)`): the joints'
designs judged and, where needed, slowed on the measured matrix so they hold with every
tuned PID running; the setpoint weights chosen for the together step; the together checks
added to each joint's verdict; the together validation on the arm; and, on the simulator,
the truth's together margins (docs/method.md §11).

Given the hand-off (the session, the arm still travelling where the identification left it,
within its excursion envelope; the matrix; the computation of each joint's outcome of the
single-joint pipeline on its own entry), it runs the together validation straight on, every
joint's identification and alone design and the set's together design computed while the
robot's own controller makes the first step (nothing waits for a design holding still:
docs/method.md §12), sets the hand-off's outcomes, and returns the arm to the start pose (the
arm tune's one return); it returns the arm section's further fields —
`together` (urtune.results.TogetherMargins, with the PID each joint runs together),
`validation` (TogetherValidation), `together_truth` (TogetherTruth) — and each joint's verdict
(`together_verdict.judge_joint`: its single-joint checks with the margins of the PID it runs
together and its together step as the validation, then the together checks), None for a joint
without a design (its verdict stays).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from urtune.engine.arm import ArmHandoff, JointOutcome
from urtune.engine.arm_motion import compute_at_rest, return_all, travel_all
from urtune.engine.together_steps import together_steps_designing
from urtune.engine.together_truth import together_truth
from urtune.method.pid import PID
from urtune.method.together_design import JointDesign, design_arm
from urtune.method.together_verdict import judge_joint, together_checks
from urtune.spec import TRAVEL_RAMP

__all__ = ["together_stage", "SubMatrix"]


class SubMatrix:
    """The measured matrix restricted to some of its joints (matrix indices `keep`): the
    joints whose design runs (a joint without one moved in the survey but runs no PID)."""

    def __init__(self, matrix: Any, keep: Sequence[int]) -> None:
        self.matrix, self.keep = matrix, list(keep)
        self.joints = tuple(matrix.joints[k] for k in self.keep)
        self.band = matrix.band
        self.omega = matrix.omega  # the measured points (together.sample_matrix reads them)
        self.P = np.asarray(matrix.P)[:, self.keep][:, :, self.keep]

    def response(self, omega: Any) -> np.ndarray:
        P = np.asarray(self.matrix.response(omega))
        out: np.ndarray = P[:, self.keep][:, :, self.keep]
        return out


async def together_stage(handoff: ArmHandoff) -> tuple[dict[str, Any], list[dict[str, Any] | None]]:
    """See the module. Fewer than two designs: nothing to judge together (the arm returns)."""
    sess, specs = handoff.session, handoff.specs
    spec = specs[0]
    ts = sess.ts
    n = len(specs)
    limits = sess.arm_limits

    def design() -> tuple[list[JointOutcome], Any]:
        """Every joint's identification and alone design, then the set's together design."""
        outcomes = handoff.identify()
        keep = [o.index for o in outcomes if o.design is not None]
        if len(keep) < 2:
            return outcomes, None
        designs = [JointDesign(o.joint, o.design.kp, o.design.ti, o.design.td, o.outcome.b, o.outcome.c)
                   for o in outcomes if o.design is not None]
        velocity = min(limits[k]["velocity"] for k in keep)
        acceleration = min(limits[k]["acceleration"] for k in keep)
        return outcomes, design_arm(SubMatrix(handoff.matrix, keep), designs, spec, ts, (velocity, acceleration))

    def holds(arm: Any) -> bool:
        return bool(arm.margins.stability.stable is True and all(
            c["passed"] for d in arm.designs for c in together_checks(arm.margins, d.joint, spec).values()))

    def pids_of(found: tuple[list[JointOutcome], Any]) -> tuple[list[PID | None], bool]:
        outcomes, arm = found
        pids: list[PID | None] = [None] * n
        if arm is None:
            return pids, False
        keep = [o.index for o in outcomes if o.design is not None]
        for k, d in zip(keep, arm.designs):
            v = float(limits[k]["velocity"])
            pids[k] = PID(d.kp, d.ti, d.td, ts, float(spec.n_filter), -v, v, b=d.b, c=d.c)
        return pids, holds(arm)

    v0 = [abs(s.travel_velocity(sess.info)) for s in specs]
    validation: dict[str, Any] | None = None
    if spec.step > 0:  # designed while the robot's own controller makes the first step
        validation, (outcomes, arm) = await together_steps_designing(
            sess, list(range(n)), design, pids_of, v0, step=float(spec.step), duration=float(spec.step_duration),
            moving=handoff.velocity)
    else:  # to rest, then designed off the loop on a real-time driver, the arm at rest
        if np.any(handoff.velocity):
            await travel_all(sess, handoff.velocity, np.zeros(n), 0.0, "travel_end", TRAVEL_RAMP)
        outcomes, arm = await compute_at_rest(sess, design, "design", "the designs of every joint, alone and "
                                              "together; the arm at rest")
    handoff.outcomes = tuple(outcomes)
    if spec.return_to_start:  # the one return of the arm tune (the truth below is the start pose's)
        await return_all(sess, "together_return")
    verdicts: list[dict[str, Any] | None] = [None] * n
    if arm is None:  # fewer than two designs: nothing together
        return {}, verdicts
    index = {o.joint: o for o in outcomes}
    steps = {row["joint"]: row for row in (validation or {}).get("joints", [])}
    for d, v, w in zip(arm.designs, arm.views, arm.omegas or [None] * len(arm.designs)):
        o = index[d.joint]
        row = steps.get(d.joint + 1)
        step: dict[str, Any] | None = None
        if row is not None:
            step = {"step": float(spec.step), "default": row["default"], "pid": row["pid"]}
        elif validation is not None and validation.get("skipped"):
            step = {"step": float(spec.step), "default": {}, "pid": None, "skipped": validation["skipped"]}
        verdicts[o.index] = judge_joint(spec, joint=d.joint, design=o.outcome.pid, predicted=v.moving.to_dict(),
                                        bound=o.outcome.bound, survey_disagreement=o.outcome.disagreement, step=step,
                                        margins=arm.margins, design_error=o.outcome.error, redesigned=w)
    extra: dict[str, Any] = {"together": arm.to_dict()}
    if validation is not None:
        extra["validation"] = validation
    truth = await together_truth(sess.driver, [d.joint for d in arm.designs], [d.gains for d in arm.designs],
                                 period=ts, n_filter=float(spec.n_filter))
    if truth is not None:
        extra["together_truth"] = truth
    return extra, verdicts
