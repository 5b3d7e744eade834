"""Carry a tuned PID to the robot: `urtune export RESULT --format ros2|json [--output FILE]`.

- `ros2`: one ros2_controllers `pid_controller` (type `pid_controller/PidController`) for
  all six joints of the arm, named as the UR ROS 2 driver names them: the UR driver starts a
  command mode only when every joint starts it, so a joint that was not tuned is a pure
  pass-through (p = i = d = 0, feedforward_gain = 1: u = r, the robot's own controller runs
  it as without the PID). A tuned joint: parallel form p = Kp, i = Kp/Ti, d = Kp·Td, u
  clamped to the limit it was validated with, conditional integration, `save_i_term: false`,
  and b = 1: pid_controller adds feedforward_gain·r *after* its clamp, so the setpoint weight
  as −Kp·(1 − b) would carry u past the clamp and keep a reachable reference from being
  reached. `--ros humble|jazzy|kilted|rolling` writes only what that distribution's
  pid_controller declares; the header says what it cannot express (N, c, b, and on Humble
  the output clamp), the derivative kick of a 0.05 rad/s reference step, and the tuned and
  the exported controller's C(jω̄) side by side.
- `json`: per joint, the ISA and parallel gains with units, Ts, N, b, c, the output
  limits, the UR joint name and the UR ROS 2 name: what `urtune.PID` needs (docs/applying.md).

RESULT is a `urtune tune --json` file (one result, or a list for several joints) or a
`urtune validate --json` file. Bad input exits 2 with one line; a design its own verdict
rejected is exported all the same, with a warning on stderr naming the reasons.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from urtune.app.context import CommandContext
from urtune.app.margin_text import margin_text, statement
from pydantic import ValidationError

from urtune.errors import ConfigError, format_validation_error
from urtune.inputs import ArgParser
from urtune.messages import UR_JOINT_NAMES
from urtune.results import TuneResult, ValidateResult

__all__ = ["cmd_export", "ROS2_JOINT_NAMES", "ROS_DISTROS", "DEFAULT_ROS", "RosTarget", "ros_target", "load_results",
           "export_entries", "select", "ros2_controller_response", "to_ros2_yaml", "to_json", "ros2_gains",
           "passthrough_gains", "reference_step_kick", "KICK_STEP_RAD_S", "MAX_RESULT_BYTES", "FORMAT_VERSION"]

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
        "accepted": r.verdict.accepted if r.verdict is not None else None,  # a validation has its own verdict too
        "reasons": list(r.verdict.reasons) if r.verdict is not None else [],
    }
    entry["predicted"] = _predicted(tuned, entry) if tuned else None
    return entry


def _predicted(r: TuneResult, e: Mapping[str, Any]) -> dict[str, Any] | None:
    """GM, PM (deg) and Ms of the loop with the measured picture, for the PID as tuned
    (urtune.PID) and as pid_controller runs it: what the export's form costs in margin."""
    from urtune.method.certify import certified_loop, certified_margins
    from urtune.method.survey import FrequencyPicture

    pic = FrequencyPicture.from_record(r.survey.picture if r.survey else None)
    if pic is None:
        return None
    ts = e["period_s"]
    out = {"urtune_pid": certified_margins(pic, e["isa"]["kp"], e["isa"]["ti_s"], e["isa"]["td_s"], ts,
                                           e["n_filter"]).to_dict(),
           "ros2_pid_controller": certified_loop(pic, lambda w: ros2_controller_response(e, w), ts).to_dict()}
    keys = ("gm", "pm_deg", "ms", "w_gm", "w_unmeasured", "no_crossing", "unknown")
    return {k: {m: v[m] for m in keys if m in v} for k, v in out.items()}


def _header_margins(d: Mapping[str, Any]) -> str:
    """GM, PM, Ms of one form for the header: 3 digits, 'none'/'unknown' where no number (the
    line after says why, in the words of every other surface: urtune/app/margin_text.py)."""
    def f(name: str, unit: str = "") -> str:
        v = d.get(name)
        return margin_text(d, name, short=True) if v is None else f"{v:.3g}{unit}"
    return f"GM {f('gm')}, PM {f('pm_deg', ' deg')}, Ms {f('ms')}"


