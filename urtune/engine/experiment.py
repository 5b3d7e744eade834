"""The experiment coroutines: one async procedure that runs unchanged on every driver.

`tune(driver, spec)` is a recipe of named phases, each a function with typed inputs and
outputs: the baseline at rest, the frequency survey (travelling out and back), the choice of
the test point, the closed-loop single sine, identification and design (the one pipeline,
`urtune.method.pipeline`), validation steps (the robot's own controller alone versus the
designed PID in the loop), the verdict, and the result's assembly. `TunePlan`
(`urtune.engine.plan`) says which phases run; the progress ETA reads the same plan.

A monitor checks every cycle: robot mode and safety, position excursion, velocity and
effort limits, and a growing oscillation during the test. On any fault the arm is
commanded to stop first (shielded from cancellation), everything recorded so far is kept,
and `ExperimentAborted` is raised with the reason and the partial record (`stop_on_abort`,
shared with `validate`).
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass, field
from typing import Any, Iterator

from urtune.engine.assemble import assemble_result, version
from urtune.engine.driver import Driver
from urtune.engine.gate import PidSource, margin_checks, result_picture, source_mismatch
from urtune.engine.guard import AbortSink, stop_on_abort, timing
from urtune.engine.motion import (
    Baseline,
    compute_holding,
    compute_travelling,
    measure_baseline,
    post_roll,
    return_to_start,
    run_survey,
    sine_test,
    travel,
)
from urtune.engine.plan import TunePlan, travel_direction
from urtune.engine.room import ensure_room, sine_need
from urtune.engine.session import EventSink, CycleLoop, Trace
from urtune.engine.validation import validation_steps
from urtune.method.pid import PID
from urtune.method.pipeline import (
    DesignOutcome,
    SineTest,
    StepLimits,
    SurveyTest,
    choose_test_omega,
    design_pipeline,
    fit_survey,
    survey_multisine,
)
from urtune.method.predict import OmegaChoice
from urtune.method.verdict import judge
from urtune.method.survey import FrequencyPicture, Multisine
from urtune.results import TuneResult
from urtune.errors import SafetyError
from urtune.spec import TRAVEL_SETTLE, TuneSpec

__all__ = ["tune", "validate", "TuneResult", "EventSink"]

#: While travelling, the joint's velocity deviation stays this far short of the offset, so
#: friction (whose smooth region is a few mm/s wide) never sees a reversal, rad/s.
REVERSAL_MARGIN = 0.025


@dataclass(frozen=True)
class SurveyOutcome:
    """The survey's multisine, the picture fitted from it and (ω̄ = 'auto') the frequency chosen on it."""

    multisine: Multisine
    picture: FrequencyPicture
    choice: OmegaChoice | None
    #: the sine's test point, worked out with the fit (off the loop) for the test that follows
    point: TestPoint | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"multisine": self.multisine.to_dict(), "picture": self.picture.to_dict()}


@dataclass(frozen=True)
class TestPoint:
    """Where the sine runs: ω̄, the amplitude (lowered so a travelling joint never reverses)
    and the travel velocity (signed; 0 at rest), with a note when the amplitude was lowered."""

    omega: float
    amplitude: float
    velocity: float
    note: str = ""


@dataclass
class TuneRun:
    """What the phases of one `tune` have found so far: the partial record on an abort,
    the result's sections at the end."""

    baseline: Baseline | None = None
    survey: SurveyOutcome | None = None
    point: TestPoint | None = None
    sine: Trace | None = None
    outcome: DesignOutcome | None = None
    validation: dict[str, Any] | None = None
    verdict: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)

    def judge(self, spec: TuneSpec) -> None:
        """The verdict on the design and its validation."""
        assert self.outcome is not None
        self.verdict = self.outcome.verdict(spec, self.validation)

    def sections(self) -> dict[str, Any]:
        """The result's sections found so far, in the result's order."""
        out: dict[str, Any] = {}
        if self.baseline is not None:
            out["baseline"] = self.baseline.to_dict()
        if self.survey is not None:
            out["survey"] = self.survey.to_dict()
            if self.survey.choice is not None:
                out["omega_choice"] = self.survey.choice.to_dict()
        if self.outcome is not None:
            out["identification"] = self.outcome.identification()
            out["pid"] = self.outcome.pid
        if self.validation is not None:
            out["validation"] = self.validation
        if self.verdict is not None:
            out["verdict"] = self.verdict
        return out


