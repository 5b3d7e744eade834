"""The papercuts a new user hit (issue 23, finding 8), each reproduced and fixed:

- global flags after the command, as before it (`tune --no-record`), unless the command has
  a flag of that name; the session flags checked together wherever they were given;
- a usage error names the command once (`urtune tune: ...`, not `urtune: urtune tune:`), a
  range error echoes the value once;
- `-o` is the driver option everywhere: export and log recover write with `--output`;
- `validate --pid` takes urtune's own `export --format json` file;
- `emulate` listens on 127.0.0.5 by default (never the UR ports of 127.0.0.1);
- the ETA of an edge tune starts at the plan, not at 0:00;
- `log info` calls a recovered log recovered, not complete;
- the confirmation says what omega 'auto' means;
- a derivative filter shorter than one sample is said to be;
- `--json` may be a character device or a pipe with a reader (`/dev/null`);
- the README states the Python floor and the install's size and time.

(`jobs` on a read-only bridge: tests/plugins/test_zenoh_jobs.py; the plots' markers, zoom,
legends and the sine's travel: tests/app/test_report.py.)
"""

from __future__ import annotations

import io
import ipaddress
import json
import math
import os
import re
import tomllib
from pathlib import Path

import pytest

from hardening_support import Probe, run_main
from result_support import lti_result
from robot_support import MOVED, RealLti, ctx_for

ROOT = Path(__file__).resolve().parents[2]
LTI = ["--driver", "lti"]
QUICK = ["--omega", "22", "--periods", "6", "--step", "0"]


@pytest.fixture(scope="module")
def probe():
    p = Probe()
    yield p
    p.close()


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    """An lti tune of joints 2 and 3 (one at a time) and its json export."""
    d = tmp_path_factory.mktemp("tuned")
    r = run_main([*LTI, "tune", "--joint", "2,3", "--one-at-a-time", *QUICK, "--json", str(d / "r.json"),
                  "--records", "none"])
    assert r.code == 0, r.err
    r = run_main(["export", str(d / "r.json"), "--format", "json", "--output", str(d / "e.json")])
    assert r.code == 0, r.err
    return d


# -- global flags after the command ---------------------------------------------------------

def test_global_flags_after_the_command_act_as_before_it(probe):
    # the rtde driver's flags after the command point it at the probe: it connects there
    r = run_main(["status", *probe.argv()])
    assert r.code == 1 and probe.drain() >= 1, r.err
    # a driver option after the command is the driver's option
    r = run_main(["status", "--driver", "lti", "-o", "delay=0.02", "--no-record", "--yes"])
    assert r.code == 0 and "delay_samples: 10" in r.out, (r.code, r.err)  # 0.02 s at 500 Hz
    r = run_main([*LTI, "tune", *QUICK, "--no-record", "--json", "-"])
    assert r.code == 0, r.err


@pytest.mark.parametrize("argv,needle", [
    (["tune", "--record", "{tmp}/a.mcap", "--no-record"], "--record and --no-record"),
    (["--no-record", "tune", "--record", "{tmp}/a.mcap"], "--record and --no-record"),
    (["--overwrite", "status"], "--overwrite applies to --record"),
    (["status", "--overwrite"], "--overwrite applies to --record"),
    (["--host", "127.0.0.61", "status", "--host", "127.0.0.62"], "--host: given twice"),
])
def test_session_flags_are_checked_together_wherever_given(probe, tmp_path, argv, needle):
    r = run_main([a.replace("{tmp}", str(tmp_path)) for a in argv] + probe.argv(record=True)[:6])
    assert r.code == 2 and needle in r.err and len(r.err_lines) == 1, r.err
    assert probe.drain() == 0 and not list(tmp_path.iterdir())


def test_a_commands_own_flag_is_its_own(tuned, tmp_path):
    # export has its own --robot (a fleet result's robot), not the zenoh driver's
    r = run_main(["export", str(tuned / "r.json"), "--format", "json", "--robot", "nosuch"])
    assert r.code == 2 and "--robot 'nosuch': no such robot" in r.err, r.err
    # tune's own --yes (the same meaning) and the global one are one switch
    r = run_main([*LTI, "tune", *QUICK, "--yes", "--no-record"])
    assert r.code == 0, r.err


