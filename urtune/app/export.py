"""Carry a tuned PID to the robot: `urtune export RESULT --format ros2|json [-o FILE]`.

- `ros2`: a parameter file for ros2_controllers' `pid_controller` (Jazzy and newer
  parameter names: `gains.<dof>.p/i/d/u_clamp_max/u_clamp_min/antiwindup_strategy/
  tracking_time_constant/feedforward_gain`), one controller for every joint in RESULT,
  named as the UR ROS 2 driver names them. Parallel form: p = Kp, i = Kp/Ti, d = Kp·Td.
  The setpoint weight b is expressed exactly by feedforward_gain = −Kp·(1 − b) (the
  controller adds feedforward_gain·reference to its PID output); the derivative filter N
  and the derivative weight c are not expressible (its D is unfiltered and acts on the
  error, c = 1); its integral is forward Euler where urtune's is backward Euler. The file
  says so, and gives the tuned and the exported controller's C(jω̄) side by side.
- `json`: per joint, the ISA and parallel gains with units, Ts, N, b, c, the output
  limits, the UR joint name and the UR ROS 2 name: what `urtune.PID` needs (docs/applying.md).

RESULT is a `urtune tune --json` file (one result, or a list for several joints) or a
`urtune validate --json` file. Bad input exits 2 with one line; a design its own verdict
rejected is exported all the same, with a warning on stderr naming the reasons.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

from urtune.app.context import CommandContext
from pydantic import ValidationError

from urtune.errors import ConfigError, format_validation_error
from urtune.inputs import ArgParser
from urtune.messages import UR_JOINT_NAMES
from urtune.results import TuneResult, ValidateResult

__all__ = ["cmd_export", "ROS2_JOINT_NAMES", "load_results", "export_entries", "select", "ros2_controller_response", "to_ros2_yaml", "to_json", "ros2_gains",
           "MAX_RESULT_BYTES", "FORMAT_VERSION"]

#: UR ROS 2 driver joint names by joint index (Universal_Robots_ROS2_Driver, ur_controllers.yaml).
ROS2_JOINT_NAMES = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
                    "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
#: A result file with its records is under a megabyte a joint; this bounds what is read.
MAX_RESULT_BYTES = 256 << 20
#: Version of the json export's layout.
FORMAT_VERSION = 1


def _num(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return float(value)


def _entry(r: TuneResult | ValidateResult, source: str, index: int) -> dict[str, Any]:
    """One joint's exported PID from one result; ConfigError when it holds no usable PID."""
    where = f"{source}" + (f" [{index}]" if index >= 0 else "")
    j = r.joint
    if not 1 <= j <= 6:
        raise ConfigError(f"{where}: not a urtune result (no joint 1–6)")
    tuned = r if isinstance(r, TuneResult) else None
    pid = r.pid
    if pid is None:
        raise ConfigError(f"{where}: joint {j} has no PID to export ({_reasons(r) or 'no PID was designed'})")
    kp, ti, td = (_num(v) for v in (pid.kp, pid.ti, pid.td))
    if kp is None or kp <= 0 or ti is None or ti <= 0 or td is None or td < 0:
        raise ConfigError(f"{where}: joint {j}: pid needs finite kp > 0, ti > 0, td ≥ 0 "
                          f"(got kp={pid.kp!r}, ti={pid.ti!r}, td={pid.td!r})")
    ts = _num(getattr(pid, "period", None)) or _num(r.driver.period)
    if ts is None or ts <= 0:
        raise ConfigError(f"{where}: joint {j}: no sample period (pid.period or driver.period)")
    b, c = pid.b, pid.c
    if not (0 <= b <= 1 and 0 <= c <= 1):
        raise ConfigError(f"{where}: joint {j}: setpoint weights b, c must be in [0, 1] (got {b}, {c})")
    n = _num(getattr(pid, "n_filter", None)) or _num(r.spec.n_filter) or 10.0
    vmax = _velocity_limit(r, j - 1)
    names = r.driver.joint_names
    entry = {
        "joint": j,
        "joint_name": str((tuned.joint_name if tuned else None) or (names[j - 1] if len(names) >= j else UR_JOINT_NAMES[j - 1])),
        "ros2_name": ROS2_JOINT_NAMES[j - 1],
        "robot": (tuned.robot if tuned else None) or None,
        "period_s": ts,
        "isa": {"kp": kp, "ti_s": ti, "td_s": td},
        "parallel": {"kp": kp, "ki_per_s": kp / ti, "kd_s": kp * td},
        "n_filter": n,
        "b": b,
        "c": c,
        "limits": {"u_min_rad_s": -vmax, "u_max_rad_s": vmax} if vmax is not None else None,
        "omega_rad_s": (_num(tuned.identification.omega) or _num(tuned.omega)) if tuned else None,
        "accepted": tuned.verdict.accepted if tuned else None,
        "reasons": list(tuned.verdict.reasons) if tuned else [],
    }
    entry["predicted"] = _predicted(tuned, entry) if tuned else None
    return entry


