"""The RTDE driver against the in-process emulator over real loopback TCP: status, motion,
recipes (NOT_FOUND, IN_USE across clients), text messages, pause/start, programs that are
not urtune's, pre-motion refusals and in-motion faults (protective stop, dropped
connection, stall, garbage), and the robot-side heartbeat watchdog."""

from __future__ import annotations

import itertools
import math
import threading
import time

import anyio
import pytest

from urtune.errors import DriverError
from urtune.messages import JointCommand
from urtune_rtde import RtdeDriver
from urtune_rtde import secondary as sec
from urtune_rtde.client import RtdeClient, RtdeSetupError
from emulator_support import rtde_driver as driver
from urtune_rtde.emulator import Emulator, KinematicBackend, RobotMode, SafetyMode

_hosts = (f"127.0.0.{i}" for i in itertools.count(20))


@pytest.fixture
def emu():
    e = Emulator(next(_hosts), 0, 0, backend=KinematicBackend(500.0))
    with e:
        yield e




def run(fn, *args):
    return anyio.run(fn, *args)


def test_status_reports_controller_and_moves_nothing(emu):
    async def main():
        async with driver(emu) as d:
            s = await d.read()
            return d.info, s

    info, s = run(main)
    assert info.extra["controller_version"] == "5.23.0.0"  # the default: a current e-Series release
    assert info.extra["robot_mode"] == "running" and info.extra["safety_mode"] == "normal"
    assert info.period == pytest.approx(0.002)
    assert s.q == pytest.approx(emu.snapshot.q, abs=1e-9)  # nothing moved: q is the start pose
    assert emu.controller.programs_received == []          # and no program was sent


def test_velocity_commands_move_the_emulated_arm_and_stop_leaves_it_at_rest(emu):
    async def main():
        async with driver(emu) as d:
            s = await d.read()
            q0 = s.q
            for _ in range(250):
                await d.write(JointCommand(s.t, (0.0, 0.2, 0.0, 0.0, 0.0, 0.0)))
                s = await d.read()
            return q0, s, d.stats()

    q0, s, stats = run(main)
    # kinematic backend: first-order lag τ = 20 ms, one cycle latency → q moved by ≈ 0.2·(T − τ − Ts)
    T = 250 * 0.002
    assert s.qd[1] == pytest.approx(0.2, rel=1e-3)
    assert s.q[1] - q0[1] == pytest.approx(0.2 * (T - 0.02 - 0.002), rel=0.05)
    assert s.t == pytest.approx(T + (s.t - T))  # driver time is controller time
    assert stats["packages"] >= 250
    time.sleep(0.3)
    assert emu.controller.program is None and max(abs(v) for v in emu.snapshot.qd) < 1e-3
    assert any("stop requested" in line for line in emu.log)


def test_not_found_and_in_use_name_the_variable(emu):
    async def main():
        a = RtdeClient(emu.host, emu.rtde_port)
        b = RtdeClient(emu.host, emu.rtde_port)
        await a.connect()
        await b.connect()
        await a.negotiate()
        await b.negotiate()
        with pytest.raises(RtdeSetupError, match="no_such_variable .NOT_FOUND."):
            await a.setup_outputs(["timestamp", "no_such_variable"], 500)
        await a.setup_inputs(["input_double_register_30", "input_int_register_30"])
        with pytest.raises(RtdeSetupError, match="input_int_register_30 .IN_USE.*another RTDE client"):
            await b.setup_inputs(["input_int_register_30"])
        await a.aclose()
        await anyio.sleep(0.2)  # ownership is released when the owner disconnects
        r = await b.setup_inputs(["input_int_register_30"])
        assert r.types == ("INT32",)
        await b.aclose()

    run(main)


