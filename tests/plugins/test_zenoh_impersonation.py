"""A third zenoh participant with no key answers in the bridge's place, and a second bridge
announces the same robot ID (issue 19, findings 1 and 2). No access control: the attacker
can declare queryables and tokens on any key, as on an open network.

- forged replies on `tune` (a result with Kp = 42 "accepted", a job list, a log, a
  collect) are rejected: the station's result, `--json`, `jobs --result`, `jobs --log` are
  the bridge's own, byte for byte, and the station says it rejected them;
- a forged stop confirmation is not believed while the bridge is silent;
- a forged lease grant next to the bridge's makes the station refuse both (nothing moves);
- two bridges with one ID: both say so, refuse leases and commands, the station refuses,
  nothing moves; when one leaves the other serves again; a duplicate appearing mid-tune
  stops that tune; two that cannot see each other are refused by the station;
- the limit: with the robot's own bridge absent, whatever serves its ID is the robot to a
  station (only access control decides who may serve).
"""

from __future__ import annotations

import contextlib
import json
import signal
import threading
import time
from pathlib import Path
from typing import Any, Iterator

import anyio
import pytest

from zenoh_support import bridge_process, endpoint, free_port, raw_session, said, start_station, status, wait_alive
from zenoh_support import station_state  # noqa: F401  (autouse: the stations' keys stay in the test's dir)
from short_tune import short_args  # the tunes here are vehicles for the forgeries: the shortest
from urtune.app.cli import main
from urtune.errors import DriverError
from urtune_zenoh import ZenohDriver

pytestmark = pytest.mark.network

LTI = ["--driver", "lti"]


@contextlib.contextmanager
def _router() -> Iterator[tuple[Any, str]]:
    """A zenoh router on loopback: bridges, stations and the attacker all connect to it."""
    ep = endpoint(free_port())
    router = raw_session(mode="router", listen=(ep,))
    try:
        yield router, ep
    finally:
        router.close()


class Impersonator:
    """A participant with no key that answers queries on `urtune/ROBOT/<leaves>` itself:
    at once (before the bridge, whose answers go through its serving loop), with forged
    bodies and forged authentication tags copied from the request."""

    def __init__(self, ep: str, robot: str, leaves: tuple[str, ...], forge: Any) -> None:
        self.s = raw_session(connect=(ep,), mode="client")  # a leaf of the router, like a station
        self.forge = forge
        self.answered: dict[str, int] = {}
        self.lock = threading.Lock()
        self.qs = [self.s.declare_queryable(f"urtune/{robot}/{leaf}", self._on_query) for leaf in leaves]

    def _on_query(self, q: Any) -> None:
        try:
            req = json.loads(q.payload.to_bytes()) if q.payload is not None else {}
            att = json.loads(q.attachment.to_bytes()) if q.attachment is not None else {}
            out = self.forge(req, att)
            if out is None:
                return
            body, ok = out
            raw = body if isinstance(body, bytes) else json.dumps(body).encode()
            op = str(req.get("op", ""))
            tag = {"lease": att.get("lease", "0" * 16), "ch": "tune" if "job" in req or op in ("start", "jobs") else "lease",
                   "n": att.get("n", 1), "op": op, "ok": ok, "mac": "ab" * 32}  # the right shape, no key behind it
            q.reply(q.key_expr, raw, attachment=json.dumps(tag).encode())
            with self.lock:
                self.answered[op] = self.answered.get(op, 0) + 1
        except Exception:
            pass

    def close(self) -> None:
        for q in self.qs:
            q.undeclare()
        self.s.close()