def _predicted(r: TuneResult, e: Mapping[str, Any]) -> dict[str, Any] | None:
    """GM, PM (deg) and Ms of the loop with the measured picture, for the PID as tuned
    (urtune.PID) and as pid_controller runs it: what the export's form costs in margin."""
    import numpy as np

    from urtune.method.margins import loop_margins
    from urtune.method.pid import pid_response
    from urtune.method.survey import FrequencyPicture

    pic = FrequencyPicture.from_record(r.survey.picture if r.survey else None)
    if pic is None:
        return None
    ts = e["period_s"]
    w = np.logspace(math.log10(0.3), math.log10(min(0.98 * math.pi / ts, 2.0 * pic.band[1])), 900)
    P, _ = pic.response(w)
    C, _ = pid_response(e["isa"]["kp"], e["isa"]["ti_s"], e["isa"]["td_s"], w, period=ts, n_filter=e["n_filter"])
    out = {"urtune_pid": loop_margins(w, P * C).to_dict(),
           "ros2_pid_controller": loop_margins(w, P * ros2_controller_response(e, w)).to_dict()}
    return {k: {m: v[m] for m in ("gm", "pm_deg", "ms")} for k, v in out.items()}


def _reasons(r: TuneResult | ValidateResult) -> str:
    return "; ".join(r.verdict.reasons) if isinstance(r, TuneResult) else ""


def _velocity_limit(r: TuneResult | ValidateResult, j: int) -> float | None:
    """The output limit the PID was validated with: the tighter of the spec's max_velocity
    and the driver's joint velocity limit (TuneSpec.effective_limits)."""
    lim = []
    v = _num(r.spec.limits.max_velocity)
    if v is not None and v > 0:
        lim.append(v)
    dl = r.driver.limits.velocity
    if len(dl) > j and _num(dl[j]) is not None and dl[j] > 0:
        lim.append(float(dl[j]))
    return min(lim) if lim else None


def load_results(data: Any, source: str = "RESULT") -> list[TuneResult | ValidateResult]:
    """A loaded result file (one result or a list) as typed results: a `tune --json`
    entry as a TuneResult, a `validate --json` one as a ValidateResult. ConfigError, one
    line naming the entry and the field, for anything else."""
    if isinstance(data, Mapping):
        items, indexed = [data], False
    elif isinstance(data, list) and data and all(isinstance(x, Mapping) for x in data):
        items, indexed = list(data), True
    else:
        raise ConfigError(f"{source}: not a urtune result (expected a JSON object or a list of them)")
    out: list[TuneResult | ValidateResult] = []
    for i, r in enumerate(items):
        where = f"{source}" + (f" [{i}]" if indexed else "")
        j = r.get("joint")
        if isinstance(j, bool) or not isinstance(j, int) or not 1 <= j <= 6:
            raise ConfigError(f"{where}: not a urtune result (no joint 1–6)")
        if r.get("aborted") or r.get("error"):
            raise ConfigError(f"{where}: joint {j} has no PID to export ({r.get('aborted') or r.get('error')})")
        model: type[TuneResult | ValidateResult] = TuneResult if "identification" in r else ValidateResult
        try:
            out.append(model.model_validate(r))
        except ValidationError as exc:
            raise ConfigError(format_validation_error(exc, prefix=f"{where}: ", model=model)) from None
    return out


def export_entries(results: Sequence[TuneResult | ValidateResult], source: str = "RESULT", *,
                   indexed: bool = False) -> list[dict[str, Any]]:
    """Every joint's exported PID in these results (`load_results` of a file; `indexed`:
    the file held a list, and an error names the entry's index)."""
    entries = [_entry(r, source, i if indexed else -1) for i, r in enumerate(results)]
    seen: dict[tuple[Any, int], int] = {}
    for e in entries:
        key = (e["robot"], e["joint"])
        seen[key] = seen.get(key, 0) + 1
    dup = [k for k, n in seen.items() if n > 1]
    if dup:
        raise ConfigError(f"{source}: joint {dup[0][1]} appears more than once"
                          + (f" for robot {dup[0][0]}" if dup[0][0] else "") + "; export one result per joint")
    return entries


