"""The core commands: tune, validate, kc, drivers, status."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any, Optional, Sequence

import anyio

from pydantic import Field

from urtune.engine import registry
from urtune.app.cliio import dump_json, load_json, load_toml
from urtune.app.context import CommandContext
from urtune.app.failure import FailedRun
from urtune.errors import ConfigError, DesignError
from urtune.messages import complex_json
from urtune.inputs import ArgParser, InputModel, field_type, finite_float, parse_joint_list, shorten
from urtune.engine.interrupts import interrupted_by
from urtune.app.progress import Progress
from urtune.app.validate_gate import saved_result as _saved_result
from urtune.engine.plan import planned_phases, planned_seconds
from urtune.spec import Limits, TuneSpec, load_spec
from urtune.app.summary import format_kc, format_tune, format_validation
from urtune.app.arm_cli import arm_applies, tune_together
from urtune.app.export import cmd_export  # noqa: F401  (cli dispatches core commands by name from here)
from urtune.results import SUMMARY_POINTS, TuneResult, ValidateResult, slim_result

__all__ = ["cmd_tune", "cmd_validate", "cmd_kc", "cmd_drivers", "cmd_status", "spec_arguments", "spec_from_args",
           "sine_frequency"]




def _omega_flag(text: str) -> str | float:
    """--omega: 'auto' or a finite number written in ASCII (its range is TuneSpec's)."""
    if text.strip().lower() == "auto":
        return "auto"
    return finite_float(name="omega")(text)


def spec_arguments(p: argparse.ArgumentParser) -> None:
    """The TuneSpec flags shared by tune, validate and plugin commands that tune; each
    flag is validated against the TuneSpec field it sets (type, finite, range)."""
    t = lambda name: field_type(TuneSpec, name)  # noqa: E731
    p.add_argument("--joint", help="joint(s): UR name or the paper's number; '2,3' tunes several in turn")
    p.add_argument("--omega", type=_omega_flag, help="test frequency, rad/s, or 'auto' (default: auto, chosen from a frequency survey)")
    p.add_argument("--amplitude", type=t("amplitude"), help="reference sine amplitude, rad/s (default 0.1)")
    p.add_argument("--periods", type=t("periods"), help="sine periods (default: as many as fit in about 3.5 s, at least 6; sine_seconds "
                                                        "in --spec sets the time)")
    p.add_argument("--survey-periods", type=t("survey_periods"), help="base periods (0.5 s each) the frequency survey fits "
                                                                      "(default 3; more lift its tones above a noisy joint's noise)")
    p.add_argument("--offset", type=t("offset"), help="velocity the joint travels at during the tests, rad/s (default 0.04; 0: at rest)")
    p.add_argument("--b", type=t("b"), help="PID setpoint weight on P, 0–1 (default: chosen by the tuner)")
    p.add_argument("--test-gain", type=t("test_gain"), help="P gain of the test controller (default 0.5)")
    p.add_argument("--gm", type=t("gm"), help="required gain margin (default 2)")
    p.add_argument("--pm", type=t("pm"), help="required phase margin, degrees (default 45)")
    p.add_argument("--third-condition", choices=["ti_ratio", "fixed_td", "fixed_ti"], help="PID third condition")
    p.add_argument("--ti-ratio", type=t("ti_ratio"), help="Ti = ratio·Td (default 8; 4 is the paper's rule)")
    p.add_argument("--ti", type=t("ti"), help="fixed Ti, s")
    p.add_argument("--td", type=t("td"), help="fixed Td, s")
    p.add_argument("--step", type=t("step"), help="validation velocity step, rad/s (0 skips validation)")
    p.add_argument("--step-duration", type=t("step_duration"), help="validation step duration, s")
    p.add_argument("--max-velocity", type=field_type(Limits, "max_velocity"), help="safety: peak joint velocity, rad/s")
    p.add_argument("--max-excursion", type=field_type(Limits, "max_excursion"), help="safety: max move from the start pose, rad")
    p.add_argument("--pose", help="start pose: paper1 | paper2 | q1,..,q6 in degrees (drivers with a pose option)")
    p.add_argument("--spec", type=Path, help="TuneSpec as JSON or TOML (flags override it)")
    p.add_argument("--yes", action="store_true", help="do not ask for confirmation on a real robot")


_SPEC_FLAGS = ("omega", "amplitude", "periods", "survey_periods", "offset", "b", "test_gain", "gm", "pm", "third_condition", "ti_ratio", "ti", "td",
               "step", "step_duration")


def _json_kind(value: Any) -> str:
    return {list: "a list", str: "a string", bool: "a boolean", type(None): "null", int: "a number",
            float: "a number"}.get(type(value), type(value).__name__)


def _read_spec_file(path: Path) -> dict[str, Any]:
    """A TuneSpec from JSON (a spec, or a saved result holding one) or TOML (a [tune]
    table, or the fields at top level); anything but an object of fields is refused."""
    if path.suffix == ".toml":
        data: Any = load_toml(path, "--spec")
        where, data = ("[tune]", data["tune"]) if "tune" in data else ("the file", data)
    else:
        data = load_json(path, "--spec")  # a spec, or a saved result as big as tune --json writes
        where = "the file"
        if isinstance(data, dict) and "spec" in data:  # a saved result: its spec, and the pose it ran at
            if "identification" in data:  # a tune's result: the whole of it is checked here, at the edge
                _saved_result(data, f"--spec {path}")
            saved, where, data = data, "spec", data["spec"]
            pose = _saved_pose(saved)
            if isinstance(data, dict) and pose is not None and "pose" not in data:
                data = {**data, "pose": pose}
    if not isinstance(data, dict):
        raise ConfigError(f"--spec {path}: {where} must be an object of TuneSpec fields, not {_json_kind(data)}")
    if "pose" in data and not (isinstance(data["pose"], str) and data["pose"].strip()):
        raise ConfigError(f"--spec {path}: pose must be 'paper1', 'paper2' or 'q1,…,q6' in degrees, "
                          f"not {shorten(data['pose'])}")
    return data


def _saved_pose(result: dict[str, Any]) -> str | None:
    """The start pose a saved result ran at, as the pose option takes it (degrees): the
    driver's own pose_deg when it reported one, else the measured start pose."""
    extra = (result.get("driver") or {}).get("extra") if isinstance(result.get("driver"), dict) else None
    deg = extra.get("pose_deg") if isinstance(extra, dict) else None
    if not (isinstance(deg, list) and deg and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in deg)):
        q = result.get("start_pose")
        if not (isinstance(q, list) and q and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in q)):
            return None
        deg = [round(math.degrees(v), 6) for v in q]
    if not all(math.isfinite(v) for v in deg):
        return None
    return ",".join(f"{v:g}" for v in deg)


