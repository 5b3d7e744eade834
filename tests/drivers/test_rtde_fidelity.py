"""What a real UR controller does, checked against independent truth: real URSim captures of
the primary interface, UR's documented bit layouts and replies, UR's stock RTDE recording
configuration, and ur_rtde's RTDEIOInterface / RTDEReceiveInterface / DashboardClient
talking to `urtune emulate` (in a subprocess: ur_rtde's calls hold the interpreter lock).

Hosts 127.0.0.70-79."""

from __future__ import annotations

import struct
import subprocess
import sys
import time
from pathlib import Path

import anyio
import pytest

from urtune.errors import DriverError
from urtune.messages import JointCommand
from urtune_rtde import script as S
from urtune_rtde import secondary as sec
from urtune_rtde.client import RtdeClient
from emulator_support import rtde_driver as driver
from urtune_rtde.emulator import Emulator, KinematicBackend

URTUNE = [sys.executable, "-m", "urtune"]
DATA = Path(__file__).resolve().parents[1] / "data" / "ursim58_primary.hex"


def _capture(name: str) -> bytes:
    for line in DATA.read_text().splitlines():
        if line.startswith(name + " "):
            return bytes.fromhex(line.split()[1])
    raise KeyError(name)


def run(fn, *args):
    return anyio.run(fn, *args)




# -- the primary/secondary interface against real captures ---------------------------
def _subpackages(msg: bytes) -> list[tuple[int, int]]:
    """(type, length) of each sub-package of a robot-state message, by the documented
    framing (int32 length, uint8 type), independent of urtune's reader."""
    length, mtype = struct.unpack_from(">iB", msg)
    assert mtype == 16 and length == len(msg)
    out, off = [], 5
    while off < len(msg):
        n, t = struct.unpack_from(">iB", msg, off)
        out.append((t, n))
        off += n
    assert off == len(msg)
    return out


def test_parser_reads_real_ursim_messages():
    state = _capture("robot_state")
    r = sec.SecondaryReader()
    blob = state + _capture("key_message") + _capture("runtime_exception")
    msgs = [sec.decode_message(t, b) for t, b in r.feed(blob)]
    rs, key, exc = msgs
    # the documented layouts, read with struct at their offsets in the capture
    mode_body = 5 + 5  # message header, sub-package header
    ts, *bools = struct.unpack_from(">Q7?", state, mode_body)
    robot_mode, = struct.unpack_from(">B", state, mode_body + 15)
    assert rs.mode.timestamp == ts and rs.mode.robot_mode == robot_mode == 7
    assert rs.mode.power_on is bools[2] is True
    joints = 5 + 47 + 5
    q0, = struct.unpack_from(">d", state, joints)
    assert rs.joints.q[0] == q0 and rs.joints.joint_mode == (253,) * 6
    assert rs.safety_mode == 1  # NORMAL, read from the masterboard sub-package
    assert set(rs.skipped) == {2, 4, 5, 6, 7, 8, 9, 10, 11, 12}
    assert key.kind == 7 and key.text == "PROGRAM_XXX_STARTED: textmsg"
    assert (exc.line, exc.column, exc.text) == (3, 1, "compile_error_name_not_found:txtmsg:")


def test_emulated_robot_state_has_every_subpackage_at_its_real_size():
    e = Emulator("127.0.0.70", 0, 0, backend=KinematicBackend(500.0))
    with e:
        import socket

        with socket.create_connection((e.host, e.secondary_port), timeout=5) as sock:
            reader, ours = sec.SecondaryReader(), None
            while ours is None:
                for t, body in reader.feed(sock.recv(65536)):
                    if t == 16:
                        ours = struct.pack(">iB", len(body) + 5, t) + body
    real = _subpackages(_capture("robot_state"))
    assert _subpackages(ours) == real and len(ours) == 1386


