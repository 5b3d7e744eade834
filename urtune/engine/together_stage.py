"""The together stage of an arm tune (`tune_arm(..., together=together_stage)`): the joints'
designs judged and, where needed, slowed on the measured matrix so they hold with every
tuned PID running; the setpoint weights chosen for the together step; the together checks
added to each joint's verdict; the together validation on the arm; and, on the simulator,
the truth's together margins (docs/method.md §11).

Given the hand-off (the session, at rest at the start pose; the matrix; each joint's outcome
of the single-joint pipeline on its own entry), it returns the arm section's further fields —
`together` (urtune.results.TogetherMargins, with the PID each joint runs together),
`validation` (TogetherValidation), `together_truth` (TogetherTruth) — and each joint's verdict
(`together_verdict.judge_joint`: its single-joint checks with the margins of the PID it runs
together and its together step as the validation, then the together checks), None for a joint
without a design (its verdict stays).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from urtune.engine.arm import ArmHandoff
from urtune.engine.arm_motion import compute_while, return_all
from urtune.engine.together_steps import together_steps
from urtune.engine.together_truth import together_truth
from urtune.method.pid import PID
from urtune.method.together_design import JointDesign, design_arm
from urtune.method.together_verdict import judge_joint, together_checks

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
    """See the module. Fewer than two designs: nothing to judge together."""
    sess, outcomes, specs = handoff.session, handoff.outcomes, handoff.specs
    spec = specs[0]
    ts = sess.ts
    keep = [o.index for o in outcomes if o.design is not None]
    verdicts: list[dict[str, Any] | None] = [None] * len(outcomes)
    if len(keep) < 2:
        return {}, verdicts
    matrix = SubMatrix(handoff.matrix, keep)
    designs = [JointDesign(o.joint, o.design.kp, o.design.ti, o.design.td, o.outcome.b, o.outcome.c)
               for o in outcomes if o.design is not None]
    limits = [sess.arm_limits[k] for k in keep]
    velocity = min(lim["velocity"] for lim in limits)
    acceleration = min(lim["acceleration"] for lim in limits)

    def design() -> Any:
        return design_arm(matrix, designs, spec, ts, (velocity, acceleration))

    async def hold(done: Callable[[], bool]) -> None:
        """The arm held at rest while the set is designed: design_hold s (a fixed count, so a
        virtual-time run stays deterministic), longer on a real robot if the computation is."""
        trace = sess.enter_arm("together_design", "the designs judged with every tuned PID running; "
                               "holding the arm still")
        zeros = np.zeros(sess.n_tuned)
        k = 0
        while k < int(round(spec.design_hold / ts)) or not done():
            assert sess.state is not None
            await sess.cycle_all(zeros, zeros, trace, sess.measured_all(sess.state))
            k += 1

    arm = await compute_while(sess, design, hold)  # off the loop on a real-time driver
    predicted_ok = arm.margins.stability.stable is True and all(
        c["passed"] for d in arm.designs for c in together_checks(arm.margins, d.joint, spec).values())
    index = {o.joint: o for o in outcomes}
    v0 = [abs(s.travel_velocity(sess.info)) for s in specs]
    validation: dict[str, Any] | None = None
    if spec.step > 0:
        pids: list[PID | None] = [None] * len(outcomes)
        for k, d in zip(keep, arm.designs):
            v = float(sess.arm_limits[k]["velocity"])
            pids[k] = PID(d.kp, d.ti, d.td, ts, float(spec.n_filter), -v, v, b=d.b, c=d.c)
        validation = await together_steps(sess, pids, v0, step=float(spec.step), duration=float(spec.step_duration),
                                          holds=predicted_ok)
        if spec.return_to_start:
            await return_all(sess, "together_return")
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