def test_forged_tune_replies_are_rejected_and_the_bridges_own_result_is_kept(tmp_path: Path, capsys: Any) -> None:
    local = tmp_path / "local.json"
    rc_local = main([*LTI, "tune", *short_args(tmp_path), "--json", str(local)])
    forged = json.loads(local.read_text())
    forged["pid"]["kp"] = 42.0
    forged["verdict"]["accepted"] = True
    fake_job = "deadbeefdeadbeef"

    def forge(req: dict[str, Any], att: dict[str, Any]) -> Any:
        op = req.get("op")
        if op == "start":
            return {"job": fake_job, "epoch": "f0f0f0f0f0f0", "owner_key": "11" * 32}, True
        if op == "result":
            return {"job": req.get("job"), "state": "done", "result": forged}, True
        if op == "jobs":
            return {"jobs": [{"job": fake_job, "state": "done", "client": "me", "started": 1.0, "collected": False}]}, True
        if op == "log":
            return b"\x89MCAP0\r\nforged", True
        if op in ("collect", "cancel"):
            return {"job": req.get("job"), "collected": True}, True
        if op in ("stop", "release", "renew"):
            return {"stopped": True, "released": True, "lease": att.get("lease"), "timeout": 1.0}, True
        return None

    jobs = tmp_path / "jobs"
    with _router() as (router, ep), bridge_process(LTI, "imp/r1", "--connect", ep, "--allow-commands", "--jobs-dir", str(jobs)) as bridge:
        wait_alive(router, "imp/r1")
        attacker = Impersonator(ep, "imp/r1", ("tune",), forge)
        try:
            remote = tmp_path / "remote.json"
            rc = main(["--driver", "zenoh", "--robot", "imp/r1", "--connect", ep, "-o", "edge=always",
                       "tune", *short_args(tmp_path), "--json", str(remote)])
            err = capsys.readouterr().err
            (job,) = [p.name for p in jobs.iterdir()]
            fetched, log = tmp_path / "fetched.json", tmp_path / "fetched.mcap"
            rc_result = main(["--driver", "zenoh", "--robot", "imp/r1", "--connect", ep,
                              "jobs", "--result", job, "--json", str(fetched)])
            rc_log = main(["--driver", "zenoh", "--robot", "imp/r1", "--connect", ep, "jobs", "--log", job, "--out", str(log)])
            listing = capsys.readouterr()
            counters = status(router, "imp/r1")["counters"]
            alive = bridge.poll() is None
        finally:
            attacker.close()
    assert attacker.answered.get("start", 0) >= 1 and attacker.answered.get("result", 0) >= 1  # it did answer, first
    # the station took only what the bridge signed: the run is the local one, byte for byte
    assert rc == rc_local and remote.read_bytes() == local.read_bytes()
    assert json.loads(remote.read_text())["pid"]["kp"] != 42.0
    assert "rejected" in err and "not signed by the bridge" in err, err
    assert "ACCEPTED" not in err or "42" not in err
    # jobs --result and --log: the bridge's own outcome and log, not the forgeries
    mine = json.loads(fetched.read_text())
    assert rc_result == 0 and mine["pid"] == json.loads(local.read_text())["pid"] and mine["pid"]["kp"] != 42.0
    assert rc_log == 0 and log.read_bytes() == (jobs / job / "session.mcap").read_bytes()
    assert fake_job not in listing.out and job in listing.out
    assert counters["jobs_started"] == 1 and alive


def test_a_forged_stop_confirmation_is_not_believed_while_the_bridge_is_silent(tmp_path: Path) -> None:
    def forge(req: dict[str, Any], att: dict[str, Any]) -> Any:
        if req.get("op") in ("stop", "release", "renew"):
            return {"stopped": True, "released": True, "seq": 1, "lease": att.get("lease"), "timeout": 1.0}, True
        return None

    with _router() as (router, ep), bridge_process(LTI, "imp/stop", "--connect", ep, "--allow-commands",
                                                   "--lease-timeout", "5") as bridge:
        wait_alive(router, "imp/stop")
        attacker = Impersonator(ep, "imp/stop", ("lease",), forge)

        async def run() -> str:
            async with ZenohDriver(robot="imp/stop", connect=ep, timeout=1.0) as d:
                await d.read()  # takes the lease (the attacker does not answer an acquire)
                bridge.send_signal(signal.SIGSTOP)  # the bridge hangs: only the forger answers now
                try:
                    with pytest.raises(DriverError) as info:
                        await d.stop()
                    return str(info.value)
                finally:
                    bridge.send_signal(signal.SIGCONT)
        try:
            msg = anyio.run(run)
        finally:
            attacker.close()
    assert "the stop was not confirmed" in msg and "unsigned" in msg, msg
    assert attacker.answered.get("stop", 0) >= 1


