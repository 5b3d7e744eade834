"""The experiment coroutine: one async procedure that runs unchanged on every driver.

`tune(driver, spec)`: pre-roll at rest (baseline and noise), the closed-loop single-sine
test on one joint with the P test controller (other joints held), post-roll,
identification, KC design, validation step tests (the robot's own controller alone versus
the designed PID in the loop), and a return to the start pose.

A monitor checks every cycle: robot mode and safety, position excursion, velocity and
effort limits, and a growing oscillation during the test. On any fault the arm is
commanded to stop first (shielded from cancellation), everything recorded so far is kept,
and `ExperimentAborted` is raised with the reason and the partial record.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import pickle
import socket
import sys
from typing import Any, Callable, Iterator

if sys.version_info < (3, 11):
    from exceptiongroup import BaseExceptionGroup  # anyio's dependency there

import anyio
import numpy as np

from urtune.engine.driver import Driver
from urtune.engine.interrupts import interrupted_by
from urtune.errors import DesignError, DriverError, ExperimentAborted, IdentificationError
from urtune.method.identify import FrequencyPoint, identify_closed_loop
from urtune.method.kc import PIDDesign, design_uncertainty, kc_design
from urtune.method.margins import loop_margins
from urtune.method.pid import PID, pid_response
from urtune.method.predict import OmegaChoice, choose_omega, choose_weights, predicted_margins
from urtune.results import TuneResult
from urtune.engine.session import Abort, EventSink, CycleLoop, Trace
from urtune.spec import STEP_SETTLE, TRAVEL_RAMP, TRAVEL_SETTLE, TuneSpec
from urtune.method.survey import FrequencyPicture, Multisine, fit_multisine, plan_multisine
from urtune.engine.validation import step_test
from urtune.method.verdict import judge

__all__ = ["tune", "validate", "TuneResult", "EventSink"]


def _cjson(z: complex) -> dict[str, float]:
    return {"re": float(z.real), "im": float(z.imag)}


async def _baseline(sess: CycleLoop) -> tuple[float, float]:
    trace = sess.enter("pre_roll", "at rest: measuring baseline and noise")
    assert sess.state is not None
    ys = [sess.state.qd[sess.j]]
    for _ in range(max(int(round(sess.spec.pre_roll / sess.ts)), 2)):
        s = await sess.cycle(0.0, 0.0, trace, sess.state.qd[sess.j])
        ys.append(s.qd[sess.j])
    arr = np.asarray(ys)
    base, noise = float(np.mean(arr)), float(np.std(arr))
    sess.noise = noise
    return base, noise


#: The sine test aborts when |e| exceeds this many times the amplitude: |S| that large means
#: the test loop is unstable or nearly so (a closed-loop sensitivity peak above 6).
MAX_SENSITIVITY = 6.0
#: Peak of the survey's multisine reference, rad/s (the joint moves |T|·that: ≈ 0.02 rad/s).
SURVEY_PEAK = 0.1
#: While travelling, the joint's velocity deviation stays this far short of the offset, so
#: friction (whose smooth region is a few mm/s wide) never sees a reversal, rad/s.
REVERSAL_MARGIN = 0.025
#: Error-bound floors (relative) for what neither measurement sees.
BOUND_FLOOR_P = 0.01
BOUND_FLOOR_DP = 0.03


#: a sine whose first TRANSIENT_GUARD seconds (where the slope's transient sum lies) ran late
#: commands is started again, in place, at most SINE_RESTARTS times — when the excursion allows
TRANSIENT_GUARD = 1.0
SINE_RESTARTS = 2


class _LateTransient(Exception):
    """The sine's transient ran late commands: start it again (see TRANSIENT_GUARD)."""


def _restart_room(sess: CycleLoop, omega: float, A: float, n_total: int, v0: float) -> bool:
    """Whether a restart (the guard spent, a settle, the whole sine again, the ramp down)
    stays within 90 % of the excursion limit from where the joint is now."""
    if not v0:
        return True  # at rest the sine returns where it began
    assert sess.state is not None
    now = sess.state.q[sess.j] - sess.q0[sess.j]  # signed: the joint may be on the far side, coming back
    end = now + v0 * (TRANSIENT_GUARD + sess.spec.reverse_settle + n_total * sess.ts + TRAVEL_RAMP / 2)
    return max(abs(now), abs(end)) + 2 * A / omega <= 0.9 * sess.limits["excursion"]


async def _sine_test(sess: CycleLoop, baseline: float, omega: float, A: float, periods: int, v0: float = 0.0) -> Trace:
    """The closed-loop single sine w = A·sin(Ω·n) with the P test controller, from the
    steady state at travel velocity v0 (0: at rest, the paper's test). On a real-time robot
    whose client paused inside the transient (late commands there leave the slope to the
    survey alone), the test loop is opened, the robot's own controller settles at v0, and
    the sine starts again — up to SINE_RESTARTS times, while the excursion allows."""
    n_total = int(round(periods * 2 * math.pi / (omega * sess.ts)))
    for attempt in range(SINE_RESTARTS + 1):
        guard = attempt < SINE_RESTARTS and _restart_room(sess, omega, A, n_total, v0)
        try:
            return await _one_sine(sess, baseline, omega, A, periods, v0, guard)
        except _LateTransient as late:
            name = f"sine_late{attempt + 1}"
            sess.traces[name] = given_up = sess.traces.pop("sine")  # kept in the records
            sess.relabel(len(given_up.t), name)  # and so named in the timing
            sess.emit("info", f"late commands in the sine's transient ({late}): settling and starting it again",
                      attempt=attempt + 1)
            await _travel(sess, baseline, v0, v0, sess.spec.reverse_settle, f"sine_restart{attempt + 1}", ramp=sess.ts)
    raise AssertionError("unreachable: the last attempt has no guard")


