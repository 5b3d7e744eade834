"""Edge execution over loopback zenoh: the bridge runs the experiment next to the robot.

- a real-time bridge (lti paced to the wall clock at 500 Hz) tunes at the edge and gives
  the local run's identification and PID; a lock-step bridge asked to tune at the edge
  gives the local TuneResult byte for byte; the session log recorded on the bridge host
  is fetched and is a valid MCAP;
- a station killed mid-tune: the edge aborts and stops the arm within the lease timeout;
- Ctrl-C at the station stops the run at the edge;
- an edge killed mid-tune is reported at the station at once;
- an outcome stays at the edge until collected, across a bridge restart.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path
from typing import Any

import anyio
import pytest

from zenoh_support import EDGE_LEASE, bridge_process, endpoint, free_port, raw_session, start_station, status, wait_alive
from zenoh_support import station_state  # noqa: F401  (autouse: the stations' keys stay in the test's dir)
from short_tune import short_args, short_spec
from urtune.app.cli import main
from urtune_zenoh import ZenohDriver

pytestmark = [pytest.mark.network, pytest.mark.realtime]

LTI = ["--driver", "lti"]
LEASE = EDGE_LEASE
QUICK = ("--periods", "6", "--step", "0")
#: the station's long tune to interrupt: the short spec's (no survey: the sine within 0.2 s of
#: the start) with a 5 s sine to act in
LONG_SINE = ("--periods", "40")


class _Watch:
    """Everything the edge says in public: states (wall time, t, qd of joint 2) and progress."""

    def __init__(self, session: Any, robot: str) -> None:
        self.states: list[tuple[float, float, float]] = []
        self.phases: list[str] = []
        self.lock = threading.Lock()
        self.subs = [session.declare_subscriber(f"urtune/{robot}/state", self._state),
                     session.declare_subscriber(f"urtune/{robot}/progress", self._progress)]

    def _state(self, smp: Any) -> None:
        d = json.loads(smp.payload.to_bytes())
        with self.lock:
            self.states.append((time.monotonic(), d["t"], d["qd"][1]))

    def _progress(self, smp: Any) -> None:
        d = json.loads(smp.payload.to_bytes())
        if d.get("event", {}).get("kind") == "phase":
            with self.lock:
                self.phases.append(d["event"]["phase"])

    def wait_phase(self, phase: str, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if phase in self.phases:
                    return
            time.sleep(0.02)
        raise TimeoutError(f"no phase {phase!r}; saw {self.phases}")

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def _jobs(ep: str, robot: str = "e/rt") -> list[dict[str, Any]]:
    async def run() -> list[dict[str, Any]]:
        async with ZenohDriver(robot=robot, connect=ep) as d:
            await d._acquire(observe_if_refused=False)
            return (await d.edge_client().jobs())[0]
    return anyio.run(run)


def _outcome(ep: str, job: str, robot: str = "e/rt") -> dict[str, Any]:
    async def run() -> dict[str, Any]:
        async with ZenohDriver(robot=robot, connect=ep) as d:
            await d._acquire(observe_if_refused=False)
            return await d.edge_client().outcome(job)
    return anyio.run(run)


def test_realtime_robot_is_tuned_at_the_edge_like_a_local_run(edge: Any, tmp_path: Path) -> None:
    out = tmp_path / "edge.json"
    before = status(edge["session"], "e/rt")["counters"]
    t0 = time.monotonic()
    short = short_args(tmp_path)  # the tune is the vehicle here: no survey, six periods (the lock-step test below has the survey)
    rc = main(["--driver", "zenoh", "--robot", "e/rt", "--connect", edge["ep"], "tune", *short, "--json", str(out)])
    wall = time.monotonic() - t0
    remote = json.loads(out.read_text())
    rc_local = main([*LTI, "tune", *short, "--json", str(tmp_path / "local.json")])
    local = json.loads((tmp_path / "local.json").read_text())
    assert rc_local in (0, 3) and rc == rc_local  # the exit status follows the result as a local run's does
    # the same experiment on the same plant: identification and design agree to rounding
    # (the edge's plant had run at rest before the tune: its state differs from exact 0 by ~1e-16)
    for k in ("kp", "ti", "td"):
        assert remote["pid"][k] == pytest.approx(local["pid"][k], rel=1e-9), k
    assert remote["identification"]["P"] == pytest.approx(local["identification"]["P"], rel=1e-9)
    assert remote["driver"]["name"] == "lti" and "virtual_time" not in remote["driver"]["capabilities"]  # ran in real time
    assert len(remote["records"]["sine"]["t"]) == len(local["records"]["sine"]["t"])
    duration = remote["records"]["sine"]["t"][-1]
    assert wall > duration  # paced to the wall clock at the edge: not faster than the robot
    after = status(edge["session"], "e/rt")["counters"]
    assert after["jobs_done"] == before["jobs_done"] + 1 and after["commands_accepted"] == before["commands_accepted"]
    # the outcome was collected; the session log stays on the bridge host and can be fetched
    job = [j for j in _jobs(edge["ep"]) if j["state"] == "done"][-1]
    assert job["collected"] and job["log"]
    log = tmp_path / "edge.mcap"
    assert main(["--driver", "zenoh", "--robot", "e/rt", "--connect", edge["ep"], "jobs", "--log", job["job"], "--out", str(log)]) == 0
    assert log.read_bytes() == (edge["jobs"] / job["job"] / "session.mcap").read_bytes()
    assert log.read_bytes()[:8] == b"\x89MCAP0\r\n"
    from mcap.reader import make_reader

    with open(log, "rb") as fh:
        topics = {ch.topic for _, ch, _ in make_reader(fh).iter_messages()}
    assert {"/state", "/command"} <= topics or any("state" in t for t in topics), topics


def test_lockstep_bridge_tuned_at_the_edge_is_byte_identical(tmp_path: Path) -> None:
    port = free_port()
    with bridge_process(LTI, "e/ls", "--listen", endpoint(port), "--allow-commands", "--jobs-dir", str(tmp_path / "jobs")):
        s = raw_session(connect=(endpoint(port),))
        try:
            wait_alive(s, "e/ls")
        finally:
            s.close()
        rc = main(["--driver", "zenoh", "--robot", "e/ls", "--connect", endpoint(port), "-o", "edge=always",
                   "tune", *QUICK, "--json", str(tmp_path / "edge.json")])
    assert rc == main([*LTI, "tune", *QUICK, "--json", str(tmp_path / "local.json")])
    assert (tmp_path / "edge.json").read_bytes() == (tmp_path / "local.json").read_bytes()


def test_a_vanished_station_makes_the_edge_stop_the_arm_within_the_lease_timeout(edge: Any, tmp_path: Path) -> None:
    watch = _Watch(edge["session"], "e/rt")
    station = start_station(edge["ep"], *short_args(tmp_path), *LONG_SINE)
    try:
        watch.wait_phase("sine")
        time.sleep(0.5)  # well into the sine
        station.send_signal(signal.SIGKILL)
        station.wait()
        wall_kill = time.time()
        time.sleep(LEASE + 0.7)
    finally:
        if station.poll() is None:
            station.kill()
        watch.close()
    st = status(edge["session"], "e/rt")
    assert st["edge"]["running"] is None and st["lease"] is None
    assert "went silent" in st["last_stop"]["reason"], st["last_stop"]
    # the stop came when the lease lapsed (the last renewal was up to a quarter timeout
    # before the kill), within the lease timeout of the kill
    stopped_after = st["last_stop"]["at"] - wall_kill
    assert LEASE * 0.5 < stopped_after < LEASE + 0.15, stopped_after  # + scheduling slack on a shared host
    with watch.lock:
        tail = [qd for w, t, qd in watch.states if t > st["last_stop"]["t"] + 0.4]
    assert tail and max(abs(q) for q in tail) < 1e-3  # at rest: the arm was commanded to stop
    job = [j for j in _jobs(edge["ep"]) if j["state"] == "failed" and not j["collected"]][-1]
    outcome = _outcome(edge["ep"], job["job"])  # kept at the edge until collected
    assert outcome["error"]["type"] == "ExperimentAborted" and outcome["error"]["stopped"] is True
    assert "went silent" in outcome["error"]["message"]


def test_ctrl_c_at_the_station_stops_the_run_at_the_edge(edge: Any, tmp_path: Path) -> None:
    watch = _Watch(edge["session"], "e/rt")
    partial_json = tmp_path / "partial.json"
    station = start_station(edge["ep"], *short_args(tmp_path), *LONG_SINE, "--json", str(partial_json))
    try:
        watch.wait_phase("sine")
        time.sleep(0.3)
        t_int, wall_int = time.monotonic(), time.time()
        station.send_signal(signal.SIGINT)
        _, err = station.communicate(timeout=20)
        t_done = time.monotonic()
        time.sleep(0.5)  # the arm comes to rest (lti: 50 ms time constant)
    finally:
        if station.poll() is None:
            station.kill()
        watch.close()
    assert station.returncode == 130 and "interrupted" in err, err  # an interrupt exits 130
    st = status(edge["session"], "e/rt")
    assert st["edge"]["running"] is None and st["lease"] is None
    assert t_done - t_int < 5.0
    with watch.lock:
        tail = [qd for w, t, qd in watch.states if w > t_done]
    job = [j for j in _jobs(edge["ep"]) if j["state"] == "failed"][-1]
    outcome = _outcome(edge["ep"], job["job"])
    assert "cancelled" in outcome["error"]["message"] and outcome["error"]["stopped"] is True
    # ended by the station's cancel as soon as it arrived, not by a lapsed lease
    assert 0 < job["finished"] - wall_int < 1.0, job["finished"] - wall_int
    assert all(abs(q) < 1e-3 for q in tail[-5:])
    # the partial --json holds the data the edge recorded so far, as a local run's does (issue 19)
    partial = json.loads(partial_json.read_text())
    assert partial["aborted"].startswith("interrupted by SIGINT") and partial["stopped"] is True, partial.get("aborted")
    assert len(partial["records"]["sine"]["t"]) > 100 and partial["spec"]["periods"] == 40


def test_a_vanished_edge_is_reported_at_the_station(tmp_path: Path) -> None:
    port = free_port()
    s = raw_session(connect=(endpoint(port),))
    try:
        with bridge_process(LTI, "e/doomed", "--listen", endpoint(port), "--allow-commands", "--realtime",
                            "--jobs-dir", str(tmp_path / "jobs")) as bridge:
            wait_alive(s, "e/doomed")
            watch = _Watch(s, "e/doomed")
            station = start_station(endpoint(port), *short_args(tmp_path), *LONG_SINE, robot="e/doomed")
            try:
                watch.wait_phase("sine")
                bridge.send_signal(signal.SIGKILL)
                bridge.wait()
                t_kill = time.monotonic()
                _, err = station.communicate(timeout=20)
                t_told = time.monotonic()
            finally:
                if station.poll() is None:
                    station.kill()
                watch.close()
        assert station.returncode == 1
        assert "left the network" in err and "during edge tune" in err, err
        assert t_told - t_kill < 4.0  # noticed by liveliness, not a long timeout
        # a bridge that comes back with the same jobs dir says what became of that tune
        with bridge_process(LTI, "e/doomed", "--listen", endpoint(port), "--allow-commands", "--realtime",
                            "--jobs-dir", str(tmp_path / "jobs")):
            wait_alive(s, "e/doomed")
            (job,) = _jobs(endpoint(port), "e/doomed")
            assert job["state"] == "failed" and not job["collected"]
            assert "ended during this tune" in _outcome(endpoint(port), job["job"], "e/doomed")["error"]["message"]
    finally:
        s.close()


def test_an_outcome_stays_at_the_edge_until_collected(tmp_path: Path) -> None:
    port = free_port()
    ep = endpoint(port)
    # lock-step: what is kept across the restart is the subject, not the pacing (the real-time
    # edge tunes above and below pace theirs)
    args = ["--listen", ep, "--allow-commands", "--jobs-dir", str(tmp_path / "jobs")]
    s = raw_session(connect=(ep,))
    try:
        with bridge_process(LTI, "e/keep", *args):
            wait_alive(s, "e/keep")

            async def start_and_leave() -> str:
                async with ZenohDriver(robot="e/keep", connect=ep) as d:  # a station that starts a tune ...
                    await d._acquire(observe_if_refused=False)
                    ok, reply, _ = await d.tune_request({"op": "start", "spec": short_spec()})
                    assert ok
                    job = reply["job"]
                    edge = d.edge_client()
                    while (await edge.outcome(job))["state"] == "running":  # ... sees it end, then goes away
                        await anyio.sleep(0.1)
                    return job

            job = anyio.run(start_and_leave)
        with bridge_process(LTI, "e/keep", *args):  # the bridge restarted: the outcome is still there
            wait_alive(s, "e/keep")
            (listed,) = _jobs(ep, "e/keep")
            assert listed["job"] == job and listed["state"] == "done" and not listed["collected"]
            result = _outcome(ep, job, "e/keep")["result"]
            assert result["spec"]["periods"] == 6 and result["pid"]["kp"] > 0
            assert main(["--driver", "zenoh", "--robot", "e/keep", "--connect", ep, "jobs", "--collect", job]) == 0
            (listed,) = _jobs(ep, "e/keep")
            assert listed["collected"]
    finally:
        s.close()


@pytest.mark.slow
def test_rtde_robot_tuned_through_its_bridge_at_the_edge(tmp_path: Path) -> None:
    """The real-robot path end to end: `urtune emulate` as the robot, an RTDE bridge next to
    it, a station tuning through zenoh. Noise and Coulomb friction off (as in
    test_rtde_interop), so the truth is the simulator's own tune with the same options."""
    from emulator_support import Emulate

    opts = ["-o", "noise_std=0", "-o", "coulomb=0"]
    # the default tune (survey, automatic ω̄, travelling sine) but six sine periods and no
    # validation steps: the emulator's validation over RTDE is test_rtde_interop's and
    # test_validate_gate's subject; the path through the bridge is this one's
    rtde_tune = ("--periods", "6", "--step", "0")
    emu = Emulate(tmp_path, "127.0.0.52", *opts, args=("--grace", "5"))
    port = free_port()
    try:
        # package_timeout 0.5 s: a loaded CI host may pause the emulator (a Python process at
        # 500 Hz) beyond the default 100 ms; that is the host's jitter, not the robot's
        with bridge_process(["--driver", "rtde", "--host", "127.0.0.52", "--secondary-port", str(emu.ports["secondary_port"]),
                             "-o", "package_timeout=0.5"],
                            "e/ur", "--listen", endpoint(port), "--allow-commands", "--jobs-dir", str(tmp_path / "jobs")):
            s = raw_session(connect=(endpoint(port),))
            try:
                wait_alive(s, "e/ur")
            finally:
                s.close()
            rc = main(["--driver", "zenoh", "--robot", "e/ur", "--connect", endpoint(port), "tune", "--yes", *rtde_tune,
                       "--json", str(tmp_path / "edge.json")])
    finally:
        log = emu.close()
    edge = json.loads((tmp_path / "edge.json").read_text())
    assert "pid" in edge, (edge.get("aborted"), log[-2000:])
    rc_sim = main(["--driver", "sim", *opts, "--no-record", "tune", *rtde_tune, "--json", str(tmp_path / "sim.json")])
    assert rc_sim in (0, 3) and rc == rc_sim
    sim = json.loads((tmp_path / "sim.json").read_text())
    assert edge["driver"]["name"] == "rtde" and "real_robot" in edge["driver"]["capabilities"]
    for k in ("kp", "ti", "td"):
        assert edge["pid"][k] == pytest.approx(sim["pid"][k], rel=0.05), k
    (job,) = [j for j in (tmp_path / "jobs").iterdir()]
    assert (job / "session.mcap").stat().st_size > 100_000  # the session log, recorded next to the robot