def select(entries: list[dict[str, Any]], *, joints: set[int] | None = None, robot: str | None = None,
           one_robot: bool = False, source: str = "RESULT") -> list[dict[str, Any]]:
    """The entries of these joints and this robot; with `one_robot` (a ros2 file is one
    robot's controller_manager) refuse entries of several robots."""
    if robot is not None:
        entries = [e for e in entries if e["robot"] == robot]
        if not entries:
            raise ConfigError(f"--robot {robot!r}: no such robot in {source}")
    if joints is not None:
        missing = sorted(joints - {e["joint"] for e in entries})
        if missing:
            raise ConfigError(f"--joint: joint {missing[0]} is not in {source}")
        entries = [e for e in entries if e["joint"] in joints]
    robots = sorted({str(e["robot"]) for e in entries if e["robot"]})
    if one_robot and (len(robots) > 1 or (robots and any(not e["robot"] for e in entries))):
        raise ConfigError(f"{source} holds joints of {len(robots)} robots ({', '.join(robots)}): "
                          "a ros2 file is one robot's; pick one with --robot")
    return entries


def ros2_gains(e: Mapping[str, Any]) -> dict[str, Any]:
    """The pid_controller gains of one entry: p = Kp, i = Kp/Ti, d = Kp·Td, the setpoint
    weight b as feedforward_gain = −Kp·(1 − b), output limits, conditional integration."""
    kp, ti, td = e["isa"]["kp"], e["isa"]["ti_s"], e["isa"]["td_s"]
    g: dict[str, Any] = {"p": kp, "i": kp / ti, "d": kp * td, "feedforward_gain": -kp * (1.0 - e["b"])}
    if e.get("limits"):
        g["u_clamp_max"] = e["limits"]["u_max_rad_s"]
        g["u_clamp_min"] = e["limits"]["u_min_rad_s"]
    g["antiwindup_strategy"] = "conditional_integration"
    g["tracking_time_constant"] = math.sqrt(ti * td) if td > 0 else ti / 2
    return g


def ros2_controller_response(e: Mapping[str, Any], omega: Any) -> Any:
    """C(e^{jωTs}) of the feedback path of control_toolbox's PID with these gains, as it runs
    at Ts: u[k] = p·e[k] + I[k−1] + d·(e[k] − e[k−1])/Ts, I[k] = I[k−1] + Ts·i·e[k]
    (ω a number or an array)."""
    import numpy as np

    g = ros2_gains(e)
    ts = e["period_s"]
    z = np.exp(1j * np.asarray(omega, dtype=float) * ts)
    C = g["p"] + g["i"] * ts / (z - 1) + g["d"] * (1 - 1 / z) / ts
    return complex(C) if np.ndim(C) == 0 else C


def _tuned_response(e: Mapping[str, Any], omega: float) -> complex:
    from urtune.method.pid import pid_response

    C, _ = pid_response(e["isa"]["kp"], e["isa"]["ti_s"], e["isa"]["td_s"], omega,
                        period=e["period_s"], n_filter=e["n_filter"])
    return complex(C)


def _yaml_float(value: float) -> str:
    """A float that every YAML reader takes for a double: 12 significant digits, always a
    decimal point and a signed exponent (YAML 1.1 reads `1e-05` as a string, and ROS 2 reads
    `1` as an integer, which a double parameter refuses)."""
    if math.isinf(value):
        return ".inf" if value > 0 else "-.inf"
    text = f"{value + 0.0:.12g}"
    mant, _, exp = text.partition("e")
    if "." not in mant:
        mant += ".0"
    return f"{mant}e{exp}" if exp else mant


def _yaml_scalar(value: Any) -> str:
    """A YAML scalar: floats as `_yaml_float`, strings and booleans in JSON's spelling (valid YAML)."""
    if isinstance(value, float):
        return _yaml_float(value)
    return json.dumps(value)


