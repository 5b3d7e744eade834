"""The joint survey phase: every tuned joint travelling one way under its P test controller,
each tracking its own zippered multisine (`urtune.method.joint_survey`), all at once; then
the fit that gives the n × n matrix of the tuned joints."""

from __future__ import annotations

import numpy as np

from urtune.engine.arm_loop import ArmLoop, ArmTrace
from urtune.engine.session import Abort
from urtune.method.joint_survey import JointMultisine, MatrixPicture, fit_joint_multisine

__all__ = ["run_joint_survey", "fit_joint_survey", "MAX_SENSITIVITY"]

#: The survey aborts when a joint's |e| exceeds this many times its reference's peak: the
#: test loops together are unstable or nearly so.
MAX_SENSITIVITY = 6.0


async def run_joint_survey(sess: ArmLoop, v0: np.ndarray, ms: JointMultisine) -> ArmTrace:
    """The joint survey with every tuned joint's test loop closed, travelling at v0 (per
    joint); the references fade in over the lead-in, which the fit leaves out."""
    gains = np.array([s.test_gain for s in sess.specs])
    W = ms.samples(sess.ts)
    limit = MAX_SENSITIVITY * np.maximum(ms.peak(), 1e-9)
    trace = sess.enter_arm("joint_survey", f"joint survey: {sess.n_tuned} joints, "
                           f"{sum(w.size for w in ms.omega)} interleaved tones "
                           f"{min(w[0] for w in ms.omega):.3g}–{max(w[-1] for w in ms.omega):.3g} rad/s",
                           samples=int(W.shape[0]), tones=[int(w.size) for w in ms.omega])
    for n in range(W.shape[0]):
        assert sess.state is not None
        y = sess.measured_all(sess.state, v0)
        e = W[n] - y
        big = np.abs(e) > limit
        if np.any(big):
            k = int(np.argmax(big))
            raise Abort(f"the test loops amplify joint {sess.joints[k] + 1}'s reference (joint survey) "
                        f"{abs(e[k]) / ms.peak()[k]:.1f}× (> {MAX_SENSITIVITY:g}): together they are unstable or "
                        "nearly so at these test gains; lower --test-gain")
        await sess.cycle_all(v0 + gains * e, W[n], trace, y)
    return trace


def fit_joint_survey(sess: ArmLoop, settle: ArmTrace, survey: ArmTrace, v0: np.ndarray,
                     ms: JointMultisine) -> MatrixPicture:
    """The matrix from the survey's record; the static gains from the settle at v0 before it."""
    half = len(settle) // 2
    u = settle.array("u")[half:]
    y = settle.array("y")[half:]
    u_dc = np.where(v0 != 0, u.mean(axis=0), 0.0) if u.size else np.zeros(sess.n_tuned)
    y_dc = np.where(v0 != 0, y.mean(axis=0) + v0, 0.0) if y.size else np.zeros(sess.n_tuned)
    t = np.asarray(survey.t)
    w = survey.array("w")
    e = w - survey.array("y")
    dev = survey.deviation()
    gains = [s.test_gain for s in sess.specs]
    if len(set(gains)) != 1:
        raise ValueError("the joint survey needs one test gain for every joint")
    return fit_joint_multisine(t, w, e, u_dc, y_dc, ms, gains[0], joints=sess.joints,
                               disturbance=dev if np.any(dev) else None)