async def _one_sine(sess: CycleLoop, baseline: float, omega: float, A: float, periods: int, v0: float,
                    guard: bool) -> Trace:
    C, omega_d = sess.spec.test_gain, omega * sess.ts
    n_total = int(round(periods * 2 * math.pi / omega_d))
    trace = sess.enter("sine", f"closed-loop sine: A={A:.3g} rad/s at {omega:.4g} rad/s, C={C:g}"
                       + (f", travelling at {v0:+.3g} rad/s" if v0 else ""), samples=n_total, periods=periods)
    n_guard = int(round(TRANSIENT_GUARD / sess.ts)) if guard else 0
    spp = 2 * math.pi / omega_d
    next_period = 1
    peaks: list[float] = []
    peak = 0.0
    limited_before = sess.limited
    e_max = MAX_SENSITIVITY * A
    for n in range(n_total):
        assert sess.state is not None
        w = A * math.sin(omega_d * n)
        y = sess.measured(sess.state, baseline + v0)
        e = w - y
        peak = max(peak, abs(e))
        if peak > e_max:
            raise Abort(
                f"the test loop amplifies the reference {peak / A:.1f}× (|e| {peak:.3g} rad/s > {MAX_SENSITIVITY:g}·A): "
                f"it is unstable or nearly so at test gain {C:g}; lower --test-gain"
            )
        trace.q.append(sess.state.q[sess.j])
        await sess.cycle(v0 + C * e, w, trace, y)
        if n < n_guard and trace.lag[-1]:
            raise _LateTransient(f"{n * sess.ts:.2f} s after its start")
        if sess.limited != limited_before:
            raise Abort(
                f"the test command C·e = {C * e:+.3g} rad/s hit the {sess.last_limit} limit, so u ≠ C·e and "
                f"the sine test would be invalid; lower --test-gain or --amplitude"
            )
        if n + 1 >= next_period * spp:
            peaks.append(peak)
            peak = 0.0
            if len(peaks) >= 3 and peaks[-1] > 1.5 * A and all(
                peaks[-k] > 1.15 * peaks[-k - 1] for k in range(1, 3)
            ):
                raise Abort(
                    f"growing oscillation: error peak rose {peaks[-3]:.3g} → {peaks[-1]:.3g} rad/s over 2 periods; "
                    f"the test loop is unstable at test gain {C:g} (lower --test-gain)"
                )
            sess.emit("progress", "", periods_done=next_period, periods=periods,
                      running_S=_cjson(_running_S(trace, spp, omega_d, A)))
            next_period += 1
    return trace


async def _travel(sess: CycleLoop, baseline: float, v_from: float, v_to: float, settle: float, name: str,
                  ramp: float = TRAVEL_RAMP) -> Trace:
    """Ramp the commanded velocity from v_from to v_to (raised cosine over `ramp` s), then
    hold it for `settle` s: the robot's own controller alone, whose modes decay fast, so a
    test that follows starts from a steady state (the slope sums the test's transient
    alone; the test loop's slower mode is never excited by the ramp)."""
    trace = sess.enter(name, f"travel velocity {v_from:+.3g} → {v_to:+.3g} rad/s")
    n_ramp = max(int(round(ramp / sess.ts)), 1)
    for k in range(1, n_ramp + 1):
        assert sess.state is not None
        v = v_from + (v_to - v_from) * 0.5 * (1 - math.cos(math.pi * k / n_ramp))
        await sess.cycle(v, 0.0, trace, sess.measured(sess.state, baseline + v))
    for _ in range(int(round(settle / sess.ts))):
        assert sess.state is not None
        await sess.cycle(v_to, 0.0, trace, sess.measured(sess.state, baseline + v_to))
    return trace


async def _survey(sess: CycleLoop, baseline: float, v0: float, ms: Multisine) -> Trace:
    """The multisine frequency survey with the test controller (travelling at v0); the
    reference fades in over the lead-in base period, which the fit leaves out."""
    C = sess.spec.test_gain
    n_total = int(round(ms.duration / sess.ts))
    peak = float(np.sum(ms.amplitude))
    trace = sess.enter("survey", f"frequency survey: {ms.omega.size} tones {ms.omega[0]:.3g}–{ms.omega[-1]:.3g} rad/s",
                       samples=n_total, tones=ms.omega.size)
    for n in range(n_total):
        assert sess.state is not None
        t = n * sess.ts
        fade = 0.5 * (1 - math.cos(math.pi * t / ms.base_period)) if t < ms.base_period else 1.0
        w = fade * ms.value(t)
        y = sess.measured(sess.state, baseline + v0)
        e = w - y
        if abs(e) > MAX_SENSITIVITY * peak:
            raise Abort(f"the test loop amplifies the reference (survey) {abs(e) / peak:.1f}× (> {MAX_SENSITIVITY:g}): "
                        f"it is unstable or nearly so at test gain {C:g}; lower --test-gain")
        await sess.cycle(v0 + C * e, w, trace, y)
    return trace


def _running_S(trace: Trace, spp: float, omega_d: float, A: float) -> complex:
    """S over the last whole period (cheap estimate for the progress display)."""
    m = int(round(spp))
    if len(trace.w) < m:
        return complex(0.0)
    n = np.arange(len(trace.w) - m, len(trace.w))
    e = np.asarray(trace.w[-m:]) - np.asarray(trace.y[-m:])
    z = 2 / m * np.sum(e * np.exp(-1j * omega_d * n))
    return complex(1j * z / A)