def test_a_usage_error_names_the_command_once():
    r = run_main([*LTI, "tune", "--no-such-flag"])
    assert r.code == 2 and r.err.startswith("urtune tune: unrecognized arguments: --no-such-flag"), r.err
    assert "urtune: urtune" not in r.err


def test_a_range_error_echoes_the_value_once():
    r = run_main([*LTI, "tune", "--omega", "201"])
    assert r.code == 2 and "0 < omega ≤ 200" in r.err, r.err
    assert len(re.findall(r"got 201", r.err)) == 1, r.err


# -- -o is the driver option; export and log recover write with --output -----------------------

def test_export_writes_with_output_and_minus_o_is_the_driver_option(tuned, tmp_path):
    out = tmp_path / "pid.yaml"
    r = run_main(["export", str(tuned / "r.json"), "--format", "ros2", "--output", str(out)])
    assert r.code == 0 and out.read_text().count("dof_names") == 1, r.err
    r = run_main(["export", str(tuned / "r.json"), "--format", "ros2", "-o", str(tmp_path / "old.yaml")])
    assert r.code == 2 and "expected KEY=VALUE" in r.err and "--output FILE" in r.err, r.err
    assert not (tmp_path / "old.yaml").exists()


def test_log_recover_writes_with_output(tmp_path):
    log = tmp_path / "s.mcap"
    assert run_main([*LTI, "--record", str(log), "tune", *QUICK]).code == 0
    data = log.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) * 2 // 3])
    r = run_main(["log", "recover", str(tmp_path / "cut.mcap"), "--output", str(tmp_path / "r.mcap")])
    assert r.code == 0 and (tmp_path / "r.mcap").exists(), r.err
    r = run_main(["log", "recover", str(tmp_path / "cut.mcap"), "-o", str(tmp_path / "o.mcap")])
    assert r.code == 2 and "--output FILE" in r.err and not (tmp_path / "o.mcap").exists(), r.err


# -- validate --pid takes the export file ------------------------------------------------------

def test_validate_takes_its_own_json_export(tuned, tmp_path):
    exported = json.loads((tuned / "e.json").read_text())
    saved = json.loads((tuned / "r.json").read_text())
    out = tmp_path / "v.json"
    r = run_main([*LTI, "validate", "--pid", str(tuned / "e.json"), "--joint", "3", "--json", str(out)])
    assert r.code == 0, r.err
    v = json.loads(out.read_text())
    j3 = next(e for e in exported["joints"] if e["joint"] == 3)
    pid3 = next(s["pid"] for s in saved if s["joint"] == 3)
    # the gains validated are the export's ISA gains, the tuned result's own
    assert v["joint"] == 3 and v["pid"]["kp"] == j3["isa"]["kp"] == pid3["kp"]
    assert v["pid"]["ti"] == pid3["ti"] and v["pid"]["td"] == pid3["td"] and v["pid"]["b"] == pid3["b"]
    assert "tuned for joint 3" in r.out and "verdict ACCEPTED" in r.out, r.out
    # two joints in the file: which one must be said
    r = run_main([*LTI, "validate", "--pid", str(tuned / "e.json")])
    assert r.code == 2 and "name one with --joint" in r.err, r.err


def test_a_bad_export_entry_is_refused_naming_its_field(tuned, tmp_path):
    bad = json.loads((tuned / "e.json").read_text())
    bad["joints"][0]["isa"]["kp"] = -1.0
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    r = run_main([*LTI, "validate", "--pid", str(tmp_path / "bad.json"), "--joint", "2"])
    assert r.code == 2 and "joints[0].isa.kp" in r.err and "0.0001 ≤ kp ≤ 1000" in r.err, r.err