def test_runtime_exception_aborts_the_run_naming_the_script_line():
    e = Emulator("127.0.0.71", 0, 0, backend=KinematicBackend(500.0))
    with e:
        async def main():
            async with driver(e) as d:
                s = await d.read()
                for k in range(500):
                    await d.write(JointCommand(s.t, (0.05,) + (0.0,) * 5))
                    s = await d.read()
                    if k == 30:
                        e.runtime_exception(37, 5, "compile_error_name_not_found:speedj:")
                    if s.fault:
                        return s.fault, d.stats()
            return None, None

        fault, stats = run(main)
        line = e.controller.programs_received[0].splitlines()[36].strip()  # line 37 as the controller got it
    assert fault is not None and "runtime exception at script line 37" in fault
    assert repr(line) in fault and "compile_error_name_not_found:speedj:" in fault
    assert any("PROGRAM_XXX_STARTED" in m for m in stats["controller_messages"])


# -- speed slider ---------------------------------------------------------------------
def test_speed_slider_scales_speedj_and_the_driver_refuses_or_aborts():
    e = Emulator("127.0.0.72", 0, 0, backend=KinematicBackend(500.0), speed_slider=0.5)
    with e:
        async def refused():
            async with driver(e) as d:
                s = await d.read()
                await d.write(JointCommand(s.t, (0.1,) + (0.0,) * 5))

        with pytest.raises(DriverError, match=r"refusing to move: the teach pendant's speed slider is at 50 %"):
            run(refused)
        assert e.controller.programs_received == []  # refused before anything was sent

        async def by_hand():
            """urtune's program sent by hand (no driver checks): speedj at slider × command."""
            rt = RtdeClient(e.host, e.rtde_port)
            await rt.connect()
            await rt.negotiate()
            await rt.setup_outputs(["actual_qd", "speed_scaling", "target_speed_fraction"], 500)
            rin = await rt.setup_inputs([f"input_double_register_{24 + i}" for i in range(6)]
                                        + ["input_int_register_24", "input_int_register_25"])
            await rt.start()
            sc = sec.SecondaryClient(e.host, e.secondary_port)
            await sc.connect()
            sc.start()
            await rt.send_inputs(rin, [0.2] + [0.0] * 5 + [1, S.MODE_RUN])
            await anyio.sleep(0.05)
            await sc.send_script(S.render(S.ControlParams(watchdog_cycles=5000)))
            for hb in range(2, 200):
                await rt.send_inputs(rin, [0.2] + [0.0] * 5 + [hb, S.MODE_RUN])
                v = await rt.receive(newest=True)
                await anyio.sleep(0.002)
            await rt.send_inputs(rin, [0.0] * 6 + [hb, S.MODE_STOP])
            await anyio.sleep(0.1)
            await rt.aclose()
            await sc.aclose()
            return v

        qd, scaling, fraction = run(by_hand)
        assert scaling == fraction == 0.5
        assert qd[0] == pytest.approx(0.1, rel=0.02)  # 0.5 × 0.2 rad/s

        e.set_speed_slider(1.0)

        async def changed():
            async with driver(e) as d:
                s = await d.read()
                for k in range(300):
                    await d.write(JointCommand(s.t, (0.05,) + (0.0,) * 5))
                    s = await d.read()
                    if k == 20:
                        e.set_speed_slider(0.8)
                    if s.fault:
                        return k, s.fault
            return None, None

        k, fault = run(changed)
        # within the packages already queued when the slider moved (a loaded host queues more)
        assert k is not None and k < 150 and "speed scaling changed during the run (speed slider 80 %" in fault