async def tune(driver: Driver, spec: TuneSpec | None = None, *, events: EventSink | None = None,
               on_abort: AbortSink | None = None) -> TuneResult:
    """Run the whole tuning experiment on a connected driver and return the result.

    A coroutine: await it where the driver is connected, e.g. (`import anyio, urtune, urtune_lti`)

        async def main():
            async with urtune_lti.LtiDriver() as driver:
                return await urtune.tune(driver, urtune.TuneSpec(joint="shoulder"))
        result = anyio.run(main)

    `events` receives every ExperimentEvent as it happens; `on_abort` receives the partial
    record on any abort or interrupt (after the stop)."""
    with one_blas_thread():
        spec = spec or TuneSpec()
        spec.check_against(driver.info)
        sess = CycleLoop(driver, spec, events)
        sess.emit("info", "spec", spec=spec.model_dump(mode="json"))
        plan = TunePlan(spec, driver.info)
        ms = survey_multisine(spec, sess.ts) if plan.surveys else None  # planned before anything moves
        run = TuneRun()
        async with stop_on_abort(sess, on_abort, run.sections):
            await sess.first()
            run.baseline = await measure_baseline(sess)
            base = run.baseline.velocity
            v0 = plan.speed * _direction(sess)
            if plan.surveys:
                run.survey = await survey(sess, base, v0, ms)
            elif plan.travels:
                await travel(sess, base, 0.0, -v0, spec.reverse_settle, "travel_back")
            run.point = choose_test_point(sess, run.survey, v0)
            if run.point.note:
                run.notes.append(run.point.note)
            run.sine = await sine(sess, base, run.point)
            run.outcome = await identify_and_design(sess, base, run.sine, run.point, run.survey)
            run.validation = await validate_design(sess, plan, base, run.outcome, v0)
            # judged once the validation's metrics are in (deferred bookkeeping), right after the
            # return's first command (or at the stop)
            sess.defer(functools.partial(run.judge, spec))
            if plan.returns:
                await return_to_start(sess, base)
            sess.phase = "done"
            await sess.stop()
        return await assemble_result(sess, driver, run.sine, run.point.omega, run.point.amplitude, run.outcome,
                                     run.sections(), run.notes)


# -- the phases of tune ---------------------------------------------------------------

async def survey(sess: CycleLoop, baseline: float, v0: float, ms: Multisine) -> SurveyOutcome:
    """Travel out at v0, run the multisine `ms`, then reverse to −v0 while the picture is
    fitted, (ω̄ = 'auto') the test frequency chosen on it and the sine's test point worked
    out (the test loop is off)."""
    spec = sess.spec
    settle = await travel(sess, baseline, 0.0, v0, TRAVEL_SETTLE, "travel_out")
    sv = await run_survey(sess, baseline, v0, ms)

    def fit_and_choose() -> SurveyOutcome:
        # the record's arrays are built here too, off the loop: the reverse's first command
        # goes out before any of the survey's bookkeeping, and the sine's after none of it
        test = SurveyTest.from_loop(settle.u, settle.y, sv.t, sv.w, sv.y, sv.u, sv.lag, v0, ms, spec.test_gain)
        picture = fit_survey(test)
        choice = choose_test_omega(spec, picture, sess.ts) if spec.auto_omega else None
        omega = choice.omega if choice is not None else float(spec.omega)
        return SurveyOutcome(ms, picture, choice, sine_point(spec, picture, omega, v0))

    return await compute_travelling(sess, baseline, v0, -v0, fit_and_choose, "travel_back")