def spec_from_args(ctx: CommandContext, ns: argparse.Namespace, base: dict[str, Any] | None = None) -> list[TuneSpec]:
    """Spec(s) from: the driver's suggestion (e.g. a recorded spec), the config file's [tune]
    table, --spec FILE, then flags. One spec per joint when --joint lists several."""
    data: dict[str, Any] = dict(base or {})
    data.update(ctx.flags.get("tune_table") or {})
    if getattr(ns, "spec", None):
        data.update(_read_spec_file(ns.spec))
    data.pop("pose", None)  # a driver option, applied by _apply_pose
    for name in _SPEC_FLAGS:
        v = getattr(ns, name, None)
        if v is not None:
            data[name] = v
    flags = {k: getattr(ns, k) for k in ("max_velocity", "max_excursion") if getattr(ns, k, None) is not None}
    if flags:
        limits = data.get("limits") if data.get("limits") is not None else {}
        if isinstance(limits, dict):  # anything else is refused, named, by the model
            data["limits"] = {**limits, **flags}
    if getattr(ns, "joint", None) is not None:
        return [load_spec({**data, "joint": j}) for j in parse_joint_list(ns.joint)]
    return [load_spec(data)]


def _apply_pose(ctx: CommandContext, ns: argparse.Namespace) -> None:
    """--pose, else the pose of a --spec file (a saved result's start pose) unless -o pose
    is given: the driver's pose option. A driver without one refuses --pose and, for a
    spec file's pose, says that the robot must be moved there."""
    if getattr(ns, "pose", None):
        cls = ctx.driver_class()
        if "pose" not in cls.Config.model_fields:
            raise ConfigError(f"--pose: driver {ctx.driver_name!r} cannot set a pose; move the robot there first")
        ctx.driver_options["pose"] = ns.pose
    elif getattr(ns, "spec", None):
        pose = _read_spec_file(ns.spec).get("pose")
        if pose is not None and "pose" not in ctx.driver_options:
            if "pose" in ctx.driver_class().Config.model_fields:
                ctx.driver_options["pose"] = pose
            else:
                ctx.say(f"note: --spec {ns.spec} was run at the pose {pose} (degrees); driver {ctx.driver_name!r} "
                        "cannot set a pose: the robot is tuned where it stands")
    if getattr(ns, "yes", False):
        ctx.yes = True