async def _post_roll(sess: CycleLoop, baseline: float) -> None:
    trace = sess.enter("post_roll", "test controller holding zero reference")
    C = sess.spec.test_gain
    for _ in range(int(round(sess.spec.post_roll / sess.ts))):
        assert sess.state is not None
        y = sess.measured(sess.state, baseline)
        await sess.cycle(-C * y, 0.0, trace, y)


async def _compute_holding(sess: CycleLoop, baseline: float, compute: Callable[[], Any], *,
                           seconds: float | None = None, phase: str = "design",
                           message: str = "identification and KC design; holding the arm still") -> Any:
    """Identify and design while the arm holds still.

    The computation takes 0.1–0.4 s; a real robot meanwhile keeps executing its last
    command and its watchdog wants a heartbeat, so the engine keeps cycling zero commands
    for `spec.design_hold` seconds — a fixed count, so virtual-time runs stay
    deterministic — and computes off the loop on real-time drivers (`_offload`; longer if the
    computation needs it). Virtual-time drivers compute inline.
    """
    trace = sess.enter(phase, message)
    n_hold = int(round((sess.spec.design_hold if seconds is None else seconds) / sess.ts))

    async def hold() -> None:
        assert sess.state is not None
        await sess.cycle(0.0, 0.0, trace, sess.measured(sess.state, baseline))

    if sess.info.has("virtual_time"):
        value = compute()
        for _ in range(n_hold):
            await hold()
        return value
    box: dict[str, Any] = {}

    async def work() -> None:
        try:
            box["value"] = await _offload(compute)
        except Exception as exc:  # re-raised below, outside the task group
            box["error"] = exc

    switch = sys.getswitchinterval()
    sys.setswitchinterval(min(switch, 0.0005))  # let the control loop take the GIL back quickly
    try:
        with _plain_errors():
            async with anyio.create_task_group() as tg:
                tg.start_soon(work)
                k = 0
                while k < n_hold or not box:
                    await hold()
                    k += 1
    finally:
        sys.setswitchinterval(switch)
    if "error" in box:
        raise box["error"]
    return box["value"]


async def _compute_travelling(sess: CycleLoop, baseline: float, v_from: float, v_to: float,
                              compute: Callable[[], Any], name: str) -> Any:
    """Reverse the travel (ramp and `reverse_settle`, as `_travel`) while `compute` runs:
    inline on virtual-time drivers (deterministic), off the loop on real-time ones (`_offload`),
    the settle extended at the new velocity until the computation is done (a replay of the
    session sets `reverse_settle` to what was recorded)."""
    settle = sess.spec.reverse_settle
    if sess.info.has("virtual_time"):
        value = compute()
        await _travel(sess, baseline, v_from, v_to, settle, name, ramp=2 * TRAVEL_RAMP)
        return value
    box: dict[str, Any] = {}

    async def work() -> None:
        try:
            box["value"] = await _offload(compute)
        except Exception as exc:
            box["error"] = exc

    with _plain_errors():
        async with anyio.create_task_group() as tg:
            tg.start_soon(work)
            trace = await _travel(sess, baseline, v_from, v_to, settle, name, ramp=2 * TRAVEL_RAMP)
            while not box:
                assert sess.state is not None
                await sess.cycle(v_to, 0.0, trace, sess.measured(sess.state, baseline + v_to))
    if "error" in box:
        raise box["error"]
    return box["value"]


@contextlib.contextmanager
def _plain_errors() -> Iterator[None]:
    """A task group raises its one error wrapped in an ExceptionGroup; the engine's handlers
    (abort, stop, say why) expect the error itself — an Abort or DriverError in the loop
    beside a computation would otherwise end as an 'internal error'."""
    try:
        yield
    except BaseExceptionGroup as eg:
        if len(eg.exceptions) == 1:
            raise eg.exceptions[0] from eg.exceptions[0].__cause__
        raise


#: the design computation runs in a forked child on Linux (set URTUNE_DESIGN_THREAD=1 to
#: compute in a thread instead, e.g. to compare the two)
_FORK = sys.platform.startswith("linux") and hasattr(os, "fork")
#: seconds the forked child may take before it is killed and the work is done in a thread
OFFLOAD_TIMEOUT = 120.0


_wait_readable = getattr(anyio, "wait_readable", None) or anyio.wait_socket_readable  # anyio ≥ 4.7 / older


def _loop_is_realtime() -> int | None:
    """The control loop's niceness when its thread runs SCHED_FIFO (a driver raised it), else None."""
    try:
        if os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0) != os.SCHED_FIFO:
            return None
        return min(os.getpriority(os.PRIO_PROCESS, 0), 0)
    except (AttributeError, OSError):
        return None