def to_ros2_yaml(entries: Sequence[Mapping[str, Any]], *, controller: str = "urtune_pid_controller",
                 tf_prefix: str = "", distro: str = "jazzy", source: str = "", version: str = "") -> str:
    """The pid_controller parameter file for these joints (one controller, every joint a dof)."""
    lines = [
        f"# urtune {version} export{(' of ' + source) if source else ''}: KC-tuned joint velocity PID for",
        f"# ros2_controllers' pid_controller ({distro}). It commands the joints' velocity interface (the one",
        "# forward_velocity_controller uses): deactivate that controller and activate this one (docs/applying.md).",
        f"# Run the controller_manager at {1 / entries[0]['period_s']:g} Hz (update_rate): the design is for Ts = {entries[0]['period_s']:g} s.",
        "# Parallel form: p = Kp, i = Kp/Ti (1/s), d = Kp*Td (s); u_clamp in rad/s.",
        "# feedforward_gain = -Kp*(1 - b) expresses urtune's setpoint weight b exactly (u adds ff*reference)."
        + (" On Jazzy it acts only with enable_feedforward: true (set below)." if distro == "jazzy" else ""),
        "# Not expressible here: the derivative filter N (pid_controller's D is unfiltered) and the derivative",
        "# weight c (its D acts on the error: c = 1, a reference step kicks the command for one cycle).",
    ]
    for e in entries:
        Ct = _tuned_response(e, e["omega_rad_s"]) if e.get("omega_rad_s") else None
        Cr = ros2_controller_response(e, e["omega_rad_s"]) if e.get("omega_rad_s") else None
        state = {True: "ACCEPTED", False: "REJECTED", None: "no verdict"}[e["accepted"]]
        lines.append(f"# joint {e['joint']} ({e['joint_name']}): Kp = {e['isa']['kp']:.6g}, Ti = {e['isa']['ti_s']:.6g} s,"
                     f" Td = {e['isa']['td_s']:.6g} s, N = {e['n_filter']:g}, b = {e['b']:g}, c = {e['c']:g}; verdict {state}")
        if Ct is not None and Cr is not None:
            ratio = Cr / Ct
            lines.append(f"#   at w = {e['omega_rad_s']:.4g} rad/s this controller's C is the tuned one's times {abs(ratio):.4f}"
                         f" at {math.degrees(math.atan2(ratio.imag, ratio.real)):+.2f} deg (no N, forward-Euler integral)")
        pr = e.get("predicted")
        if pr:
            def m(d: Mapping[str, Any]) -> str:
                f = lambda x, u="": "inf" if x is None else f"{x:.3g}{u}"  # noqa: E731
                return f"GM {f(d['gm'])}, PM {f(d['pm_deg'], ' deg')}, Ms {f(d['ms'])}"
            lines.append(f"#   predicted from the measured picture: tuned {m(pr['urtune_pid'])};"
                         f" this controller {m(pr['ros2_pid_controller'])}")
    prefix = tf_prefix or ""
    names = [prefix + e["ros2_name"] for e in entries]
    lines += [
        f"{controller}:",
        "  ros__parameters:",
        "    dof_names:",
        *[f"      - {_yaml_scalar(n)}" for n in names],
        "    command_interface: velocity",
        '    reference_and_state_interfaces: ["velocity"]',
    ]
    if distro == "jazzy" and any(e["b"] != 1.0 for e in entries):
        lines.append("    enable_feedforward: true")
    lines.append("    gains:")
    for n, e in zip(names, entries):
        lines.append(f"      {_yaml_scalar(n)}:")
        for k, v in ros2_gains(e).items():
            lines.append(f"        {k}: {_yaml_scalar(v)}")
    return "\n".join(lines) + "\n"


def to_json(entries: Sequence[Mapping[str, Any]], *, source: str = "", version: str = "") -> str:
    """The json export: every joint's gains with units, for `urtune.PID` or another runtime."""
    doc = {
        "format": "urtune-pid",
        "format_version": FORMAT_VERSION,
        "urtune_version": version,
        "source": source,
        "form": "u = Kp*(b*r - y) + (Kp/Ti)*integral(r - y) + Kp*Td*d(c*r - y)/dt, derivative filtered by Td/N;"
                " discrete at Ts (backward-Euler integral), as urtune.PID runs it",
        "units": {"kp": "1 (rad/s per rad/s)", "ti_s": "s", "td_s": "s", "ki_per_s": "1/s", "kd_s": "s",
                  "period_s": "s", "u_min_rad_s": "rad/s", "u_max_rad_s": "rad/s", "omega_rad_s": "rad/s"},
        "joints": [dict(e) for e in entries],
    }
    return json.dumps(doc, indent=1, allow_nan=False) + "\n"