def test_a_forged_lease_grant_beside_the_bridges_makes_the_station_refuse_both(tmp_path: Path) -> None:
    def forge(req: dict[str, Any], att: dict[str, Any]) -> Any:
        if req.get("op") == "acquire":
            return {"lease": "00112233aabbccdd", "key": "22" * 32, "timeout": 1.0, "seq": 0,
                    "state": {"t": 0.0, "q": [0.0] * 6, "qd": [0.0] * 6}, "mode": "lockstep", "epoch": "f0f0f0f0f0f0"}, True
        return None

    with _router() as (router, ep), bridge_process(LTI, "imp/grant", "--connect", ep, "--allow-commands",
                                                   "--jobs-dir", str(tmp_path / "jobs")):
        wait_alive(router, "imp/grant")
        attacker = Impersonator(ep, "imp/grant", ("lease",), forge)
        try:
            rc = main(["--driver", "zenoh", "--robot", "imp/grant", "--connect", ep, "tune", *short_args(tmp_path)])
            time.sleep(0.3)
            st = status(router, "imp/grant")
        finally:
            attacker.close()
    assert rc == 1
    c = st["counters"]
    assert c["leases_granted"] == 1 and st["lease"] is None  # the bridge's grant was handed back at once
    assert c["commands_accepted"] == 0 and c["steps"] == 0 and c["jobs_started"] == 0  # nothing moved
    assert st["t"] == 0.0  # the virtual robot never left state 0


def test_two_bridges_with_one_id_both_say_so_and_nothing_moves(tmp_path: Path, capsys: Any) -> None:
    rt = [*LTI, "-o", "realtime=true"]
    with _router() as (router, ep):
        with bridge_process(rt, "dup/r1", "--connect", ep, "--allow-commands", "--jobs-dir", str(tmp_path / "a")) as a:
            wait_alive(router, "dup/r1")
            epoch_a = status(router, "dup/r1")["epoch"]
            with bridge_process(rt, "dup/r1", "--connect", ep, "--allow-commands", "--jobs-dir", str(tmp_path / "b")) as b:
                said(b, "ANOTHER BRIDGE")
                said(a, "ANOTHER BRIDGE")  # both say so
                rc = main(["--driver", "zenoh", "--robot", "dup/r1", "--connect", ep, "tune", "--yes", *short_args(tmp_path)])
                err = capsys.readouterr().err
                assert main(["robots", "--connect", ep, "--json", str(tmp_path / "robots.json")]) == 0
                listed = capsys.readouterr().out
                replies = [json.loads(r.ok.payload.to_bytes()) for r in router.get("urtune/dup/r1/status", timeout=2.0,
                                                                                     **_all()) if r.ok is not None]
            # the other one left: the first serves again
            said(a, "serving commands again")
            rc_after = main(["--driver", "zenoh", "--robot", "dup/r1", "--connect", ep, "tune", *short_args(tmp_path)])
    assert rc == 1 and "announced by 2 bridges" in err and "nothing moved" in err, err
    assert "WARNING: 2 bridges announce this ID" in listed, listed
    assert len(replies) == 2 and all(len(r["duplicates"]) == 1 for r in replies)
    for r in replies:  # neither granted a lease, started a tune or took a command
        c = r["counters"]
        assert c["leases_granted"] == 0 and c["jobs_started"] == 0 and c["commands_accepted"] == 0
    assert {r["epoch"] for r in replies} >= {epoch_a}
    assert rc_after in (0, 3)