def choose_test_point(sess: CycleLoop, survey: SurveyOutcome | None, v0: float) -> TestPoint:
    """ω̄ (the survey's choice, or the spec's) and the sine amplitude (`sine_point`: worked
    out with the survey's fit when there is one)."""
    if survey is not None and survey.choice is not None:
        sess.emit("info", "omega", omega=survey.choice.omega, reason=survey.choice.reason)
    if survey is not None and survey.point is not None:
        return survey.point
    return sine_point(sess.spec, survey.picture if survey is not None else None, float(sess.spec.omega), v0)


def sine_point(spec: TuneSpec, picture: FrequencyPicture | None, omega: float, v0: float) -> TestPoint:
    """The sine at ω̄: the spec's amplitude, lowered so that while travelling the joint's
    velocity deviation |T(jω̄)|·A stays REVERSAL_MARGIN short of the offset (it never
    reverses). The sine runs travelling back, at −v0."""
    A, note = spec.amplitude, ""
    if v0 and picture is not None:
        P, _ = picture.response(omega)
        CP = spec.test_gain * complex(P)
        T = abs(CP / (1 + CP))
        room = abs(v0) - REVERSAL_MARGIN
        if T * A > room:
            A2 = max(room / T, 0.2 * A)
            A, note = A2, f"sine amplitude lowered to {A2:.3g} rad/s so the joint never reverses (|T(jω̄)| = {T:.2f})"
    return TestPoint(omega, A, -v0, note)


async def sine(sess: CycleLoop, baseline: float, point: TestPoint) -> Trace:
    """The closed-loop single sine at the test point, then the travel's end and the post-roll."""
    await ensure_room(sess, baseline, point.velocity, sine_need(sess.spec, point.velocity, point.omega, point.amplitude),
                      "the sine", sess.spec.reverse_settle)
    trace = await sine_test(sess, baseline, point.omega, point.amplitude, sess.spec.sine_periods(point.omega),
                            point.velocity)
    if point.velocity:
        await travel(sess, baseline, point.velocity, 0.0, 0.0, "travel_end")
    await post_roll(sess, baseline)
    return trace


async def identify_and_design(sess: CycleLoop, baseline: float, trace: Trace, point: TestPoint,
                              survey: SurveyOutcome | None) -> DesignOutcome:
    """The design pipeline on the sine just measured, computed while the arm holds still —
    all of it in one computation off the loop (seconds on a busy host: never inline on a
    real-time driver), so the design phase holds the same cycles in a replay."""
    spec = sess.spec
    picture = survey.picture if survey is not None else None
    limits = StepLimits(sess.limits["velocity"], sess.limits["acceleration"])
    q_start = sess.q0[sess.j]

    def design() -> DesignOutcome:
        # the sine's arrays are built here, off the loop: the hold's first command goes out first
        test = SineTest.from_loop(trace.t, trace.w, trace.y, trace.u, trace.lag, trace.q, q_start, point.omega,
                                  spec.test_gain, travelling=bool(point.velocity))
        return design_pipeline(spec, test, sess.ts, picture, limits)

    outcome = await compute_holding(sess, baseline, design)
    ident = outcome.identification()
    sess.emit("info", "identified", S=ident["S"], P=ident["P"], dP=ident["dP"])
    d = outcome.design
    if d is not None:
        sess.emit("info", "designed", kp=d.kp, ti=d.ti, td=d.td, b=outcome.b, alpha_deg=d.alpha_deg)
    else:
        sess.emit("info", "no design", reason=outcome.error)
    return outcome