def _progress(ctx: CommandContext, label: str = "") -> Progress:
    """The run's progress display on stderr: a live line on a terminal (one robot), phase
    lines otherwise (a fleet's robots write together, so each line is labelled)."""
    progress = Progress(ctx.stderr, label, live=False if label else None)
    if not label:
        ctx.live_line = progress  # ctx.say ends the live line first
    return progress


def _joint_name(driver: Any, spec: TuneSpec) -> str:
    names = getattr(driver.info, "joint_names", ()) or ()
    j = spec.joint_index
    return str(names[j]) if j < len(names) else str(spec.joint)


def _is_real(driver: Any) -> bool:
    """A connected driver moves real hardware: its own word first (a replay of a robot log
    says False although the recorded info says real_robot), else what it reported."""
    if driver.real_robot is not None:
        return bool(driver.real_robot)
    return driver.info.has("real_robot")


def _ready_to_move(driver: Any, specs: Sequence[TuneSpec], *, validate_only: bool = False) -> None:
    """The refusals that come before the confirmation, with nothing commanded (exit 2): every
    spec within the limits on this driver (`TuneSpec.check_against`, the engine's own check of
    the limits against the robot's) and the robot ready for commands (`Driver.check_ready`: on
    a real UR its modes, the speed slider, no program of its own running)."""
    for spec in specs:
        spec.check_against(driver.info, validate_only=validate_only, survey=False if validate_only else None)
    driver.check_ready()


def sine_frequency(spec: TuneSpec, period: float) -> str:
    """The sine's frequency as the confirmation announces it: the given one, or for 'auto'
    the band it will be chosen in after the survey (the announced limits hold over all of it)."""
    if not spec.auto_omega:
        return format(float(spec.omega), "g") + " rad/s"
    return (f"a frequency chosen after the frequency survey (omega auto), between {spec.auto_omega_min():.3g} and "
            f"{spec.omega_bound(period):.3g} rad/s")


async def _confirm(ctx: CommandContext, driver: Any, specs: Sequence[TuneSpec], what: str, *, fleet: bool = False) -> None:
    """Ask once before moving a real robot (after connecting, which moves nothing), unless
    --yes: every joint of the run, in turn, with its predicted peak velocity and excursion."""
    if ctx.yes or not _is_real(driver):
        return
    if fleet:
        raise ConfigError("tuning a fleet that includes real robots needs --yes (one prompt per robot would interleave)")
    where = ctx.flags.get("host") or ctx.flags.get("robot") or ""
    info = driver.info
    steps_only = what.startswith("validation")
    rows = []
    for spec in specs:
        v0 = spec.travel_velocity(info)
        p = spec.predicted(info.period, v0, info=info)  # the envelope on this driver's limits
        omega = sine_frequency(spec, info.period)
        motion = (f"velocity steps of {spec.step:g} rad/s for {spec.step_duration:g} s" if steps_only
                  else f"a sine of ≤ {spec.amplitude:g} rad/s at {omega}")
        rows.append(f"joint {spec.joint_index + 1} ({_joint_name(driver, spec)}): travelling at ±{v0:g} rad/s with "
                    f"{motion}, peak velocity ≤ {p['peak_velocity']:.3g} rad/s, "
                    f"excursion ≤ {p['excursion']:.3g} rad from the start pose")
    seconds = sum(planned_seconds(s, info, validate_only=steps_only) for s in specs)
    if len(rows) == 1:
        q = f"About to move a REAL robot ({info.name} {where}): {what} on {rows[0]}; about {seconds:.0f} s of motion. Proceed?"
    else:
        q = (f"About to move a REAL robot ({info.name} {where}): {what} on {len(rows)} joints, one after the other:\n"
             + "".join(f"  {r}\n" for r in rows) + f"about {seconds:.0f} s of motion in all. Proceed for all {len(rows)}?")
    if not await anyio.to_thread.run_sync(ctx.confirm, q):
        raise ConfigError("not confirmed: nothing moved")