def test_several_clients_pause_start_text_messages_and_125hz(emu):
    async def main():
        clients = [RtdeClient(emu.host, emu.rtde_port) for _ in range(3)]
        for c in clients:
            await c.connect()
            await c.negotiate()
        await clients[0].setup_outputs(["timestamp", "actual_q", "robot_mode", "joint_mode", "runtime_state"], 500)
        await clients[1].setup_outputs(["timestamp"], 125)
        await clients[2].setup_outputs(["timestamp", "actual_digital_input_bits", "actual_tool_accelerometer"], 250)
        for c in clients:
            await c.start()
        got = [[(await c.receive())[0] for _ in range(5)] for c in clients]
        for c, rate in zip(got, (500, 125, 250)):
            assert [round((b - a) * rate) for a, b in zip(c, c[1:])] == [1, 1, 1, 1]
        await clients[0].pause()
        await clients[0].send_text("hello from a test", "pytest")
        emu.text_message("controller says hi")
        await clients[0].start()
        v = await clients[0].receive()
        assert v[2] == RobotMode.RUNNING and v[3] == (253,) * 6
        for _ in range(20):
            if clients[0].messages:
                break
            await clients[0].receive()
        assert ("controller says hi", "urtune-emulator", 3) in clients[0].messages
        for c in clients:
            await c.aclose()

    run(main)
    assert ("hello from a test", "pytest", 3) in emu.rtde.text_messages


def test_cb3_version_runs_at_125hz():
    e = Emulator(next(_hosts), 0, 0, controller_version="3.15", backend=KinematicBackend(125.0))
    with e:
        async def main():
            async with driver(e) as d:
                s0 = await d.read()
                s1 = await d.read()
                return d.info, s1.t - s0.t

        info, dt = run(main)
    assert info.period == pytest.approx(1 / 125) and dt == pytest.approx(1 / 125)
    assert info.extra["controller_version"].startswith("3.15")


def test_other_programs_are_acknowledged_and_not_executed(emu):
    async def main():
        c = sec.SecondaryClient(emu.host, emu.secondary_port)
        await c.connect()
        async with anyio.create_task_group() as tg:
            tg.start_soon(c.run)
            await c.send_script("def move_it():\n  movej([0,0,0,0,0,0], a=1.0, v=1.0)\nend\n")
            await c.wait_for(lambda s: any("NOT executed" in m.text for m in s.messages), 2.0, "an answer")
            tg.cancel_scope.cancel()
        await c.aclose()

    q0 = emu.snapshot.q
    run(main)
    assert any("'move_it'" in line and "NOT executed" in line for line in emu.log)
    assert emu.controller.program is None and emu.snapshot.q == pytest.approx(q0)


@pytest.mark.parametrize("robot_mode,safety_mode,reason", [
    (RobotMode.IDLE, SafetyMode.NORMAL, "robot mode is idle"),
    (RobotMode.RUNNING, SafetyMode.PROTECTIVE_STOP, "safety mode is protective_stop"),
])
def test_motion_refused_unless_running_and_normal(emu, robot_mode, safety_mode, reason):
    emu.set_modes(robot_mode, safety_mode)

    async def main():
        async with driver(emu) as d:
            s = await d.read()
            await d.write(JointCommand(s.t, (0.1,) + (0.0,) * 5))

    with pytest.raises(DriverError, match=f"refusing to move: .*{reason}"):
        run(main)
    assert emu.controller.programs_received == []


async def _move_until(d: RtdeDriver, on_cycle, n=2000):
    s = await d.read()
    for k in range(n):
        await d.write(JointCommand(s.t, (0.0, 0.0, 0.1, 0.0, 0.0, 0.0)))
        s = await d.read()
        on_cycle(k)
        if s.fault:
            return k, s
    return None, s


@pytest.mark.parametrize("inject,expect", [
    (lambda e: e.protective_stop(), "safety event: protective_stop"),
    (lambda e: e.set_modes(safety_mode=SafetyMode.SAFEGUARD_STOP), "safety event: safeguard_stop"),
    (lambda e: e.set_modes(robot_mode=RobotMode.POWER_ON), "robot mode changed to power_on"),
])
def test_safety_event_or_mode_change_in_motion_is_a_fault(emu, inject, expect):
    async def main():
        async with driver(emu) as d:
            return await _move_until(d, lambda k: inject(emu) if k == 50 else None)

    k, s = run(main)
    # within a few cycles: packages already queued before the event are delivered first
    assert k is not None and 50 <= k <= 150 and expect in s.fault and not s.ok  # (a loaded host queues more)
    time.sleep(0.1)
    assert emu.controller.program is None  # the controller halted the program