async def _offload(compute: Callable[[], Any]) -> Any:
    """Run `compute` off the control loop: in a forked child with one BLAS thread, which
    shares nothing the loop needs (no interpreter lock, no BLAS pool; not niced: on a busy
    host a niced child starves, and the arm keeps travelling until it answers); its result
    or design error comes back pickled over a socket pair between this process and its own
    child. Where fork is unavailable, or the child fails, in a thread."""
    if not _FORK or os.environ.get("URTUNE_DESIGN_THREAD"):
        return await anyio.to_thread.run_sync(compute)
    parent, child = socket.socketpair()
    keep_nice = _loop_is_realtime()
    try:
        pid = os.fork()
    except OSError:
        parent.close()
        child.close()
        return await anyio.to_thread.run_sync(compute)
    if pid == 0:  # the child: compute, send, leave without running any of the parent's exit code
        code = 0
        try:
            parent.close()
            try:
                if keep_nice is not None:
                    # the loop runs SCHED_FIFO, so nothing at a niceness can delay it: keep the
                    # loop's raised priority (the child was reset to niceness 0 on fork) and
                    # beat the host's CPU-bound jobs — the arm travels until this answers
                    os.setpriority(os.PRIO_PROCESS, 0, keep_nice)
                elif os.getpriority(os.PRIO_PROCESS, 0) < 0:
                    # not the real-time loop's raised priority (a driver may have lowered its niceness)
                    os.setpriority(os.PRIO_PROCESS, 0, 0)
            except OSError:
                pass
            try:
                from threadpoolctl import threadpool_limits

                threadpool_limits(limits=1, user_api="blas")
            except Exception:
                pass
            try:
                payload = pickle.dumps((True, compute()))
            except Exception as exc:
                try:
                    payload = pickle.dumps((False, exc))
                except Exception:
                    payload = pickle.dumps((False, RuntimeError(f"{type(exc).__name__}: {exc}")))
            child.sendall(payload)
        except BaseException:
            code = 1
        finally:
            os._exit(code)
    child.close()
    parent.setblocking(False)
    chunks: list[bytes] = []
    data = b"x"
    try:
        with anyio.move_on_after(OFFLOAD_TIMEOUT):  # a child that hangs is abandoned, not waited for
            while True:
                await _wait_readable(parent)
                data = parent.recv(1 << 20)
                if not data:
                    break
                chunks.append(data)
        if data:  # timed out
            os.kill(pid, 9)
            chunks = []
    except BaseException:
        os.kill(pid, 9)  # cancelled (Ctrl-C, abort): the child's work is not wanted
        raise
    finally:
        parent.close()
        with anyio.CancelScope(shield=True):
            while os.waitpid(pid, os.WNOHANG) == (0, 0):
                await anyio.sleep(0.001)
    if not chunks:  # the child died (or hung) without an answer: compute here after all
        return await anyio.to_thread.run_sync(compute)
    ok, value = pickle.loads(b"".join(chunks))
    if not ok:
        raise value
    return value


async def _return_to_start(sess: CycleLoop, baseline: float) -> None:
    trace = sess.enter("return", "returning to the start pose")
    gain, tol = 2.0, 2e-4
    vmax = 0.5 * sess.limits["velocity"]
    for _ in range(int(round(8.0 / sess.ts))):
        s = sess.state
        assert s is not None
        err = [s.q[i] - sess.q0[i] for i in range(sess.n)]
        if max(abs(e) for e in err) < tol and abs(s.qd[sess.j] - baseline) < 0.01:
            break
        hold = tuple(max(min(-gain * e, vmax), -vmax) for e in err)
        await sess.cycle(hold[sess.j], 0.0, trace, sess.measured(s, baseline), hold=hold)


def _kc_options(spec: TuneSpec) -> dict[str, Any]:
    return dict(gm=spec.gm, pm_deg=spec.pm, third_condition=spec.third_condition, ti_ratio=spec.ti_ratio,
                ti=spec.ti, td=spec.td, n_filter=spec.n_filter)


def _design(spec: TuneSpec, fp: FrequencyPoint, ts: float) -> tuple[PIDDesign, list[str], dict[str, Any]]:
    """The KC design (the discrete PID as it runs, when asked) and how much it would move
    with the identification's standard errors."""
    notes: list[str] = []
    kwargs = _kc_options(spec)
    design = kc_design(fp.P, fp.dP, fp.omega, period=ts if spec.discrete_design else None, **kwargs)
    spread = design_uncertainty(fp.P, fp.dP, fp.omega, fp.se_P, fp.se_dP, **kwargs)
    return design, notes, spread


async def _truth(driver: Driver, j: int, omega: float, design: PIDDesign | None, ts: float, nf: float) -> dict[str, Any]:
    grid = np.unique(np.concatenate([np.logspace(-1, math.log10(0.98 * math.pi / ts), 1200), [omega]]))
    P, dP = await driver.true_response(j, grid)
    P, dP = np.asarray(P), np.asarray(dP)
    k = int(np.flatnonzero(grid == omega)[0])
    out: dict[str, Any] = {"P": _cjson(complex(P[k])), "dP": _cjson(complex(dP[k])), "omega_bar": omega}
    if design is None:
        return out
    C, _ = pid_response(design.kp, design.ti, design.td, grid, period=ts, n_filter=nf)
    L = P * C
    m = loop_margins(grid, L)
    return {**out, **m.to_dict(), "omega": grid.tolist(), "L_re": L.real.tolist(), "L_im": L.imag.tolist()}


def _version() -> str:
    from urtune import __version__

    return __version__


def _timing(sess: CycleLoop, driver: Driver) -> dict[str, Any]:
    """Late and missed cycles per phase (real-time drivers), with the driver's own counts."""
    timing = sess.timing()
    if not timing:
        return {}
    try:
        stats = driver.stats()
    except Exception as exc:  # diagnostics only: never fail a run for them
        stats = {"error": str(exc)}
    if stats is not None:
        timing["driver"] = stats
    return timing


def _timing_note(timing: dict[str, Any]) -> str | None:
    if not timing or not (timing["late"] or timing["missed"]):
        return None
    per = ", ".join(f"{k} {v['late']}/{v['missed']}" for k, v in timing["phases"].items() if v["late"] or v["missed"])
    return (f"real-time loop: {timing['late']} late and {timing['missed']} missed controller cycles "
            f"(late/missed per phase: {per}); see the result's timing")


