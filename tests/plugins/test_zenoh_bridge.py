"""The bridge's guard rails, against real bridge subprocesses over loopback zenoh:
commands without the lease, a second client, malformed payloads, limits, read-only
mode, a killed client (robot stopped within the lease timeout), a restarted bridge."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from typing import Any

import anyio
import pytest

from zenoh_support import PY, ROOT, bridge_process, endpoint, free_port, get_json, raw_session, status, wait_alive
from zenoh_support import station_state  # noqa: F401  (autouse: the stations' keys stay in the test's dir)
from urtune.errors import DriverError, ExperimentAborted
from urtune.messages import JointCommand
from urtune_wire.auth import AuthTag
from urtune_zenoh import ZenohDriver

pytestmark = pytest.mark.network

LTI = ["--driver", "lti"]


@pytest.fixture(scope="module")
def bridges() -> Any:
    """Three bridges started together: lock-step with commands, read-only, real time."""
    ports = {name: free_port() for name in ("lock", "ro", "rt", "paced")}
    with bridge_process(LTI, "t/lock", "--listen", endpoint(ports["lock"]), "--allow-commands", "--lease-timeout", "0.5"), \
         bridge_process(LTI, "t/ro", "--listen", endpoint(ports["ro"])), \
         bridge_process([*LTI, "-o", "realtime=true"], "t/rt", "--listen", endpoint(ports["rt"]), "--allow-commands", "--lease-timeout", "0.3"), \
         bridge_process([*LTI, "-o", "rate=250"], "t/paced", "--listen", endpoint(ports["paced"]), "--allow-commands", "--realtime"):
        eps = tuple(endpoint(p) for p in ports.values())
        s = raw_session(connect=eps)
        try:
            for robot in ("t/lock", "t/ro", "t/rt", "t/paced"):
                wait_alive(s, robot)
            yield {"session": s, "ep": {k: endpoint(v) for k, v in ports.items()}}
        finally:
            s.close()


def _driver(b: dict[str, Any], robot: str, **kw: Any) -> ZenohDriver:
    return ZenohDriver(robot=f"t/{robot}", connect=b["ep"][robot], timeout=3.0, **kw)


def _counters(b: dict[str, Any], robot: str) -> dict[str, int]:
    return status(b["session"], f"t/{robot}")["counters"]


def test_commands_without_lease_are_rejected_and_counted(bridges: Any) -> None:
    s = bridges["session"]
    before = status(s, "t/lock")
    seen: list[int] = []
    sub = s.declare_subscriber("urtune/t/lock/state", lambda smp: seen.append(json.loads(smp.attachment.to_bytes())["seq"]))
    cmd = JointCommand(before["t"], (0.5,) * 6).to_json()
    for i in range(5):  # well-formed authentication tags, of leases that do not exist
        s.put("urtune/t/lock/command", cmd, attachment=AuthTag(f"{i:016x}", 1, before["seq"], "0" * 64).encode())
    time.sleep(0.3)
    after = status(s, "t/lock")
    sub.undeclare()
    assert after["counters"]["rejected_no_lease"] - before["counters"]["rejected_no_lease"] == 5
    assert after["counters"]["commands_accepted"] == before["counters"]["commands_accepted"]
    assert after["seq"] == before["seq"] and seen == []  # the robot did not advance


def test_second_client_is_refused_while_the_lease_is_held(bridges: Any) -> None:
    async def run() -> None:
        refused0 = _counters(bridges, "lock")["leases_refused"]
        async with _driver(bridges, "lock", client="first") as a:
            s0 = await a.read()
            async with _driver(bridges, "lock", client="second") as b:
                seen = await b.read()  # it may watch ...
                assert seen.t == s0.t
                with pytest.raises(DriverError, match="commanded by 'first'"):
                    await b.write(JointCommand(seen.t, (0.3,) * 6))  # ... but not command
            assert _counters(bridges, "lock")["leases_refused"] == refused0 + 2
            for _ in range(10):  # the holder is unaffected
                await a.write(JointCommand(s0.t, (0.1,) * 6))
                s1 = await a.read()
            assert s1.t == pytest.approx(s0.t + 10 * a.info.period)
        async with _driver(bridges, "lock", client="third") as c:  # released on close: free again
            await c.read()

    anyio.run(run)


def test_malformed_payloads_are_counted_and_the_bridge_survives(bridges: Any) -> None:
    s = bridges["session"]
    c0 = _counters(bridges, "lock")
    bad_commands = [
        (b"not json", None),                                   # no attachment
        (b"{}", b"\xff\xfe"),                                  # attachment not JSON
        (b"{}", json.dumps({"lease": 3, "seq": 0}).encode()),  # lease not a string
        (b"{}", json.dumps({"lease": "x", "seq": -1}).encode()),
    ]
    for payload, att in bad_commands:
        s.put("urtune/t/lock/command", payload, attachment=att)
    bad_queries = [b"", b"[1,2]", b'{"op":"steal"}', b'{"op":"acquire","timeout":-1}', b"[" * 100_000]
    for q in bad_queries:
        ok, d = get_json(s, "urtune/t/lock/lease", q)
        assert not ok and d["error"] == "malformed"
    ok, d = get_json(s, "urtune/t/lock/lease", b'{"op":"renew"}')  # a renewal without authentication
    assert not ok and d["error"] == "invalid_lease"
    ok, d = get_json(s, "urtune/t/lock/truth", b'{"joint":"elbow"}')
    assert not ok and d["error"] == "malformed"
    time.sleep(0.2)

    async def run() -> None:
        async with _driver(bridges, "lock") as drv:
            s0 = await drv.read()
            # the holder's own garbage: counted, reported to it, and its read raises
            garbage = b'{"t": 0, "qd": [1, 2]}'
            drv._pub.put(garbage, attachment=drv._signer.attachment("command", garbage, drv._seq))
            with pytest.raises(DriverError, match="malformed"):
                await drv._wait_state(lambda seq: False)
        async with _driver(bridges, "lock") as drv:  # and the bridge serves on
            s1 = await drv.read()
            await drv.write(JointCommand(s1.t, (0.2,) * 6))
            s2 = await drv.read()
            assert s2.t > s1.t >= s0.t
            P, _ = await drv.true_response(1, [22.0])  # the truth query still answers
            assert abs(P[0]) > 0

    anyio.run(run)
    c1 = _counters(bridges, "lock")
    assert c1["malformed"] - c0["malformed"] == len(bad_commands) + len(bad_queries) + 1 + 1 + 1


def test_command_beyond_the_velocity_limit_is_rejected_and_stops(bridges: Any) -> None:
    async def run() -> None:
        async with _driver(bridges, "lock") as drv:
            s0 = await drv.read()
            stops = _counters(bridges, "lock")["stops"]
            vmax = drv.info.limits.velocity[0]
            await drv.write(JointCommand(s0.t, (vmax * 1.5,) + (0.0,) * 5))
            with pytest.raises(DriverError, match="limit"):
                await drv.read()
            # the bridge answers the read with the refusal and stops the arm beside it: its
            # counter may land a moment after the station's error (a loaded host)
            deadline = time.monotonic() + 3.0
            c = _counters(bridges, "lock")
            while c["stops"] == stops and time.monotonic() < deadline:
                await anyio.sleep(0.05)
                c = _counters(bridges, "lock")
            assert c["rejected_limits"] >= 1 and c["stops"] == stops + 1

    anyio.run(run)


def test_read_only_bridge_refuses_lease_and_commands(bridges: Any) -> None:
    s = bridges["session"]
    ok, d = get_json(s, "urtune/t/ro/lease", b'{"op":"acquire","client":"x"}')
    assert not ok and d["error"] == "read_only"
    st = status(s, "t/ro")
    s.put("urtune/t/ro/command", JointCommand(0.0, (0.1,) * 6).to_json(), attachment=b'{"lease":"x","seq":0}')
    time.sleep(0.2)
    assert status(s, "t/ro")["counters"]["rejected_read_only"] == st["counters"]["rejected_read_only"] + 1

    async def run() -> None:
        async with _driver(bridges, "ro") as drv:
            assert drv.info.name == "lti"  # info and state are served read-only
            st = await drv.read()
            assert st.t == 0.0 and st.qd == (0.0,) * 6
            with pytest.raises(DriverError, match="read-only"):
                await drv.write(JointCommand(st.t, (0.1,) * 6))

    anyio.run(run)


KILLED_CLIENT = """
import anyio, sys
from urtune.messages import JointCommand
from urtune_zenoh import ZenohDriver
async def main():
    async with ZenohDriver(robot="t/rt", connect=sys.argv[1], client="doomed") as d:
        while True:
            s = await d.read()
            await d.write(JointCommand(s.t, (0.5,) + (0.0,) * 5))
            if s.qd[0] > 0.45:
                print("GO", flush=True)
