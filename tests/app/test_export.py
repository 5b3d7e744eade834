"""urtune export: the ros2_controllers pid_controller file (parsed by PyYAML) and the json
export, with the gains computed here from the result's ISA gains; names, limits, exit codes."""

from __future__ import annotations

import cmath
import json
import math
from pathlib import Path

import pytest

from urtune.app.cli import main
from urtune.results import TuneResult
from result_support import lti_result

yaml = pytest.importorskip("yaml")

UR_ROS2 = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
DEFS = Path(__file__).resolve().parents[1] / "data" / "ros2_controllers"
DISTROS = ["humble", "jazzy", "kilted", "rolling"]


def declared(distro: str) -> tuple[dict, dict]:
    """pid_controller's top-level and per-dof gain parameters, as its source declares them."""
    d = yaml.safe_load((DEFS / distro / "pid_controller.yaml").read_text())["pid_controller"]
    gains = d.pop("gains")["__map_dof_names"]
    return d, gains


NAMES = ["base", "shoulder", "elbow", "wrist1", "wrist2", "wrist3"]


def result(joint: int = 2, *, kp=1.7, ti=0.09, td=0.012, b=0.85, c=0.0, accepted=True, robot=None) -> dict:
    """A complete TuneResult (validated by the model) with this PID, at 500 Hz, ω̄ = 25 rad/s,
    max_velocity 0.5 and these joint velocity limits; no survey (so no predicted margins)."""
    r = lti_result()
    r["spec"].update(joint=joint, n_filter=10.0)
    r["spec"]["limits"]["max_velocity"] = 0.5
    r["driver"].update(name="sim", period=0.002, joint_names=NAMES)
    r["driver"]["limits"]["velocity"] = [2.0, 2.0, 3.1, 0.4, 3.1, 3.1]
    r.update(joint=joint, joint_name=NAMES[joint - 1], survey=None)
    r["identification"]["omega"] = 25.0
    r["pid"].update(kp=kp, ti=ti, td=td, ki=kp / ti, kd=kp * td, b=b, c=c, period=0.002, n_filter=10.0)
    r["verdict"].update(accepted=accepted, reasons=[] if accepted else ["predicted PM 30° below 42.75°"])
    if robot:
        r["robot"] = robot
    assert TuneResult.model_validate(r).model_dump(mode="json") == r
    return r