def test_a_real_robot_refuses_an_exported_pid_of_another_joint_before_moving(tuned):
    from urtune.app.commands import cmd_validate
    from urtune.errors import ConfigError

    doc = json.loads((tuned / "e.json").read_text())
    doc["joints"] = [e for e in doc["joints"] if e["joint"] == 2]
    only2 = tuned / "only2.json"
    only2.write_text(json.dumps(doc))
    MOVED.clear()
    ctx = ctx_for(RealLti, yes=True, no_record=True)
    with pytest.raises(ConfigError, match="the PID was tuned for joint 2, not joint 3"):
        cmd_validate(ctx, ["--pid", str(only2), "--joint", "3"])
    assert not MOVED


# -- emulate's address --------------------------------------------------------------------------

def test_emulate_listens_on_its_own_loopback_address_by_default():
    from urtune_rtde.commands import DEFAULT_BIND, _parser

    bind = _parser("urtune emulate").parse_args([]).bind
    assert bind == DEFAULT_BIND == "127.0.0.5"
    addr = ipaddress.ip_address(bind)
    assert addr.is_loopback and 2 <= int(addr) - int(ipaddress.ip_address("127.0.0.0")) <= 99
    readme = (ROOT / "README.md").read_text()
    assert "urtune emulate &" in readme and "--host 127.0.0.5" in readme
    assert "127.0.0.5 unless" in (ROOT / "docs" / "real-robot.md").read_text()


# -- the ETA at the edge ------------------------------------------------------------------------

def test_the_eta_of_an_edge_tune_starts_at_the_plan():
    """The events as an edge tune delivers them: the connect info stamped 0.0 before any state,
    then the phases on the bridge's robot clock, which has run for as long as the bridge has
    (here 0.944 s); they reach the station in real time."""
    from urtune.app.progress import Progress
    from urtune.messages import ExperimentEvent

    plan = [("pre_roll", 0.5), ("travel_out", 1.0), ("survey", 2.0), ("travel_back", 1.2), ("sine", 3.5),
            ("post_roll", 0.5), ("design", 0.5), ("return", 0.1)]
    wall = [100.0]
    out = io.StringIO()
    p = Progress(out, live=False, clock=lambda: wall[0])
    p.start(1, 1, "shoulder", plan, period=0.002)
    p(ExperimentEvent(0.0, "info", "connect", "connected", {}))
    wall[0] += 0.01
    t = 0.944
    for name, seconds in plan:
        p(ExperimentEvent(t, "phase", name, name, {}))
        t += seconds
        wall[0] += seconds  # a real-time robot: wall time as robot time
    etas = [int(m[0]) * 60 + int(m[1]) for m in re.findall(r"ETA (\d+):(\d\d)", out.getvalue())]
    total = sum(d for _, d in plan)
    assert len(etas) == len(plan) and abs(etas[0] - total) <= 1, (etas, out.getvalue())
    assert all(a >= b for a, b in zip(etas, etas[1:])), etas  # it only counts down
    left = [total - sum(d for _, d in plan[:k]) for k in range(len(plan))]
    assert all(abs(e - s) <= 1 for e, s in zip(etas, left)), (etas, left)


# -- log info of a recovered log ----------------------------------------------------------------

def test_log_info_calls_a_recovered_log_recovered(tmp_path):
    log = tmp_path / "s.mcap"
    assert run_main([*LTI, "--record", str(log), "tune", *QUICK]).code == 0
    r = run_main(["log", "info", str(log)])
    assert r.code == 0 and r.out.splitlines()[0].endswith("(complete)"), r.out
    data = log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    rec = tmp_path / "rec.mcap"
    assert run_main(["log", "recover", str(cut), "--output", str(rec)]).code == 0
    r = run_main(["log", "info", str(rec)])
    head = r.out.splitlines()[0]
    assert r.code == 0 and "(complete)" not in r.out and "RECOVERED, the session is cut short" in head, r.out
    assert "cut.mcap" in head and f"of {len(data) // 2} bytes kept" in head
    r = run_main(["log", "info", str(rec), "--json", "-"])
    doc = json.loads(r.out)
    assert doc["complete"] is False and doc["recovered"]["source"] == "cut.mcap"
    # the marker travels through a second recovery (of the now intact file), which adds none
    again = tmp_path / "again.mcap"
    assert run_main(["log", "recover", str(rec), "--output", str(again)]).code == 0
    doc = json.loads(run_main(["log", "info", str(again), "--json", "-"]).out)
    assert doc["complete"] is False and doc["recovered"]["source"] == "cut.mcap"
    # a recovered log still replays its cycles (the replay says where the log ends)
    assert "RECOVERED" in run_main(["log", "info", str(again)]).out


