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
import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Iterator

from urtune.engine.assemble import assemble_result, version
from urtune.engine.driver import Driver
from urtune.engine.gate import PidSource, margin_checks, result_picture, source_mismatch
from urtune.engine.guard import AbortSink, stop_on_abort, timing
from urtune.engine.motion import (
    Baseline,
    SurveyUnstable,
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
from urtune.engine.room import ROOM_FRACTION, ensure_room, sine_need
from urtune.engine.session import Abort, EventSink, CycleLoop, Trace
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
from urtune.method.noise_plan import REVERSAL_MARGIN, NoisePlan, noise_plan, survey_periods_needed
from urtune.method.predict import OmegaChoice
from urtune.method.repeat import average_pictures
from urtune.method.verdict import judge, uncertain_margins
from urtune.method.survey import FrequencyPicture, Multisine, sine_test_gain
from urtune.results import TuneResult
from urtune.calibration import REMEASURE_NARROWING, REMEASURES, SURVEY_GAIN_STEP, SURVEY_RETRIES
from urtune.errors import IdentificationError, NoisySurvey, SafetyError, TransientTooLong
from urtune.spec import TRAVEL_RAMP, TRAVEL_SETTLE, Limits, TuneSpec

__all__ = ["tune", "validate", "TuneResult", "EventSink"]

#: REVERSAL_MARGIN (urtune.method.noise_plan): while travelling, the joint's velocity deviation
#: stays this far short of the offset, so friction never sees a reversal, rad/s.
#: at rest, a sine whose transient outlasted it runs again this many times as long, at most LONGER_SINES times
LONGER_SINE = 2
LONGER_SINES = 2


@dataclass(frozen=True)
class SurveyOutcome:
    """The survey's multisine, the picture fitted from it, (ω̄ = 'auto') the frequency chosen
    on it, and the test gains: the one the survey ran at (the spec's, or lower after its
    watchdog tripped) and the one the sine will run at (`sine_test_gain`), with why."""

    multisine: Multisine
    picture: FrequencyPicture
    choice: OmegaChoice | None
    survey_gain: float = 0.0
    sine_gain: float = 0.0
    gain_reason: str = ""
    given_up: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"multisine": self.multisine.to_dict(), "picture": self.picture.to_dict()}

    def test_gain(self) -> dict[str, Any]:
        """The result's `test_gain` section."""
        return {"survey": self.survey_gain, "sine": self.sine_gain, "reason": self.gain_reason,
                "surveys_given_up": list(self.given_up)}


@dataclass(frozen=True)
class TestPoint:
    """Where the sine runs: ω̄, the amplitude (lowered so a travelling joint never reverses),
    the travel velocity (signed; 0 at rest) and the test gain, with a note when the amplitude
    was lowered."""

    omega: float
    amplitude: float
    velocity: float
    note: str = ""
    test_gain: float = 0.0
    periods: int = 0  # 0: the spec's for ω̄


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
    remeasure: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)

    def sections(self) -> dict[str, Any]:
        """The result's sections found so far, in the result's order."""
        out: dict[str, Any] = {}
        if self.baseline is not None:
            out["baseline"] = self.baseline.to_dict()
        if self.survey is not None:
            out["survey"] = self.survey.to_dict()
            if self.survey.choice is not None:
                out["omega_choice"] = self.survey.choice.to_dict()
            out["test_gain"] = self.survey.test_gain()
        if self.outcome is not None:
            out["identification"] = self.outcome.identification()
            out["pid"] = self.outcome.pid
        if self.remeasure is not None:
            out["remeasure"] = self.remeasure
        if self.validation is not None:
            out["validation"] = self.validation
        if self.verdict is not None:
            out["verdict"] = self.verdict
        return out


async def tune(driver: Driver, spec: TuneSpec | None = None, *, events: EventSink | None = None,
               on_abort: AbortSink | None = None, truth: bool = True) -> TuneResult:
    """Run the whole tuning experiment on a connected driver and return the result.

    A coroutine: await it where the driver is connected, e.g. (`import anyio, urtune, urtune_lti`)

        async def main():
            async with urtune_lti.LtiDriver() as driver:
                return await urtune.tune(driver, urtune.TuneSpec(joint="shoulder"))
        result = anyio.run(main)

    `events` receives every ExperimentEvent as it happens; `on_abort` receives the partial
    record on any abort or interrupt (after the stop). `truth=False`: a caller that reads no
    `result.truth` spares the driver's exact answer (the sim's: ≈ 10 % of a tune's CPU); the
    result's `truth` is then null, as for a driver without one (the CLI always reports it)."""
    with one_blas_thread():
        return await _tune(driver, spec, events=events, on_abort=on_abort, truth=truth)