def _interrupt_reason(exc: BaseException, stopped: bool) -> str:
    """'interrupted by SIGTERM; the arm was commanded to stop' (the CLI's handler records the signal)."""
    sig = interrupted_by()
    what = f"interrupted by {sig}" if sig else f"interrupted ({type(exc).__name__})"
    return what + ("; the arm was commanded to stop" if stopped else "; the stop command could not be delivered")


def _emit_quietly(sess: CycleLoop, reason: str) -> None:
    """The abort event on an interrupt; a recorder that fails now must not hide the interrupt."""
    try:
        sess.emit("abort", reason)
    except Exception:
        pass


def _partial(sess: CycleLoop, spec: TuneSpec, extra: dict[str, Any]) -> dict[str, Any]:
    timing = _timing(sess, sess.driver)
    return {
        "spec": spec.model_dump(mode="json"),
        "driver": sess.info.to_dict(),
        "records": {name: tr.to_dict() for name, tr in sess.traces.items()},
        "events": sess.events,
        **({"timing": timing} if timing else {}),
        **extra,
    }


def _test_amplitude(spec: TuneSpec, picture: FrequencyPicture | None, omega: float, v0: float) -> tuple[float, str]:
    """The sine amplitude: the spec's, lowered so that while travelling the joint's velocity
    deviation |T(jω̄)|·A stays REVERSAL_MARGIN short of the offset (it never reverses)."""
    A = spec.amplitude
    if not v0 or picture is None:
        return A, ""
    P, _ = picture.response(omega)
    CP = spec.test_gain * complex(P)
    T = abs(CP / (1 + CP))
    room = abs(v0) - REVERSAL_MARGIN
    if T * A <= room:
        return A, ""
    A2 = max(room / T, 0.2 * A)
    return A2, f"sine amplitude lowered to {A2:.3g} rad/s so the joint never reverses (|T(jω̄)| = {T:.2f})"


def combine_slope(fp: FrequencyPoint, picture: FrequencyPicture) -> FrequencyPoint:
    """dP/dω from both measurements: the sine's transient (paper §3.2, sampled form) and the
    survey's slope at ω̄, weighted by their inverse variances — two independent estimates,
    the transient's noisy when its tail is long, the survey's limited by its tone spacing.
    When they disagree beyond 3 combined standard errors the transient's is kept; when the
    transient ran late commands (`slope_disturbed`) the survey's is the only one."""
    _, dPs = picture.response(fp.omega)
    dPs = complex(dPs)
    se_s = picture.slope_se(fp.omega)
    se_t = fp.se_dP
    if fp.slope_disturbed:  # late commands inside the transient sum: only the survey's slope is left
        return dataclasses.replace(fp, dP=dPs, se_dP=se_s, dP_survey=dPs, se_dP_survey=se_s,
                                   slope_method=fp.slope_method + "+survey only (late commands in the transient)")
    if not (se_s > 0 and se_t > 0) or abs(dPs - fp.dP) > 3 * math.hypot(se_s, se_t):
        return dataclasses.replace(fp, dP_transient=fp.dP, se_dP_transient=se_t, dP_survey=dPs, se_dP_survey=se_s,
                                   slope_method=fp.slope_method + "+transient only")
    wt, ws = 1 / se_t**2, 1 / se_s**2
    dP = (wt * fp.dP + ws * dPs) / (wt + ws)
    return dataclasses.replace(fp, dP=dP, se_dP=1 / math.sqrt(wt + ws), dP_transient=fp.dP, se_dP_transient=se_t,
                               dP_survey=dPs, se_dP_survey=se_s, slope_method=fp.slope_method + "+survey")


def error_bound(fp: FrequencyPoint, picture: FrequencyPicture | None, pose_drift: float = 0.0
                ) -> tuple[dict[str, float], float | None]:
    """Relative bounds on P and dP/dω meant to cover bias and noise (≥ 90 %): a noise term
    (2.5 standard errors), half (P) or a quarter (dP/dω) of the disagreement between the two
    independent measurements of the point (the sine test and the survey's coarser
    interpolation; coefficients calibrated on the 144-case grid), twice the change of S between the
    sine's start (where the slope is measured) and the start pose (where P is reported), and
    a floor for what none of them sees."""
    P, dP = complex(fp.P), complex(fp.dP)
    noise_P = 2.5 * fp.se_P / abs(P)
    noise_dP = 2.5 * fp.se_dP / abs(dP)
    gap_P = gap_dP = 0.0
    disagreement = None
    if picture is not None:
        Ps, dPs = picture.response(fp.omega)
        gap_P = abs(complex(Ps) - P) / abs(P)
        ref = complex(fp.dP_transient) if fp.dP_transient is not None else dP
        gap_dP = abs(complex(dPs) - ref) / abs(dP)
        disagreement = gap_P
    return ({"P_rel": float(noise_P + 0.5 * gap_P + BOUND_FLOOR_P),
             "dP_rel": float(noise_dP + 0.25 * gap_dP + 2 * pose_drift + BOUND_FLOOR_DP),
             "noise_P_rel": float(noise_P), "noise_dP_rel": float(noise_dP), "pose_drift_rel": float(pose_drift),
             "survey_gap_P_rel": float(gap_P), "survey_gap_dP_rel": float(gap_dP)}, disagreement)


