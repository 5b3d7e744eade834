"""`urtune validate`'s side of the gate (`urtune.engine.gate`): the PID file read into one
PID per joint asked for, each with its source; the tune-only flags refused; the refusals a
real robot gets before anything moves (exit 2); and the confirmation, which shows every
joint's gains, their source (joint, pose, driver, verdict) and where its predicted margins
will come from."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Optional, Sequence

import anyio
from pydantic import Field, ValidationError

from urtune.engine.gate import PidSource, result_picture, source_mismatch
from urtune.errors import ConfigError
from urtune.app.cliio import load_json
from urtune.inputs import InputModel, format_validation_error, joint_index, parse_joint_list, shorten
from urtune.results import TuneResult

__all__ = ["PidGains", "ExportedPid", "saved_result", "load_pid_file", "validation_pids", "pid_source", "spec_base",
           "refuse_tune_only_flags", "refusals_before_motion", "confirm_validation", "TUNE_ONLY_FLAGS", "EXPORT_FORMAT"]

#: The `format` of an `urtune export --format json` file (urtune.app.export.to_json).
EXPORT_FORMAT = "urtune-pid"

#: Flags of `tune` that shape the sine test or the design, which `validate` does not run: it
#: refuses them rather than ignore them (the PID file holds the gains, b and c; the margins
#: it is judged against are the saved result's).
TUNE_ONLY_FLAGS = ("omega", "amplitude", "periods", "b", "gm", "pm", "third_condition", "ti_ratio", "ti", "td")


class PidGains(InputModel):
    """The PID of a pid file: finite gains in a physical range (a saved result's other pid
    fields — rule, alpha, uncertainty — are ignored)."""

    model_config = {**InputModel.model_config, "extra": "ignore"}  # type: ignore[misc]

    kp: float = Field(ge=1e-4, le=1000.0, description="proportional gain, (rad/s) per (rad/s)")
    ti: float = Field(ge=1e-3, le=100.0, description="integral time, s")
    td: float = Field(ge=0.0, le=10.0, description="derivative time, s")
    b: float = Field(1.0, ge=0.0, le=1.0, description="setpoint weight on the proportional term (a saved result's)")
    c: float = Field(0.0, ge=0.0, le=1.0, description="setpoint weight on the derivative term (a saved result's)")


class ExportedIsa(InputModel):
    """The ISA gains of one joint of an export file."""

    model_config = {**InputModel.model_config, "extra": "ignore"}  # type: ignore[misc]

    kp: float = Field(ge=1e-4, le=1000.0, description="proportional gain, (rad/s) per (rad/s)")
    ti_s: float = Field(ge=1e-3, le=100.0, description="integral time, s")
    td_s: float = Field(ge=0.0, le=10.0, description="derivative time, s")


class ExportedPid(InputModel):
    """One joint of an `urtune export --format json` file, as far as validate needs it (its
    parallel gains, units and predictions are ignored: the ISA gains are the PID)."""

    model_config = {**InputModel.model_config, "extra": "ignore"}  # type: ignore[misc]

    joint: int = Field(ge=1, le=6, description="the joint it was tuned for (the paper's number)")
    isa: ExportedIsa = Field(description="Kp, Ti, Td")
    b: float = Field(1.0, ge=0.0, le=1.0, description="setpoint weight on the proportional term")
    c: float = Field(0.0, ge=0.0, le=1.0, description="setpoint weight on the derivative term")
    n_filter: float = Field(10.0, ge=2.0, le=100.0, description="derivative filter N")
    period_s: Optional[float] = Field(None, gt=0.0, le=1.0, description="the sample period it was designed for, s")


def _exported(path: Path, data: dict[str, Any]) -> list[dict[str, Any]]:
    """The joints of an export file, each checked (ConfigError naming the joint and field)."""
    joints = data.get("joints")
    if not isinstance(joints, list) or not joints or not all(isinstance(e, dict) for e in joints):
        raise ConfigError(f"--pid {path}: an export file ({EXPORT_FORMAT}) must hold a list of joints")
    for i, e in enumerate(joints):
        try:
            ExportedPid.model_validate(e)
        except ValidationError as exc:
            raise ConfigError(format_validation_error(exc, prefix=f"--pid {path}: joints[{i}].", model=ExportedPid)) from None
    return joints


def _is_export_entry(entry: Any) -> bool:
    return isinstance(entry, dict) and isinstance(entry.get("isa"), dict) and "identification" not in entry


def pid_source(saved: Any, gains: dict[str, float], path: str) -> PidSource:
    """Where the PID came from: a saved result, one joint of an export file, or bare gains."""
    if _is_export_entry(saved):
        return PidSource.from_export(saved, gains, path)
    return PidSource.from_saved(saved, gains, path)


def spec_base(saved: Any) -> dict[str, Any]:
    """The TuneSpec fields a PID file fixes for its validation: a saved result's spec and
    joint, an export entry's joint and derivative filter N (flags override them)."""
    if not isinstance(saved, dict):
        return {}
    if _is_export_entry(saved):
        return {"joint": saved["joint"], "n_filter": saved.get("n_filter", 10.0)}
    base = dict(saved["spec"]) if isinstance(saved.get("spec"), dict) else {}
    if "joint" in saved:
        base["joint"] = saved["joint"]
    return base