async def _tune(driver: Driver, spec: TuneSpec | None, *, events: EventSink | None,
                on_abort: AbortSink | None, truth: bool) -> TuneResult:
    """The recipe of `tune`, with one BLAS thread."""
    spec = spec or TuneSpec()
    spec.check_against(driver.info)
    driver.check_ready()  # the robot's own state: refused before the first command, nothing moved
    sess = CycleLoop(driver, spec, events)
    sess.emit("info", "spec", spec=spec.model_dump(mode="json"))
    plan = TunePlan(spec, driver.info)
    run = TuneRun()
    async with stop_on_abort(sess, on_abort, run.sections):
        await sess.first()
        run.baseline = await measure_baseline(sess)
        base = run.baseline.velocity
        v0 = plan.speed * _direction(sess)
        noise = plan_for_noise(sess, v0)
        if plan.surveys:
            run.survey = await survey(sess, base, v0, noise)
        elif plan.travels:
            await travel(sess, base, 0.0, -v0, spec.reverse_settle, "travel_back")
        run.point = choose_test_point(sess, run.survey, v0, noise)
        if run.point.note:
            run.notes.append(run.point.note)
        run.sine = await sine(sess, base, run.point)
        run.outcome, run.sine = await identify_with_longer_sine(sess, run, base)
        run.outcome = await measure_again(sess, run, base, v0, may_return=plan.returns)
        run.validation = await validate_design(sess, plan, base, run.outcome, v0)
        run.verdict = run.outcome.verdict(spec, run.validation)
        if plan.returns:
            await return_to_start(sess, base)
        sess.phase = "done"
        await sess.stop()
    return await assemble_result(sess, driver, run.sine, run.point.omega, run.point.amplitude, run.outcome,
                                 run.sections(), run.notes, truth=truth)



@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """One BLAS thread while a tune runs: the same arithmetic to the last bit in every process
    that runs it (a bridge's edge tune and a local one, a process whose BLAS pool another
    library resized), and no spinning pool threads beside the control loop (the method's
    matrices are small); restored afterwards."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # a declared dependency
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield

# -- the phases of tune ---------------------------------------------------------------

def plan_for_noise(sess: CycleLoop, v0: float, gain: float | None = None) -> NoisePlan:
    """The test plan for the pre-roll's noise (`urtune.method.noise_plan`) inside the run's
    announced envelope; `gain`: the survey's again at a gain its watchdog lowered."""
    spec = sess.spec
    default = survey_multisine(spec, sess.ts, gain if gain is not None else spec.test_gain)
    found = noise_plan(spec, sess.noise, sess.envelope.command_velocity, sess.limits["acceleration"], sess.ts, v0,
                       default)
    if gain is None or not found.adapted:
        return found
    again = noise_plan(spec.model_copy(update={"test_gain": gain}), sess.noise, sess.envelope.command_velocity,
                       sess.limits["acceleration"], sess.ts, v0, default)
    return dataclasses.replace(again, reason=found.reason)


