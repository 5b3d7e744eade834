"""CLI commands of the MCAP plugin: `urtune log info|recover` and `urtune analyze`."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from urtune.app.context import CommandContext
from urtune.errors import ConfigError
from urtune.files import check_apart, check_output_dir, check_output_file
from urtune.inputs import ArgParser, field_type, finite_float
from urtune.spec import TuneSpec

__all__ = ["log", "analyze"]



def _write_json(doc: Any, dest: str, ctx: CommandContext) -> None:
    text = json.dumps(doc, indent=2, allow_nan=False, default=str)
    if dest == "-":
        ctx.stdout.write(text + "\n")
    else:
        try:
            Path(dest).write_text(text + "\n")
        except OSError as exc:
            raise ConfigError(f"--json {dest}: cannot write ({exc.strerror or exc})") from None
        ctx.say(f"wrote {dest}")


def log(ctx: CommandContext, argv: list[str]) -> int:
    """`urtune log info PATH [--json PATH|-]` and `urtune log recover PATH [--output OUT]`."""
    parser = ArgParser(prog=ctx.prog or "urtune log", description="Inspect and repair urtune session logs (MCAP).")
    sub = parser.add_subparsers(dest="action", metavar="{info,recover}")
    p_info = sub.add_parser("info", help="summarise a log: duration, channels, counts, spec, result")
    p_info.add_argument("path", type=Path)
    p_info.add_argument("--json", metavar="PATH|-", help="write the summary as JSON")
    p_rec = sub.add_parser("recover", help="turn a truncated log into a valid, indexed one")
    p_rec.add_argument("path", type=Path)
    p_rec.add_argument("--output", type=Path, help="output file (default: NAME.recovered.mcap; -o is the global driver option)")
    for p in (p_info, p_rec):
        p.error = parser.error  # type: ignore[method-assign]
    args = parser.parse_args(argv)
    if args.action is None:
        raise ConfigError(f"{parser.prog}: give an action: info PATH or recover PATH")
    if getattr(args, "json", None) not in (None, "-"):
        check_output_file(args.json, what="--json", stream=True)
    if getattr(args, "output", None) is not None:
        check_output_file(args.output, what="--output")
    check_apart({"--json": getattr(args, "json", None), "--output": getattr(args, "output", None)}, {"PATH": args.path})
    if args.action == "info":
        from .info import format_summary, summarise
        from .log import SessionLog

        session = SessionLog.load(args.path)
        if args.json:
            _write_json(summarise(session), args.json, ctx)
            if args.json == "-":
                return 0
        ctx.stdout.write(format_summary(session) + "\n")
        return 0
    from .recover import recover

    report = recover(args.path, args.output)
    ctx.stdout.write(report.summary() + "\n")
    return 0


def analyze(ctx: CommandContext, argv: list[str]) -> int:
    """`urtune analyze PATH`: identify and design from a recorded sine test, no robot."""
    parser = ArgParser(
        prog=ctx.prog or "urtune analyze",
        description="Identify P, dP/dω and design the KC PID from a recorded sine test: an urtune "
                    "session log, or a ROS 2 bag (MCAP) with JointState and a Float64MultiArray command.",
    )
    parser.add_argument("path", type=Path)
    parser.add_argument("--joint", help="joint: UR/ROS name or the paper's 1-based number (default: the log's)")
    t = lambda name: field_type(TuneSpec, name)  # noqa: E731 - the ranges are TuneSpec's
    parser.add_argument("--omega", type=finite_float(0.0, 200.0, lo_open=True, name="omega"),
                        help="test frequency, rad/s, 0 < omega ≤ 200 (default: from the log/data)")
    parser.add_argument("--test-gain", type=t("test_gain"), help="P gain C of the test controller (default: from the log/data)")
    parser.add_argument("--gm", type=t("gm"), help="required gain margin (default: the spec's, else 2)")
    parser.add_argument("--pm", type=t("pm"), help="required phase margin, degrees (default: the spec's, else 45)")
    ros = parser.add_argument_group("ROS 2 bags")
    ros.add_argument("--state-topic", help="sensor_msgs/msg/JointState topic (default /joint_states)")
    ros.add_argument("--command-topic", help="std_msgs/msg/Float64MultiArray velocity command topic "
                                            "(default /forward_velocity_controller/commands)")
    ros.add_argument("--command-index", type=int, help="position of the joint in the command array (default: UR order)")
    ros.add_argument("--amplitude", type=t("amplitude"), help="reference amplitude, rad/s (default: from the data)")
    ros.add_argument("--start", type=finite_float(0.0, 1e6, name="start"), help="sine start, s from the first command (default: from the "
                                                                                "data)")
    ros.add_argument("--open-loop", action="store_true", help="the command is the sine (no test controller)")
    parser.add_argument("--allow-incomplete", action="store_true",
                        help="analyse a sine window shorter than the recorded spec (flagged in the result)")
    parser.add_argument("--json", metavar="PATH|-", help="write the analysis as JSON")
    parser.add_argument("--report", type=Path, metavar="DIR", help="write report.json, report.md and plots into DIR")
    args = parser.parse_args(argv)
    if args.gm is not None and args.pm is not None:  # the forbidden circle must exist
        cos_pm = math.cos(math.radians(args.pm))
        if cos_pm <= 1 / args.gm:
            raise ConfigError(f"--gm {args.gm:g} with --pm {args.pm:g}°: need cos(pm) > 1/gm for a forbidden circle")
    if args.json not in (None, "-"):
        check_output_file(args.json, what="--json", stream=True)
    if args.report is not None:
        check_output_dir(args.report, what="--report")
    check_apart({"--json": args.json}, {"PATH": args.path}, directories={"--report": args.report})
    from .analyze import analyze_record, load_record

    options = {
        "joint": args.joint, "omega": args.omega, "test_gain": args.test_gain, "gm": args.gm, "pm": args.pm,
        "state_topic": args.state_topic, "command_topic": args.command_topic,
        "command_index": args.command_index, "amplitude": args.amplitude, "start": args.start,
        "open_loop": args.open_loop or None, "allow_incomplete": args.allow_incomplete,
    }
    gm, pm = options.pop("gm"), options.pop("pm")
    record = load_record(args.path, **options)
    result = analyze_record(record, gm=gm, pm=pm)
    if args.report is not None:
        from .report import write_report

        for written in write_report(result, args.report, record):
            ctx.say(f"wrote {written}")
    failed = _failed(result)
    if args.json:
        _write_json(result, args.json, ctx)
        if args.json == "-":
            if failed:
                ctx.say(f"urtune analyze: {failed}")
            return 1 if failed else 0
    ctx.stdout.write(_summary(result) + "\n")
    if failed:
        ctx.say(f"urtune analyze: {failed}")
    return 1 if failed else 0


def _failed(result: dict[str, Any]) -> str:
    """Why the analysis is no success ('' when it is): no design, or a non-finite one."""
    pid = result.get("pid")
    if not pid:
        return f"no PID design ({result.get('design_error', 'infeasible')}); exit code 1"
    bad = [k for k in ("kp", "ti", "td") if not (isinstance(pid.get(k), (int, float)) and math.isfinite(pid[k]))]
    if bad:
        return f"the design is not finite ({', '.join(bad)}); exit code 1"
    return ""


def _cx(z: dict[str, float] | None) -> str:
    return "—" if z is None else f"{z['re']:+.6g}{z['im']:+.6g}j"


def _summary(r: dict[str, Any]) -> str:
    ident = r["identification"]
    lines = [
        f"{r['source']}: joint {r['joint']}, ω̄ = {r['omega']:.6g} rad/s, "
        + ("open-loop test" if r["test_gain"] is None else f"test gain C = {r['test_gain']:.6g}")
        + f", amplitude {r['amplitude']:.4g}, sine from t = {r['start_s']:.4f} s",
    ]
    lines += [f"  {n}" for n in r["notes"]]
    if ident.get("S") is not None:
        lines.append(f"S  = {_cx(ident['S'])}   dS/dω = {_cx(ident['dS'])}")
    d = ident["diagnostics"]
    lines.append(f"P  = {_cx(ident['P'])}   dP/dω = {_cx(ident['dP'])}   "
                 f"(±{d['se_P']:.2g}, ±{d['se_dP']:.2g}; noise {d['noise_std']:.3g}, K = {d['transient_length']})")
    pid = r.get("pid")
    if pid:
        lines.append(f"PID: Kp = {pid['kp']:.5g}, Ti = {pid['ti']:.5g} s, Td = {pid['td']:.5g} s "
                     f"(α = {pid['alpha_deg']:.3g}°, {pid['rule']})")
    else:
        lines.append(f"PID: no design ({r.get('design_error', 'infeasible')})")
    return "\n".join(lines)