async def validate_design(sess: CycleLoop, plan: TunePlan, baseline: float, outcome: DesignOutcome,
                          v0: float) -> dict[str, Any] | None:
    """The validation steps of a design (none without one, or with `step` 0), from the
    start pose: the robot's own controller, then the PID — which a real robot runs only
    when its predicted margins pass."""
    spec, d = sess.spec, outcome.design
    if d is None or not plan.validates:
        return None
    if plan.returns:
        await return_to_start(sess, baseline)
    pid = None
    if outcome.margins_ok(spec) or not sess.info.has("real_robot"):
        pid = PID(d.kp, d.ti, d.td, sess.ts, spec.n_filter, -sess.envelope.pid_range, sess.envelope.pid_range,
                  b=outcome.b, c=outcome.c)
    default, tuned = await validation_steps(sess, baseline, pid, v0)
    validation: dict[str, Any] = {"step": spec.step, "travelling": abs(v0), "default": default, "pid": tuned}
    if pid is None:
        validation["skipped"] = "PID step not run on the real robot: its predicted margins fail"
    return validation


def _direction(sess: CycleLoop) -> float:
    """Travel towards the side with more room to the joint's position limits (+1 or −1)."""
    return travel_direction(sess.info, sess.q0, sess.j)


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """One BLAS thread while a tune runs: the method's matrices are small (a few thousand
    rows by a few dozen), where a BLAS pool only adds threads that spin, 10× the CPU of the
    one-threaded least squares on a shared host; restored afterwards. (The results do not
    change: the grid of bench_tuning.py is the same to the last bit either way.)"""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # a declared dependency; without it only the CPU suffers
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield


# -- validate ---------------------------------------------------------------------------