async def survey(sess: CycleLoop, baseline: float, v0: float, noise: NoisePlan | None = None) -> SurveyOutcome:
    """Travel out at v0, run the multisine survey, then reverse to −v0 while the picture is
    fitted, the sine's test gain checked on it and (ω̄ = 'auto') the test frequency chosen
    (the test loop is off). When the survey's watchdog trips (the test loop amplifies or
    grows), the test loop is opened, the robot's own controller settles, and the survey runs
    again at a test gain SURVEY_GAIN_STEP lower — while the excursion allows, at most
    SURVEY_RETRIES times; else the tune stops with the gain to try."""
    spec = sess.spec
    noise = noise or plan_for_noise(sess, v0)
    gain, noise_reason, ms = noise.test_gain, noise.reason, noise.multisine
    if noise.adapted:
        sess.emit("info", "survey plan", noise=noise.noise, test_gain=gain, multisine=ms.to_dict(),
                  sine_seconds=noise.sine_seconds, reason=noise.reason)
    if noise.adapted and v0:
        needed = survey_periods_needed(noise.noise, sess.ts, abs(v0) - REVERSAL_MARGIN)
        if needed > NOISE_REFUSE_FACTOR * spec.survey_periods:
            raise IdentificationError(
                f"refused before the survey, nothing moved: the pre-roll measured noise {noise.noise:.2g} rad/s, which "
                f"needs a survey of about {needed} base periods for its tones to stand above it (this run's has "
                f"{spec.survey_periods}); {noise_advice(sess, v0, needed)}")
    settle = await travel(sess, baseline, 0.0, v0, TRAVEL_SETTLE, "travel_out")
    given_up: list[str] = []
    while True:
        try:
            sv, ringing = await run_survey(sess, baseline, v0, ms, gain)
            if ringing is None or len(given_up) >= SURVEY_RETRIES or not _survey_room(sess, ms, v0):
                if ringing is not None:
                    sess.emit("info", f"{ringing} at test gain {gain:g}; no survey left to try a lower gain")
                break
            raise SurveyUnstable(f"{ringing} at test gain {gain:g}")
        except SurveyUnstable as why:
            name = f"survey_unstable{len(given_up) + 1}"
            sess.traces[name] = dropped = sess.traces.pop("survey")
            sess.relabel(len(dropped.t), name)
            given_up.append(str(why))
            lower = gain / SURVEY_GAIN_STEP
            if len(given_up) > SURVEY_RETRIES or not _survey_room(sess, ms, v0):
                raise Abort(f"{why}; the test loop opened. Run again with --test-gain {lower:.3g} (or lower)"
                            + ("" if len(given_up) > SURVEY_RETRIES else
                               " — no room left in the excursion to try it here")) from None
            sess.emit("info", f"survey given up ({why}): the test loop opened; settling, then the survey again "
                      f"at test gain {lower:.3g}", attempt=len(given_up), test_gain=lower)
            await travel(sess, baseline, v0, v0, spec.reverse_settle, f"survey_settle{len(given_up)}", ramp=sess.ts)
            gain = lower
            ms = plan_for_noise(sess, v0, gain).multisine if noise.adapted else survey_multisine(spec, sess.ts, gain)
            if noise.adapted:
                sess.emit("info", "survey plan", noise=noise.noise, test_gain=gain, multisine=ms.to_dict(),
                          sine_seconds=noise.sine_seconds, reason=noise.reason)

    def fit_and_choose() -> tuple[FrequencyPicture, OmegaChoice | None]:
        # the record's arrays are built here too, off the loop: the reverse's first command
        # goes out before any of the survey's bookkeeping
        test = SurveyTest.from_loop(settle.u, settle.y, sv.t, sv.w, sv.y, sv.u, sv.lag, v0, ms, gain)
        picture = fit_survey(test)
        return picture, (choose_test_omega(spec, picture, sess.ts) if spec.auto_omega else None)

    try:
        picture, choice = await compute_travelling(sess, baseline, v0, -v0, fit_and_choose, "travel_back")
    except IdentificationError as exc:
        if ringing is not None:  # the cause, when the watchdog saw it: no noise the user could lower
            raise IdentificationError(f"{exc}; {ringing} at test gain {gain:g}, the lowest tried (a lightly damped "
                                      "mode a P test loop cannot settle within the survey)") from None
        if isinstance(exc, NoisySurvey) and exc.periods_needed and v0:
            needed = max(exc.periods_needed, spec.survey_periods + 1)
            raise IdentificationError(f"{exc}; {noise_advice(sess, v0, needed)}") from None
        raise
    sine_gain, reason = sine_test_gain(picture, gain)
    reason = f"start: {noise_reason}; sine: {reason}"
    if given_up:
        reason = f"the survey ran at {gain:g} after its watchdog tripped at higher gains; " + reason
    sess.emit("info", "test gain", survey=gain, sine=sine_gain, reason=reason)
    return SurveyOutcome(ms, picture, choice, gain, sine_gain, reason, tuple(given_up))


#: Before the survey, the tune refuses (nothing moved) when the noise needs this many times the
#: survey's base periods by the calibrated model (`survey_periods_needed`); below it the survey
#: runs, and if its tones still drown the fit's own figures say how long a survey would do.
NOISE_REFUSE_FACTOR = 2.0