def _reasons(r: TuneResult | ValidateResult) -> str:
    return "; ".join(r.verdict.reasons) if r.verdict is not None else ""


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


#: The ROS 2 distributions `--ros` targets, oldest first; the default is the newest.
ROS_DISTROS = ("humble", "jazzy", "kilted", "rolling")
DEFAULT_ROS = ROS_DISTROS[-1]
#: The reference step whose derivative kick the header quantifies: the validation step, rad/s.
KICK_STEP_RAD_S = 0.05


@dataclass(frozen=True)
class RosTarget:
    """What one distribution's pid_controller declares and does (its pid_controller.yaml and
    control_toolbox's Pid::compute_command), as far as the export depends on it."""

    name: str
    release: str
    output_clamp: bool       # u_clamp_max/min and antiwindup_strategy are declared
    save_i_term: bool        # save_i_term is declared (else the integral is always reset on activation)
    enable_feedforward: bool  # a top-level enable_feedforward switches the feedforward on
    type_in_file: bool       # the spawner reads the controller's `type` from its parameter file
    backward_euler: bool     # the integral includes the current error (Humble's computeCommand)
    floor: str               # what an older release of this distribution does with this file


_TARGETS = {
    "humble": RosTarget("humble", "ros2_controllers 2.x, control_toolbox 3.x", False, False, False, False, True,
                        ""),
    "jazzy": RosTarget("jazzy", "ros2_controllers 4.27 or newer, control_toolbox 4.5 or newer", True, True, True, True,
                       False, "older Jazzy (ros2_controllers <= 4.26, before June 2025) does not declare u_clamp_max/min"
                       " and antiwindup_strategy and ignores them without an error: no clamp, no anti-windup;"
                       " check `ros2 pkg xml pid_controller -t version` >= 4.27.0"),
    "kilted": RosTarget("kilted", "ros2_controllers 5.x", True, True, False, True, False, ""),
    "rolling": RosTarget("rolling", "ros2_controllers 6.x", True, True, False, True, False, ""),
}


def ros_target(distro: str) -> RosTarget:
    """The RosTarget of a distribution name; ConfigError naming the allowed ones."""
    try:
        return _TARGETS[distro]
    except KeyError:
        raise ConfigError(f"--ros {distro!r}: one of {', '.join(ROS_DISTROS)}") from None


def ros2_gains(e: Mapping[str, Any], distro: str = DEFAULT_ROS) -> dict[str, Any]:
    """The pid_controller gains of one tuned joint: p = Kp, i = Kp/Ti, d = Kp·Td, no
    feedforward (b = 1: pid_controller adds it after the clamp), u clamped to the validated
    limit with conditional integration (Humble: the integral bounded to the limit instead),
    and the integral reset on every activation."""
    t = ros_target(distro)
    kp, ti, td = e["isa"]["kp"], e["isa"]["ti_s"], e["isa"]["td_s"]
    g: dict[str, Any] = {"p": kp, "i": kp / ti, "d": kp * td, "feedforward_gain": 0.0}
    lim = e.get("limits")
    if t.output_clamp:
        if lim:
            g["u_clamp_max"] = lim["u_max_rad_s"]
            g["u_clamp_min"] = lim["u_min_rad_s"]
        g["antiwindup_strategy"] = "conditional_integration"
    elif lim:  # Humble: i_clamp (default 0.0 there: no integral at all unless set) bounds the integral state
        g["antiwindup"] = True
        g["i_clamp_max"] = lim["u_max_rad_s"]
        g["i_clamp_min"] = lim["u_min_rad_s"]
    else:
        g["antiwindup"] = True
        g["i_clamp_max"] = math.inf
        g["i_clamp_min"] = -math.inf
    if t.save_i_term:
        g["save_i_term"] = False
    return g


def passthrough_gains(distro: str = DEFAULT_ROS) -> dict[str, Any]:
    """The gains of a joint the export does not tune: u = 1·r, no PID, no clamp: the
    reference goes to the robot's own velocity controller as forward_velocity_controller sends it."""
    g: dict[str, Any] = {"p": 0.0, "i": 0.0, "d": 0.0, "feedforward_gain": 1.0}
    if ros_target(distro).save_i_term:
        g["save_i_term"] = False
    return g


