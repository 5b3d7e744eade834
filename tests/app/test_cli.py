"""The command line as a user runs it: exit codes, JSON, lazy loading."""

import json
import subprocess
import sys

import pytest

from urtune.app.cli import main


def urtune(*args, **kw):
    return subprocess.run([sys.executable, "-m", "urtune", *args], capture_output=True, text=True, timeout=120, **kw)


@pytest.mark.slow
def test_lti_tune_end_to_end_json(tmp_path):
    out = tmp_path / "r.json"
    p = urtune("--driver", "lti", "-o", "num=2", "-o", "den=0.05,1", "-o", "delay=0.01", "tune", "--json", str(out))
    assert p.returncode == 0, p.stderr
    assert "the tuned PID" in p.stdout and "validation" in p.stdout
    r = json.loads(out.read_text())
    assert set(r["identification"]["P"]) == {"re", "im"}
    assert r["pid"]["kp"] > 0 and r["pid"]["ti"] > 0 and r["pid"]["td"] > 0


def test_kc_from_a_known_point():
    p = urtune("kc", "--omega", "22", "--P=-0.024+0.0145j", "--dP=-3.86e-4+5.4e-4j", "--json", "-")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["pid"]["kp"] == pytest.approx(9.42, rel=0.03)
    assert d["pid"]["td"] == pytest.approx(0.21, rel=0.05)


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--driver", "lti", "-o", "bogus=1", "tune"], "bogus"),
        (["--driver", "lti", "-o", "delay=5", "tune"], "delay"),
        (["--driver", "lti", "tune", "--amplitude", "2"], "amplitude"),
        (["--driver", "lti", "tune", "--joint", "9"], "joint"),
        (["--driver", "nosuch", "tune"], "nosuch"),
        (["--driver", "lti", "tune", "--step", "0.5", "--step-duration", "3"], "excursion"),
        (["kc", "--omega", "22", "--P=1", "--dP=0"], "higher test frequency"),
        (["frobnicate"], "unknown command"),
    ],
)
def test_bad_input_exits_2_with_one_clear_line(args, needle, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


@pytest.mark.slow
def test_several_joints_one_result_each(capsys):
    assert main(["--driver", "lti", "tune", "--joint", "2,3", "--json", "-", "--periods", "10"]) == 0
    rs = json.loads(capsys.readouterr().out)
    assert [r["joint"] for r in rs] == [2, 3]


def test_validate_a_saved_pid(tmp_path, capsys):
    saved = tmp_path / "pid.json"
    saved.write_text(json.dumps({"pid": {"kp": 0.16, "ti": 0.011, "td": 0.0028}, "joint": 3}))
    assert main(["--driver", "lti", "validate", "--pid", str(saved), "--json", "-"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["joint"] == 3 and r["validation"]["pid"]["iae"] < r["validation"]["default"]["iae"]


def test_status_moves_nothing(capsys):
    assert main(["--driver", "lti", "status", "--json", "-"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["info"]["name"] == "lti" and d["state"]["q"] == [0.0] * 6


HEAVY = ("pinocchio", "zenoh", "mcap", "matplotlib", "urtune_sim", "urtune_rtde", "urtune_zenoh",
         "urtune_bridge", "urtune_mcap", "urtune_replay", "urtune_lti")


def test_help_and_drivers_import_no_driver_or_plugin():
    code = (
        "import sys, contextlib, io\n"
        "import urtune\n"
        "from urtune.app.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    try: main(['--help'])\n"
        "    except SystemExit: pass\n"
        "    main(['drivers'])\n"
        f"bad = [m for m in {HEAVY!r} if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == ""


def test_drivers_lists_every_entry_point():
    p = urtune("drivers")
    assert p.returncode == 0
    for name in ("lti", "sim", "rtde", "replay", "zenoh", "mcap", "bridge"):
        assert f"  {name} " in p.stdout


def test_toml_config_sets_driver_options_and_spec(tmp_path, capsys):
    cfg = tmp_path / "urtune.toml"
    cfg.write_text('[driver.lti]\nnum = [1.0]\nden = [0.02, 1.0]\ndelay = 0.03\n\n[tune]\nomega = 18.0\nperiods = 12\n')
    rc = main(["--driver", "lti", "--config", str(cfg), "tune", "--json", "-", "--step", "0"])
    r = json.loads(capsys.readouterr().out)
    assert rc == (0 if r["verdict"]["accepted"] else 3)  # this plant has no tangency at 18 rad/s: exit 3
    assert r["spec"]["omega"] == 18.0 and r["spec"]["periods"] == 12
    assert r["driver"]["extra"]["den"] == [0.02, 1.0] and r["driver"]["extra"]["delay_samples"] == 15
    cfg.write_text("[tune]\nomega = 'fast'\n")
    assert main(["--driver", "lti", "--config", str(cfg), "tune"]) == 2
    assert "omega" in capsys.readouterr().err


def test_aborted_run_keeps_the_partial_record(tmp_path, capsys):
    out = tmp_path / "partial.json"
    rc = main(["--driver", "lti", "-o", "delay=0.02", "tune", "--test-gain", "2.3", "--amplitude", "0.05", "--json", str(out)])
    assert rc == 1
    err = capsys.readouterr().err
    assert "commanded to stop" in err
    d = json.loads(out.read_text())
    assert d["aborted"] and sum(len(r["t"]) for r in d["records"].values()) > 0


def test_core_imports_no_driver_or_plugin():
    import pathlib

    core = pathlib.Path(__file__).resolve().parents[2] / "urtune"
    for f in core.rglob("*.py"):
        text = f.read_text()
        assert "import urtune_" not in text and "from urtune_" not in text, f.name


def test_a_later_joint_failing_keeps_the_earlier_results(tmp_path):
    import io

    from urtune import JointState
    from urtune.app.commands import cmd_tune
    from urtune.app.context import CommandContext
    from urtune.errors import ExperimentAborted
    from urtune_lti import LtiDriver

    class FaultsLater(LtiDriver):
        async def read(self):
            s = await super().read()
            if self.k >= 9500:  # well into the second joint's experiment
                return JointState(s.t, s.q, s.qd, s.effort, "running", "protective_stop")
            return s

    out = tmp_path / "two.json"
    ctx = CommandContext(driver_name="lti", command="tune", stdout=io.StringIO(), stderr=io.StringIO())
    ctx.driver_class = lambda: FaultsLater  # type: ignore[method-assign]
    with pytest.raises(ExperimentAborted):
        cmd_tune(ctx, ["--joint", "2,3", "--one-at-a-time", "--json", str(out)])
    done, failed = json.loads(out.read_text())
    assert done["joint"] == 2 and done["pid"]["kp"] > 0
    assert "protective_stop" in failed["aborted"] and failed["stopped"] is True
    assert failed["spec"]["joint"] == 3 and sum(len(r["t"]) for r in failed["records"].values()) > 0


def test_validate_picks_the_pid_of_the_joint_asked_for(tmp_path, capsys):
    saved = tmp_path / "two.json"
    saved.write_text(json.dumps([
        {"joint": 3, "pid": {"kp": 0.16, "ti": 0.011, "td": 0.0028}},
        {"joint": 2, "pid": {"kp": 0.17, "ti": 0.012, "td": 0.003}},
    ]))
    assert main(["--driver", "lti", "validate", "--pid", str(saved), "--json", "-"]) == 2
    assert "name one with --joint" in capsys.readouterr().err
    assert main(["--driver", "lti", "validate", "--pid", str(saved), "--joint", "2", "--json", "-"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["joint"] == 2 and r["pid"]["kp"] == 0.17


@pytest.mark.parametrize(
    "args,needles",
    [
        (["tune", "--periods", "2"], ["periods", "4 ≤ periods ≤ 500", "got 2"]),
        (["tune", "--omega", "500"], ["omega", "0 < omega ≤ 200"]),
        (["-o", "rate=abc", "tune"], ["rate", "10 ≤ rate ≤ 10000", "'abc'"]),
        (["-o", "bogus=1", "tune"], ["bogus", "unknown option", "options: delay, den"]),
        (["tune", "--gm", "1.2", "--pm", "60"], ["cos(pm) > 1/gm"]),
    ],
)
def test_bad_values_name_the_field_and_the_whole_allowed_range(args, needles, capsys):
    assert main(["--driver", "lti", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    for n in needles:
        assert n in err