#: How much of the per-cycle records a --json result keeps (`--records`): none, summary, full.
RECORDS_LEVELS = ("none", "summary", "full")
RECORDS_DEFAULT = "summary"
def _records_flag(text: str) -> str:
    """--records: none, summary or full."""
    if text.strip().lower() not in RECORDS_LEVELS:
        raise argparse.ArgumentTypeError(f"expected one of {', '.join(RECORDS_LEVELS)}; got {shorten(text, raw=True)}")
    return text.strip().lower()


def _records_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--records", type=_records_flag, default=RECORDS_DEFAULT, metavar="none|summary|full",
                   help=f"how much of the per-cycle records --json keeps: none, summary ({SUMMARY_POINTS} points per trace, "
                        "evenly spread; the default) or full (a partial record on an abort is always full)")


def _partial_of(exc: BaseException) -> dict[str, Any]:
    """The partial record an engine failure carries (with whether the stop was delivered)."""
    partial = getattr(exc, "partial", None)
    if not isinstance(partial, dict):
        return {}
    return {"stopped": getattr(exc, "stopped", True), **partial}


#: What a tune run leaves per robot and joint: its TuneResult, or the record of its failure.
RunOutcome = TuneResult | FailedRun | ValidateResult


def _json_of(r: RunOutcome) -> dict[str, Any]:
    """The JSON dict of one outcome (the output edge: nothing before it dumps a result)."""
    return r.model_dump(mode="json") if isinstance(r, (TuneResult, ValidateResult)) else r.to_json()


def _write_outputs(ctx: CommandContext, results: list[RunOutcome], json_target: str | None, report: Path | None) -> None:
    if json_target:
        level = ctx.flags.get("records", RECORDS_DEFAULT)
        slim = [slim_result(_json_of(r), level) for r in results]  # the report keeps all
        dump_json(slim[0] if len(slim) == 1 else slim, json_target)
    if report is not None and any(isinstance(r, TuneResult) for r in results):
        from urtune.app.report import write_reports

        ctx.say(f"report: {write_reports(results, report)}")
        arm = next((r.arm for r in results if isinstance(r, TuneResult) and r.arm is not None), None)
        if arm is not None:  # the joints tuned together: the matrix, the coupling, the together steps
            from urtune.app.arm_report import write_arm_report

            data = arm.model_dump(mode="json")
            ctx.say(f"arm report: {write_arm_report(data, report / 'arm', traces=data.get('records') or {})}")


async def _tune_one(ctx: CommandContext, cfg: Any, specs: list[TuneSpec], label: str, out: Any,
                    results: list[RunOutcome], aborted: dict[str, Any] | None = None) -> list[RunOutcome]:
    """Tune each spec in turn on one robot, appending to `results` as each finishes (so a
    later joint's failure loses nothing of the earlier ones); `aborted` receives the
    partial record of a joint that was aborted or interrupted."""
    from urtune.engine.experiment import tune

    driver = ctx.make_driver(cfg, record_suffix=label.strip(" []"))
    progress = _progress(ctx, label)
    async with driver:
        base = driver.suggested_spec()
        if base:
            specs = [load_spec({**base, **s.model_dump(exclude_unset=True)}) for s in specs]
        _ready_to_move(driver, specs)
        await _confirm(ctx, driver, specs, "closed-loop sine test and validation steps", fleet=bool(label))
        info = driver.info
        if arm_applies(specs, bool(ctx.flags.get("one_at_a_time")), driver.remote_tuner()):
            await tune_together(driver, specs, progress, out, label, results, aborted)
            return results
        plans = [planned_phases(s, info) for s in specs]
        for k, spec in enumerate(specs):
            later = sum(d for plan in plans[k + 1:] for _, d in plan)
            progress.start(k + 1, len(specs), _joint_name(driver, spec), plans[k], later, info.period,
                           virtual=info.has("virtual_time"))
            # a robot that runs the experiment next to itself (a real-time robot behind a
            # zenoh bridge) is given the spec; any other is driven from here
            remote = driver.remote_tuner()
            try:
                if remote is not None:
                    res = await remote.tune_at_edge(spec, events=progress, taps=driver.taps,
                                                    on_abort=aborted.update if aborted is not None else None)
                else:
                    res = await tune(driver, spec, events=progress,
                                     on_abort=aborted.update if aborted is not None else None)
            except BaseException:
                progress.end_line()  # the error that follows gets a line of its own
                raise
            progress.done()
            if label:
                res.robot = label.strip(" :[]")
            results.append(res)
            out.write(format_tune(res, label) + "\n")
            out.flush()
    return results