def _json_kind(value: Any) -> str:
    return {list: "a list", str: "a string", bool: "a boolean", type(None): "null", int: "a number",
            float: "a number"}.get(type(value), type(value).__name__)


def saved_result(data: Any, what: str) -> TuneResult:
    """A saved tune result read as input, validated at the edge: a ConfigError (one line
    naming the field) when it is not a complete TuneResult."""
    try:
        return TuneResult.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, prefix=f"{what}: ", model=TuneResult)) from None


def _gains(path: Path, entry: Any) -> dict[str, float]:
    if not isinstance(entry, dict):
        raise ConfigError(f"--pid {path}: must be a JSON object ({{kp, ti, td}} or a saved result), not {_json_kind(entry)}")
    pid = entry.get("pid", entry)
    if _is_export_entry(entry):  # one joint of an export file: its ISA gains (checked by _exported)
        isa = entry["isa"]
        pid = {"kp": isa["kp"], "ti": isa["ti_s"], "td": isa["td_s"], "b": entry.get("b", 1.0), "c": entry.get("c", 0.0)}
    if "identification" in entry:  # a tune's result: the whole of it is checked here, at the edge
        result = saved_result(entry, f"--pid {path}")
        if result.pid is None:
            raise ConfigError(f"--pid {path}: joint {result.joint} has no PID to validate "
                              f"({'; '.join(result.verdict.reasons) or 'see its verdict'})")
        pid = result.pid.model_dump(mode="json")
    if not isinstance(pid, dict):
        raise ConfigError(f"--pid {path}: pid must be an object {{kp, ti, td}}, not {_json_kind(pid)}")
    try:
        return PidGains.model_validate(pid).model_dump()
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, prefix=f"--pid {path}: ", model=PidGains)) from None


def load_pid_file(path: Path, joint: str | None) -> tuple[Any, dict[str, float]]:
    """A pid file: a saved TuneResult, a list of them (the entry for --joint) or {kp, ti,
    td}; returns (the entry, its validated gains). Any other shape is refused, named."""
    return validation_pids(path, joint)[0][1:]  # type: ignore[return-value]


def validation_pids(path: Path, joint: str | None) -> list[tuple[str | None, Any, dict[str, float]]]:
    """One (joint asked, saved entry, gains) per joint --joint names (several: '2,3'), or the
    file's one PID when --joint is not given. A result list gives each joint its own entry;
    a joint it has none for, or several joints asked of a file with one PID, is refused."""
    saved = load_json(path, "--pid")  # a saved result as big as tune --json writes, parsed bounded
    asked = parse_joint_list(joint) if joint is not None else [None]
    if isinstance(saved, dict) and saved.get("format") == EXPORT_FORMAT:  # `urtune export --format json`
        saved = _exported(path, saved)
        if len(saved) == 1 and len(asked) == 1:  # one PID, as a single saved result: the gate judges the joint
            return [(asked[0], saved[0], _gains(path, saved[0]))]
    if isinstance(saved, list):  # a multi-joint (or fleet) result: each joint's entry
        entries = [r for r in saved if isinstance(r, dict) and ("pid" in r or _is_export_entry(r))]
        out = []
        for j in asked:
            mine = entries if j is None else [r for r in entries if r.get("joint") == joint_index(j) + 1]
            if len(mine) != 1:
                joints = ", ".join(shorten(r.get("joint"), 12) for r in saved if isinstance(r, dict))
                raise ConfigError(
                    f"--pid {path}: holds results for joints {joints or 'none'}; "
                    + ("name one with --joint" if j is None else f"none (or several) for joint {j}"))
            out.append((j, mine[0], _gains(path, mine[0])))
        return out
    if len(asked) > 1:
        held = saved.get("joint") if isinstance(saved, dict) else None
        raise ConfigError(f"--joint {joint}: --pid {path} holds one PID"
                          + (f" (tuned for joint {held})" if held is not None else "")
                          + "; validate several joints with a result that has each of them "
                            "('urtune tune --joint 2,3 --json FILE'), or one joint at a time")
    return [(asked[0], saved, _gains(path, saved))]