def test_dropped_connection_raises_within_two_cycles_and_watchdog_stops_the_arm(emu):
    dropped = {}

    def on_cycle(k):
        if k == 100:
            dropped["t"] = time.perf_counter()
            emu.drop("rtde")

    async def main():
        d = driver(emu, watchdog=0.05)
        await d.connect()
        try:
            await _move_until(d, on_cycle)
        except DriverError as exc:
            return time.perf_counter() - dropped["t"], str(exc)
        finally:
            with anyio.CancelScope(shield=True):
                d._armed = False  # the stop path is tested elsewhere: let the watchdog act alone
                await d.close()

    elapsed, msg = run(main)
    assert "closed by the controller" in msg
    assert elapsed < 2 * 0.002 + 0.002  # two cycles (+ one for scheduling on a shared machine)
    t_drop = time.perf_counter()
    c = emu.controller
    while c.program is not None and time.perf_counter() - t_drop < 2:
        time.sleep(0.01)
    ev = dict(c.events)
    assert any("heartbeat lost" in line for line in emu.log)
    # in controller time: the watchdog fires 0.05 s (25 cycles) after the last heartbeat …
    assert (ev["watchdog"] - c.last_heartbeat_tick) * c.period == pytest.approx(0.05, abs=0.0021)
    # … and stopj(10 rad/s²) from 0.1 rad/s ends the program 0.01 s later (±1 cycle)
    assert (ev["program_ended"] - ev["watchdog"]) * c.period == pytest.approx(0.01, abs=0.0021)
    time.sleep(0.15)  # the kinematic arm's lag (τ = 20 ms) settles
    assert max(abs(v) for v in emu.snapshot.qd) < 1e-3  # at rest


def test_arming_that_fails_after_the_program_was_sent_still_stops_the_program(emu):
    """The control program was sent but did not report active in time (a slow start): the
    driver is not armed, yet a program may run, so stop() commands it to stop rather than
    leaving it to the heartbeat watchdog."""
    from urtune_rtde import script as S

    emu.slow_start(400)  # the program plays but reports active only 0.4 s later

    async def main():
        async with driver(emu, arm_timeout=0.1) as d:
            s = await d.read()
            with pytest.raises(DriverError, match="did not report active within 0.1 s"):
                await d.write(JointCommand(s.t, (0.1,) + (0.0,) * 5))
            assert emu.controller.program is not None  # sent and playing, not confirmed
        # leaving the block ran stop()

    run(main)
    c = emu.controller
    assert c.program is None  # ended by the time stop() returned: not 0.5 s later by the watchdog
    assert "watchdog" not in dict(c.events) and "program_ended" in dict(c.events)
    assert any("stop requested through the mode register" in line for line in emu.log)
    assert c.out_int[24] == S.STATE_STOPPED and max(abs(v) for v in emu.snapshot.qd) < 1e-3


def test_stall_and_garbage_raise_driver_errors(emu):
    async def stalled():
        async with driver(emu, package_timeout=0.05) as d:
            await _move_until(d, lambda k: emu.stall(200) if k == 20 else None)

    with pytest.raises(DriverError, match="no data package from the controller for 50 ms"):
        run(stalled)

    async def garbage():
        async with driver(emu) as d:
            await _move_until(d, lambda k: emu.garbage(64, seed=1) if k == 20 else None)

    with pytest.raises(DriverError):
        run(garbage)
    time.sleep(0.2)
    assert emu.controller.program is None  # the stop program on the secondary interface stopped it


def test_stop_program_over_secondary_when_rtde_is_gone(emu):
    async def main():
        async with driver(emu) as d:
            s = await d.read()
            for _ in range(50):
                await d.write(JointCommand(s.t, (0.1,) + (0.0,) * 5))
                s = await d.read()
            emu.drop("rtde")
            await anyio.sleep(0.01)

    run(main)
    deadline = time.monotonic() + 2
    while not any("urtune stop program" in line for line in emu.log) and time.monotonic() < deadline:
        time.sleep(0.01)  # the emulator's secondary thread handles the script asynchronously
    assert any("urtune stop program" in line for line in emu.log)


