"""`urtune analyze` of a log equals the `tune` that wrote it, on every log the tool writes: a
session recorded with `--record`, analysed with `urtune analyze --json`, gives the tune's
own identification (P, dP/dω, S, the slope method, the late-sample count, the error bound)
and PID (Kp, Ti, Td, b, c, the predicted margins) to the last bit — from the sim, the lti
plant, the sim with client pauses (late commands), an RTDE session against `urtune emulate`
whose client was paused mid-run, and a tune run at a zenoh edge (its log recorded there)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from urtune.app.cli import main


def _analyze(log: Path, tmp: Path, *args: str) -> dict[str, Any]:
    out = tmp / f"{log.stem}.analysis.json"
    assert main(["analyze", str(log), *args, "--json", str(out)]) == 0
    return json.loads(out.read_text())


def _assert_same(tuned: dict[str, Any], analysed: dict[str, Any]) -> None:
    """The analysis is the tune's identification and design, field for field and bit for bit."""
    ti, ai = tuned["identification"], analysed["identification"]
    for key in ("P", "dP", "S", "dS"):
        assert ai[key] == ti[key], key
    for key in ("slope_method", "disturbed_samples", "slope_disturbed", "transient_length", "window"):
        assert ai["diagnostics"][key] == ti["diagnostics"][key], key
    assert ai == ti  # everything else too: the error bound and its terms, the survey's slope
    assert analysed["omega"] == tuned["omega"]
    for key in ("kp", "ti", "td", "b", "c"):
        assert analysed["pid"][key] == tuned["pid"][key], key
    assert analysed["pid"] == tuned["pid"]  # the setpoint weights' reason and prediction, the margins


@pytest.mark.parametrize("name,driver,flags", [
    ("sim", ["--driver", "sim"], []),
    ("sim_paper2_elbow", ["--driver", "sim", "-o", "seed=1"], ["--pose", "paper2", "--joint", "3"]),
    ("lti", ["--driver", "lti"], []),
    ("sim_at_rest", ["--driver", "sim"], ["--offset", "0", "--step", "0"]),
    # issue 21: surveys given up by their watchdog, run again at lower gains, the sine at the gain chosen
    ("lti_lightly_damped", ["--driver", "lti", "-o", "num=3600", "-o", "den=1,12,3600", "-o", "delay=0.01"], []),
    # issue 21: a noisy joint's survey is the noise plan's multisine (its 'survey plan' event), the sine longer
    ("sim_noisy", ["--driver", "sim", "-o", "noise_std=0.004"], []),
    # an uncertain predicted PM: the survey measured again after the sine, the pictures averaged
    ("sim_remeasured", ["--driver", "sim", "-o", "payload=5", "-o", "rate=125", "-o", "seed=553"],
     ["--pose", "paper1", "--joint", "2"]),
])
def test_analyze_of_a_recorded_tune_is_that_tune(tmp_path, name, driver, flags):
    log, res = tmp_path / f"{name}.mcap", tmp_path / f"{name}.json"
    assert main([*driver, "--record", str(log), "tune", *flags, "--json", str(res)]) in (0, 3)
    tuned = json.loads(res.read_text())
    if name == "sim_remeasured":
        assert tuned["remeasure"]["attempts"]  # the case is the one asked for
    _assert_same(tuned, _analyze(log, tmp_path))


@pytest.mark.slow
def test_analyze_models_the_late_commands_of_a_paused_client_as_tune_did(tmp_path):
    """The sim with client pauses (-o stall_rate=0.5): commands come late in the survey and
    the sine; analyze finds the same late samples and takes them out with the same
    Laguerre columns, and restarts (a sine whose transient ran late) are read as the engine
    did: from the last attempt."""
    log, res = tmp_path / "stall.mcap", tmp_path / "stall.json"
    assert main(["--driver", "sim", "-o", "stall_rate=0.5", "--record", str(log), "tune", "--json", str(res)]) in (0, 3)
    tuned = json.loads(res.read_text())
    assert tuned["identification"]["diagnostics"]["disturbed_samples"] > 0  # the case is the one asked for
    analysed = _analyze(log, tmp_path)
    _assert_same(tuned, analysed)
    assert any("late command" in n for n in analysed["notes"])