def refuse_tune_only_flags(ns: argparse.Namespace) -> None:
    """validate runs no sine and no design: their flags are refused, not ignored (exit 2)."""
    given = [f"--{f.replace('_', '-')}" for f in TUNE_ONLY_FLAGS if getattr(ns, f, None) is not None]
    if given:
        raise ConfigError(f"validate: {', '.join(given)} {'is a tune option' if len(given) == 1 else 'are tune options'}"
                          " (the sine test and the design): validate runs the PID file's gains (its b and c too) and "
                          "judges them against the margins of the result they came from")


def is_real(driver: Any) -> bool:
    """A connected driver moves real hardware (a replay of a robot log does not)."""
    if driver.real_robot is not None:
        return bool(driver.real_robot)
    return driver.info.has("real_robot")


def refusals_before_motion(driver: Any, runs: Sequence[tuple[Any, PidSource]], force: bool) -> None:
    """On a real robot, unless --force: a PID from another joint, from a rejected result or
    designed for another sample period is refused before anything moves (exit 2)."""
    if force or not is_real(driver):
        return
    info = driver.info
    problems = []
    for spec, source in runs:
        for why in source_mismatch(source, spec.joint_index + 1, info.name, info.period):
            problems.append(f"joint {spec.joint_index + 1}: {why}")
    if problems:
        raise ConfigError("validation refused on a real robot, nothing moved: " + "; ".join(problems)
                          + " (--force runs it anyway: the PID may make the loop unstable on the arm; the oscillation "
                            "watchdog then aborts it within a few periods)")


async def confirm_validation(ctx: Any, driver: Any, runs: Sequence[tuple[Any, PidSource]], force: bool,
                             seconds: float) -> None:
    """Ask once before a real robot moves (unless --yes): per joint, the gains and their
    source, where the margins will be predicted from (the saved picture at this pose, or a
    survey first), the announced peak velocity and excursion; with --force, the risk."""
    if not is_real(driver):
        return
    info = driver.info
    state = await driver.read()  # the pose decides whether the saved picture stands for it; moves nothing
    rows, risks = [], []
    for spec, source in runs:
        j = spec.joint_index + 1
        picture, why = result_picture(source, j, info.name, state.q)
        env = spec.envelope(info, validate_only=True, survey=picture is None)
        p = spec.predicted(info.period, spec.travel_velocity(info), validate_only=True, survey=picture is None, info=info)
        margins = ("predicted margins from the saved result's own picture (same joint, pose and driver)" if picture
                   is not None else f"a survey first ({why}), then the predicted margins decide whether the PID step runs")
        rows.append(f"joint {j} ({info.joint_names[j - 1]}): {source.describe()}; {margins}; peak velocity ≤ "
                    f"{env.peak_velocity:.3g} rad/s, excursion ≤ {p['excursion']:.3g} rad from the start pose")
        risks += [f"joint {j}: {w}" for w in source_mismatch(source, j, info.name, info.period)]
    if force and risks:
        ctx.say("urtune: WARNING: --force on a real robot: " + "; ".join(risks)
                + ": the PID may make the loop unstable; only the oscillation watchdog and the motion envelope guard it")
    if ctx.yes:
        return
    where = ctx.flags.get("host") or ctx.flags.get("robot") or ""
    body = rows[0] if len(rows) == 1 else "\n" + "".join(f"  {r}\n" for r in rows)
    q = (f"About to move a REAL robot ({info.name} {where}): validation step tests of {body}"
         + (f"\nFORCED despite: {'; '.join(risks)}" if force and risks else "")
         + f"\nabout {seconds:.0f} s of motion. Proceed?")
    if not await anyio.to_thread.run_sync(ctx.confirm, q):
        raise ConfigError("not confirmed: nothing moved")