def ros2_controller_response(e: Mapping[str, Any], omega: Any, distro: str = DEFAULT_ROS) -> Any:
    """C(e^{jωTs}) of the feedback path of control_toolbox's PID with these gains, as it runs
    at Ts: u[k] = p·e[k] + I + d·(e[k] − e[k−1])/Ts, I += Ts·i·e[k] after the output (Jazzy
    and newer) or before it (Humble) (ω a number or an array)."""
    import numpy as np

    g = ros2_gains(e, distro)
    ts = e["period_s"]
    z = np.exp(1j * np.asarray(omega, dtype=float) * ts)
    integ = ts * z / (z - 1) if ros_target(distro).backward_euler else ts / (z - 1)
    C = g["p"] + g["i"] * integ + g["d"] * (1 - 1 / z) / ts
    return complex(C) if np.ndim(C) == 0 else C


def _tuned_response(e: Mapping[str, Any], omega: float) -> complex:
    from urtune.method.pid import pid_response

    C, _ = pid_response(e["isa"]["kp"], e["isa"]["ti_s"], e["isa"]["td_s"], omega,
                        period=e["period_s"], n_filter=e["n_filter"])
    return complex(C)


def reference_step_kick(e: Mapping[str, Any], distro: str = DEFAULT_ROS, step: float = KICK_STEP_RAD_S) -> dict[str, float]:
    """The command's jump in the first cycle after a reference step (loop at rest): pid_controller
    (p + d/Ts)·Δr, its D on the unfiltered error, clamped where the distribution clamps; urtune.PID
    Kp·(b + c·g)·Δr with g = Td·N/(Td + N·Ts); and both controllers' gain at the Nyquist frequency."""
    kp, ti, td, n, ts = e["isa"]["kp"], e["isa"]["ti_s"], e["isa"]["td_s"], e["n_filter"], e["period_s"]
    g = ros2_gains(e, distro)
    ros = (g["p"] + g["d"] / ts) * step
    if "u_clamp_max" in g:
        ros = min(max(ros, g["u_clamp_min"]), g["u_clamp_max"])
    gd, beta = td * n / (td + n * ts), td / (td + n * ts)
    tuned = kp * (e["b"] + e["c"] * gd) * step
    # z = −1: the integral ts/(z − 1) is −Ts/2 (forward Euler) or +Ts/2 (backward), the difference (1 − 1/z)/Ts is 2/Ts
    hf_ros = abs(g["p"] + g["i"] * ts / 2 * (1 if ros_target(distro).backward_euler else -1) + 2 * g["d"] / ts)
    hf_tuned = abs(kp * (1 + ts / (2 * ti) + 2 * gd / (1 + beta)))
    return {"step_rad_s": step, "ros2_rad_s": ros, "unclamped_ros2_rad_s": (g["p"] + g["d"] / ts) * step,
            "urtune_rad_s": tuned, "hf_gain_ratio": hf_ros / hf_tuned}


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
                 tf_prefix: str = "", distro: str = DEFAULT_ROS, source: str = "", version: str = "") -> str:
    """The pid_controller parameter file of one UR arm: all six joints as dofs, in the driver's
    order, each tuned joint with its entry's gains and every other joint a pass-through."""
    t = ros_target(distro)
    by_joint = {e["joint"]: e for e in entries}
    if len(by_joint) != len(entries) or not by_joint or not set(by_joint) <= set(range(1, 7)):
        raise ConfigError("ros2 export: one entry per joint 1–6, at least one")
    ts = entries[0]["period_s"]
    untuned = [j for j in range(1, 7) if j not in by_joint]
    tuned_names = ", ".join(ROS2_JOINT_NAMES[j - 1] for j in sorted(by_joint))
    lines = [
        f"# urtune {version} export{(' of ' + source) if source else ''}: KC-tuned joint velocity PID, one",
        f"# ros2_controllers pid_controller (type pid_controller/PidController) for ROS 2 {t.name} ({t.release}).",
        "# It claims the velocity command interface of all six joints (the UR driver starts a command mode only",
        "# when every joint starts it): deactivate scaled_joint_trajectory_controller and forward_velocity_controller,",
        "# activate this one (docs/applying.md).",
        f"# Run the controller_manager at {1 / ts:g} Hz (update_rate): the design is for Ts = {ts:g} s.",
        f"# Tuned: {tuned_names}. Parallel form p = Kp, i = Kp/Ti (1/s), d = Kp*Td (s).",
    ]
    if untuned:
        lines.append("# Pass-through (not tuned): " + ", ".join(ROS2_JOINT_NAMES[j - 1] for j in untuned)
                     + ": p = i = d = 0, feedforward_gain = 1, u = reference, as forward_velocity_controller sends it.")
        if t.name == "humble":
            lines.append("# HUMBLE: the feedforward is off after activation, so the pass-through joints are held at 0 rad/s until"
                         f" `ros2 service call /{controller}/set_feedforward_control std_srvs/srv/SetBool '{{data: true}}'`.")
    lines += [
        "# Setpoint weight b is exported as b = 1 (feedforward_gain = 0 on tuned joints): pid_controller adds",
        "# feedforward_gain*reference AFTER its clamp, so -Kp*(1 - b) would push u past the clamp and keep a reachable",
        "# reference from being reached. The cost: a reference step moves the command by Kp*dr instead of Kp*b*dr",
        "# (more overshoot on steps); the loop's margins depend on the feedback path only and are unchanged.",
        "# Not expressible: the derivative filter N (pid_controller's D is unfiltered) and the derivative weight c",
        "# (its D acts on the error, c = 1): a reference step kicks the command for one cycle (figures below).",
    ]
    if t.output_clamp:
        lines.append("# u_clamp bounds u itself (no feedforward on tuned joints); conditional integration stops the integral there.")
        if t.floor:
            lines.append(f"# Needs {t.release}: {t.floor}.")
    else:
        lines.append("# HUMBLE cannot clamp u (no u_clamp_*): the P and D parts are not bounded, only the integral")
        lines.append("# (antiwindup: true, i_clamp = the limit). Bound the reference you send; Jazzy or newer clamps u.")
    if not t.type_in_file:
        lines.append("# HUMBLE: the spawner does not read `type` from this file: spawn with --controller-type pid_controller/PidController.")
    for j in sorted(by_joint):
        e = by_joint[j]
        state = {True: "ACCEPTED", False: "REJECTED", None: "no verdict"}[e["accepted"]]
        lim = e.get("limits")
        lines.append(f"# joint {j} ({e['joint_name']}): Kp = {e['isa']['kp']:.6g}, Ti = {e['isa']['ti_s']:.6g} s,"
                     f" Td = {e['isa']['td_s']:.6g} s, N = {e['n_filter']:g}, b = {e['b']:g}, c = {e['c']:g}; verdict {state};"
                     + (f" u limit +-{lim['u_max_rad_s']:g} rad/s" if lim else " NO output limit in the result"))
        k = reference_step_kick(e, distro)
        lines.append(f"#   derivative kick: a {k['step_rad_s']:g} rad/s reference step moves the command by"
                     f" {k['ros2_rad_s']:.3g} rad/s in its first cycle"
                     + (f" (clamped from {k['unclamped_ros2_rad_s']:.3g})" if k["ros2_rad_s"] != k["unclamped_ros2_rad_s"] else "")
                     + f", {k['urtune_rad_s']:.3g} with urtune.PID; gain at Nyquist {k['hf_gain_ratio']:.2f}x the tuned one")
        if e.get("omega_rad_s"):
            ratio = ros2_controller_response(e, e["omega_rad_s"], distro) / _tuned_response(e, e["omega_rad_s"])
            lines.append(f"#   at w = {e['omega_rad_s']:.4g} rad/s this controller's C is the tuned one's times {abs(ratio):.4f}"
                         f" at {math.degrees(math.atan2(ratio.imag, ratio.real)):+.2f} deg (no N,"
                         f" {'backward' if t.backward_euler else 'forward'}-Euler integral)")
        pr = e.get("predicted")
        if pr:
            lines.append(f"#   predicted from the measured picture (certified over the measured band): tuned"
                         f" {_header_margins(pr['urtune_pid'])}; pid_controller (forward-Euler integral)"
                         f" {_header_margins(pr['ros2_pid_controller'])}")
            said = [s for s in (statement(pr[k], n) for k in ("urtune_pid", "ros2_pid_controller")
                                for n in ("gm", "pm_deg", "ms")) if s is not None]
            for kind, why in dict.fromkeys(said):
                lines.append(f"#     {'unknown: ' if kind == 'unknown' else ''}{why}"
                             + ("; the GM above is 1/max|L| the survey cannot exclude above the band"
                                if kind == "no_crossing" else ""))
        else:
            lines.append("#   predicted margins: unknown (no survey measured the frequency picture): not certified")
    prefix = tf_prefix or ""
    names = [prefix + n for n in ROS2_JOINT_NAMES]
    lines += [f"{controller}:", "  ros__parameters:"]
    if t.type_in_file:
        lines.append("    type: pid_controller/PidController")
    lines += [
        "    dof_names:",
        *[f"      - {_yaml_scalar(n)}" for n in names],
        "    command_interface: velocity",
        '    reference_and_state_interfaces: ["velocity"]',
    ]
    if t.enable_feedforward and untuned:
        lines.append("    enable_feedforward: true")
    lines.append("    gains:")
    for j, n in enumerate(names, start=1):
        lines.append(f"      {_yaml_scalar(n)}:")
        gains = ros2_gains(by_joint[j], distro) if j in by_joint else passthrough_gains(distro)
        for k, v in gains.items():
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
    from urtune.app.cliio import load_json

    return load_json(path, "RESULT")  # bounded: size, nesting, digits (a 5 000-digit number is bad input)