def test_analyze_of_a_survey_free_tune_is_that_tune(tmp_path):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"survey": False, "omega": 20, "sine_seconds": 2.0, "limits": {"max_excursion": 0.25}}))
    log, res = tmp_path / "ns.mcap", tmp_path / "ns.json"
    assert main(["--driver", "sim", "--record", str(log), "tune", "--spec", str(spec), "--json", str(res)]) in (0, 3)
    tuned = json.loads(res.read_text())
    assert "survey" not in tuned["identification"]["diagnostics"]["slope_method"]
    _assert_same(tuned, _analyze(log, tmp_path))


def _pause_now_and_then(proc: subprocess.Popen[str], stop: threading.Event, pause: float = 0.03,
                        every: float = 0.45) -> None:
    """A real client pause: the tuning process stopped (SIGSTOP) for `pause` s now and then,
    while the emulated controller runs on — its commands come late, as on a loaded host."""
    time.sleep(2.0)  # past connecting and arming
    while not stop.is_set() and proc.poll() is None:
        try:
            os.kill(proc.pid, signal.SIGSTOP)
            time.sleep(pause)
            os.kill(proc.pid, signal.SIGCONT)
        except ProcessLookupError:  # the run ended between poll() and the signal
            return
        stop.wait(every)


@pytest.mark.realtime
def test_analyze_of_an_rtde_session_with_late_commands_is_that_tune(tmp_path):
    """`urtune --driver rtde --record` against `urtune emulate`, the client paused every half
    second: the late commands the driver reported (the heartbeat's echo) are in the log, and
    analyze's handling of them is tune's."""
    from emulator_support import URTUNE, Emulate

    host = "127.0.0.61"
    emu = Emulate(tmp_path, host, args=("--grace", "5"))
    log, res = tmp_path / "rtde.mcap", tmp_path / "rtde.json"
    stop = threading.Event()
    try:
        proc = subprocess.Popen(URTUNE + ["--driver", "rtde", "--host", host, "--secondary-port",
                                          str(emu.ports["secondary_port"]), "-o", "package_timeout=0.5",
                                          "--record", str(log), "tune", "--yes", "--step", "0", "--json", str(res)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        pauser = threading.Thread(target=_pause_now_and_then, args=(proc, stop), daemon=True)
        pauser.start()
        try:
            _, err = proc.communicate(timeout=240)
        finally:
            stop.set()
            pauser.join(5)
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGCONT)
                proc.kill()
    finally:
        emu.close()
    assert proc.returncode in (0, 3), err[-3000:]
    tuned = json.loads(res.read_text())
    late = sum(v["late"] for v in tuned["timing"]["phases"].values())
    lagged = sum(1 for name in ("survey", "sine") for x in tuned["records"].get(name, {}).get("lag", []) if x)
    assert late > 0 and lagged > 0, (late, lagged)  # the client really paused, and the robot ran older commands
    _assert_same(tuned, _analyze(log, tmp_path))


@pytest.mark.network
@pytest.mark.realtime
def test_analyze_of_a_log_recorded_at_the_edge_is_that_tune(edge, tmp_path):
    """A real-time robot tuned at a zenoh edge: the bridge records the session next to the
    robot; analysed at the station, it gives the result the station received."""
    from short_tune import short_args

    res = tmp_path / "edge.json"
    # the shortest tune (no survey: a survey's log is the other cases' subject); the log is
    # the edge's, recorded next to the robot in real time
    rc = main(["--driver", "zenoh", "--robot", "e/rt", "--connect", edge["ep"], "tune", *short_args(tmp_path),
               "--json", str(res)])
    assert rc in (0, 3)
    tuned = json.loads(res.read_text())
    assert "virtual_time" not in tuned["driver"]["capabilities"]  # it ran in real time at the edge
    logs = sorted(edge["jobs"].glob("*/session.mcap"), key=lambda p: p.stat().st_mtime)
    _assert_same(tuned, _analyze(logs[-1], tmp_path))