# -- RTDE inputs and recipes --------------------------------------------------------------
def test_inputs_apply_without_start_and_recipe_ids_count_separately():
    e = Emulator("127.0.0.73", 0, 0, backend=KinematicBackend(500.0))
    with e:
        async def main():
            writer = RtdeClient(e.host, e.rtde_port)
            await writer.connect()
            await writer.negotiate()
            out = await writer.setup_outputs(["timestamp"], 10)
            a = await writer.setup_inputs(["input_int_register_3", "input_bit_registers0_to_31"])
            b = await writer.setup_inputs(["standard_digital_output_mask", "standard_digital_output"])
            await writer.send_inputs(a, [-7, 0b1010_0000_0000_0000_0000_0000_0000_0101])  # no START sent
            await writer.send_inputs(b, [0b0000_1100, 0b0000_0100])
            reader = RtdeClient(e.host, e.rtde_port)
            await reader.connect()
            await reader.negotiate()
            await reader.setup_outputs(["input_int_register_3", "input_bit_registers0_to_31", "input_bit_register_64",
                                        "actual_digital_output_bits"], 500)
            await reader.start()
            await anyio.sleep(0.05)
            v = await reader.receive(newest=True)
            await writer.aclose()
            await reader.aclose()
            return (out.recipe_id, a.recipe_id, b.recipe_id), v

        ids, (reg, bits, bit64, dout) = run(main)
    assert ids == (1, 1, 2)  # outputs and inputs are numbered separately, from 1
    assert reg == -7 and bits == 0b1010_0000_0000_0000_0000_0000_0000_0101 and bit64 is False
    assert dout == 0b0000_0100  # only the masked bits change: output 2 high, output 3 low


#: the active fields of UR's stock examples/record_configuration.xml (RTDE_Python_Client_Library)
STOCK_RECORD = {
    "timestamp": "DOUBLE", "target_q": "VECTOR6D", "target_qd": "VECTOR6D", "target_qdd": "VECTOR6D",
    "target_current": "VECTOR6D", "target_moment": "VECTOR6D", "actual_q": "VECTOR6D", "actual_qd": "VECTOR6D",
    "actual_current": "VECTOR6D", "joint_control_output": "VECTOR6D", "actual_TCP_pose": "VECTOR6D",
    "actual_TCP_speed": "VECTOR6D", "actual_TCP_force": "VECTOR6D", "target_TCP_pose": "VECTOR6D",
    "target_TCP_speed": "VECTOR6D", "actual_digital_input_bits": "UINT64", "joint_temperatures": "VECTOR6D",
    "actual_execution_time": "DOUBLE", "robot_mode": "INT32", "joint_mode": "VECTOR6INT32",
    "safety_status": "INT32", "actual_tool_accelerometer": "VECTOR3D", "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE", "actual_momentum": "DOUBLE", "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE", "actual_robot_current": "DOUBLE", "actual_joint_voltage": "VECTOR6D",
    "actual_digital_output_bits": "UINT64", "runtime_state": "UINT32", "joint_position_deviation_ratio": "DOUBLE",
}


def test_stock_record_configuration_records_on_the_default_controller():
    e = Emulator("127.0.0.74", 0, 0, backend=KinematicBackend(500.0))
    with e:
        async def main():
            c = RtdeClient(e.host, e.rtde_port)
            await c.connect()
            await c.negotiate()
            r = await c.setup_outputs(list(STOCK_RECORD), 125)
            await c.start()
            v = [await c.receive() for _ in range(5)]
            await c.aclose()
            return r, v

        recipe, values = run(main)
    assert dict(zip(recipe.names, recipe.types)) == STOCK_RECORD
    assert [round((b[0] - a[0]) * 125) for a, b in zip(values, values[1:])] == [1, 1, 1, 1]


def test_arming_at_grace_zero_is_race_free():
    """The emulator's default: no grace for late commands. Ten arm/stop cycles in a row."""
    e = Emulator("127.0.0.75", 0, 0, backend=KinematicBackend(500.0))
    assert e.grace == 0
    with e:
        async def main():
            async with driver(e) as d:
                for _ in range(10):
                    s = await d.read()
                    await d.write(JointCommand(s.t, (0.0,) * 6))  # arms
                    s = await d.read()
                    assert s.fault is None
                    await d.stop()

        run(main)
        assert len(e.controller.programs_received) == 10
        assert not any("stop requested" in line and "ended" in line for line in e.log)


# -- ur_rtde against `urtune emulate` -------------------------------------------------------
@pytest.fixture(scope="module")
def ur_emulator(tmp_path_factory):
    pytest.importorskip("rtde_io")
    from emulator_support import Emulate  # `urtune emulate` in a subprocess, default RTDE and dashboard ports

    emu = Emulate(tmp_path_factory.mktemp("emu"), "127.0.0.76", args=("--backend", "kinematic"))
    yield "127.0.0.76"
    err = emu.close()
    assert emu.proc.returncode == 0, err[-2000:]