def cmd_tune(ctx: CommandContext, argv: Sequence[str]) -> int:
    """urtune tune: the whole experiment, with a summary, --json and --report."""
    p = ArgParser(prog=ctx.prog, description="Identify, design and validate a PID for one or more joints.")
    spec_arguments(p)
    p.add_argument("--json", metavar="PATH|-", help="write the TuneResult JSON (a list for several joints/robots)")
    p.add_argument("--report", type=Path, metavar="DIR", help="write PNG plots and index.html")
    _records_argument(p)
    p.add_argument("--one-at-a-time", action="store_true", help="several joints: tune each alone, in turn (the "
                   "default tunes them together: one joint survey, their sines at once, a matrix of their coupling)")
    ns = p.parse_args(list(argv))
    ctx.flags["records"] = ns.records
    ctx.flags["one_at_a_time"] = ns.one_at_a_time
    _apply_pose(ctx, ns)
    specs = spec_from_args(ctx, ns)
    out = ctx.stderr if ns.json == "-" else ctx.stdout
    cls = ctx.driver_class()
    config = ctx.driver_config()
    ctx.check_outputs(json=ns.json, report=ns.report, inputs={"--spec": ns.spec})  # before anything connects or moves

    results: list[RunOutcome] = []
    aborted: dict[str, Any] = {}

    async def run() -> list[RunOutcome]:
        configs = await cls.expand(config)
        if len(configs) == 1:
            return await _tune_one(ctx, configs[0], specs, "", out, results, aborted)

        async def one(c: Any) -> None:
            label = f"[{getattr(c, 'robot', '?')}] "
            try:
                await _tune_one(ctx, c, specs, label, out, results)
            except Exception as exc:  # one robot's failure does not stop the others
                out.write(f"{label}failed: {exc}\n")
                results.append(FailedRun.of_robot(getattr(c, "robot", "?"), str(exc), _partial_of(exc)))

        async with anyio.create_task_group() as tg:
            for c in configs:
                tg.start_soon(one, c)
        return sorted(results, key=lambda r: str(r.robot if r.robot is not None else ""))

    try:
        results = anyio.run(run)
    except BaseException as exc:
        # keep everything: the joints already tuned and the failed one's partial record
        if ns.json:
            _write_partial(ctx, exc, results, aborted, ns.json)
        raise
    _write_outputs(ctx, results, ns.json, ns.report)
    return exit_status(results)


def exit_status(results: list[RunOutcome]) -> int:
    """1 when any robot or joint failed, 3 when any design was rejected by its verdict, else 0."""
    if any(isinstance(r, FailedRun) for r in results):
        return 1
    if any(not r.verdict.accepted for r in results if isinstance(r, TuneResult)
           or (isinstance(r, ValidateResult) and r.verdict is not None)):
        return 3
    return 0


