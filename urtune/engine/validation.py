"""Validation step tests (paper §4, Figs. 19–22): the robot's own controller alone versus
the designed PID in the loop, and the metrics that compare them."""

from __future__ import annotations

from typing import Any

import numpy as np

from urtune.method.pid import PID
from urtune.method.steps import step_metrics
from urtune.engine.session import CycleLoop
from urtune.spec import STEP_REST, TuneSpec

__all__ = ["step_profile", "step_test"]


def step_profile(spec: TuneSpec, ts: float, travelling: bool = False) -> np.ndarray:
    """At rest: +step for T, rest T/2, −step for T, rest T/2 (the joint ends where it
    started). Travelling: one step in the travel direction for T, then back to the travel
    velocity (a step against it would reverse the joint, and friction with it)."""
    n1 = int(round(spec.step_duration / ts))
    if travelling:
        return np.concatenate([np.full(n1, spec.step), np.zeros(int(round(STEP_REST / ts)))])
    n2 = int(round(spec.step_duration / 2 / ts))
    return np.concatenate([np.full(n1, spec.step), np.zeros(n2), np.full(n1, -spec.step), np.zeros(n2)])


async def step_test(sess: CycleLoop, mode: str, pid: PID | None, baseline: float, v0: float = 0.0) -> dict[str, Any]:
    """One controller's velocity step (reference and measurement relative to the travel
    velocity v0, in its direction): the robot's own controller gets the reference as its
    command, the PID closes the loop around it; returns the step metrics."""
    spec = sess.spec
    sign = -1.0 if v0 < 0 else 1.0
    trace = sess.enter(f"validate_{mode}", f"velocity step test, {mode} controller"
                       + (f", travelling at {v0:+.3g} rad/s" if v0 else ""), step=spec.step)
    profile = sign * step_profile(spec, sess.ts, travelling=bool(v0))
    if pid is not None:
        assert sess.state is not None
        pid.reset(0.0, sess.measured(sess.state, baseline + v0))
    for w in profile:
        assert sess.state is not None
        y = sess.measured(sess.state, baseline + v0)
        u = float(w) if pid is None else pid.update(float(w), y)
        await sess.cycle(v0 + u, float(w), trace, y)
        if pid is not None:
            pid.track(sess.u_prev - v0)  # what was sent: the engine's acceleration limit may have cut it
    if not v0:
        await sess.rest(0.3, trace, baseline)
    n1 = int(round(spec.step_duration / sess.ts))
    return step_metrics(np.asarray(trace.t[:n1]), sign * np.asarray(trace.y[:n1]), spec.step, sess.noise)