async def tune(driver: Driver, spec: TuneSpec | None = None, *, events: EventSink | None = None,
               on_abort: Callable[[dict[str, Any]], None] | None = None) -> TuneResult:
    """Run the whole tuning experiment on a connected driver and return the result.

    A coroutine: await it where the driver is connected, e.g. (`import anyio, urtune, urtune_lti`)

        async def main():
            async with urtune_lti.LtiDriver() as driver:
                return await urtune.tune(driver, urtune.TuneSpec(joint="shoulder"))
        result = anyio.run(main)

    `events` receives every ExperimentEvent as it happens; `on_abort` receives the partial
    record on any abort or interrupt (after the stop)."""
    spec = spec or TuneSpec()
    spec.check_against(driver.info)
    sess = CycleLoop(driver, spec, events)
    j = sess.j
    sess.emit("info", "spec", spec=spec.model_dump(mode="json"))
    out: dict[str, Any] = {}
    notes: list[str] = []
    design: PIDDesign | None = None
    design_error: str | None = None
    picture: FrequencyPicture | None = None
    try:
        await sess.first()
        baseline, noise = await _baseline(sess)
        out["baseline"] = {"velocity": baseline, "noise_std": noise}
        v0 = spec.travel_velocity(driver.info) * _direction(sess)
        choice: OmegaChoice | None = None
        if spec.survey or spec.auto_omega:
            ms = plan_multisine(sess.ts, SURVEY_PEAK * min(spec.amplitude / 0.1, 1.0))
            settle = await _travel(sess, baseline, 0.0, v0, TRAVEL_SETTLE, "travel_out")
            half = len(settle.u) // 2
            u_dc = float(np.mean(settle.u[half:])) if v0 else 0.0
            y_dc = float(np.mean(settle.y[half:])) + v0 if v0 else 0.0
            sv = await _survey(sess, baseline, v0, ms)
            st, sw, sy, sd = np.asarray(sv.t), np.asarray(sv.w), np.asarray(sv.y), sv.deviation()

            def survey_and_choice() -> tuple[FrequencyPicture, OmegaChoice | None]:
                pic = fit_multisine(st, sw, sw - sy, u_dc, y_dc, ms, spec.test_gain, disturbance=sd)
                return pic, (_choose_omega(spec, pic, sess.ts) if spec.auto_omega else None)

            # fitted and the ω̄ chosen while the joint reverses and settles (the test loop is off)
            picture, choice = await _compute_travelling(sess, baseline, v0, -v0, survey_and_choice, "travel_back")
            out["survey"] = {"multisine": ms.to_dict(), "picture": picture.to_dict()}
            if choice is not None:
                out["omega_choice"] = choice.to_dict()
                omega = choice.omega
                sess.emit("info", "omega", omega=omega, reason=choice.reason)
            else:
                omega = float(spec.omega)
        else:
            omega = float(spec.omega)
            if v0:
                await _travel(sess, baseline, 0.0, -v0, spec.reverse_settle, "travel_back")
        A, why = _test_amplitude(spec, picture, omega, v0)
        if why:
            notes.append(why)
        sine = await _sine_test(sess, baseline, omega, A, spec.sine_periods(omega), -v0)
        if v0:
            await _travel(sess, baseline, -v0, 0.0, 0.0, "travel_end")
        await _post_roll(sess, baseline)
        t = np.asarray(sine.t)
        w = np.asarray(sine.w)
        e = w - np.asarray(sine.y)
        late = sine.deviation()

        def identify_and_design() -> tuple[FrequencyPoint, PIDDesign | None, str | None, dict[str, Any]]:
            # travelling, the plant changes slowly with the pose: P where the joint passes its start pose
            at = int(np.argmin(np.abs(np.asarray(sine.q) - sess.q0[j]))) if v0 else None
            fp = identify_closed_loop(t, w, e, omega, spec.test_gain, drift=bool(v0), at=at, disturbance=late)
            if picture is not None:
                fp = combine_slope(fp, picture)
            elif fp.slope_disturbed:
                raise IdentificationError(
                    f"{fp.disturbed} cycles of the sine's transient ran a late command (the client paused, so the robot "
                    "kept an older one): dP/dω from the transient would be wrong, and with the survey off there is no "
                    "second slope measurement; rerun on a less loaded host, or with the survey on")
            try:
                d, _, spread = _design(spec, fp, sess.ts)
            except DesignError as exc:
                return fp, None, str(exc), {}
            return fp, d, None, spread

        def predict(d: PIDDesign) -> tuple[Any, dict[str, Any] | None]:
            m = predicted_margins(picture, d.kp, d.ti, d.td, sess.ts, spec.n_filter)
            wt = None if spec.b is not None else choose_weights(
                picture, d.kp, d.ti, d.td, sess.ts, spec.n_filter, spec.step_duration, spec.step or 0.05,
                sess.limits["velocity"], sess.limits["acceleration"])
            return m, wt

        def design_and_predict() -> tuple[Any, ...]:
            """All of it in one computation off the loop (seconds on a busy host: never inline
            on a real-time driver), so the design phase holds the same cycles in a replay."""
            fp, d, err, spread = identify_and_design()
            return fp, d, err, spread, (predict(d) if d is not None and picture is not None else None)

        fp, design, design_error, spread, prediction = await _compute_holding(sess, baseline, design_and_predict)
        ident = fp.to_dict()
        S0 = complex(fp.S_start) if fp.S_start is not None else complex(fp.S or 0j)
        drift = abs(complex(fp.S or 0j) - S0) / abs(S0) if S0 else 0.0
        bound, disagreement = error_bound(fp, picture, drift)
        ident["error_bound"] = {"P_rel": bound["P_rel"], "dP_rel": bound["dP_rel"]}
        ident["error_bound_terms"] = bound
        out["identification"] = ident
        sess.emit("info", "identified", S=ident["S"], P=ident["P"], dP=ident["dP"])
        predicted = None
        validation = None
        if design is not None:
            b = spec.b
            weight: dict[str, Any] = {"b": spec.b, "c": spec.c, "reason": "given"}
            if prediction is not None:
                m, wt = prediction
                predicted = m.to_dict()
                if wt is not None:
                    weight = wt
                    b = weight["b"]
            if b is None:
                b, weight = 1.0, {"b": 1.0, "c": spec.c, "reason": "no survey: no prediction to choose b from"}
            c = weight["c"] if spec.b is None and "predicted" in weight else spec.c
            out["pid"] = {**design.to_dict(), "b": b, "c": c, "setpoint_weight": weight,
                          "uncertainty": spread, "predicted": predicted}
            sess.emit("info", "designed", kp=design.kp, ti=design.ti, td=design.td, b=b, alpha_deg=design.alpha_deg)
            pre = judge(spec=spec, design=out["pid"], predicted=predicted, bound=bound,
                        survey_disagreement=disagreement, validation=None)
            margins_ok = all(pre["checks"][k]["passed"] for k in ("predicted_gm", "predicted_pm") if k in pre["checks"])
            if spec.step > 0:
                if spec.return_to_start:
                    await _return_to_start(sess, baseline)
                pid = None
                if margins_ok or not driver.info.has("real_robot"):
                    pid = PID(design.kp, design.ti, design.td, sess.ts, spec.n_filter,
                              -sess.limits["velocity"], sess.limits["velocity"], b=b, c=c)
                default, tuned = await _validation_steps(sess, baseline, pid, v0)
                validation = {"step": spec.step, "travelling": abs(v0), "default": default, "pid": tuned}
                if pid is None:
                    validation["skipped"] = "PID step not run on the real robot: its predicted margins fail"
                out["validation"] = validation
        else:
            out["pid"] = None
            sess.emit("info", "no design", reason=design_error)
        out["verdict"] = judge(spec=spec, design=out["pid"], predicted=predicted, bound=bound,
                               survey_disagreement=disagreement, validation=validation, design_error=design_error)
        if spec.return_to_start:
            await _return_to_start(sess, baseline)
        sess.phase = "done"
        await sess.stop()
    except (Abort, DriverError, IdentificationError, DesignError, OSError) as exc:
        reason = str(exc) or type(exc).__name__
        stopped = await sess.stop()
        if not stopped and sess.stop_error:
            reason += f"; stop: {sess.stop_error}"
        sess.phase = "aborted"
        _emit_quietly(sess, reason)
        partial = _partial(sess, spec, out)
        if on_abort is not None:
            on_abort({"aborted": reason, "stopped": stopped, **partial})
        if isinstance(exc, (IdentificationError, DesignError)):
            exc.partial = partial  # type: ignore[attr-defined]
            raise
        raise ExperimentAborted(reason, partial=partial, stopped=stopped) from exc
    except BaseException as exc:  # cancellation, Ctrl-C, SIGTERM: stop first, say so, re-raise
        stopped = await sess.stop()
        sess.phase = "aborted"
        reason = _interrupt_reason(exc, stopped)
        _emit_quietly(sess, reason)
        if on_abort is not None:
            on_abort({"aborted": reason, "stopped": stopped, **_partial(sess, spec, out)})
        raise
    truth = None
    if driver.info.has("truth"):
        truth = await _truth(driver, j, omega, design, sess.ts, spec.n_filter)
        tP, tdP = complex(truth["P"]["re"], truth["P"]["im"]), complex(truth["dP"]["re"], truth["dP"]["im"])
        truth["P_rel_error"] = abs(fp.P - tP) / abs(tP)
        truth["dP_rel_error"] = abs(fp.dP - tdP) / abs(tdP)
        truth["bound_covers_P"] = truth["P_rel_error"] <= bound["P_rel"]
        truth["bound_covers_dP"] = truth["dP_rel_error"] <= bound["dP_rel"]
    if sess.limited:
        notes.append(f"command limited by velocity/acceleration limits in {sess.limited} cycles")
    timing = _timing(sess, driver)
    if timing:
        out["timing"] = timing
        note = _timing_note(timing)
        if note:
            notes.append(note)
    out["notes"] = notes
    sine_rec = sine.to_dict()
    sine_rec["e"] = e.tolist()
    S = fp.S or 0j
    n = np.arange(e.size)
    ess = A * np.imag(S * np.exp(1j * omega * sess.ts * n))
    sine_rec["e_tr"] = (e - ess - fp.bias).tolist()
    records: dict[str, Any] = {
        "sine": sine_rec,
        "steps": {k[len("validate_"):]: v.to_dict() for k, v in sess.traces.items() if k.startswith("validate_")},
    }
    for name, trace in sess.traces.items():  # pre_roll, survey, travel, post_roll, design, return
        if name != "sine" and not name.startswith("validate_"):
            records[name] = trace.to_dict()
    motion = sum(len(tr.t) for tr in sess.traces.values()) * sess.ts
    # the sections are built as JSON-shaped dicts and validated into the typed models once
    result = TuneResult.model_validate(dict(
        urtune_version=_version(),
        spec=spec.model_dump(mode="json"),
        driver=driver.info.to_dict(),
        joint=j + 1,
        joint_name=driver.info.joint_names[j],
        start_pose=list(sess.q0),
        truth=truth,
        records=records,
        events=sess.events,
        omega=omega,
        motion_time=motion,
        **out,
    ))
    if sess.taps is not None:
        sess.taps.result(result.model_dump(mode="json"))
    return result