def _write_partial(ctx: CommandContext, exc: BaseException, results: list[RunOutcome],
                   aborted: dict[str, Any], target: str) -> None:
    """The partial record of an aborted or interrupted run (with the reason and every
    sample recorded so far), after the results of the joints already done; to stdout too."""
    if isinstance(exc, ConfigError) and not results and not _moved(aborted):
        return  # refused before anything moved: there is no record to keep
    failed = {**_partial_of(exc), **aborted}
    if "aborted" not in failed or not failed["aborted"]:
        sig = interrupted_by()
        failed["aborted"] = (f"interrupted by {sig}" if sig and isinstance(exc, KeyboardInterrupt)
                             else str(getattr(exc, "reason", exc) or type(exc).__name__))
    failed = {"aborted": failed.pop("aborted"), **failed}
    try:
        dump_json(failed if not results else [*map(_json_of, results), failed], target)
    except (OSError, ValueError) as err:
        ctx.say(f"urtune: the partial record could not be written to {target}: {err}")
        return
    ctx.say(f"partial record written to {'stdout' if target == '-' else target}")


def cmd_validate(ctx: CommandContext, argv: Sequence[str]) -> int:
    """urtune validate --pid FILE: step tests of a saved PID versus the default controller,
    gated like tune (urtune.app.validate_gate, urtune.engine.gate); exit 0/3 by its verdict."""
    from urtune.app import validate_gate as vg

    p = ArgParser(prog=ctx.prog, description="Validation step tests with a PID saved by 'urtune tune --json', "
                "gated like tune: its predicted margins on this joint at this pose first.")
    p.add_argument("--pid", type=Path, required=True, help="JSON from 'tune --json', from 'export --format json', or {kp, ti, td}")
    spec_arguments(p)
    p.add_argument("--force", action="store_true", help="on a real robot, run a PID the gate refuses (another "
                   "joint's, a rejected result's, failing predicted margins): at the risk of an unstable loop")
    p.add_argument("--json", metavar="PATH|-", help="write the validation JSON (a list for several joints)")
    _records_argument(p)
    ns = p.parse_args(list(argv))
    vg.refuse_tune_only_flags(ns)
    entries = vg.validation_pids(ns.pid, ns.joint)
    _apply_pose(ctx, ns)
    runs = []
    for joint, saved, pid in entries:
        ns.joint = joint
        runs.append((spec_from_args(ctx, ns, vg.spec_base(saved))[0], vg.pid_source(saved, pid, str(ns.pid)), pid))
    ctx.driver_config()
    ctx.check_outputs(json=ns.json, inputs={"--pid": ns.pid, "--spec": ns.spec})  # before anything connects or moves
    from urtune.engine.experiment import validate

    aborted: dict[str, Any] = {}
    results: list[RunOutcome] = []

    async def run() -> list[RunOutcome]:
        async with ctx.make_driver() as driver:
            pairs = [(spec, source) for spec, source, _ in runs]
            vg.refusals_before_motion(driver, pairs, ns.force)
            _ready_to_move(driver, [s for s, _ in pairs], validate_only=True)
            seconds = sum(planned_seconds(s, driver.info, validate_only=True) for s, _ in pairs)
            await vg.confirm_validation(ctx, driver, pairs, ns.force, seconds)
            progress = _progress(ctx)
            for k, (spec, source, pid) in enumerate(runs):
                progress.start(k + 1, len(runs), _joint_name(driver, spec),
                               planned_phases(spec, driver.info, validate_only=True),
                               period=driver.info.period, virtual=driver.info.has("virtual_time"))
                try:
                    res = await validate(driver, spec, pid, source=source, force=ns.force, events=progress,
                                         on_abort=aborted.update)
                except BaseException:
                    progress.end_line()
                    raise
                progress.done()
                results.append(ValidateResult.model_validate(res))
                (ctx.stderr if ns.json == "-" else ctx.stdout).write(format_validation(res) + "\n")
            return results

    try:
        anyio.run(run)
    except BaseException as exc:
        if ns.json:
            _write_partial(ctx, exc, results, aborted, ns.json)
        raise
    slim = [slim_result(_json_of(r), ns.records) for r in results]
    dump_json(slim[0] if len(slim) == 1 else slim, ns.json)
    return exit_status(results)


def _moved(partial: dict[str, Any]) -> bool:
    """Whether a partial record holds any cycle driven (a refusal before motion holds none)."""
    records = partial.get("records") if isinstance(partial.get("records"), dict) else {}
    return any(isinstance(r, dict) and r.get("t") for r in records.values())


