"""Validation together: a step on each tuned joint in turn while the others hold their
reference, with every tuned PID running at once, against the robot's own controller doing
the same (every joint on it, the stepped one's command stepped).

As the single-joint validation does, the steps run travelling when the tests did (every
tuned joint at its own travel velocity, so Coulomb friction is a constant torque and the
loop is the one the joint survey measured): out at +v0 for the robot's own controller's
step, back at −v0 for the PIDs' step, so each joint's pair ends about where it began (each
pair's first leg heads back towards the start pose, and the arm returns to it first when a
leg would leave EXCURSION_USE of the excursion limit: what is left over adds up); at rest
(v0 = 0, a linear plant) the step goes up, rests, down and rests. Each step reports the
stepped joint's IAE, overshoot and settling (`step_metrics`) and the cross-talk: the largest
|velocity| of the other tuned joints per unit step.

On a real robot, a set whose predicted together margins fail is not run (the robot's own
controller's steps neither: nothing to compare), and the result says why.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from urtune.calibration import BEATS_OVERSHOOT
from urtune.engine.arm_motion import return_all, travel_all
from urtune.engine.arm_loop import ArmLoop, ArmTrace
from urtune.engine.validation import step_profile
from urtune.method.pid import PID
from urtune.method.steps import PEAK_SMOOTHING, step_metrics
from urtune.spec import STEP_REST, STEP_SETTLE, TRAVEL_RAMP

__all__ = ["together_steps", "planned_seconds", "crosstalk"]


def planned_seconds(n: int, step_duration: float, travelling: bool) -> float:
    """Robot time of the together steps of n joints (the plan, for the budget and the ETA)."""
    if travelling:
        per = (TRAVEL_RAMP + STEP_SETTLE + step_duration + STEP_REST  # out, the robot's own step
               + 2 * TRAVEL_RAMP + STEP_SETTLE + step_duration + STEP_REST  # back, the PIDs' step
               + TRAVEL_RAMP)  # to rest
    else:
        per = 2 * (3 * step_duration + 0.3)  # up T, rest T/2, down T, rest T/2, then 0.3 s; twice
    return n * per


def crosstalk(y: np.ndarray, stepped: int, step: float, ts: float) -> tuple[float | None, int | None]:
    """The largest change of the other joints' velocity from its value at the step's start,
    per unit step, over the record (y: (N, n)), read from its PEAK_SMOOTHING moving average
    as the overshoot is (the raw record's peak is the noise's; what is left of the travel's
    settling at the start is not the step's), and which (matrix index); None with one joint."""
    others = [k for k in range(y.shape[1]) if k != stepped]
    if not others or step == 0 or y.shape[0] == 0:
        return None, None
    width = max(int(round(PEAK_SMOOTHING / ts)), 1)
    kernel = np.ones(width) / width
    smooth = np.column_stack([np.convolve(y[:, k], kernel, mode="valid") for k in others])
    peaks = np.max(np.abs(smooth - smooth[0]), axis=0) / abs(step)
    k = int(np.argmax(peaks))
    return float(peaks[k]), others[k]


async def _step(sess: ArmLoop, stepped: int, mode: str, pids: Sequence[PID | None] | None, v0: np.ndarray,
                step: float, duration: float, name: str) -> dict[str, Any]:
    """One step on matrix joint `stepped`: the robot's own controllers (pids None: commands
    v0 plus the step) or every tuned PID closing its loop round the robot's (references 0
    but the stepped joint's), relative to each joint's travel velocity; the metrics."""
    n = sess.n_tuned
    travelling = bool(np.any(v0))
    sign = -1.0 if v0[stepped] < 0 else 1.0
    spec = sess.spec.model_copy(update={"step": step, "step_duration": duration})
    profile = sign * step_profile(spec, sess.ts, travelling=travelling)
    joint = sess.joints[stepped]
    trace: ArmTrace = sess.enter_arm(name, f"together step on joint {joint + 1}, {mode} controller"
                                     + (" (every tuned PID running)" if pids is not None else ""), step=step)
    assert sess.state is not None
    if pids is not None:  # the PIDs take over bumpless: their first command is the robot's (v0)
        y0 = sess.measured_all(sess.state, v0)
        for k, pid in enumerate(pids):
            if pid is not None:
                pid.reset(0.0, float(y0[k]), reference=0.0)
    zeros = np.zeros(n)
    for w in profile:
        assert sess.state is not None
        y = sess.measured_all(sess.state, v0)
        ref = zeros.copy()
        ref[stepped] = float(w)
        if pids is None:
            u = v0 + ref
        else:  # a joint without a PID (no design) stays on the robot's own controller
            u = v0 + np.array([float(ref[k]) if pid is None else pid.update(float(ref[k]), float(y[k]))
                               for k, pid in enumerate(pids)])
        await sess.cycle_all(u, ref, trace, y)
        if pids is not None:
            for k, pid in enumerate(pids):
                if pid is not None:
                    pid.track(float(sess.u_prev_all[k] - v0[k]))  # what was sent: the limits may have cut it
    if not travelling:
        for _ in range(int(round(0.3 / sess.ts))):
            assert sess.state is not None
            await sess.cycle_all(zeros, zeros, trace, sess.measured_all(sess.state))
    n1 = int(round(duration / sess.ts))
    t = np.asarray(trace.t[:n1])
    Y = trace.array("y")
    m = step_metrics(t, sign * Y[:n1, stepped], step, float(sess.noises[stepped]))
    x, k = crosstalk(Y[:n1], stepped, step, sess.ts)
    return {**m, "crosstalk": x, "crosstalk_joint": None if k is None else sess.joints[k] + 1}


#: Before each step the travel holds until every tuned joint has settled at its travel velocity:
#: the mean of its deviation over the last STEADY_WINDOW s within STEADY_BAND of the step (or 3σ
#: of the noise of that difference) of its mean over the window before (a constant offset — the
#: rest baseline's bias — is settled too), at most STEADY_MAX s beyond STEP_SETTLE. A joint that
#: Coulomb friction held at rest takes longer than STEP_SETTLE to reach its travel velocity (the
#: simulator's wrists 0.5–0.7 s at the paper pose, 15–30 % of the step short at the step's start);
#: a step from an unsettled travel adds that joint's catching up to both controllers' steps (the
#: PIDs' most: their integrators fight it) and to the other joints' cross-talk.
STEADY_WINDOW = 0.05
STEADY_BAND = 0.02
STEADY_MAX = 0.3  # at the travel velocity at most 0.3·v0 beyond a planned leg: within the excursion margin


def _steady(sess: ArmLoop, name: str, step: float) -> Callable[[], bool]:
    """Whether every tuned joint's travel in phase `name` has settled (see STEADY_BAND), or
    STEADY_MAX has passed."""
    window = max(int(round(STEADY_WINDOW / sess.ts)), 1)
    limit = np.maximum(STEADY_BAND * abs(step), 3 * np.asarray(sess.noises, dtype=float) * np.sqrt(2 / window))
    start: list[int] = []

    def done() -> bool:
        trace = sess.arm_traces[name]
        if not start:
            start.append(len(trace))
        if len(trace) - start[0] >= int(round(STEADY_MAX / sess.ts)):
            return True
        if len(trace) < 2 * window:
            return False
        y = trace.array("y")[-2 * window:]
        return bool(np.all(np.abs(y[window:].mean(axis=0) - y[:window].mean(axis=0)) <= limit))

    return done


#: A pair of steps may take a joint at most this fraction of the excursion limit from the start pose.
EXCURSION_USE = 0.9
#: A joint this far from its start position (rad) starts its next pair's first leg back towards it;
#: nearer, in its own travel direction.
DRIFT = 0.01


async def _pair_directions(sess: ArmLoop, stepped: int, v0: np.ndarray, step: float, duration: float) -> np.ndarray:
    """Each joint's travel direction for the next pair of steps: its first leg heads back
    towards the start pose (a pair ends about where it began, but what is left over adds up
    over n joints: the robot's own controller and the PIDs do not travel exactly alike); if a
    leg would still take a joint beyond EXCURSION_USE of the excursion limit, the arm returns
    to the start pose first."""
    assert sess.state is not None
    offset = np.array([sess.state.q[j] - sess.q0[j] for j in sess.joints])
    speed = np.abs(v0)
    sign = np.where(offset > DRIFT, -1.0, np.where(offset < -DRIFT, 1.0, np.sign(v0)))
    leg = speed * (TRAVEL_RAMP / 2 + STEP_SETTLE + duration + STEP_REST)
    leg[stepped] += abs(step) * duration
    limit = EXCURSION_USE * np.array([lim["excursion"] for lim in sess.arm_limits])
    if np.any(np.maximum(np.abs(offset), np.abs(offset + sign * leg)) > limit):
        await return_all(sess, f"together_return_j{sess.joints[stepped] + 1}")
        sign = np.sign(v0)
    out: np.ndarray = sign * speed
    return out


def _beats(default: dict[str, Any], pid: dict[str, Any] | None) -> bool | None:
    if pid is None or default.get("iae") is None or pid.get("iae") is None:
        return None
    if default.get("overshoot_pct") is None or pid.get("overshoot_pct") is None:
        return None
    return bool(pid["iae"] < default["iae"] and pid["overshoot_pct"] <= default["overshoot_pct"] + BEATS_OVERSHOOT)


async def together_steps(sess: ArmLoop, pids: Sequence[PID | None], v0: Sequence[float], *, step: float,
                         duration: float, holds: bool) -> dict[str, Any]:
    """The together validation (see the module): `pids` one per tuned joint (in the session's
    order; None: a joint without a design, on the robot's own controller and not stepped), `v0`
    each joint's travel velocity (0: at rest), `holds` whether the set's predicted together
    margins pass (a real robot runs nothing when they do not). Returns the arm result's
    `validation` section (urtune.results.TogetherValidation)."""
    v = np.asarray(v0, dtype=float)
    if len(pids) != sess.n_tuned or v.size != sess.n_tuned:
        raise ValueError(f"one PID and one travel velocity per tuned joint ({sess.n_tuned})")
    out: dict[str, Any] = {"step": step, "duration": duration, "travelling": [float(abs(x)) for x in v],
                           "joints": [], "beats_default": 0}
    if not holds and sess.info.has("real_robot"):
        out["skipped"] = "together steps not run on the real robot: the set's predicted together margins fail"
        return out
    travelling = bool(np.any(v))
    for i in range(sess.n_tuned):
        joint = sess.joints[i]
        if pids[i] is None:
            continue
        if travelling:
            v = await _pair_directions(sess, i, v, step, duration)
            await travel_all(sess, np.zeros_like(v), v, STEP_SETTLE, f"together_travel_j{joint + 1}", TRAVEL_RAMP,
                             until=_steady(sess, f"together_travel_j{joint + 1}", step))
            default = await _step(sess, i, "default", None, v, step, duration, f"together_default_j{joint + 1}")
            await travel_all(sess, v, -v, STEP_SETTLE, f"together_reverse_j{joint + 1}", 2 * TRAVEL_RAMP,
                             until=_steady(sess, f"together_reverse_j{joint + 1}", step))
            tuned = await _step(sess, i, "pid", pids, -v, step, duration, f"together_pid_j{joint + 1}")
            await travel_all(sess, -v, np.zeros_like(v), 0.0, f"together_stop_j{joint + 1}", TRAVEL_RAMP)
        else:
            default = await _step(sess, i, "default", None, v, step, duration, f"together_default_j{joint + 1}")
            tuned = await _step(sess, i, "pid", pids, v, step, duration, f"together_pid_j{joint + 1}")
        beats = _beats(default, tuned)
        out["joints"].append({"joint": joint + 1, "default": default, "pid": tuned, "beats_default": beats})
        out["beats_default"] += int(bool(beats))
    return out
