"""Issue 23, finding 7: a real robot that is not ready is refused before the confirmation and
before anything moves — `urtune --driver rtde tune` against `urtune emulate`, the robot's state
set the way a user sets it (ur_rtde's RTDEIOInterface moves the speed slider, its
DashboardClient powers the arm and plays a pendant program) and read back by ur_rtde's
RTDEReceiveInterface as a third party sees it: exit 2, "refusing to move: …", no prompt, no
program sent to the controller, the arm where it was."""

from __future__ import annotations

import json
import socket
import time

import pytest

from urtune.app.cli import main

from emulator_support import Emulate

pytestmark = pytest.mark.realtime
HOST = "127.0.0.78"


@pytest.fixture(scope="module")
def emu(tmp_path_factory):
    pytest.importorskip("rtde_io")
    e = Emulate(tmp_path_factory.mktemp("emu"), HOST, args=("--backend", "kinematic", "--control-port", "0"))
    ctl = socket.create_connection((HOST, e.ports["control_port"]), timeout=5)
    f = ctl.makefile("rw")

    def status() -> dict:
        f.write("status\n")
        f.flush()
        return json.loads(f.readline())

    e.status = status
    yield e
    ctl.close()
    err = e.close()
    assert e.proc.returncode == 0, err[-2000:]


def _tune(emu, capsys, *extra: str) -> tuple[int, str]:
    """A tune as a user starts it, without --yes (no terminal here: the prompt would refuse)."""
    before = emu.status()
    rc = main(["--driver", "rtde", "--host", HOST, "--secondary-port", str(emu.ports["secondary_port"]),
               "--no-record", "tune", *extra])
    err = capsys.readouterr().err
    after = emu.status()
    # nothing commanded: no program reached the controller, the arm did not move
    assert after["programs_received"] == before["programs_received"] and after["program"] is False
    assert after["q"] == pytest.approx(before["q"], abs=1e-9)
    return rc, err


def _refused(rc: int, err: str, why: str) -> None:
    assert rc == 2, err
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and "refusing to move: " in lines[0] and why in lines[0], err
    assert "About to move a REAL robot" not in err and "no terminal to confirm" not in err  # before the prompt


def test_a_ready_robot_reaches_the_confirmation(emu, capsys):
    """The control case: with the robot ready the run gets as far as the prompt (which refuses
    without a terminal) — so the refusals below are the checks, not the prompt's."""
    rc, err = _tune(emu, capsys)
    assert rc == 2 and "About to move a REAL robot" in err and "refusing: no terminal to confirm on" in err


def test_the_speed_slider_below_100_percent_is_refused_before_the_confirmation(emu, capsys):
    import rtde_io
    import rtde_receive

    io = rtde_io.RTDEIOInterface(HOST)
    r = rtde_receive.RTDEReceiveInterface(HOST)
    try:
        assert io.setSpeedSlider(0.5)
        time.sleep(0.2)
        assert r.getTargetSpeedFraction() == pytest.approx(0.5)
        io.disconnect()
        rc, err = _tune(emu, capsys)
        _refused(rc, err, "the teach pendant's speed slider is at 50 % (must be 100 %")
    finally:
        io = rtde_io.RTDEIOInterface(HOST)
        assert io.setSpeedSlider(1.0)
        time.sleep(0.2)
        assert r.getTargetSpeedFraction() == pytest.approx(1.0)
        io.disconnect()
        r.disconnect()


def test_a_robot_with_its_brakes_on_is_refused_before_the_confirmation(emu, capsys):
    import dashboard_client
    import rtde_receive

    d = dashboard_client.DashboardClient(HOST)
    d.connect()
    r = rtde_receive.RTDEReceiveInterface(HOST)
    try:
        d.powerOff()
        d.powerOn()  # powered, brakes still engaged: robot mode IDLE
        time.sleep(0.2)
        assert d.robotmode() == "Robotmode: IDLE" and r.getRobotMode() == 5
        rc, err = _tune(emu, capsys)
        _refused(rc, err, "robot mode is idle (must be running")
    finally:
        d.brakeRelease()
        time.sleep(0.2)
        assert r.getRobotMode() == 7
        d.disconnect()
        r.disconnect()


def test_a_program_of_the_robots_own_running_is_refused_before_the_confirmation(emu, capsys):
    """A pendant program playing (loaded and played over the dashboard server): RTDE's
    runtime_state says PLAYING to any client, as on a real controller, and urtune refuses
    rather than replace it."""
    import dashboard_client
    import rtde_receive

    d = dashboard_client.DashboardClient(HOST)
    d.connect()
    r = rtde_receive.RTDEReceiveInterface(HOST)
    try:
        d.loadURP("palletizing.urp")
        d.play()
        time.sleep(0.2)
        assert d.running() and r.getRuntimeState() == 2  # PLAYING, as ur_rtde reads it
        rc, err = _tune(emu, capsys)
        _refused(rc, err, "a program of the robot's own is playing")
    finally:
        d.stop()
        time.sleep(0.2)
        assert not d.running() and r.getRuntimeState() == 1  # STOPPED
        d.disconnect()
        r.disconnect()


def test_limits_beyond_the_run_are_refused_before_the_confirmation(emu, capsys):
    """A spec the limits refuse (a step whose excursion passes max_excursion) on a real robot:
    the engine's own limit check, now before the prompt."""
    rc = main(["--driver", "rtde", "--host", HOST, "--secondary-port", str(emu.ports["secondary_port"]),
               "--no-record", "tune", "--step", "0.5", "--step-duration", "3"])
    err = capsys.readouterr().err
    assert rc == 2 and "experiment refused before motion" in err and "excursion" in err, err
    assert "About to move a REAL robot" not in err and "no terminal to confirm" not in err