def noise_advice(sess: CycleLoop, v0: float, periods: int) -> str:
    """What to run instead when the survey needs `periods` base periods: the flags, with the
    excursion the longer survey travels (what the run will then announce), or why none would do."""
    spec = sess.spec
    if periods > TuneSpec.model_fields["survey_periods"].metadata[-1].le:
        return (f"{periods} periods is more than a survey may run; the joint's noise is too high for a travelling test "
                "(lower it: the velocity measurement's filter, the controller's rate)")
    longer = spec.model_copy(update={"survey_periods": periods})
    need = longer.predicted(sess.ts, abs(v0), info=sess.info)["excursion"] / ROOM_FRACTION
    excursion = max(spec.limits.max_excursion, math.ceil(need * 100) / 100)
    if excursion > Limits.model_fields["max_excursion"].metadata[-1].le:
        return (f"a survey of {periods} periods travels {need:.2g} rad, more than an excursion may be; the joint's "
                "noise is too high for a travelling test (lower it: the velocity measurement's filter, the "
                "controller's rate)")
    flag = f" --max-excursion {excursion:g}" if excursion > spec.limits.max_excursion else ""
    return (f"run again with --survey-periods {periods}{flag} (the survey then runs {longer.survey_seconds:g} s and the "
            f"test travels up to {need * ROOM_FRACTION:.2g} rad from the start pose)")


def _survey_room(sess: CycleLoop, ms: Multisine, v0: float) -> bool:
    """Whether another survey (a settle, then the whole multisine, travelling on at v0) and
    the planned way back keep the joint within 90 % of its excursion limit."""
    if not v0:
        return True
    assert sess.state is not None
    now = sess.state.q[sess.j] - sess.q0[sess.j]
    out = now + v0 * (sess.spec.reverse_settle + ms.duration + 2 * TRAVEL_RAMP)
    back = sess.spec.travel_plan(sess.ts, abs(v0))["back"] * (1 if v0 > 0 else -1)
    return max(abs(out), abs(out - back)) <= 0.9 * sess.limits["excursion"]


def choose_test_point(sess: CycleLoop, survey: SurveyOutcome | None, v0: float,
                      noise: NoisePlan | None = None) -> TestPoint:
    """ω̄ (the survey's choice, or the spec's) and the sine amplitude: the spec's, lowered so
    that while travelling the joint's velocity deviation |T(jω̄)|·A stays REVERSAL_MARGIN
    short of the offset (it never reverses); its length the noise plan's. The sine runs
    travelling back, at −v0."""
    spec = sess.spec
    if survey is not None and survey.choice is not None:
        omega = survey.choice.omega
        sess.emit("info", "omega", omega=omega, reason=survey.choice.reason)
    else:
        omega = float(spec.omega)
    A, note = spec.amplitude, ""
    gain = survey.sine_gain if survey is not None else spec.test_gain
    if survey is not None and gain < spec.test_gain:
        # a lower test gain: a larger reference keeps the command C·A (and P's noise) as planned,
        # while the joint moves no more than the spec's amplitude
        P, _ = survey.picture.response(omega)
        T = abs(gain * complex(P) / (1 + gain * complex(P)))
        A = min(spec.amplitude * spec.test_gain / gain, spec.amplitude / max(T, 1e-9))
        note = f"sine amplitude {A:.3g} rad/s at the lowered test gain {gain:.3g} (command C·A as planned)"
    if v0 and survey is not None:
        P, _ = survey.picture.response(omega)
        CP = gain * complex(P)
        T = abs(CP / (1 + CP))
        room = abs(v0) - REVERSAL_MARGIN
        if T * A > room:
            A2 = max(room / T, 0.2 * A)
            A, note = A2, f"sine amplitude lowered to {A2:.3g} rad/s so the joint never reverses (|T(jω̄)| = {T:.2f})"
    periods = noise.sine_periods(spec, omega) if noise is not None and noise.adapted else 0
    return TestPoint(omega, A, -v0, note, gain, periods)


async def sine(sess: CycleLoop, baseline: float, point: TestPoint) -> Trace:
    """The closed-loop single sine at the test point, then the travel's end and the post-roll."""
    spec = sess.spec.model_copy(update={"periods": point.periods}) if point.periods else sess.spec
    await ensure_room(sess, baseline, point.velocity, sine_need(spec, point.velocity, point.omega, point.amplitude),
                      "the sine", sess.spec.reverse_settle)
    trace = await sine_test(sess, baseline, point.omega, point.amplitude,
                            point.periods or sess.spec.sine_periods(point.omega), point.velocity, point.test_gain)
    if point.velocity:
        await travel(sess, baseline, point.velocity, 0.0, 0.0, "travel_end")
    await post_roll(sess, baseline, point.test_gain)
    return trace