def _load(path: Path) -> Any:
    from urtune.files import read_input_text

    text = read_input_text(path, what="RESULT", limit=MAX_RESULT_BYTES)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"RESULT {path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    except RecursionError:
        raise ConfigError(f"RESULT {path}: nested too deeply") from None


def cmd_export(ctx: CommandContext, argv: Sequence[str]) -> int:
    """urtune export RESULT --format ros2|json [-o FILE]: the tuned PID in a form a robot's
    own stack loads; exits 2 on bad input, 0 otherwise (a rejected design warns on stderr)."""
    p = ArgParser(prog=ctx.prog, description="Export a tuned PID: a ros2_controllers pid_controller parameter file, or JSON.")
    p.add_argument("result", type=Path, metavar="RESULT", help="JSON written by 'urtune tune --json' (or 'validate --json')")
    p.add_argument("--format", required=True, choices=["ros2", "json"], help="ros2: pid_controller YAML; json: gains with units")
    p.add_argument("-o", "--output", metavar="FILE", help="write here (default: standard output)")
    p.add_argument("--joint", help="export only these joints (UR names or numbers, '2,3'; default: every joint in RESULT)")
    p.add_argument("--robot", help="export only this robot's joints (a fleet result; see the result's 'robot')")
    p.add_argument("--controller", default="urtune_pid_controller", help="ros2: the controller's name (default urtune_pid_controller)")
    p.add_argument("--tf-prefix", default=None, help="ros2: prefix of the joint names, as the UR driver's tf_prefix (default none)")
    p.add_argument("--distro", choices=["jazzy", "kilted", "rolling"], default="jazzy",
                   help="ros2: ROS 2 distribution whose pid_controller parameters to write (default jazzy)")
    ns = p.parse_args(list(argv))
    import re

    if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", ns.controller):
        raise ConfigError(f"--controller {ns.controller!r}: a ROS name (letters, digits, _; a letter first)")
    if ns.tf_prefix and not re.fullmatch(r"[A-Za-z0-9_/]*", ns.tf_prefix):
        raise ConfigError(f"--tf-prefix {ns.tf_prefix!r}: letters, digits, _ and / only")
    if ns.output is not None and ns.output != "-":
        from urtune.files import check_output_file

        check_output_file(ns.output, what="-o")
    wanted = None
    if ns.joint is not None:
        from urtune.inputs import parse_joint_list
        from urtune.spec import joint_index

        wanted = {joint_index(j) + 1 for j in parse_joint_list(ns.joint)}
    data = _load(ns.result)
    entries = select(export_entries(load_results(data, f"RESULT {ns.result}"), f"RESULT {ns.result}",
                                    indexed=isinstance(data, list)), joints=wanted, robot=ns.robot,
                     one_robot=ns.format == "ros2", source=f"RESULT {ns.result}")
    periods = sorted({e["period_s"] for e in entries})
    if ns.format == "ros2" and len(periods) > 1:
        raise ConfigError(f"RESULT {ns.result}: joints tuned at different sample periods "
                          f"({', '.join(f'{t:g} s' for t in periods)}); one controller runs at one rate: "
                          "export them separately with --joint")
    from urtune import __version__

    src = ns.result.name
    text = (to_ros2_yaml(entries, controller=ns.controller, tf_prefix=ns.tf_prefix or "", distro=ns.distro,
                         source=src, version=__version__)
            if ns.format == "ros2" else to_json(entries, source=src, version=__version__))
    for e in entries:
        if e["accepted"] is False:
            why = "; ".join(e["reasons"]) or "see the result's verdict"
            ctx.say(f"urtune: warning: joint {e['joint']} ({e['joint_name']}): its design was REJECTED by the verdict"
                    f" ({why}); exported anyway, check it before use")
    if ns.output is None or ns.output == "-":
        ctx.stdout.write(text)
        ctx.stdout.flush()
    else:
        try:
            Path(ns.output).write_text(text, encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"-o {ns.output}: cannot write ({exc.strerror or exc})") from None
        ctx.say(f"exported {len(entries)} joint{'s' if len(entries) != 1 else ''} ({ns.format}): {ns.output}")
    return 0