async def validate(driver: Driver, spec: TuneSpec, pid: dict[str, float], *, source: PidSource | None = None,
                   force: bool = False, events: EventSink | None = None,
                   on_abort: AbortSink | None = None) -> dict[str, Any]:
    """Validation step tests of a given PID ({kp, ti, td, b, c}), gated like `tune`'s
    (`urtune.engine.gate`): its predicted margins on a picture of this joint at this pose
    first (the `source` result's own when joint, pose and driver match, else a survey now);
    on a real robot a mismatched source is refused before motion (SafetyError) and failing
    margins stop the run before the steps (verdict rejected), unless `force`. Returns the
    metrics, the predicted margins and a verdict as `tune` gives one."""
    spec.check_against(driver.info, validate_only=True, survey=False)
    src = source or PidSource.from_saved(None, pid)
    real = bool(driver.real_robot) if driver.real_robot is not None else driver.info.has("real_robot")
    mismatch = source_mismatch(src, spec.joint_index + 1, driver.info.name, driver.info.period)
    if mismatch and real and not force:
        raise SafetyError("validation refused before motion on a real robot: " + "; ".join(mismatch)
                          + " (--force runs it anyway, at the risk of an unstable loop on the arm)")
    sess = CycleLoop(driver, spec, events)
    plan = TunePlan(spec, driver.info, validate_only=True)
    gains = {k: float(pid[k]) for k in ("kp", "ti", "td")} | {"b": float(pid.get("b", 1.0)), "c": float(pid.get("c", 0.0))}
    notes: list[str] = []
    gate: dict[str, Any] = {"source": src.describe(), "mismatch": mismatch, "forced": bool(force and real)}
    found: dict[str, Any] = {}
    predicted: dict[str, Any] | None = None
    default = tuned = None
    v0 = 0.0
    async with stop_on_abort(sess, on_abort, lambda: dict(found)):
        await sess.first()
        picture, where = result_picture(src, spec.joint_index + 1, driver.info.name, sess.q0)
        need_survey = picture is None
        if need_survey:
            spec.check_against(driver.info, validate_only=True, survey=True)
        sess.set_envelope(spec.envelope(driver.info, validate_only=True, survey=need_survey))
        base = await measure_baseline(sess)
        found["baseline"] = base.to_dict()
        v0 = plan.speed * _direction(sess)
        if picture is None:
            sess.emit("info", f"no picture to predict the PID's margins from ({where}): measuring one with a survey")
            outcome = await _validation_survey(sess, base.velocity, v0)
            found["survey"] = outcome.to_dict()
            picture, where = outcome.picture, f"a survey measured now ({where})"
        predicted, fails = margin_checks(picture, gains, sess.ts, spec.n_filter, spec.gm, spec.pm)
        gate.update(picture=where, margins_fail=fails)
        sess.emit("info", "predicted", predicted=predicted, picture=where, fails=fails)
        run_it = not (fails and real and not force)
        if fails and not real:
            notes.append("the PID's predicted margins fail (" + "; ".join(fails) + "): run because the driver is not "
                         "a real robot; on one it would be refused")
        if mismatch and not real:
            notes.append("run although " + "; ".join(mismatch) + " (refused on a real robot)")
        if (fails or mismatch) and real and force:
            notes.append("FORCED on a real robot: " + "; ".join(mismatch + fails)
                         + "; the oscillation watchdog and the envelope were the only guard")
        gate["ran"] = run_it
        for note in notes:
            sess.emit("warning", note)
        if run_it:
            ctl = PID(gains["kp"], gains["ti"], gains["td"], sess.ts, spec.n_filter,
                      -sess.envelope.pid_range, sess.envelope.pid_range, b=gains["b"], c=gains["c"])
            default, tuned = await validation_steps(sess, base.velocity, ctl, v0)
        else:
            sess.emit("info", "PID step not run on the real robot: its predicted margins fail", fails=fails)
        if plan.returns:
            await return_to_start(sess, base.velocity)
        await sess.stop()
    validation = ({"step": spec.step, "travelling": abs(v0), "default": default, "pid": tuned}
                  if default is not None else None)
    skipped = None if run_it else ("PID step not run on the real robot: its predicted margins fail ("
                                   + "; ".join(gate.get("margins_fail") or []) + ")")
    verdict = judge(spec=spec, design={**gains, "slope_mismatch_deg": None}, predicted=predicted, bound=None,
                    survey_disagreement=None, validation=validation)
    if skipped:
        verdict = {**verdict, "accepted": False, "reasons": [skipped, *verdict["reasons"]]}
    if sess.limited:
        notes.append(f"command limited by velocity/acceleration limits in {sess.limited} cycles")
    records: dict[str, Any] = {"steps": {k[len("validate_"):]: v.to_dict() for k, v in sess.traces.items()
                                         if k.startswith("validate_")}}
    records.update({k: v.to_dict() for k, v in sess.traces.items() if not k.startswith("validate_")})
    return {
        "urtune_version": version(),
        "spec": spec.model_dump(mode="json"),
        "driver": driver.info.to_dict(),
        "joint": sess.j + 1,
        "joint_name": driver.info.joint_names[sess.j],
        "start_pose": list(sess.q0),
        "pid": gains,
        "predicted": predicted,
        "gate": gate,
        "verdict": verdict,
        "baseline": found["baseline"],
        **({"survey": found["survey"]} if "survey" in found else {}),
        "validation": validation,
        "envelope": {**sess.envelope.to_dict(), "measured_velocity": sess.peak_velocity,
                     "measured_command_acceleration": sess.peak_command_acceleration},
        "motion_time": sess.cycles * sess.ts,
        "notes": notes,
        "records": records,
        "events": sess.events,
        **({"timing": t} if (t := timing(sess, driver)) else {}),
    }


async def _validation_survey(sess: CycleLoop, baseline: float, v0: float) -> SurveyOutcome:
    """The survey of `tune`, for a validation with no picture of this joint at this pose:
    out at v0, the multisine, to rest, fitted while the arm holds still, back to the start."""
    spec = sess.spec
    ms = survey_multisine(spec, sess.ts)
    settle = await travel(sess, baseline, 0.0, v0, TRAVEL_SETTLE, "travel_out")
    sv = await run_survey(sess, baseline, v0, ms)
    test = SurveyTest.from_loop(settle.u, settle.y, sv.t, sv.w, sv.y, sv.u, sv.lag, v0, ms, spec.test_gain)
    if v0:
        await travel(sess, baseline, v0, 0.0, 0.0, "travel_end")
    picture = await compute_holding(sess, baseline, lambda: fit_survey(test),
                                    message="fitting the survey; holding the arm still")
    await return_to_start(sess, baseline)
    return SurveyOutcome(ms, picture, None)