async def identify_with_longer_sine(sess: CycleLoop, run: TuneRun, baseline: float) -> tuple[DesignOutcome, Trace]:
    """`identify_and_design` on the sine just run; when its transient had not died out within
    the record (a lightly damped test loop rings for seconds), at rest the sine runs again
    LONGER_SINE times as long, at most LONGER_SINES times (the attempts stay in the records
    as `sine_short1`, …); travelling, or past that, the error stands with what to do."""
    assert run.point is not None and run.sine is not None
    for attempt in range(LONGER_SINES + 1):
        try:
            return await identify_and_design(sess, baseline, run.sine, run.point, run.survey), run.sine
        except TransientTooLong as why:
            periods = run.point.periods or sess.spec.sine_periods(run.point.omega)
            if attempt == LONGER_SINES or run.point.velocity:
                longer = periods * LONGER_SINE
                raise TransientTooLong(f"{why} (run again with --periods {longer})") from None
            name = f"sine_short{attempt + 1}"
            sess.traces[name] = short = sess.traces.pop("sine")
            sess.relabel(len(short.t), name)
            run.point = dataclasses.replace(run.point, periods=periods * LONGER_SINE)
            sess.emit("info", f"the sine's transient outlasted its {periods} periods: running it again with "
                      f"{run.point.periods}", attempt=attempt + 1)
            run.sine = await sine(sess, baseline, run.point)
    raise AssertionError("unreachable")


async def measure_again(sess: CycleLoop, run: TuneRun, baseline: float, v0: float, *,
                        may_return: bool = True) -> DesignOutcome:
    """When a predicted margin's decision is `uncertain` (within its own error of its limit,
    `urtune.method.verdict.uncertain_margins`), measure again by itself: the survey once more
    with the same multisine, test gain and travel velocity v0 as the first (the same operating
    point, within the announced envelope), from where the joint is when that keeps it within
    90 % of its excursion (after the sine, which travelled back past the start, the first
    repeat usually does), else from the start pose after a return (when the spec allows one);
    its picture averaged with the earlier ones tone by tone (`urtune.method.repeat`), and the
    design redone on the sine already measured (ω̄ stays). At most REMEASURES times; then the
    verdict decides on the values. What was done is the result's `remeasure` section; its
    robot time counts like any other phase's. Returns the design outcome to judge."""
    spec = sess.spec
    outcome = run.outcome
    assert outcome is not None and run.sine is not None and run.point is not None
    if run.survey is None or outcome.design is None:
        return outcome
    verdict = outcome.verdict(spec)
    names = uncertain_margins(verdict)
    if not names:
        return outcome
    survey_run = run.survey
    pictures = [survey_run.picture]
    attempts: list[dict[str, Any]] = []
    stop = ""
    gain, ms = survey_run.survey_gain or spec.test_gain, survey_run.multisine
    while names and len(attempts) < REMEASURES:
        start = sess.cycles
        if not _resurvey_room(sess, ms, v0):
            if not may_return or spec.travel_plan(sess.ts, abs(v0))["out"] > 0.9 * sess.limits["excursion"]:
                stop = ("no room in the excursion for another survey" if may_return else
                        "no room in the excursion for another survey without a return to the start, which the spec "
                        "turns off")
                break
            await return_to_start(sess, baseline)
        n = len(pictures) + 1
        remedy = (f"survey {n} (the first's multisine, test gain and travel), averaged tone by tone with "
                  + ("the first" if n == 2 else f"the {n - 1} before it") + "; the design redone on the same sine")
        before, errors = names, _errors(verdict, names)
        sess.emit("info", f"{', '.join(names)} within its own error of the limit: measuring again (survey {n}, "
                  "averaged with the earlier ones)", attempt=len(attempts) + 1, uncertain=names)
        settle = await travel(sess, baseline, 0.0, v0, TRAVEL_SETTLE, "resurvey_out")
        try:
            sv, _ = await run_survey(sess, baseline, v0, ms, gain)
            test = SurveyTest.from_loop(settle.u, settle.y, sv.t, sv.w, sv.y, sv.u, sv.lag, v0, ms, gain)
        except SurveyUnstable as why:
            stop = f"the repeated survey was given up ({why})"
        if v0:
            await travel(sess, baseline, v0, 0.0, 0.0, "resurvey_end")
        if not stop:

            def fit_and_average(test: SurveyTest = test) -> tuple[FrequencyPicture, FrequencyPicture]:
                new = fit_survey(test)
                return new, average_pictures([*pictures, new])

            try:
                new, picture = await compute_holding(sess, baseline, fit_and_average, phase="resurvey_fit",
                                                     message="fitting the repeated survey; holding the arm still")
            except IdentificationError as why:
                stop = f"the repeated survey could not be used ({why})"
        if stop:  # the repeat ran, its robot time spent, but it gave nothing to average
            attempts.append({"uncertain": before, "remedy": f"survey {n}: {stop}",
                             "robot_time": (sess.cycles - start) * sess.ts, "uncertain_after": before,
                             "error_before": errors, "error_after": errors})
            break
        pictures.append(new)
        survey_run = dataclasses.replace(survey_run, picture=picture)
        run.survey = survey_run
        outcome = await identify_and_design(sess, baseline, run.sine, run.point, survey_run)
        verdict = outcome.verdict(spec)
        names = uncertain_margins(verdict) if outcome.design is not None else []
        after = _errors(verdict, before)
        attempts.append({"uncertain": before, "remedy": remedy, "robot_time": (sess.cycles - start) * sess.ts,
                         "uncertain_after": names, "error_before": errors, "error_after": after})
        if outcome.design is None:
            break
        if names and all(after.get(k, 0.0) > REMEASURE_NARROWING * errors[k] for k in names if k in errors):
            stop = (f"measuring again narrowed the error by less than {(1 - REMEASURE_NARROWING) * 100:.0f} %: "
                    "the sine and the survey disagree by more than their noise")
            break
    if not attempts:
        decided = f"not measured again: {stop}; the verdict decides on the values"
    elif names:
        decided = (f"still uncertain after {len(attempts)} repeated survey{'s' if len(attempts) > 1 else ''}"
                   + (f" ({stop})" if stop else "") + ": the verdict decides on the values")
    else:
        decided = f"clear after {len(attempts)} repeated survey{'s' if len(attempts) > 1 else ''}"
    run.remeasure = {"attempts": attempts, "decided": decided}
    run.notes.append(f"a predicted margin was within its own error of its limit: {decided}")
    return outcome