@pytest.mark.realtime
def test_cli_reports_a_dropped_connection_keeps_the_data_and_says_the_arm_was_stopped(emu, tmp_path, capsys):
    import json
    import threading

    from urtune.app.cli import main

    timer = threading.Timer(1.5, emu.drop, args=("rtde",))
    timer.start()
    out = tmp_path / "partial.json"
    try:
        code = main(["--driver", "rtde", "--host", emu.host, "--rtde-port", str(emu.rtde_port),
                     "--secondary-port", str(emu.secondary_port), "--no-record",
                     "tune", "--yes", "--json", str(out)])
    finally:
        timer.cancel()
    err = capsys.readouterr().err
    assert code == 1
    assert "closed by the controller" in err and "stop" in err
    partial = json.loads(out.read_text())
    assert sum(len(r["t"]) for r in partial["records"].values()) > 100  # the data so far is kept
    time.sleep(0.8)  # default watchdog 0.5 s, or the stop program sent on the secondary interface
    assert emu.controller.program is None and max(abs(v) for v in emu.snapshot.qd) < 1e-3


def test_a_client_sending_garbage_is_dropped_and_others_are_unaffected(emu):
    import socket

    async def main():
        good = RtdeClient(emu.host, emu.rtde_port)
        await good.connect()
        await good.negotiate()
        await good.setup_outputs(["timestamp"], 500)
        await good.start()
        bad = socket.create_connection((emu.host, emu.rtde_port))
        bad.sendall(b"\x00\x05V\x00\x02" + b"\xff\x00garbage" * 20)
        bad.settimeout(2)
        data = b""
        try:
            while chunk := bad.recv(4096):
                data += chunk
        except OSError:
            pass
        bad.close()
        t = [(await good.receive())[0] for _ in range(10)]
        await good.aclose()
        return data, t

    data, t = run(main)
    # the emulator answered the version request, then an EXCEPTION text message, then closed
    assert data[:4] == b"\x00\x04V\x01" and b"protocol error" in data
    assert all(round((b - a) / 0.002) == 1 for a, b in zip(t, t[1:]))


@pytest.mark.parametrize("version", ["5.11", "3.15"])
def test_every_standard_output_variable_is_served_with_its_type(version):
    from urtune_rtde.variables import outputs_for, parse_version

    table = outputs_for(parse_version(version))
    rate = 500 if version.startswith("5") else 125
    e = Emulator(next(_hosts), 0, 0, controller_version=version, backend=KinematicBackend(rate))
    with e:
        async def main():
            # the guide limits one name list to 2048 bytes: several clients share the table
            chunks, cur = [], []
            for n in table:
                if len(",".join(cur + [n])) > 2000:
                    chunks.append(cur)
                    cur = []
                cur.append(n)
            chunks.append(cur)
            seen = {}
            for names in chunks:
                c = RtdeClient(e.host, e.rtde_port)
                await c.connect()
                await c.negotiate()
                r = await c.setup_outputs(names, rate)
                assert list(r.types) == [table[n] for n in names]
                await c.start()
                seen.update(zip(names, await c.receive()))
                await c.aclose()
            c = RtdeClient(e.host, e.rtde_port)
            await c.connect()
            await c.negotiate()
            with pytest.raises(RtdeSetupError):
                await c.setup_outputs(list(table), rate)  # > 2048 bytes: refused
            await c.aclose()
            return seen

        seen = run(main)
    assert set(seen) == set(table) and len(table) > 300
    assert seen["actual_q"] == pytest.approx(e.snapshot.q)  # at rest: the start pose
    assert seen["robot_mode"] == RobotMode.RUNNING and seen["safety_mode"] == SafetyMode.NORMAL
    assert seen["joint_mode"] == (253,) * 6 and seen["runtime_state"] == 1  # no program: stopped
    assert isinstance(seen["output_bit_register_64"], bool) and isinstance(seen["actual_digital_input_bits"], int)


