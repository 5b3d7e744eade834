"""SIGKILL mid-session: a real-time-paced 500 Hz sim tune recorded by the CLI
(`urtune --driver sim -o realtime=true --record X tune`) is killed with -9 after ~2 s;
`urtune log recover` gives a valid, indexed log holding all but the last ≤ ~1 s."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from urtune.app.cli import main
from urtune_mcap.log import SessionLog


@pytest.mark.realtime
def test_sigkill_loses_at_most_about_one_second(tmp_path, capsys):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "urtune", "--driver", "sim", "-o", "realtime=true", "--record", str(path), "tune"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    try:
        seen = []
        for line in proc.stderr:  # phase lines go to stderr when it is not a terminal
            seen.append(line)
            if "pre_roll" in line:
                break
        else:
            pytest.fail("the session never started: " + "".join(seen))
        t0 = time.monotonic()  # the first state (t = 0) was read just before this line
        time.sleep(2.0)
        os.kill(proc.pid, signal.SIGKILL)
        killed_after = time.monotonic() - t0
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    out = tmp_path / "kept.mcap"
    assert main(["log", "recover", str(path), "--output", str(out)]) == 0
    assert "recovered (file ends early" in capsys.readouterr().out
    log = SessionLog.load(out)
    assert log.complete and log.spec is not None and log.driver_info.name == "sim"
    n = len(log.states)
    assert [round(s.t / 0.002) for s in log.states] == list(range(n))  # a gap-free prefix from t = 0
    kept = log.t_last
    # flushed every 0.5 s of driver time: all but the last ≤ ~1 s survives
    assert killed_after - 1.0 <= kept <= killed_after + 0.1, (kept, killed_after)
    assert abs(len(log.commands) - n) <= 1
    phases = [e.phase for e in log.events if e.kind == "phase"]
    assert phases[:2] == ["pre_roll", "travel_out"]
    print(f"killed after {killed_after:.3f} s, kept {kept:.3f} s of driver time ({n} cycles)")
