"""Real robots: confirmation before motion and recording by default — also for a driver that
only learns on connect that it drives real hardware (a robot behind a bridge)."""

from pathlib import Path

import pytest

from urtune.app.commands import cmd_tune
from urtune.errors import ConfigError
from robot_support import MOVED, BridgedLti, RealLti, ctx_for

@pytest.mark.parametrize("cls", [RealLti, BridgedLti])
def test_no_terminal_and_no_yes_means_nothing_moves(cls, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    MOVED.clear()
    ctx = ctx_for(cls)
    with pytest.raises(ConfigError, match="not confirmed"):
        cmd_tune(ctx, ["--omega", "22", "--periods", "5", "--step", "0"])
    assert MOVED == []
    assert "REAL robot" in ctx.stderr.getvalue() and "--yes" in ctx.stderr.getvalue()


@pytest.mark.parametrize("cls", [RealLti, BridgedLti])
def test_real_robot_sessions_are_recorded_by_default(cls, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    ctx = ctx_for(cls, yes=True)
    assert cmd_tune(ctx, ["--omega", "22", "--periods", "5", "--step", "0"]) == 0
    logs = list(Path(tmp_path, "urtune", "sessions").glob("*.mcap"))
    assert len(logs) == 1 and logs[0].stat().st_size > 10_000
    ctx2 = ctx_for(cls, yes=True, no_record=True)
    assert cmd_tune(ctx2, ["--omega", "22", "--periods", "5", "--step", "0"]) == 0
    assert len(list(Path(tmp_path, "urtune", "sessions").glob("*.mcap"))) == 1


@pytest.mark.realtime
def test_sigterm_stops_the_run_like_ctrl_c(tmp_path):
    """A service manager's SIGTERM mid-experiment: the engine stops the arm, records the abort,
    and the CLI exits 130 (an interrupt) saying so (a paced lti run, recorded)."""
    import signal
    import subprocess
    import sys
    import time

    from urtune_mcap.log import SessionLog

    log = tmp_path / "term.mcap"
    p = subprocess.Popen([sys.executable, "-m", "urtune", "--driver", "lti", "-o", "realtime=true", "--record", str(log),
                          "tune"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(2.5)  # inside the sine test
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 130, err
    assert "interrupted" in err and "commanded to stop" in err
    assert f"recording to {log}" in err  # printed at the start, so the log is findable
    events = SessionLog.load(log).events
    aborts = [e for e in events if e.kind == "abort"]
    assert aborts and "the arm was commanded to stop" in aborts[-1].message


def test_replaying_a_robot_log_moves_nothing_and_asks_nothing(tmp_path, monkeypatch):
    from urtune.app.cli import main

    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    log = tmp_path / "robot.mcap"
    ctx = ctx_for(BridgedLti, yes=True, record=str(log))  # its DriverInfo carries real_robot
    assert cmd_tune(ctx, ["--omega", "22", "--periods", "5", "--step", "0"]) == 0
    # the recorded DriverInfo says real_robot; the replay driver says it is not
    assert main(["--driver", "replay", "--log", str(log), "tune"]) == 0