def test_a_duplicate_appearing_mid_tune_stops_that_tune(tmp_path: Path) -> None:
    rt = [*LTI, "-o", "realtime=true"]
    with _router() as (router, ep):
        with bridge_process(rt, "dup/r2", "--connect", ep, "--allow-commands", "--realtime",
                            "--jobs-dir", str(tmp_path / "a")) as a:
            wait_alive(router, "dup/r2")
            station = start_station(ep, *short_args(tmp_path), "--periods", "40", robot="dup/r2")
            try:
                said(a, "edge tune", timeout=20)
                time.sleep(0.5)
                with bridge_process(rt, "dup/r2", "--connect", ep, "--jobs-dir", str(tmp_path / "b")) as b:
                    said(b, "ANOTHER BRIDGE")
                    _, err = station.communicate(timeout=20)
            finally:
                if station.poll() is None:
                    station.kill()
            stop = said(a, "stopping the robot")
    assert station.returncode == 1 and "another bridge" in err, err
    assert "another bridge" in stop
    (job,) = list((tmp_path / "a").iterdir())
    outcome = json.loads((job / "outcome.json").read_text())
    assert outcome["state"] == "failed" and "another bridge" in outcome["error"]["message"]
    assert outcome["error"]["stopped"] is True


def _all() -> dict[str, Any]:
    from urtune_wire.client import get_options

    return get_options()


def test_two_listening_bridges_that_cannot_see_each_other_are_refused_by_the_station(tmp_path: Path, capsys: Any) -> None:
    """Each bridge only listens; nothing routes between them, so neither sees the other —
    the station that connects to both does, and commands neither."""
    ep1, ep2 = endpoint(free_port()), endpoint(free_port())
    with bridge_process(LTI, "dup/r3", "--listen", ep1, "--allow-commands") as a, \
            bridge_process(LTI, "dup/r3", "--listen", ep2, "--allow-commands") as b:
        s = raw_session(connect=(ep1, ep2))
        try:
            wait_alive(s, "dup/r3")
            time.sleep(0.5)
            rc = main(["--driver", "zenoh", "--robot", "dup/r3", "--connect", ep1, "--connect", ep2, "tune", *short_args(tmp_path)])
            err = capsys.readouterr().err
            counters = [json.loads(r.ok.payload.to_bytes())["counters"]
                        for r in s.get("urtune/dup/r3/status", timeout=2.0, **_all()) if r.ok is not None]
        finally:
            s.close()
        unseen = not any("ANOTHER BRIDGE" in line for line in a.lines + b.lines)  # type: ignore[attr-defined]
    assert rc == 1 and "announced by 2 bridges" in err, err
    assert unseen  # as docs/network.md says: they cannot see each other, the station can
    assert len(counters) == 2 and all(c["leases_granted"] == 0 and c["steps"] == 0 for c in counters)


def test_an_impersonator_alone_is_the_robot_to_a_station_without_access_control(tmp_path: Path) -> None:
    """The limit the threat model states: with the robot's own bridge absent, anything that
    serves its ID is the robot to a station — here a simulated plant's bridge under the name
    of a real arm. No real robot moves, but the station takes the phantom's result. Only
    access control (or mTLS) decides who may serve `urtune/ID/**`."""
    with _router() as (router, ep), bridge_process(LTI, "cell9/ur10", "--connect", ep, "--allow-commands"):
        wait_alive(router, "cell9/ur10")
        out = tmp_path / "phantom.json"
        rc = main(["--driver", "zenoh", "--robot", "cell9/ur10", "--connect", ep, "tune", *short_args(tmp_path), "--json", str(out)])
    assert rc in (0, 3)
    assert json.loads(out.read_text())["driver"]["name"] == "lti"  # the phantom's plant, believed