# -- the confirmation of an automatic omega -----------------------------------------------------

def test_the_confirmation_says_what_omega_auto_means():
    from urtune.app.commands import cmd_tune
    from urtune.errors import ConfigError
    from urtune.spec import TuneSpec

    MOVED.clear()
    ctx = ctx_for(RealLti, no_record=True)  # no terminal, no --yes: asked, and refused
    with pytest.raises(ConfigError, match="not confirmed"):
        cmd_tune(ctx, ["--step", "0"])
    asked = ctx.stderr.getvalue()
    spec = TuneSpec()
    lo, hi = spec.auto_omega_min(), spec.omega_bound(0.002)  # the lti driver's 500 Hz
    assert "at auto" not in asked and "chosen after the frequency survey (omega auto)" in asked, asked
    assert f"between {lo:.3g} and {hi:.3g} rad/s" in asked, asked
    assert not MOVED


# -- the derivative filter below one sample ------------------------------------------------------

@pytest.mark.parametrize("ts,short", [(0.008, True), (0.0005, False)])
def test_a_derivative_filter_shorter_than_a_sample_is_said_to_be(ts, short):
    from urtune.app.summary import format_tune
    from urtune.results import TuneResult

    data = lti_result()
    td, n = 0.00818, 10.0
    data["pid"].update(period=ts, td=td, n_filter=n, kd=data["pid"]["kp"] * td)
    text = format_tune(TuneResult.model_validate(data))
    line = next(x for x in text.splitlines() if "Td/N" in x)
    assert "Td/N = 0.818 ms" in line, line
    if short:
        pole = td / (td + n * ts)  # the backward-Euler filter's pole
        assert "shorter than one sample (Ts = 8 ms)" in line and f"a pole at z = {pole:.2g}" in line, line
    else:
        assert "shorter than one sample" not in line, line


# -- --json onto a device or a pipe ---------------------------------------------------------------

def test_json_may_be_dev_null_a_character_device_or_a_pipe_with_a_reader(tmp_path):
    assert run_main(["kc", "--omega", "22", "--P", "-0.024+0.0145j", "--dP", "-3.86e-4+5.4e-4j",
                     "--json", "/dev/null"]).code == 0
    r = run_main([*LTI, "status", "--json", "/dev/null"])
    assert r.code == 0, r.err
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    r = run_main([*LTI, "status", "--json", str(fifo)])  # nobody reads it: refused, not hung
    assert r.code == 2 and "named pipe that cannot be written (no process reads it)" in r.err, r.err
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    try:
        r = run_main([*LTI, "status", "--json", str(fifo)])
        assert r.code == 0, r.err
        got = b""
        while chunk := os.read(reader, 1 << 16):
            got += chunk
        assert json.loads(got)["info"]["name"] == "lti"
    finally:
        os.close(reader)
    # /dev/full fails every write: refused before anything connects, as an unwritable file is
    r = run_main([*LTI, "status", "--json", "/dev/full"])
    assert r.code == 2 and "--json /dev/full" in r.err and len(r.err_lines) == 1, r.err
    # a session log is still a regular file: locked and appended, never a device
    r = run_main([*LTI, "--record", "/dev/null", "status"])
    assert r.code == 2 and "--record /dev/null" in r.err, r.err


# -- the README's floor, size and time --------------------------------------------------------------

def test_the_readme_states_the_python_floor_and_the_install_size_and_time():
    readme = (ROOT / "README.md").read_text()
    floor = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["requires-python"]
    assert floor == ">=3.10" and "Python ≥ 3.10" in readme
    assert re.search(r"about \d+ MB", readme) and re.search(r"\d+ (minutes?|s) ", readme), readme[:2000]
    assert math.isfinite(float(re.search(r"about (\d+) MB", readme).group(1)))
