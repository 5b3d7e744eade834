"""Validation step tests (paper §4, Figs. 19–22): the robot's own controller alone versus
the designed PID in the loop, the metrics that compare them, and the rounds that measure a
step again when late commands spoiled it."""

from __future__ import annotations

import functools
from typing import Any, Callable

import numpy as np

from urtune.engine.motion import travel
from urtune.engine.plan import STEP_TAIL
from urtune.engine.room import ensure_room, step_need
from urtune.engine.session import Abort, CycleLoop, Trace
from urtune.engine.watchdog import watchdog_for
from urtune.method.pid import PID
from urtune.method.steps import step_metrics
from urtune.spec import STEP_REST, STEP_SETTLE, TRAVEL_RAMP, TuneSpec

__all__ = ["step_profile", "step_test", "validation_steps", "VALIDATION_ROUNDS"]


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
    return (await _step_run(sess, mode, pid, baseline, v0))()


async def _step_run(sess: CycleLoop, mode: str, pid: PID | None, baseline: float, v0: float = 0.0
                    ) -> Callable[[], dict[str, Any]]:
    """`step_test`'s motion; returns what computes its metrics (bookkeeping, which
    `validation_steps` defers past the next phase's first command)."""
    spec = sess.spec
    sign = -1.0 if v0 < 0 else 1.0
    await ensure_room(sess, baseline, v0, step_need(spec, v0), f"the {mode} step", STEP_SETTLE)
    trace = sess.enter(f"validate_{mode}", f"velocity step test, {mode} controller"
                       + (f", travelling at {v0:+.3g} rad/s" if v0 else ""), step=spec.step)
    profile = sign * step_profile(spec, sess.ts, travelling=bool(v0))
    if pid is not None:
        assert sess.state is not None
        pid.reset(0.0, sess.measured(sess.state, baseline + v0))
    watchdog = watchdog_for(sess, spec.step, f"the {'PID' if pid is not None else 'default'} controller's step")
    last_w = 0.0
    for w in profile:
        assert sess.state is not None
        y = sess.measured(sess.state, baseline + v0)
        if w != last_w:
            watchdog.reset()  # a new step: its transient is no oscillation
            last_w = float(w)
        u = float(w) if pid is None else pid.update(float(w), y)
        await sess.cycle(v0 + u, float(w), trace, y)
        if pid is not None:
            pid.track(sess.u_prev - v0)  # what was sent: the engine's acceleration limit may have cut it
        why = watchdog.update(float(w) - y)
        if why:
            raise Abort(f"{why}: the loop is unstable or nearly so" + ("; do not use this PID" if pid is not None else ""))
    if not v0:
        await sess.rest(STEP_TAIL, trace, baseline)
    n1 = int(round(spec.step_duration / sess.ts))
    t_step, y_step = trace.t[:n1], trace.y[:n1]
    return lambda: step_metrics(np.asarray(t_step), sign * np.asarray(y_step), spec.step, sess.noise)


#: validation rounds at most: a round whose step ran late commands (the client paused) is
#: no fair comparison, so the pair of steps is repeated — travelling out and back again, a
#: round ends where it began (travelling with the default step alone it does not: one round)
VALIDATION_ROUNDS = 3


def _fill(metrics: dict[str, Any], compute: Callable[[], dict[str, Any]], late: int, round_: int) -> None:
    metrics.update(compute())
    metrics.update(late_cycles=late, round=round_)


def _late_in(trace: Trace) -> int:
    """Cycles of a step test whose command came late (the robot ran an older one)."""
    return sum(1 for x in trace.lag if x > 0)


async def validation_steps(sess: CycleLoop, baseline: float, pid: PID | None, v0: float
                            ) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """The robot's own controller, then the PID (if given), each stepping once: at rest, or
    travelling as the identification did (out at +v0 for the default, back at −v0 for the
    PID: friction is a constant torque there, at standstill it would stick). A step that
    ran late commands is measured again in another round (up to VALIDATION_ROUNDS); each
    result says how many late cycles it had and in which round it was measured. Each step's
    metrics are computed after the next phase's first command (`CycleLoop.defer`); the last
    ones, if no command came since, before returning."""
    chosen: dict[str, tuple[dict[str, Any], Trace]] = {}
    last: dict[str, tuple[dict[str, Any], Trace]] = {}
    modes = ("default", "pid") if pid is not None else ("default",)
    for round_ in range(1, VALIDATION_ROUNDS + 1):
        if round_ > 1:
            sess.emit("info", f"validation round {round_}: a step ran late commands, measuring it again",
                      round=round_)
        for mode in modes:
            if not v0:
                compute = await _step_run(sess, mode, pid if mode == "pid" else None, baseline)
            elif mode == "default":
                await travel(sess, baseline, 0.0, v0, STEP_SETTLE, "validate_travel")
                compute = await _step_run(sess, "default", None, baseline, v0)
            else:
                await travel(sess, baseline, v0, -v0, STEP_SETTLE, "validate_reverse", ramp=2 * TRAVEL_RAMP)
                compute = await _step_run(sess, "pid", pid, baseline, -v0)
            trace = sess.latest[f"validate_{mode}"]
            late = _late_in(trace)
            metrics: dict[str, Any] = {}
            # filled right after the next phase's first command is written (see CycleLoop.defer)
            sess.defer(functools.partial(_fill, metrics, compute, late, round_))
            last[mode] = (metrics, trace)
            if mode not in chosen and not late:
                chosen[mode] = (metrics, trace)
        if v0:
            end = -v0 if pid is not None else v0
            await travel(sess, baseline, end, 0.0, 0.0, "validate_stop")
        if all(m in chosen for m in modes) or (v0 and pid is None):
            break  # (travelling without the PID step a round does not come back: no second one)
    sess.flush()  # the metrics still held back (no command came after the last step)
    out: dict[str, Any] = {}
    for mode in modes:
        metrics, trace = chosen.get(mode) or last[mode]
        sess.promote(f"validate_{mode}", trace)  # the records show the step the metrics are from
        out[mode] = metrics
    return out["default"], out.get("pid")