class KcPoint(InputModel):
    """The known frequency point of `urtune kc`: where it is and how it is sampled."""

    omega: float = Field(gt=0.0, le=1e4, description="frequency ω̄, rad/s")
    period: Optional[float] = Field(None, ge=1e-5, le=1.0, description="sample period of the discrete PID, s")


#: |P| and |dP/dω| a joint can have: beyond these the design's numbers are meaningless.
KC_MAGNITUDE = (1e-9, 1e9)


def _complex(text: str, name: str, *, nonzero: bool = False) -> complex:
    """A finite complex number (`-0.024+0.0145j`, `i` for `j` accepted) of a sane size."""
    try:
        z = complex(text.replace(" ", "").replace("i", "j"))
    except ValueError:
        raise ConfigError(f"--{name}: expected a complex number like -0.024+0.0145j (got {shorten(text)})") from None
    lo, hi = KC_MAGNITUDE
    if not (math.isfinite(z.real) and math.isfinite(z.imag)) or abs(z) > hi or (nonzero and abs(z) < lo):
        raise ConfigError(f"--{name}: must be finite with {lo:g} ≤ |{name}| ≤ {hi:g} (got {shorten(text)})")
    return z


def cmd_kc(ctx: CommandContext, argv: Sequence[str]) -> int:
    """urtune kc: design from a known point P, dP/dω at ω̄ (no robot)."""
    t = lambda name: field_type(TuneSpec, name)  # noqa: E731
    p = ArgParser(prog=ctx.prog, description="KC design from a known frequency point.")
    p.add_argument("--omega", type=field_type(KcPoint, "omega"), required=True, help="frequency ω̄, rad/s")
    p.add_argument("--P", required=True, help="P(jω̄), e.g. -0.024+0.0145j")
    p.add_argument("--dP", required=True, help="dP/dω at ω̄, e.g. -3.86e-4+5.4e-4j")
    p.add_argument("--gm", type=t("gm"), default=2.0, help="gain margin (default 2)")
    p.add_argument("--pm", type=t("pm"), default=45.0, help="phase margin, degrees (default 45)")
    p.add_argument("--third-condition", choices=["ti_ratio", "fixed_td", "fixed_ti"], default="ti_ratio")
    p.add_argument("--ti-ratio", type=t("ti_ratio"), default=4.0, help="Ti = ratio·Td (default 4)")
    p.add_argument("--ti", type=t("ti"), help="fixed Ti, s")
    p.add_argument("--td", type=t("td"), help="fixed Td, s")
    p.add_argument("--period", type=field_type(KcPoint, "period"),
                   help="design the discrete PID that runs at this sample period, s")
    p.add_argument("--n-filter", type=t("n_filter"), default=10.0, help="derivative filter N (with --period)")
    p.add_argument("--json", metavar="PATH|-", help="write the design as JSON")
    ns = p.parse_args(list(argv))
    from urtune.method.kc import kc_design

    P, dP = _complex(ns.P, "P", nonzero=True), _complex(ns.dP, "dP")
    if ns.period is not None and ns.omega * ns.period >= math.pi:
        raise ConfigError(f"--omega {ns.omega:g} with --period {ns.period:g}: above the Nyquist frequency "
                          f"{math.pi / ns.period:.4g} rad/s")
    if ns.json is not None and ns.json != "-":
        from urtune.files import check_output_file

        check_output_file(ns.json, what="--json", stream=True)
    try:
        d = kc_design(P, dP, ns.omega, gm=ns.gm, pm_deg=ns.pm, third_condition=ns.third_condition,
                      ti_ratio=ns.ti_ratio, ti=ns.ti, td=ns.td, period=ns.period, n_filter=ns.n_filter)
    except (DesignError, ArithmeticError) as exc:
        raise ConfigError(str(exc) or type(exc).__name__) from None
    if not all(math.isfinite(v) and v >= 0 for v in (d.kp, d.ti, d.td)):
        raise ConfigError(f"no usable design: Kp {d.kp:.4g}, Ti {d.ti:.4g}, Td {d.td:.4g} are not finite and positive "
                          "(the point is outside what a PID can shape)")
    data = {"omega": ns.omega, "P": complex_json(P), "dP": complex_json(dP), "pid": d.to_dict()}
    (ctx.stderr if ns.json == "-" else ctx.stdout).write(format_kc(data) + "\n")
    dump_json(data, ns.json)
    return 0


