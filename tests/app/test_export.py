"""urtune export: the ros2_controllers pid_controller file (parsed by PyYAML) and the json
export, with the gains computed here from the result's ISA gains; names, limits, exit codes."""

from __future__ import annotations

import cmath
import copy
import functools
import json
import math
from pathlib import Path

import pytest

from urtune.app.cli import main
from urtune.results import TuneResult

yaml = pytest.importorskip("yaml")

UR_ROS2 = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
# ros2_controllers pid_controller/src/pid_controller.yaml (Jazzy): the parameters it declares
TOP_PARAMS = {"dof_names", "reference_and_state_dof_names", "command_interface", "reference_and_state_interfaces",
              "set_current_state_as_first_setpoint", "use_external_measured_states", "enable_feedforward", "gains"}
GAIN_PARAMS = {"p", "i", "d", "u_clamp_max", "u_clamp_min", "antiwindup", "i_clamp_max", "i_clamp_min",
               "antiwindup_strategy", "tracking_time_constant", "error_deadband", "feedforward_gain",
               "angle_wraparound", "save_i_term", "activate_state_publisher"}
STRATEGIES = {"back_calculation", "conditional_integration", "none"}


@functools.cache
def _tuned() -> dict:
    """A real lti tune (records dropped), the complete TuneResult every test result is built from."""
    import anyio

    import urtune
    from urtune.results import slim_result
    from urtune_lti import LtiDriver

    async def go():
        async with LtiDriver() as d:
            return await urtune.tune(d, urtune.TuneSpec())

    return slim_result(anyio.run(go).model_dump(mode="json"), "none")


NAMES = ["base", "shoulder", "elbow", "wrist1", "wrist2", "wrist3"]


def result(joint: int = 2, *, kp=1.7, ti=0.09, td=0.012, b=0.85, c=0.0, accepted=True, robot=None) -> dict:
    """A complete TuneResult (validated by the model) with this PID, at 500 Hz, ω̄ = 25 rad/s,
    max_velocity 0.5 and these joint velocity limits; no survey (so no predicted margins)."""
    r = copy.deepcopy(_tuned())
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
    rc, out, err = export(capsys, write(tmp_path, r), "--format", "ros2")
    assert rc == 0 and err == ""
    doc = yaml.safe_load(out)
    assert list(doc) == ["urtune_pid_controller"]
    params = doc["urtune_pid_controller"]["ros__parameters"]
    assert set(params) <= TOP_PARAMS
    assert params["dof_names"] == ["shoulder_lift_joint"]
    assert params["command_interface"] == "velocity"
    assert params["reference_and_state_interfaces"] == ["velocity"]
    assert params["enable_feedforward"] is True  # Jazzy, b < 1
    g = params["gains"]["shoulder_lift_joint"]
    assert set(g) <= GAIN_PARAMS
    kp, ti, td, b = r["pid"]["kp"], r["pid"]["ti"], r["pid"]["td"], r["pid"]["b"]
    assert g["p"] == pytest.approx(kp, rel=1e-12)
    assert g["i"] == pytest.approx(kp / ti, rel=1e-11)
    assert g["d"] == pytest.approx(kp * td, rel=1e-11)
    # u = ff·r + p·(r − y) + … = Kp·(b·r − y) + …  ⇔  ff = −Kp·(1 − b)
    assert g["feedforward_gain"] == pytest.approx(-kp * (1 - b), rel=1e-11)
    # the limit the PID was validated with: min(spec 0.5, driver 2.0) rad/s
    assert (g["u_clamp_min"], g["u_clamp_max"]) == (-0.5, 0.5)
    assert g["antiwindup_strategy"] in STRATEGIES
    assert g["tracking_time_constant"] == pytest.approx(math.sqrt(ti * td), rel=1e-11)
    # the header says what the controller cannot express
    assert "derivative filter N" in out and "weight c" in out and "500 Hz" in out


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
                        "--controller", "arm_pid", "--distro", "kilted")
    assert rc == 0
    params = yaml.safe_load(out)["arm_pid"]["ros__parameters"]
    assert params["dof_names"] == ["left_" + n for n in UR_ROS2]
    assert "enable_feedforward" not in params  # Kilted: a nonzero feedforward_gain alone
    for j, name in enumerate(UR_ROS2, start=1):
        assert params["gains"]["left_" + name]["p"] == pytest.approx(1.0 + j)
    # wrist 1's driver limit 0.4 rad/s is tighter than the spec's 0.5
    assert params["gains"]["left_wrist_1_joint"]["u_clamp_max"] == 0.4


def test_b_one_needs_no_feedforward(tmp_path, capsys):
    rc, out, _ = export(capsys, write(tmp_path, result(b=1.0)), "--format", "ros2")
    params = yaml.safe_load(out)["urtune_pid_controller"]["ros__parameters"]
    assert "enable_feedforward" not in params
    assert params["gains"]["shoulder_lift_joint"]["feedforward_gain"] == 0.0


def test_json_export_has_isa_parallel_units_and_names(tmp_path, capsys):
    r = result(3, kp=2.0, ti=0.1, td=0.01, b=0.7)
    out_file = tmp_path / "pid.json"
    rc, out, err = export(capsys, write(tmp_path, r), "--format", "json", "-o", out_file)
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
    (lambda p: p.write_text(json.dumps(result())), ["--format", "ros2", "-o", "/proc/nope.yaml"], "-o"),
    (lambda p: p.write_text(json.dumps(result())), ["--format", "ros2", "-o", "{dir}"], "-o"),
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
    assert yaml.safe_load(out)["urtune_pid_controller"]["ros__parameters"]["dof_names"] == ["elbow_joint"]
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
    saved.write_text(json.dumps({"joint": 3, "pid": {"kp": 1.2, "ti": 0.1, "td": 0.01, "b": 1.0, "c": 0.0}}))
    v = tmp_path / "v.json"
    assert main(["--no-record", "--driver", "lti", "validate", "--pid", str(saved), "--max-velocity", "0.5",
                 "--records", "none", "--json", str(v)]) == 0
    capsys.readouterr()
    rc, out, _ = export(capsys, v, "--format", "json")
    (g,) = json.loads(out)["joints"]
    assert rc == 0 and g["period_s"] == 0.002 and g["ros2_name"] == "elbow_joint" and g["accepted"] is None
    assert g["isa"] == {"kp": 1.2, "ti_s": 0.1, "td_s": 0.01} and g["limits"]["u_max_rad_s"] == 0.5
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
    for key in ("p", "i", "d", "feedforward_gain", "u_clamp_max", "u_clamp_min", "tracking_time_constant"):
        assert type(g[key]) is float, (key, g[key])
    assert g["i"] == pytest.approx(1e-5, rel=1e-12) and g["p"] == 2.0 and g["d"] == 0.0
    for line in out.splitlines():
        m = re.fullmatch(r"\s+(p|i|d|feedforward_gain|u_clamp_max|u_clamp_min|tracking_time_constant): (\S+)", line)
        if m:
            assert "." in m.group(2), line


def test_one_controller_runs_at_one_rate(tmp_path, capsys):
    a, b = result(2), result(3)
    b["pid"]["period"] = 0.008
    rc, _, err = export(capsys, write(tmp_path, [a, b]), "--format", "ros2")
    assert rc == 2 and "different sample periods" in err and "--joint" in err
    rc, out, _ = export(capsys, write(tmp_path, [a, b]), "--format", "ros2", "--joint", "3")
    assert rc == 0 and "125 Hz" in out