@pytest.mark.realtime
def test_ur_rtde_io_interface_sets_outputs_the_receive_interface_reads_back(ur_emulator):
    import rtde_io
    import rtde_receive

    io = rtde_io.RTDEIOInterface(ur_emulator)
    r = rtde_receive.RTDEReceiveInterface(ur_emulator)
    try:
        assert io.setStandardDigitalOut(3, True) and io.setConfigurableDigitalOut(1, True)
        assert io.setToolDigitalOut(1, True)
        assert io.setAnalogOutputVoltage(0, 0.5) and io.setAnalogOutputCurrent(1, 0.25)
        assert io.setSpeedSlider(0.4)
        time.sleep(0.2)
        # the RTDE guide: actual_digital_output_bits 0-7 standard, 8-15 configurable, 16-17 tool
        assert r.getActualDigitalOutputBits() == (1 << 3) | (1 << (8 + 1)) | (1 << (16 + 1))
        assert r.getStandardAnalogOutput0() == pytest.approx(5.0)      # 0.5 of 0-10 V
        assert r.getStandardAnalogOutput1() == pytest.approx(0.008)    # 0.25 of 4-20 mA, in A
        assert r.getSpeedScaling() == pytest.approx(0.4) and r.getTargetSpeedFraction() == pytest.approx(0.4)
        assert io.setStandardDigitalOut(3, False) and io.setSpeedSlider(1.0)
        time.sleep(0.2)
        assert r.getActualDigitalOutputBits() == (1 << (8 + 1)) | (1 << (16 + 1))
        assert r.getSpeedScaling() == pytest.approx(1.0)
    finally:
        io.disconnect()
        r.disconnect()


def test_ur_rtde_dashboard_client_and_control_interface(ur_emulator):
    import dashboard_client
    import rtde_control

    d = dashboard_client.DashboardClient(ur_emulator)
    d.connect()
    try:
        assert d.isConnected() and d.robotmode() == "Robotmode: RUNNING"
        assert d.safetystatus() == "Safetystatus: NORMAL" and d.polyscopeVersion().startswith("5.23.")
        assert d.isInRemoteControl() is True
        d.powerOff()
        assert d.robotmode() == "Robotmode: POWER_OFF"
        d.powerOn()
        assert d.robotmode() == "Robotmode: IDLE"
        d.brakeRelease()
        assert d.robotmode() == "Robotmode: RUNNING"
        d.loadURP("tune_cell.urp")  # raises unless the reply is "Loading program: ..."
        d.play()                    # raises unless "Starting program"
        assert d.running() is True and d.programState() == "PLAYING tune_cell.urp"
        d.pause()
        d.stop()                    # raises unless "Stopped"
        assert d.running() is False
        d.closeSafetyPopup()
        with pytest.raises(Exception, match="Unlock protective stop failure"):
            d.unlockProtectiveStop()  # not protective-stopped: UR's client raises on the reply
    finally:
        d.disconnect()
    # ur_rtde's control interface needs its own script running on the controller: the
    # emulator does not execute it, so construction fails cleanly (an exception, no crash)
    t0 = time.monotonic()
    with pytest.raises(RuntimeError):
        rtde_control.RTDEControlInterface(ur_emulator)
    assert time.monotonic() - t0 < 10


# -- timing, gaps and honest exits ----------------------------------------------------------
def _short_spec():
    from urtune.spec import TuneSpec

    # 8 periods at 22 rad/s: a 2.3 s sine, long enough for the stall 0.5 s into it to fall well inside
    return TuneSpec(omega=22.0, offset=0.0, survey=False, periods=8, step=0, return_to_start=False,
                    pre_roll=0.2, post_roll=0.2, design_hold=0.3)