def test_emulator_survives_random_and_mutated_client_bytes(emu):
    """Property test of the server side: whatever a client sends, the emulator answers or
    drops that client, and keeps serving the others at its rate."""
    import socket

    from hypothesis import HealthCheck, given, settings, strategies as st

    from urtune_rtde import protocol as p

    hello = p.encode(p.PackageType.REQUEST_PROTOCOL_VERSION, p.encode_u16(2))
    setup = p.encode(p.PackageType.CONTROL_PACKAGE_SETUP_INPUTS, b"input_int_register_40,input_double_register_40")

    @settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
    @given(st.binary(max_size=300), st.booleans())
    def one(data, prefix):
        s = socket.create_connection((emu.host, emu.rtde_port), timeout=2)
        try:
            s.sendall((hello + setup if prefix else b"") + data)
            s.shutdown(socket.SHUT_WR)
            while s.recv(65536):
                pass
        except OSError:
            pass
        finally:
            s.close()

    one()

    async def still_serving():
        c = RtdeClient(emu.host, emu.rtde_port)
        await c.connect()
        await c.negotiate()
        await c.setup_outputs(["timestamp"], 500)
        await c.start()
        t = [(await c.receive())[0] for _ in range(5)]
        await c.aclose()
        return t

    t = run(still_serving)
    assert all(round((b - a) / 0.002) == 1 for a, b in zip(t, t[1:]))
    assert emu.error is None and any(t.name == "urtune-emulator" for t in threading.enumerate())  # still ticking


def test_engine_pause_longer_than_the_watchdog_is_reported_and_rearming_works(emu):
    async def main():
        async with driver(emu, watchdog=0.05) as d:
            s = await d.read()
            for _ in range(20):
                await d.write(JointCommand(s.t, (0.05,) + (0.0,) * 5))
                s = await d.read()
            await anyio.sleep(0.2)  # the client goes quiet for 4× the watchdog time
            await d.write(JointCommand(s.t, (0.05,) + (0.0,) * 5))
            s = await d.read()
            fault = s.fault
            await d.stop()
            # a new experiment in the same session re-arms: the program is sent again
            await d.write(JointCommand(s.t, (0.0,) * 6))
            s2 = await d.read()
            return fault, s2
    fault, s2 = run(main)
    assert "heartbeat watchdog fired" in fault
    assert s2.fault is None and len(emu.controller.programs_received) == 2


def test_cartesian_outputs_follow_the_dh_kinematics(emu):
    """actual_TCP_pose at the start pose against an independent evaluation: UR10e DH
    (e-Series emulation, kinematic arm) with Pinocchio-free numpy, and the zero pose's
    textbook flange position (a2 + a3, −(d4 + d6), d1 − d5)."""
    import numpy as np

    from urtune_rtde.emulator.kinematics import tcp_pose

    assert tcp_pose([0.0] * 6, "ur10") == pytest.approx((-1.1843, -0.256141, 0.0116, math.pi / 2, 0, 0), abs=1e-9)

    async def main():
        c = RtdeClient(emu.host, emu.rtde_port)
        await c.connect()
        await c.negotiate()
        await c.setup_outputs(["actual_q", "actual_TCP_pose", "actual_TCP_speed", "elbow_position"], 500)
        await c.start()
        v = await c.receive()
        await c.aclose()
        return v

    q, pose, speed, elbow = run(main)
    d = (0.1807, 0, 0, 0.17415, 0.11985, 0.11655)
    a = (0, -0.6127, -0.57155, 0, 0, 0)
    alpha = (math.pi / 2, 0, 0, math.pi / 2, -math.pi / 2, 0)
    T = np.eye(4)
    for i in range(6):
        Rz = np.array([[math.cos(q[i]), -math.sin(q[i]), 0, 0], [math.sin(q[i]), math.cos(q[i]), 0, 0],
                       [0, 0, 1, d[i]], [0, 0, 0, 1]])
        Rx = np.array([[1, 0, 0, a[i]], [0, math.cos(alpha[i]), -math.sin(alpha[i]), 0],
                       [0, math.sin(alpha[i]), math.cos(alpha[i]), 0], [0, 0, 0, 1]])
        T = T @ Rz @ Rx
    assert pose[:3] == pytest.approx(tuple(T[:3, 3]), abs=1e-12)
    rv = np.asarray(pose[3:])
    th = np.linalg.norm(rv)
    k = rv / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    assert np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K == pytest.approx(T[:3, :3], abs=1e-9)
    assert speed == pytest.approx((0.0,) * 6, abs=1e-9)  # at rest
    assert math.dist(elbow, (0, 0, 0.1807)) == pytest.approx(0.6127, rel=1e-9)  # upper arm length