#: validation rounds at most: a round whose step ran late commands (the client paused) is
#: no fair comparison, so the pair of steps is repeated — travelling out and back again, a
#: round ends where it began (travelling with the default step alone it does not: one round)
VALIDATION_ROUNDS = 3


def _late_in(trace: Trace) -> int:
    """Cycles of a step test whose command came late (the robot ran an older one)."""
    return sum(1 for x in trace.lag if x > 0)


async def _validation_steps(sess: CycleLoop, baseline: float, pid: PID | None, v0: float
                            ) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """The robot's own controller, then the PID (if given), each stepping once: at rest, or
    travelling as the identification did (out at +v0 for the default, back at −v0 for the
    PID: friction is a constant torque there, at standstill it would stick). A step that
    ran late commands is measured again in another round (up to VALIDATION_ROUNDS); each
    result says how many late cycles it had and in which round it was measured."""
    chosen: dict[str, tuple[dict[str, Any], Trace]] = {}
    last: dict[str, tuple[dict[str, Any], Trace]] = {}
    modes = ("default", "pid") if pid is not None else ("default",)
    for round_ in range(1, VALIDATION_ROUNDS + 1):
        if round_ > 1:
            sess.emit("info", f"validation round {round_}: a step ran late commands, measuring it again",
                      round=round_)
        for mode in modes:
            if not v0:
                metrics = await step_test(sess, mode, pid if mode == "pid" else None, baseline)
            elif mode == "default":
                await _travel(sess, baseline, 0.0, v0, STEP_SETTLE, "validate_travel")
                metrics = await step_test(sess, "default", None, baseline, v0)
            else:
                await _travel(sess, baseline, v0, -v0, STEP_SETTLE, "validate_reverse", ramp=2 * TRAVEL_RAMP)
                metrics = await step_test(sess, "pid", pid, baseline, -v0)
            trace = sess.traces[f"validate_{mode}"]
            metrics = {**metrics, "late_cycles": _late_in(trace), "round": round_}
            last[mode] = (metrics, trace)
            if mode not in chosen and not metrics["late_cycles"]:
                chosen[mode] = (metrics, trace)
        if v0:
            end = -v0 if pid is not None else v0
            await _travel(sess, baseline, end, 0.0, 0.0, "validate_stop")
        if all(m in chosen for m in modes) or (v0 and pid is None):
            break  # (travelling without the PID step a round does not come back: no second one)
    out: dict[str, Any] = {}
    for mode in modes:
        metrics, trace = chosen.get(mode) or last[mode]
        sess.traces[f"validate_{mode}"] = trace  # the records show the step the metrics are from
        out[mode] = metrics
    return out["default"], out.get("pid")