def cmd_export(ctx: CommandContext, argv: Sequence[str]) -> int:
    """urtune export RESULT --format ros2|json [--output FILE]: the tuned PID in a form a robot's
    own stack loads; exits 2 on bad input, 0 otherwise (a rejected design warns on stderr)."""
    p = ArgParser(prog=ctx.prog, description="Export a tuned PID: a ros2_controllers pid_controller parameter file, or JSON.")
    p.add_argument("result", type=Path, metavar="RESULT", help="JSON written by 'urtune tune --json' (or 'validate --json')")
    p.add_argument("--format", required=True, choices=["ros2", "json"], help="ros2: pid_controller YAML; json: gains with units")
    p.add_argument("--output", metavar="FILE", help="write here (default: standard output; -o is the global driver option)")
    p.add_argument("--joint", help="export only these joints (UR names or numbers, '2,3'; default: every joint in RESULT)")
    p.add_argument("--robot", help="export only this robot's joints (a fleet result; see the result's 'robot')")
    p.add_argument("--controller", default="urtune_pid_controller", help="ros2: the controller's name (default urtune_pid_controller)")
    p.add_argument("--tf-prefix", default=None, help="ros2: prefix of the joint names, as the UR driver's tf_prefix (default none)")
    p.add_argument("--ros", choices=list(ROS_DISTROS), default=DEFAULT_ROS,
                   help=f"ros2: the ROS 2 distribution whose pid_controller parameters to write (default {DEFAULT_ROS})")
    ns = p.parse_args(list(argv))
    import re

    if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", ns.controller):
        raise ConfigError(f"--controller {ns.controller!r}: a ROS name (letters, digits, _; a letter first)")
    if ns.tf_prefix and not re.fullmatch(r"[A-Za-z0-9_/]*", ns.tf_prefix):
        raise ConfigError(f"--tf-prefix {ns.tf_prefix!r}: letters, digits, _ and / only")
    if ns.output is not None and ns.output != "-":
        from urtune.files import check_apart, check_output_file

        check_output_file(ns.output, what="--output", stream=True)
        check_apart({"--output": ns.output}, {"RESULT": ns.result})  # never the result it exports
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
    text = (to_ros2_yaml(entries, controller=ns.controller, tf_prefix=ns.tf_prefix or "", distro=ns.ros,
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
            raise ConfigError(f"--output {ns.output}: cannot write ({exc.strerror or exc})") from None
        ctx.say(f"exported {len(entries)} joint{'s' if len(entries) != 1 else ''} ({ns.format}): {ns.output}")
    return 0