anyio.run(main)
"""


def test_killed_client_leads_to_robot_stopped_within_the_lease_timeout(bridges: Any) -> None:
    s = bridges["session"]
    lease_timeout = 0.3
    trace: list[tuple[float, float]] = []
    lock = threading.Lock()

    def on_state(smp: Any) -> None:
        with lock:
            trace.append((time.monotonic(), json.loads(smp.payload.to_bytes())["qd"][0]))

    sub = s.declare_subscriber("urtune/t/rt/state", on_state)
    expired0 = _counters(bridges, "rt")["leases_expired"]
    client = subprocess.Popen([PY, "-c", KILLED_CLIENT, bridges["ep"]["rt"]], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert client.stdout is not None
        assert client.stdout.readline().strip() == "GO"  # the robot moves at 0.5 rad/s under the client
        client.send_signal(signal.SIGKILL)
        client.wait()
        t_kill = time.monotonic()
        time.sleep(lease_timeout + 0.8)
    finally:
        if client.poll() is None:
            client.kill()
        sub.undeclare()
    with lock:
        after = [(t - t_kill, qd) for t, qd in trace if t >= t_kill]
    assert after and after[0][1] > 0.45, "still moving right after the kill (nobody stopped it yet)"
    braking = [t for t, qd in after if qd < 0.45]  # the stop command took effect (10 ms plant delay)
    stopped = [t for t, qd in after if abs(qd) < 0.01]
    assert stopped, f"robot never stopped; last qd {after[-1][1]}"
    # stopped by the lease watchdog: not before the lease timeout, and soon after it;
    # the plant then needs ~0.2 s to come to rest from 0.5 rad/s (tau 0.05 s)
    assert lease_timeout * 0.6 < braking[0] < lease_timeout + 0.25, braking[0]
    assert stopped[0] < lease_timeout + 0.8, stopped[0]
    st = status(s, "t/rt")
    assert st["counters"]["leases_expired"] == expired0 + 1 and st["lease"] is None
    assert "expired" in st["last_stop"]["reason"]


@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM"])
def test_bridge_restart_is_noticed_and_the_experiment_aborts_cleanly(how: str) -> None:
    """Killed: the client cannot know the robot stopped and says so. Terminated: the bridge
    stops its driver, says so on its way out, and the abort reports the arm stopped. Either
    way the client notices the loss at once (liveliness, not its 10 s read timeout), the
    abort names it, and the partial record keeps every state received before it."""
    from urtune.engine.experiment import tune
    from urtune.spec import TuneSpec

    port = free_port()
    args = ["--listen", endpoint(port), "--allow-commands"]
    driver_args = [*LTI, "-o", "rate=125"]
    kill_at = 200  # states published (after state 0) when the bridge is signalled
    s = raw_session(connect=(endpoint(port),))
    try:
        with bridge_process(driver_args, "t/restart", *args) as first:
            wait_alive(s, "t/restart")
            count = [0]
            t_kill = [0.0]
            killed = threading.Event()

            def on_state(_smp: Any) -> None:
                count[0] += 1
                if count[0] == kill_at and not killed.is_set():
                    t_kill[0] = time.monotonic()
                    first.send_signal(getattr(signal, how))
                    killed.set()

            sub = s.declare_subscriber("urtune/t/restart/state", on_state)

            async def run() -> tuple[ExperimentAborted, float, int]:
                async with ZenohDriver(robot="t/restart", connect=[endpoint(port)], timeout=10.0) as drv:
                    with pytest.raises(ExperimentAborted) as info:
                        await tune(drv, TuneSpec(periods=20))  # ~900 cycles: far from done at the kill
                    return info.value, time.monotonic(), drv.info.period

            abort, t_abort, period = anyio.run(run)
            sub.undeclare()
            assert killed.is_set()
        assert t_abort - t_kill[0] < 3.0, "the loss was noticed by a read timeout, not by the bridge leaving"
        assert "left the network (liveliness token gone)" in abort.reason and "t/restart" in abort.reason
        assert abort.stopped == (how == "SIGTERM")  # only a bridge that left in good order confirms the stop
        partial = abort.partial
        assert partial["driver"]["name"] == "lti" and partial["spec"]["periods"] == 20
        times = [t for tr in partial["records"].values() for t in tr["t"]]
        # every state the client got before the loss is kept: about kill_at of them (the
        # bridge may publish a few more before the signal takes effect), in time order
        assert kill_at - 5 <= len(times) <= kill_at + 20, len(times)
        assert times == sorted(times) and times[-1] == pytest.approx(len(times) * period, abs=3 * period)
        aborts = [e for e in partial["events"] if e["kind"] == "abort"]
        assert len(aborts) == 1 and "left the network" in aborts[0]["message"]
        with bridge_process(driver_args, "t/restart", *args):  # the restarted bridge serves a new client
            wait_alive(s, "t/restart")

            async def again() -> None:
                async with ZenohDriver(robot="t/restart", connect=[endpoint(port)]) as drv:
                    st = await drv.read()
                    assert st.t == 0.0

            anyio.run(again)
    finally:
        s.close()


def test_a_state_from_another_bridge_run_voids_the_lease() -> None:
    """The epoch check: between the lease and the next command a new bridge run for the
    same robot appears (a restarted bridge whose predecessor the client has not seen leave,
    or a second bridge started with the same ID) and publishes its state 0. The client
    must not take it for its robot's next state: its read raises "the bridge restarted
    (our lease is void)" naming both runs, it cannot confirm a stop, and the first
    bridge stops the robot itself (seeing the second, or when the lease lapses)."""
    port = free_port()
    ep = endpoint(port)
    router = raw_session(mode="router", listen=(ep,))
    bridge_args = ["--connect", ep, "--allow-commands", "--lease-timeout", "0.5"]
    try:
        with bridge_process(LTI, "t/epoch", *bridge_args):
            wait_alive(router, "t/epoch")
            epoch0 = status(router, "t/epoch")["epoch"]

            async def run() -> str:
                drv = ZenohDriver(robot="t/epoch", connect=[ep], timeout=3.0)
                with pytest.raises(DriverError, match="without confirming"):  # the stop on the way out
                    async with drv:
                        st = await drv.read()  # the lease is granted by the first run
                        assert drv._epoch == epoch0
                        await drv.write(JointCommand(st.t, (0.1,) * 6))
                        st = await drv.read()
                        assert st.t == pytest.approx(drv.info.period)  # one lock-step cycle served
                        await drv.write(JointCommand(st.t, (0.1,) * 6))
                        with bridge_process(LTI, "t/epoch", *bridge_args):  # a new run, same robot
                            import zenoh

                            epochs: set[str] = set()
                            for _ in range(200):  # until it answers (its state 0 is out by then)
                                epochs = {json.loads(r.ok.payload.to_bytes())["epoch"]
                                          for r in router.get("urtune/t/epoch/status", timeout=0.5, target=zenoh.QueryTarget.ALL,
                                                             consolidation=zenoh.ConsolidationMode.NONE) if r.ok is not None}
                                if len(epochs) == 2:
                                    break
                                await anyio.sleep(0.05)
                            (epoch1,) = epochs - {epoch0}
                            await anyio.sleep(0.3)
                            with pytest.raises(DriverError, match=r"restarted \(our lease is void\)") as info:
                                await drv.read()
                            assert epoch0 in str(info.value) and epoch1 in str(info.value)
                            with pytest.raises(DriverError, match="lease is void"):  # and it stays failed
                                await drv.write(JointCommand(st.t, (0.0,) * 6))
                return epoch1

            anyio.run(run)
            time.sleep(0.8)  # > the 0.5 s lease timeout
            st = status(router, "t/epoch")
            assert st["epoch"] == epoch0 and st["lease"] is None
            # the first bridge stopped the robot itself: at once, on seeing a second bridge announce its
            # ID (both are leaves of the router, issue 19), or at the latest when the lease lapsed
            reason = st["last_stop"]["reason"]
            assert "another bridge" in reason or (st["counters"]["leases_expired"] == 1 and "expired" in reason), reason
    finally:
        router.close()


def test_virtual_driver_served_in_real_time_is_paced_and_commandable(bridges: Any) -> None:
    async def run() -> None:
        async with _driver(bridges, "paced") as drv:
            assert not drv.info.has("virtual_time") and drv.info.has("truth")  # no longer virtual time
            assert not drv.lockstep
            st = await drv.read()
            t0, wall0 = st.t, time.monotonic()
            for _ in range(100):
                await drv.write(JointCommand(st.t, (0.0, 0.2, 0.0, 0.0, 0.0, 0.0)))
                st = await drv.read()
            wall = time.monotonic() - wall0
            # 100 reads at 250 Hz: at least 0.4 s of driver time, and the wall clock kept pace
            assert st.t - t0 >= 100 * drv.info.period - 1e-9
            assert wall == pytest.approx(st.t - t0, rel=0.25)
            assert st.qd[1] == pytest.approx(0.4, rel=0.02)  # the lti gain 2 at steady state, 0.2 rad/s in
    anyio.run(run)
    st = status(bridges["session"], "t/paced")
    assert st["mode"] == "realtime" and st["counters"]["commands_accepted"] >= 90


def test_stale_commands_and_requested_lease_timeout(bridges: Any) -> None:
    s = bridges["session"]

    async def run() -> None:
        async with _driver(bridges, "lock", lease_timeout=0.2) as drv:
            st = await drv.read()
            lease = status(s, "t/lock")["lease"]
            assert lease is not None and lease["expires_in"] <= 0.2  # asked for 0.2 s, under the bridge's 0.5 s
            for _ in range(3):
                await drv.write(JointCommand(st.t, (0.1,) * 6))
                st = await drv.read()
            before = _counters(bridges, "lock")
            # a command answering an old state (seq 0) is stale in lock-step: rejected, counted
            old = JointCommand(0.0, (0.1,) * 6).to_json()
            drv._pub.put(old, attachment=drv._signer.attachment("command", old, 0))
            with pytest.raises(DriverError, match="stale"):
                await drv._wait_state(lambda seq: False)
            after = _counters(bridges, "lock")
            assert after["rejected_stale"] == before["rejected_stale"] + 1
            assert after["commands_accepted"] == before["commands_accepted"]

    anyio.run(run)


def test_global_robot_and_connect_flags_serve_the_bridge() -> None:
    """`urtune --driver lti --robot ID --connect ROUTER bridge`: the global flags go to the
    bridge (the lti driver has no such options), which connects out instead of listening."""
    import os

    port = free_port()
    router = raw_session(mode="router", listen=(endpoint(port),))
    proc = subprocess.Popen([PY, "-m", "urtune", "--driver", "lti", "--robot", "g/r1", "--connect", endpoint(port), "bridge"],
                            cwd=ROOT, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        wait_alive(router, "g/r1")
        ok, st = get_json(router, "urtune/g/r1/status")
        assert ok and st["allow_commands"] is False and st["mode"] == "lockstep"
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
        router.close()
    assert proc.returncode == 130  # ended by SIGTERM: an interrupted run (docs/cli.md)
    assert "serving 'lti' as 'g/r1'" in err and "the driver was stopped" in err


def test_a_driver_can_be_entered_again(bridges: Any) -> None:
    async def run() -> None:
        drv = _driver(bridges, "lock")
        for _ in range(2):
            async with drv:
                st = await drv.read()
                await drv.write(JointCommand(st.t, (0.1,) * 6))
                assert (await drv.read()).t > st.t
        assert status(bridges["session"], "t/lock")["lease"] is None  # released both times

    anyio.run(run)