def cmd_drivers(ctx: CommandContext, argv: Sequence[str]) -> int:
    """urtune drivers [NAME]: what entry points provide, one line each, importing nothing;
    with NAME, that driver's -o options (its class is imported, nothing connects)."""
    p = ArgParser(prog=ctx.prog, description="List installed drivers, plugins and commands (importing none of them); "
                "with NAME, that driver's -o options with their defaults, ranges and meaning.")
    p.add_argument("name", nargs="?", help="a driver: list its options (nothing connects)")
    ns = p.parse_args(list(argv))
    if ns.name is not None:
        return _driver_help(ctx, ns.name)
    for title, group in (("drivers", registry.DRIVERS), ("plugins", registry.PLUGINS), ("commands", registry.COMMANDS)):
        ctx.stdout.write(f"{title}:\n")
        for r in registry.available(group):
            ctx.stdout.write(f"  {r.name:<9} {r.summary}  [{r.target}, {r.distribution}]\n")
    ctx.stdout.write("\n'urtune drivers NAME' lists a driver's -o options.\n")
    return 0


def _driver_help(ctx: CommandContext, name: str) -> int:
    """One driver's options: name, type, default, allowed range and one line each."""
    from urtune.app.context import WELL_KNOWN_FLAGS

    cls, rows = registry.driver_options(name)  # an unknown name: DriverNotFound, exit 2, naming the installed ones
    summary = next((r.summary for r in registry.available(registry.DRIVERS) if r.name == name), "")
    w = ctx.stdout
    w.write(f"driver {name}: {summary}\n")
    w.write(f"options (-o KEY=VALUE, repeatable; lists as a,b,c; or a [driver.{name}] table in --config):\n")
    table = [("option", "type", "default", "allowed", "meaning")]
    table += [(r.name, r.type, r.default, r.allowed.removeprefix("one of ") or "-", r.description) for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(4)]
    for row in table:
        w.write("  " + "  ".join(f"{cell:<{widths[i]}}" for i, cell in enumerate(row[:4])) + f"  {row[4]}\n")
    flags = [f"--{f.replace('_', '-')}" for f in WELL_KNOWN_FLAGS if f in cls.Config.model_fields]
    if flags:
        w.write(f"the global flag{'s' if len(flags) > 1 else ''} {', '.join(flags)} set the option of the same name\n")
    return 0


def cmd_status(ctx: CommandContext, argv: Sequence[str]) -> int:
    """urtune status: connect, print the driver's info and one state, move nothing."""
    p = ArgParser(prog=ctx.prog, description="Connect, print what the driver reports, move nothing.")
    p.add_argument("--json", metavar="PATH|-", help="write info and state as JSON")
    ns = p.parse_args(list(argv))
    ctx.record_by_default = False  # status moves nothing: recorded only when --record asks
    ctx.driver_config()
    ctx.check_outputs(json=ns.json)

    async def run() -> dict[str, Any]:
        async with ctx.make_driver() as driver:
            state = await driver.read()
            return {"info": driver.info.to_dict(), "state": state.to_dict()}

    data = anyio.run(run)
    info, st = data["info"], data["state"]
    w = ctx.stdout if ns.json != "-" else ctx.stderr
    w.write(f"driver {info['name']}: {info['model']}\n")
    w.write(f"  rate {1 / info['period']:g} Hz, joints {', '.join(info['joint_names'])}, capabilities {', '.join(info['capabilities']) or '-'}\n")
    for k, v in info.get("extra", {}).items():
        if isinstance(v, (str, int, float, bool)):
            w.write(f"  {k}: {v}\n")
    w.write(f"  robot mode {st['robot_mode']}, safety mode {st['safety_mode']}" + (f", fault {st['fault']}" if st["fault"] else "") + "\n")
    w.write("  q [deg]: " + ", ".join(f"{math.degrees(q):.2f}" for q in st["q"]) + "\n")
    dump_json(data, ns.json)
    return 0