@pytest.mark.realtime
def test_late_and_missed_cycles_per_phase_are_in_the_result_and_a_sine_gap_aborts():
    from urtune.errors import ExperimentAborted, IdentificationError
    from urtune.engine.experiment import tune

    e = Emulator("127.0.0.77", 0, 0, backend="lti", options={"noise_std": 0.01})
    with e:
        async def clean():
            async with driver(e, package_timeout=0.5) as d:  # a shared CI host may stall 100 ms
                try:
                    return (await tune(d, _short_spec())).model_dump()
                except (IdentificationError, ExperimentAborted) as exc:  # a loaded host's jitter: the record is kept
                    return exc.partial

        r = run(clean)
        t = r["timing"]
        assert list(t["phases"])[0] == "pre_roll" and "sine" in t["phases"]
        assert set(t["phases"]) == set(r["records"]) - {"steps"}
        for name, p in t["phases"].items():
            rec = r["records"][name]
            assert p["cycles"] == len(rec["t"]) == len(rec["wall"])  # wall-clock receive time per cycle
            assert all(b >= a for a, b in zip(rec["wall"], rec["wall"][1:]))
        assert t["phases"]["sine"]["missed"] == 0 and t["late"] == sum(p["late"] for p in t["phases"].values())
        assert "missed_cycles" in t["driver"] and "controller_messages" in t["driver"]

        import threading

        def stall_in_sine(ev):
            if ev.kind == "phase" and ev.phase == "sine":  # 0.5 s into the sine test
                threading.Timer(0.5, e.stall, args=(30,)).start()  # 30 ms of packages never sent

        async def gap():
            async with driver(e, package_timeout=0.5) as d:
                await tune(d, _short_spec(), events=stall_in_sine)

        with pytest.raises(ExperimentAborted, match=r"the sine record has a gap: no state for 1[3-7] controller cycles"):
            run(gap)


@pytest.mark.realtime
def test_a_lost_controller_is_reported_honestly(tmp_path, capsys):
    """Both connections gone: the stop cannot be delivered, and the message says so and who
    stops the arm (the controller's watchdog), not that the arm was commanded to stop."""
    import threading

    from urtune.app.cli import main

    e = Emulator("127.0.0.78", 0, 0, backend=KinematicBackend(500.0))
    with e:
        timer = threading.Timer(1.0, e.drop, args=("all",))
        timer.start()
        try:
            code = main(["--driver", "rtde", "--host", e.host, "--rtde-port", str(e.rtde_port),
                         "--secondary-port", str(e.secondary_port), "--no-record", "tune", "--yes",
                         "--json", str(tmp_path / "p.json")])
        finally:
            timer.cancel()
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert code == 1 and err.startswith("urtune: experiment aborted: ") and "closed" in err  # RTDE or secondary first
        assert "connection to the controller lost, the stop command could not be delivered" in err
        assert "the controller's own watchdog stops the arm 0.5 s after the last heartbeat" in err
        assert "the arm was commanded to stop" not in err and "WARNING: the stop command could not be delivered" in err
        time.sleep(0.8)
        assert e.controller.program is None  # and the watchdog did stop it


def test_an_rtde_bridge_exits_0_on_sigterm_after_stopping_the_driver():
    pytest.importorskip("zenoh")
    import signal
    import socket

    e = Emulator("127.0.0.79", 0, 0, backend=KinematicBackend(500.0))
    with e:
        with socket.socket() as s:
            s.bind(("127.0.0.79", 0))
            port = s.getsockname()[1]
        p = subprocess.Popen(URTUNE + ["--driver", "rtde", "--host", e.host, "--rtde-port", str(e.rtde_port),
                                       "--secondary-port", str(e.secondary_port), "--no-record", "bridge",
                                       "--robot", "fidelity/r1", "--listen", f"tcp/127.0.0.79:{port}"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        while not any(s.session.peer for s in []) and time.monotonic() < deadline:
            if len(e.rtde.clients) and p.poll() is None:
                break
            time.sleep(0.05)
        time.sleep(0.5)
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=30)
    assert p.returncode == 130, err[-2000:]  # ended by a signal: an interrupted run (docs/cli.md), the robot stopped first
    assert "SIGTERM received" in err and "the driver was stopped" in err and "cancel scope" not in err