def write(tmp_path: Path, data, name="r.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(data))
    return p


def export(capsys, *argv) -> tuple[int, str, str]:
    rc = main(["export", *map(str, argv)])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_ros2_file_parses_and_holds_the_parallel_gains(tmp_path, capsys):
    r = result()
    rc, out, err = export(capsys, write(tmp_path, r), "--format", "ros2", "--ros", "jazzy")
    assert rc == 0 and err == ""
    doc = yaml.safe_load(out)
    assert list(doc) == ["urtune_pid_controller"]
    params = doc["urtune_pid_controller"]["ros__parameters"]
    assert params["type"] == "pid_controller/PidController"
    assert params["dof_names"] == UR_ROS2  # always the whole arm
    assert params["command_interface"] == "velocity"
    assert params["reference_and_state_interfaces"] == ["velocity"]
    assert params["enable_feedforward"] is True  # Jazzy: the pass-through joints need the feedforward on
    g = params["gains"]["shoulder_lift_joint"]
    kp, ti, td = r["pid"]["kp"], r["pid"]["ti"], r["pid"]["td"]
    assert g["p"] == pytest.approx(kp, rel=1e-12)
    assert g["i"] == pytest.approx(kp / ti, rel=1e-11)
    assert g["d"] == pytest.approx(kp * td, rel=1e-11)
    assert g["feedforward_gain"] == 0.0  # b = 1 for ROS: the feedforward is added after the clamp
    # the limit the PID was validated with: min(spec 0.5, driver 2.0) rad/s
    assert (g["u_clamp_min"], g["u_clamp_max"]) == (-0.5, 0.5)
    assert g["antiwindup_strategy"] == "conditional_integration" and g["save_i_term"] is False
    for name in set(UR_ROS2) - {"shoulder_lift_joint"}:  # u = 1·r: no PID
        assert params["gains"][name] == {"p": 0.0, "i": 0.0, "d": 0.0, "feedforward_gain": 1.0, "save_i_term": False}
    # the header says what the controller cannot express
    assert "derivative filter N" in out and "weight c" in out and "500 Hz" in out and "4.27" in out


def test_ros2_header_gives_the_controllers_true_ratio_at_omega(tmp_path, capsys):
    """C of control_toolbox's law (p·e + forward-Euler integral + unfiltered D on the error)
    over urtune's discrete PID at ω̄, both written here from their difference equations."""
    r = result()
    rc, out, _ = export(capsys, write(tmp_path, r), "--format", "ros2")
    kp, ti, td, n, ts, w = 1.7, 0.09, 0.012, 10.0, 0.002, 25.0
    z = cmath.exp(1j * w * ts)
    c_ros = kp + (kp / ti) * ts / (z - 1) + kp * td * (1 - 1 / z) / ts
    beta, gd = td / (td + n * ts), td * n / (td + n * ts)
    c_tuned = kp * (1 + ts / ti * z / (z - 1) + gd * (1 - 1 / z) / (1 - beta / z))
    ratio = c_ros / c_tuned
    assert f"times {abs(ratio):.4f} at {math.degrees(cmath.phase(ratio)):+.2f} deg" in out


def test_every_joint_gets_its_ur_ros2_name_and_tf_prefix(tmp_path, capsys):
    data = [result(j, kp=1.0 + j) for j in range(1, 7)]
    rc, out, _ = export(capsys, write(tmp_path, data), "--format", "ros2", "--tf-prefix", "left_",
                        "--controller", "arm_pid", "--ros", "kilted")
    assert rc == 0
    params = yaml.safe_load(out)["arm_pid"]["ros__parameters"]
    assert params["dof_names"] == ["left_" + n for n in UR_ROS2]
    assert "enable_feedforward" not in params  # Kilted: not declared (and six tuned joints need no feedforward)
    for j, name in enumerate(UR_ROS2, start=1):
        assert params["gains"]["left_" + name]["p"] == pytest.approx(1.0 + j)
    # wrist 1's driver limit 0.4 rad/s is tighter than the spec's 0.5
    assert params["gains"]["left_wrist_1_joint"]["u_clamp_max"] == 0.4


def test_json_export_has_isa_parallel_units_and_names(tmp_path, capsys):
    r = result(3, kp=2.0, ti=0.1, td=0.01, b=0.7)
    out_file = tmp_path / "pid.json"
    rc, out, err = export(capsys, write(tmp_path, r), "--format", "json", "--output", out_file)
    assert rc == 0 and out == "" and "pid.json" in err
    doc = json.loads(out_file.read_text())
    assert doc["format"] == "urtune-pid" and doc["units"]["ki_per_s"] == "1/s" and doc["units"]["td_s"] == "s"
    (g,) = doc["joints"]
    assert (g["joint"], g["joint_name"], g["ros2_name"]) == (3, "elbow", "elbow_joint")
    assert g["isa"] == {"kp": 2.0, "ti_s": 0.1, "td_s": 0.01}
    assert g["parallel"]["ki_per_s"] == pytest.approx(20.0) and g["parallel"]["kd_s"] == pytest.approx(0.02)
    assert (g["period_s"], g["n_filter"], g["b"], g["c"]) == (0.002, 10.0, 0.7, 0.0)
    assert g["limits"] == {"u_min_rad_s": -0.5, "u_max_rad_s": 0.5}


def test_a_rejected_design_exports_with_a_warning(tmp_path, capsys):
    rc, out, err = export(capsys, write(tmp_path, result(accepted=False)), "--format", "json")
    assert rc == 0 and json.loads(out)["joints"][0]["accepted"] is False
    assert "warning" in err and "REJECTED" in err and "predicted PM" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("make, argv, needle", [
    (None, ["--format", "json"], "no such file"),
    (lambda p: p.write_text("{not json"), ["--format", "json"], "not JSON"),
    (lambda p: p.write_text('{"kp": 1, "ti": 1, "td": 0}'), ["--format", "json"], "not a urtune result"),
    (lambda p: p.write_text("[1, 2]"), ["--format", "json"], "not a urtune result"),
    (lambda p: p.write_text(json.dumps({**result(), "pid": None})), ["--format", "ros2"], "no PID"),
    (lambda p: p.write_text(json.dumps(result(kp=-1.0))), ["--format", "ros2"], "kp > 0"),
    (lambda p: p.write_text(json.dumps([result(), result()])), ["--format", "ros2"], "more than once"),
    (lambda p: p.write_text(json.dumps(result())), ["--format", "xml"], "invalid choice"),
    (lambda p: p.write_text(json.dumps(result())), ["--format", "ros2", "--output", "/proc/nope.yaml"], "--output"),
    (lambda p: p.write_text(json.dumps(result())), ["--format", "ros2", "--output", "{dir}"], "--output"),
    (lambda p: p.write_text(json.dumps(result())), ["--format", "ros2", "--controller", "9bad name"], "--controller"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, make, argv, needle):
    p = tmp_path / "r.json"
    if make:
        make(p)
    argv = [a.replace("{dir}", str(tmp_path)) for a in argv]
    rc, out, err = export(capsys, p, *argv)
    assert rc == 2 and out == ""
    assert needle in err and len(err.strip().splitlines()) == 1


def test_export_of_a_real_tune(tmp_path, capsys):
    """End to end on the lti driver: the exported p, i, d are the result's Kp, Kp/Ti, Kp·Td."""
    res = tmp_path / "t.json"
    assert main(["--driver", "lti", "tune", "--joint", "elbow", "--json", str(res)]) == 0
    capsys.readouterr()
    r = json.loads(res.read_text())
    rc, out, _ = export(capsys, res, "--format", "ros2")
    assert rc == 0
    g = yaml.safe_load(out)["urtune_pid_controller"]["ros__parameters"]["gains"]["elbow_joint"]
    assert g["p"] == pytest.approx(r["pid"]["kp"], rel=1e-11)
    assert g["i"] == pytest.approx(r["pid"]["kp"] / r["pid"]["ti"], rel=1e-11)
    assert g["d"] == pytest.approx(r["pid"]["kp"] * r["pid"]["td"], rel=1e-11)
    assert g["u_clamp_max"] == pytest.approx(min(r["spec"]["limits"]["max_velocity"], r["driver"]["limits"]["velocity"][2]))


def test_predicted_margins_of_both_forms_match_python_control(tmp_path, capsys):
    """The export predicts, from the measured picture, the margins of the PID as tuned and as
    pid_controller runs it; python-control on the lti driver's exact plant agrees."""
    import control

    res = tmp_path / "t.json"
    assert main(["--driver", "lti", "tune", "--json", str(res)]) == 0
    capsys.readouterr()
    r = json.loads(res.read_text())
    rc, out, _ = export(capsys, res, "--format", "json")
    (e,) = json.loads(out)["joints"]
    ts = e["period_s"]
    a = math.exp(-ts / 0.05)
    delay = 5  # the lti driver's default: 0.01 s at 500 Hz, ZOH
    z = cmath.exp(1j * r["omega"] * ts)
    assert abs(2 * (1 - a) / (z - a) * z**-delay - complex(r["truth"]["P"]["re"], r["truth"]["P"]["im"])) < 1e-9
    P = control.tf([2 * (1 - a)], [1, -a], ts) * control.tf([1], [1] + [0] * delay, ts)
    kp, ti, td, n = e["isa"]["kp"], e["isa"]["ti_s"], e["isa"]["td_s"], e["n_filter"]
    # control_toolbox: p·e[k] + I[k−1] + d·(e[k] − e[k−1])/Ts, I[k] = I[k−1] + Ts·i·e[k]
    c_ros = kp + control.tf([kp / ti * ts], [1, -1], ts) + control.tf([kp * td / ts, -kp * td / ts], [1, 0], ts)
    beta, gd = td / (td + n * ts), td * n / (td + n * ts)
    c_tuned = kp + control.tf([kp * ts / ti, 0], [1, -1], ts) + control.tf([kp * gd, -kp * gd], [1, -beta], ts)
    for key, C in (("ros2_pid_controller", c_ros), ("urtune_pid", c_tuned)):
        gm, pm, sm, *_ = control.stability_margins(P * C)
        got = e["predicted"][key]
        assert got["gm"] == pytest.approx(gm, rel=2e-3), key
        assert got["pm_deg"] == pytest.approx(pm, abs=0.1), key
        assert got["ms"] == pytest.approx(1 / sm, rel=2e-3), key


def test_joint_and_robot_selection(tmp_path, capsys):
    data = [result(2, robot="cell1/a"), result(3, robot="cell1/a"), result(2, robot="cell1/b")]
    p = write(tmp_path, data)
    rc, out, err = export(capsys, p, "--format", "ros2")
    assert rc == 2 and "2 robots" in err and "--robot" in err
    rc, out, _ = export(capsys, p, "--format", "ros2", "--robot", "cell1/a", "--joint", "elbow")
    assert rc == 0
    params = yaml.safe_load(out)["urtune_pid_controller"]["ros__parameters"]
    assert params["dof_names"] == UR_ROS2 and params["gains"]["elbow_joint"]["p"] > 0
    assert [n for n in UR_ROS2 if params["gains"][n]["p"] > 0] == ["elbow_joint"]
    rc, out, _ = export(capsys, p, "--format", "json")  # json holds every robot's joints, each with its robot
    assert rc == 0 and [(g["robot"], g["joint"]) for g in json.loads(out)["joints"]] == [
        ("cell1/a", 2), ("cell1/a", 3), ("cell1/b", 2)]
    rc, _, err = export(capsys, p, "--format", "json", "--robot", "cell9")
    assert rc == 2 and "no such robot" in err
    rc, _, err = export(capsys, p, "--format", "json", "--robot", "cell1/a", "--joint", "5")
    assert rc == 2 and "joint 5 is not in" in err


def test_a_validate_result_exports(tmp_path, capsys):
    """`urtune validate --json` writes pid {kp, ti, td, b, c} and the driver's period (no
    pid.period): the export runs at the driver's rate."""
    saved = tmp_path / "pid.json"
    # (Kp 1.0: at 1.2 the loop's true GM is 1.77, which the certified margins now say — issue 21)
    saved.write_text(json.dumps({"joint": 3, "pid": {"kp": 1.0, "ti": 0.1, "td": 0.01, "b": 1.0, "c": 0.0}}))
    v = tmp_path / "v.json"
    assert main(["--no-record", "--driver", "lti", "validate", "--pid", str(saved), "--max-velocity", "0.5",
                 "--records", "none", "--json", str(v)]) == 0
    capsys.readouterr()
    rc, out, _ = export(capsys, v, "--format", "json")
    (g,) = json.loads(out)["joints"]
    # a validation has its verdict (the gate's predicted margins and the steps), which the export carries
    assert rc == 0 and g["period_s"] == 0.002 and g["ros2_name"] == "elbow_joint" and g["accepted"] is True
    assert g["isa"] == {"kp": 1.0, "ti_s": 0.1, "td_s": 0.01} and g["limits"]["u_max_rad_s"] == 0.5
    rc, out, _ = export(capsys, v, "--format", "ros2")
    assert rc == 0 and "500 Hz" in out


def test_a_result_missing_a_field_is_refused_naming_it(tmp_path, capsys):
    r = result()
    del r["pid"]["ti"]
    rc, out, err = export(capsys, write(tmp_path, r), "--format", "json")
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1 and "pid.ti: Field required" in err


def test_every_number_is_written_as_a_double(tmp_path, capsys):
    """ROS 2 refuses an integer for a double parameter, and YAML 1.1 reads 1e-05 as text:
    every gain is a float to PyYAML and carries a decimal point in the file."""
    import re

    r = result(kp=2.0, ti=2e5, td=0.0, b=1.0)  # i = 1e-05, d = 0, ff = 0, p = 2
    rc, out, _ = export(capsys, write(tmp_path, r), "--format", "ros2")
    g = yaml.safe_load(out)["urtune_pid_controller"]["ros__parameters"]["gains"]["shoulder_lift_joint"]
    for key in ("p", "i", "d", "feedforward_gain", "u_clamp_max", "u_clamp_min"):
        assert type(g[key]) is float, (key, g[key])
    assert g["i"] == pytest.approx(1e-5, rel=1e-12) and g["p"] == 2.0 and g["d"] == 0.0
    for line in out.splitlines():
        m = re.fullmatch(r"\s+(p|i|d|feedforward_gain|u_clamp_max|u_clamp_min|i_clamp_max|i_clamp_min): (\S+)", line)
        if m:
            assert "." in m.group(2), line


def test_one_controller_runs_at_one_rate(tmp_path, capsys):
    a, b = result(2), result(3)
    b["pid"]["period"] = 0.008
    rc, _, err = export(capsys, write(tmp_path, [a, b]), "--format", "ros2")
    assert rc == 2 and "different sample periods" in err and "--joint" in err
    rc, out, _ = export(capsys, write(tmp_path, [a, b]), "--format", "ros2", "--joint", "3")
    assert rc == 0 and "125 Hz" in out


# --- the file against pid_controller's own parameter definitions, per distribution ---

TYPES = {"double": float, "bool": bool, "string": str}


def check_value(name: str, spec: dict, value) -> None:
    kind = spec["type"]
    if kind == "string_array":
        assert isinstance(value, list) and all(isinstance(v, str) for v in value), name
    else:
        assert type(value) is TYPES[kind], (name, value)
    allowed = (spec.get("validation") or {}).get("one_of<>")
    if allowed:
        assert value in allowed[0], (name, value)


@pytest.mark.parametrize("distro", DISTROS)
def test_each_distribution_gets_only_parameters_its_pid_controller_declares(tmp_path, capsys, distro):
    """Every parameter written is declared in that distribution's pid_controller.yaml, with
    its type and allowed values (`type` is the controller_manager's, read by Jazzy's and newer
    spawners); what the distribution needs for the design is there."""
    top, gains = declared(distro)
    data = [result(2), result(3, kp=1.2)]
    rc, out, err = export(capsys, write(tmp_path, data), "--format", "ros2", "--ros", distro)
    assert rc == 0 and err == ""
    params = yaml.safe_load(out)["urtune_pid_controller"]["ros__parameters"]
    assert ("type" in params) == (distro != "humble")
    for name, value in params.items():
        if name in ("type", "gains"):
            continue
        assert name in top, (distro, name)
        check_value(name, top[name], value)
    assert set(params["gains"]) == set(params["dof_names"]) == set(UR_ROS2)
    for dof, g in params["gains"].items():
        for name, value in g.items():
            assert name in gains, (distro, dof, name)
            check_value(name, gains[name], value)
    lift = params["gains"]["shoulder_lift_joint"]
    if distro == "humble":
        # no output clamp there; i_clamp defaults to 0.0 (no integral at all): the file bounds it to the limit
        assert gains["i_clamp_max"]["default_value"] == 0.0
        assert (lift["i_clamp_min"], lift["i_clamp_max"], lift["antiwindup"]) == (-0.5, 0.5, True)
        assert "cannot clamp u" in out and "set_feedforward_control" in out and "--controller-type" in out
    else:
        assert (lift["u_clamp_min"], lift["u_clamp_max"]) == (-0.5, 0.5) and lift["save_i_term"] is False
        assert gains["save_i_term"]["default_value"] is True  # why the file sets it
    assert ("enable_feedforward" in params) == ("enable_feedforward" in top)


def test_what_older_jazzy_ignores_is_named_in_the_header(tmp_path, capsys):
    """ros2_controllers 4.26 (the last Jazzy before June 2025) lacks some parameters the Jazzy
    file writes; those are exactly the ones the header says need 4.27."""
    _, old = declared("jazzy-4.26")
    rc, out, _ = export(capsys, write(tmp_path, result()), "--format", "ros2", "--ros", "jazzy")
    g = yaml.safe_load(out)["urtune_pid_controller"]["ros__parameters"]["gains"]["shoulder_lift_joint"]
    missing = set(g) - set(old)
    assert missing == {"u_clamp_max", "u_clamp_min", "antiwindup_strategy"}
    floor = next(line for line in out.splitlines() if "4.27" in line and "older Jazzy" in line)
    assert all(name.rstrip("_maxin") in floor for name in missing)


def test_default_distribution_is_the_newest(tmp_path, capsys):
    rc, out, _ = export(capsys, write(tmp_path, result()), "--format", "ros2")
    assert rc == 0 and "ROS 2 rolling" in out
    rc, _, err = export(capsys, write(tmp_path, result()), "--format", "ros2", "--ros", "iron")
    assert rc == 2 and "--ros" in err and "humble" in err


# --- the UR driver's mode-switch rule ---

def ur_driver_accepts(start_interfaces: list[str], tf_prefix: str = "") -> bool:
    """Universal_Robots_ROS2_Driver, URPositionHardwareInterface::prepare_command_mode_switch,
    restated: for every start interface "<joint>/<position|velocity|effort>" of one of its six
    joints, that joint's list of start modes gets the mode; the switch is refused ("Start
    modes of all joints have to be the same.") unless all six lists are equal."""
    joints = [tf_prefix + n for n in UR_ROS2]
    modes: list[list[str]] = [[] for _ in joints]
    for key in start_interfaces:
        for i, j in enumerate(joints):
            for mode in ("position", "velocity", "effort"):
                if key == f"{j}/{mode}":
                    modes[i].append(mode)
    return all(m == modes[0] for m in modes[1:])


@pytest.mark.parametrize("joints", ["2", "3,5", "1,2,3,4,5,6"])
def test_the_ur_driver_accepts_the_switch_to_the_exported_controller(tmp_path, capsys, joints):
    assert not ur_driver_accepts(["shoulder_lift_joint/velocity"])  # what a one-joint controller claimed
    data = [result(int(j)) for j in joints.split(",")]
    rc, out, _ = export(capsys, write(tmp_path, data), "--format", "ros2", "--tf-prefix", "ur_")
    params = yaml.safe_load(out)["urtune_pid_controller"]["ros__parameters"]
    claimed = [f"{d}/{params['command_interface']}" for d in params["dof_names"]]
    assert ur_driver_accepts(claimed, "ur_") and len(claimed) == 6


# --- control_toolbox's Pid and pid_controller's update, written here from their source ---

class ToolboxPid:
    """control_toolbox Pid::compute_command(error, dt) (jazzy 4.11 and master 6.3, the
    strategies the export can write): d_error = (e − e_last)/dt; u_unsat = p·e + I + d·d_error;
    u = clamp(u_unsat, u_min, u_max) when either is finite; then I += dt·i·e, unless
    conditional integration sees a saturated u pushed further by e (e·u_unsat > 0); then I is
    clamped to [i_clamp_min, i_clamp_max]. Jazzy's "legacy" strategy integrates before the output."""

    def __init__(self, g: dict, variant: str) -> None:
        self.p, self.i, self.d = g["p"], g["i"], g["d"]
        self.u_max, self.u_min = g.get("u_clamp_max", math.inf), g.get("u_clamp_min", -math.inf)
        self.i_max, self.i_min = g.get("i_clamp_max", math.inf), g.get("i_clamp_min", -math.inf)
        self.strategy = g.get("antiwindup_strategy", "legacy" if variant == "jazzy" else "none")
        assert variant in ("jazzy", "master") and (self.strategy != "legacy" or variant == "jazzy")
        self.i_term = 0.0
        self.e_last = 0.0

    def __call__(self, e: float, dt: float) -> float:
        de = (e - self.e_last) / dt
        self.e_last = e
        if self.strategy == "legacy":
            self.i_term += self.i * dt * e
        u_unsat = self.p * e + self.i_term + self.d * de
        u = min(max(u_unsat, self.u_min), self.u_max) if math.isfinite(self.u_min) or math.isfinite(self.u_max) else u_unsat
        if abs(e) > 1e-16:  # error_deadband
            if self.strategy == "conditional_integration":
                if not (abs(u_unsat - u) > 0 and e * u_unsat > 0):
                    self.i_term += dt * self.i * e
            elif self.strategy == "none":
                self.i_term += dt * self.i * e
        self.i_term = min(max(self.i_term, self.i_min), self.i_max)
        return u


def run_servo(g: dict, ts: float, ref: float, variant: str, seconds: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """pid_controller's update (u = feedforward_gain·r + Pid(r − y)) on a unity-gain velocity
    servo 1/(0.05 s + 1), zero-order hold at Ts, 8 ms of command delay; from rest."""
    pid = ToolboxPid(g, variant)
    a = math.exp(-ts / 0.05)
    queue = [0.0] * max(1, round(0.008 / ts))
    y, ys, us = 0.0, [], []
    for _ in range(int(seconds / ts)):
        u = g["feedforward_gain"] * ref + pid(ref - y, ts)
        ys.append(y)
        us.append(u)
        queue.append(u)
        y = a * y + (1 - a) * queue.pop(0)
    return np.asarray(ys), np.asarray(us)


import numpy as np  # noqa: E402

#: e-Series shoulder (sim ur10e, 500 Hz) and CB3 shoulder (sim ur10 at 125 Hz, with the b = 0.5 a CB3 tune chose)
ARMS = {"e-series": dict(kp=1.789, ti=0.09468, td=0.01183, b=0.8, period=0.002),
        "cb3": dict(kp=1.45, ti=0.0812, td=0.01014, b=0.5, period=0.008)}


@pytest.mark.parametrize("variant", ["jazzy", "master"])
@pytest.mark.parametrize("arm", list(ARMS))
def test_a_reachable_reference_is_reached_and_u_stays_in_its_clamp(tmp_path, capsys, arm, variant):
    a = ARMS[arm]
    r = result(2, kp=a["kp"], ti=a["ti"], td=a["td"], b=a["b"])
    r["pid"]["period"] = a["period"]
    rc, out, _ = export(capsys, write(tmp_path, r), "--format", "ros2", "--ros", "jazzy" if variant == "jazzy" else "rolling")
    gains = yaml.safe_load(out)["urtune_pid_controller"]["ros__parameters"]["gains"]
    g = gains["shoulder_lift_joint"]
    y, u = run_servo(g, a["period"], 0.45, variant)
    assert y[-1] == pytest.approx(0.45, abs=1e-4)
    assert np.max(np.abs(u)) <= 0.5 + 1e-12
    # the mapping b → feedforward_gain = −Kp·(1 − b) with the same clamp does not get there
    old = {**g, "feedforward_gain": -a["kp"] * (1 - a["b"])}
    y_old, _ = run_servo(old, a["period"], 0.45, variant)
    assert y_old[-1] < 0.44
    # a pass-through joint sends the reference unchanged
    y_pt, u_pt = run_servo(gains["elbow_joint"], a["period"], 0.3, variant)
    assert np.all(u_pt == 0.3) and y_pt[-1] == pytest.approx(0.3, abs=1e-9)


def test_the_derivative_kick_in_the_header(tmp_path, capsys):
    """First command after a 0.05 rad/s step from rest through control_toolbox's Pid: (p + d/Ts)·Δr,
    here under the clamp; urtune.PID's own first step is Kp·b·Δr (c = 0)."""
    a = ARMS["cb3"]
    r = result(2, kp=a["kp"], ti=a["ti"], td=a["td"], b=a["b"])
    r["pid"]["period"] = a["period"]
    rc, out, _ = export(capsys, write(tmp_path, r), "--format", "ros2", "--ros", "kilted")
    g = yaml.safe_load(out)["urtune_pid_controller"]["ros__parameters"]["gains"]["shoulder_lift_joint"]
    first = ToolboxPid(g, "master")(0.05, a["period"])
    assert first == pytest.approx((a["kp"] + a["kp"] * a["td"] / a["period"]) * 0.05, rel=1e-3)
    line = next(x for x in out.splitlines() if "derivative kick" in x)
    assert f"by {first:.3g} rad/s" in line and f"{a['kp'] * a['b'] * 0.05:.3g} with urtune.PID" in line
    # gain at the Nyquist frequency, z = −1: p − i·Ts/2 + 2d/Ts against Kp·(1 + Ts/(2Ti) + 2g/(1 + β))
    ts, n = a["period"], 10.0
    gd, beta = a["td"] * n / (a["td"] + n * ts), a["td"] / (a["td"] + n * ts)
    ratio = (g["p"] - g["i"] * ts / 2 + 2 * g["d"] / ts) / (a["kp"] * (1 + ts / (2 * a["ti"]) + 2 * gd / (1 + beta)))
    assert f"{ratio:.2f}x the tuned one" in line