def _errors(verdict: dict[str, Any], names: list[str]) -> dict[str, float]:
    """The named checks' own errors (`uncertainty`, in their units)."""
    return {k: float(verdict["checks"][k]["uncertainty"]) for k in names
            if verdict["checks"].get(k, {}).get("uncertainty") is not None}


def _resurvey_room(sess: CycleLoop, ms: Multisine, v0: float) -> bool:
    """Whether a survey from where the joint is now (at rest: the ramp to v0, the settle, the
    multisine, the stop) keeps it within 90 % of its excursion limit — after the sine, which
    travelled back at −v0 past the start, the first one usually does."""
    if not v0:
        return True
    assert sess.state is not None
    now = sess.state.q[sess.j] - sess.q0[sess.j]
    return abs(now + v0 * (TRAVEL_SETTLE + ms.duration + 2 * TRAVEL_RAMP)) <= 0.9 * sess.limits["excursion"]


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
                                  point.test_gain, travelling=bool(point.velocity))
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
    driver.check_ready()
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
    try:
        sv, _ = await run_survey(sess, baseline, v0, ms)
    except SurveyUnstable as why:
        raise Abort(f"{why}; the test loop opened: the validation's survey needs a lower --test-gain "
                    f"(at most {spec.test_gain / SURVEY_GAIN_STEP:.3g})") from None
    test = SurveyTest.from_loop(settle.u, settle.y, sv.t, sv.w, sv.y, sv.u, sv.lag, v0, ms, spec.test_gain)
    if v0:
        await travel(sess, baseline, v0, 0.0, 0.0, "travel_end")
    picture = await compute_holding(sess, baseline, lambda: fit_survey(test),
                                    message="fitting the survey; holding the arm still")
    await return_to_start(sess, baseline)
    return SurveyOutcome(ms, picture, None)