def _direction(sess: CycleLoop) -> float:
    """Travel towards the side with more room to the joint's position limits (+1 or −1)."""
    if not sess._pos_lower:
        return 1.0
    q = sess.q0[sess.j]
    return 1.0 if sess._pos_upper[sess.j] - q >= q - sess._pos_lower[sess.j] else -1.0


def _choose_omega(spec: TuneSpec, picture: FrequencyPicture, ts: float) -> OmegaChoice:
    kwargs = _kc_options(spec)
    period = ts if spec.discrete_design else None
    return choose_omega(picture, lambda P, dP, w: kc_design(P, dP, w, period=period, **kwargs), ts, spec.n_filter,
                        spec.gm, spec.pm, spec.step_duration, omega_min=spec.auto_omega_min(),
                        screen=(lambda P, dP, w: kc_design(P, dP, w, **kwargs)) if period else None)


async def validate(driver: Driver, spec: TuneSpec, pid: dict[str, float], *, events: EventSink | None = None,
                   on_abort: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run only the validation step tests with a given PID ({kp, ti, td}); returns metrics."""
    spec.check_against(driver.info)
    sess = CycleLoop(driver, spec, events)
    try:
        await sess.first()
        baseline, noise = await _baseline(sess)
        ctl = PID(float(pid["kp"]), float(pid["ti"]), float(pid["td"]), sess.ts, spec.n_filter,
                  -sess.limits["velocity"], sess.limits["velocity"], b=float(pid.get("b", 1.0)), c=float(pid.get("c", 0.0)))
        default, tuned = await _validation_steps(sess, baseline, ctl, spec.travel_velocity(driver.info) * _direction(sess))
        if spec.return_to_start:
            await _return_to_start(sess, baseline)
        await sess.stop()
    except (Abort, DriverError, OSError) as exc:
        stopped = await sess.stop()
        reason = str(exc) + (f"; stop: {sess.stop_error}" if not stopped and sess.stop_error else "")
        sess.phase = "aborted"
        _emit_quietly(sess, reason)
        if on_abort is not None:
            on_abort({"aborted": reason, "stopped": stopped, **_partial(sess, spec, {})})
        raise ExperimentAborted(reason, partial=_partial(sess, spec, {}), stopped=stopped) from exc
    except BaseException as exc:
        stopped = await sess.stop()
        sess.phase = "aborted"
        reason = _interrupt_reason(exc, stopped)
        _emit_quietly(sess, reason)
        if on_abort is not None:
            on_abort({"aborted": reason, "stopped": stopped, **_partial(sess, spec, {})})
        raise
    return {
        "urtune_version": _version(),
        "spec": spec.model_dump(mode="json"),
        "driver": driver.info.to_dict(),
        "joint": sess.j + 1,
        "pid": {k: float(pid[k]) for k in ("kp", "ti", "td")} | {"b": float(pid.get("b", 1.0)), "c": float(pid.get("c", 0.0))},
        "baseline": {"velocity": baseline, "noise_std": noise},
        "validation": {"step": spec.step, "default": default, "pid": tuned},
        "records": {"steps": {k[len("validate_"):]: v.to_dict() for k, v in sess.traces.items() if k.startswith("validate_")}},
        "events": sess.events,
        **({"timing": timing} if (timing := _timing(sess, driver)) else {}),
    }
