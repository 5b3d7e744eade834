"""The bridge survives its disk and its users; the edge never blocks its serving loop; the
`jobs` and `robots` commands are bounded and check their outputs first (issue 19,
findings 3, 5, 7 and 9).

- a job directory that turns into a file mid-tune (the disk refuses the outcome): the
  bridge lives on, answers, keeps the finished TuneResult in memory and hands it over;
- a jobs directory gone at the start: the start is refused (storage), nothing moves, the
  bridge lives on and tunes again once the directory is back;
- jobs belong to the station that started them: another lease holder cannot list, read,
  fetch the log of or collect them (not even with a proof sniffed off the network),
  unless the bridge shares its jobs;
- stored jobs are bounded: the oldest collected go first, uncollected ones never;
- a virtual-time edge tune runs off the serving loop: requests are answered throughout;
- a station that loses its edge (a frozen bridge) says where the tune is and how to collect it;
- `jobs` refuses bad outputs and job ids before connecting (exit 2, one line);
- a rogue participant's mistyped or 100 000-deep `info`/`status` does not crash `robots`.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import anyio
import pytest

from zenoh_support import (ROOT, bridge_process, cli, endpoint, free_port, raw_session, said, status,
                           wait_alive)
from zenoh_support import station_state  # noqa: F401  (autouse: the stations' keys stay in the test's dir)
from short_tune import short_args, short_spec
from urtune.app.cli import main
from urtune.spec import TuneSpec
from urtune_zenoh import ZenohDriver

pytestmark = pytest.mark.network

LTI = ["--driver", "lti"]
#: the tunes here are vehicles (for a job, an outcome, a disk to fail): the shortest (no survey, six periods)
SPEC = short_spec()


def _station(ep: str, robot: str, *args: str) -> list[str]:
    return ["--driver", "zenoh", "--robot", robot, "--connect", ep, *args]


def _wait_for_job_dir(jobs: Path, timeout: float = 20.0) -> Path:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        dirs = [p for p in jobs.iterdir() if p.is_dir()] if jobs.exists() else []
        if dirs:
            return dirs[0]
        time.sleep(0.02)
    raise TimeoutError("no job directory")


async def _as_station(ep: str, robot: str, work: Any, **kw: Any) -> Any:
    async with ZenohDriver(robot=robot, connect=ep, **kw) as d:
        await d._acquire(observe_if_refused=False)
        return await work(d)


def test_a_disk_that_refuses_the_outcome_mid_tune_loses_nothing(tmp_path: Path, capsys: Any) -> None:
    jobs = tmp_path / "jobs"
    ep = endpoint(free_port())
    with bridge_process(LTI, "d/r1", "--listen", ep, "--allow-commands", "--realtime", "--jobs-dir", str(jobs)) as bridge:
        s = raw_session(connect=(ep,))
        try:
            wait_alive(s, "d/r1")
            import threading

            out = tmp_path / "edge.json"
            quick = short_args(tmp_path)
            box: dict[str, int] = {}
            station = threading.Thread(target=lambda: box.update(rc=main(_station(ep, "d/r1", "tune", *quick,
                                                                                   "--json", str(out)))))
            station.start()
            job_dir = _wait_for_job_dir(jobs)
            said(bridge, "edge tune")  # started: its job.json is written, the tune is on
            time.sleep(0.3)
            moved = job_dir.with_name(job_dir.name + ".moved")
            os.rename(job_dir, moved)
            job_dir.write_text("not a directory any more\n")  # every write into the job's directory now fails
            station.join(60)
            said(bridge, "refused a write")
            job = job_dir.name
            listed = anyio.run(_as_station, ep, "d/r1", lambda d: d.edge_client().jobs())[0]
            again = tmp_path / "again.json"
            rc_again = main(_station(ep, "d/r1", "jobs", "--result", job, "--json", str(again)))
            alive = bridge.poll() is None
            second = main(_station(ep, "d/r1", "tune", *quick))  # and it tunes on
        finally:
            s.close()
    rc_local = main([*LTI, "tune", *quick, "--json", str(tmp_path / "local.json")])
    local = json.loads((tmp_path / "local.json").read_text())
    edge = json.loads(out.read_text())
    assert box["rc"] == rc_local and edge["pid"]["kp"] == pytest.approx(local["pid"]["kp"], rel=1e-9)
    assert alive and second == rc_local
    (mine,) = [j for j in listed if j["job"] == job]
    assert mine["state"] == "done" and mine["collected"] and "NotADirectoryError" in mine.get("disk_error", "")
    # collected, yet the only copy is in memory (the disk never took it): still handed over
    assert rc_again == 0 and json.loads(again.read_text())["pid"] == edge["pid"]


def test_a_jobs_directory_gone_at_the_start_refuses_the_tune_and_moves_nothing(tmp_path: Path, capsys: Any) -> None:
    jobs = tmp_path / "jobs"
    ep = endpoint(free_port())
    with bridge_process(LTI, "d/r2", "--listen", ep, "--allow-commands", "--realtime", "--jobs-dir", str(jobs)) as bridge:
        s = raw_session(connect=(ep,))
        try:
            wait_alive(s, "d/r2")
            os.rename(jobs, tmp_path / "jobs.away")
            jobs.write_text("a file where the jobs directory was\n")
            quick = short_args(tmp_path)
            rc = main(_station(ep, "d/r2", "tune", *quick))
            err = capsys.readouterr().err
            st = status(s, "d/r2")
            alive = bridge.poll() is None
            jobs.unlink()
            os.rename(tmp_path / "jobs.away", jobs)
            rc_back = main(_station(ep, "d/r2", "tune", *quick))
        finally:
            s.close()
    assert rc == 1 and "the edge refused the tune (storage)" in err and "nothing was started" in err, err
    assert "internal error" not in err and "not confirmed" not in err
    assert alive and st["counters"]["jobs_started"] == 0 and st["counters"]["commands_accepted"] == 0
    assert rc_back in (0, 3)


def test_jobs_belong_to_the_station_that_started_them(tmp_path: Path, capsys: Any) -> None:
    """Station A tunes; station B (another keyring: another station) holds the lease after
    it and sees, reads, fetches and collects none of A's jobs — not even by replaying the
    owner proofs a passive sniffer saw in A's requests; a `--share-jobs` bridge allows it."""
    ep = endpoint(free_port())
    b_keys = ["-o", f"keyring={tmp_path / 'b-keys.json'}"]
    sniffed: list[dict[str, Any]] = []
    with bridge_process(LTI, "o/r1", "--listen", ep, "--allow-commands", "--jobs-dir", str(tmp_path / "jobs")):
        s = raw_session(connect=(ep,))
        sniffer = s.declare_queryable("urtune/o/r1/tune", lambda q: sniffed.append(json.loads(q.payload.to_bytes())))
        try:
            wait_alive(s, "o/r1")
            assert main(_station(ep, "o/r1", "-o", "edge=always", "tune", *short_args(tmp_path))) in (0, 3)
            capsys.readouterr()
            (job,) = [p.name for p in (tmp_path / "jobs").iterdir()]
            rc_list = main(_station(ep, "o/r1", *b_keys, "jobs"))
            listing = capsys.readouterr().out
            refusals = {}
            for args in (["--result", job], ["--collect", job], ["--log", job, "--out", str(tmp_path / "b.mcap")]):
                refusals[args[0]] = (main(_station(ep, "o/r1", *b_keys, "jobs", *args)), capsys.readouterr().err)
            proofs = [r for r in sniffed if r.get("job") == job and r.get("proof")]

            async def replay(d: ZenohDriver) -> list[tuple[bool, dict[str, Any]]]:
                out = []
                for r in proofs:  # A's own requests, A's proofs, under B's lease
                    ok, reply, _ = await d.tune_request(r)
                    out.append((ok, reply))
                return out

            replayed = anyio.run(functools.partial(_as_station, ep, "o/r1", replay, keyring=str(tmp_path / "b-keys.json")))
            rc_a = main(_station(ep, "o/r1", "jobs", "--result", job, "--json", str(tmp_path / "a.json")))
        finally:
            sniffer.undeclare()
            s.close()
    assert rc_list == 0 and job not in listing and "1 more started by other stations" in listing, listing
    for flag, (rc, err) in refusals.items():
        assert rc == 2 and "of yours" in err and len(err.strip().splitlines()) == 1, (flag, err)
    assert not (tmp_path / "b.mcap").exists()
    assert proofs and all(not ok and reply["error"] == "unknown_job" for ok, reply in replayed), replayed
    assert rc_a == 0 and "pid" in json.loads((tmp_path / "a.json").read_text())  # A, the owner, still can

    ep2 = endpoint(free_port())
    with bridge_process(LTI, "o/r2", "--listen", ep2, "--allow-commands", "--share-jobs",
                        "--jobs-dir", str(tmp_path / "shared")):
        s = raw_session(connect=(ep2,))
        try:
            wait_alive(s, "o/r2")
            main(_station(ep2, "o/r2", "-o", "edge=always", "tune", *short_args(tmp_path)))
            (job2,) = [p.name for p in (tmp_path / "shared").iterdir()]
            rc_shared = main(_station(ep2, "o/r2", *b_keys, "jobs", "--result", job2, "--json", str(tmp_path / "b2.json")))
        finally:
            s.close()
    assert rc_shared == 0 and "pid" in json.loads((tmp_path / "b2.json").read_text())


def test_stored_jobs_are_bounded_oldest_collected_dropped_first(tmp_path: Path) -> None:
    jobs = tmp_path / "jobs"
    ep = endpoint(free_port())
    with bridge_process(LTI, "b/r1", "--listen", ep, "--allow-commands", "--max-jobs", "3", "--jobs-dir", str(jobs)):
        s = raw_session(connect=(ep,))
        try:
            wait_alive(s, "b/r1")

            async def work(d: ZenohDriver) -> dict[str, Any]:
                edge = d.edge_client()

                async def start() -> tuple[bool, dict[str, Any]]:
                    ok, reply, _ = await d.tune_request({"op": "start", "spec": SPEC})
                    if ok:
                        while (await edge.outcome(reply["job"]))["state"] == "running":
                            await anyio.sleep(0.05)
                    return ok, reply

                made = [await start() for _ in range(3)]  # three uncollected outcomes: the store is full
                full = await start()
                on_disk_full = sorted(p.name for p in jobs.iterdir())
                await edge.collect(made[0][1]["job"])  # the oldest collected goes first
                await edge.collect(made[1][1]["job"])
                after = await start()
                return {"made": made, "full": full, "after": after, "on_disk_full": on_disk_full,
                        "on_disk": sorted(p.name for p in jobs.iterdir())}

            r = anyio.run(_as_station, ep, "b/r1", work)
            st = status(s, "b/r1")
        finally:
            s.close()
    ids = [m[1]["job"] for m in r["made"]]
    assert all(ok for ok, _ in r["made"])
    ok, reply = r["full"]
    assert not ok and reply["error"] == "storage" and "full" in reply["message"] and "collect" in reply["message"]
    assert r["on_disk_full"] == sorted(ids)
    assert r["after"][0]
    # room made by dropping the oldest collected (made[0]); the uncollected (made[2]) kept
    assert r["on_disk"] == sorted([ids[1], ids[2], r["after"][1]["job"]])
    assert st["counters"]["jobs_started"] == 4


def test_a_virtual_time_edge_tune_never_blocks_the_serving_loop(tmp_path: Path) -> None:
    ep = endpoint(free_port())
    long = TuneSpec(periods=200, step=0).model_dump(mode="json")
    with bridge_process(LTI, "v/r1", "--listen", ep, "--allow-commands", "--jobs-dir", str(tmp_path / "jobs")):
        s = raw_session(connect=(ep,))
        try:
            wait_alive(s, "v/r1")

            async def work(d: ZenohDriver) -> tuple[list[float], str, float]:
                ok, reply, _ = await d.tune_request({"op": "start", "spec": long})
                assert ok
                edge, rtts, state = d.edge_client(), [], "running"
                t0 = time.monotonic()
                while state == "running":
                    t = time.monotonic()
                    state = (await edge.outcome(reply["job"]))["state"]
                    rtts.append(time.monotonic() - t)
                return rtts, state, time.monotonic() - t0

            rtts, state, took = anyio.run(functools.partial(_as_station, ep, "v/r1", work, timeout=2.0))
        finally:
            s.close()
    assert state == "done" and took > 1.0
    assert len(rtts) >= 10, rtts  # asked (and answered) many times while the tune computed
    assert max(rtts) < 1.0, max(rtts)  # never held up behind the tune (the station times out at 2 s)


def test_a_station_that_loses_its_edge_says_where_the_tune_is_and_how_to_collect_it(tmp_path: Path) -> None:
    ep = endpoint(free_port())
    with bridge_process(LTI, "f/r1", "--listen", ep, "--allow-commands", "--realtime", "--lease-timeout", "0.5",
                        "--jobs-dir", str(tmp_path / "jobs")) as bridge:
        s = raw_session(connect=(ep,))
        try:
            wait_alive(s, "f/r1")
            env = {**os.environ, "PYTHONUNBUFFERED": "1"}
            station = subprocess.Popen(cli(*_station(ep, "f/r1", "-o", "timeout=1", "tune", *short_args(tmp_path), "--periods", "40")),
                                       cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
            try:
                said(bridge, "edge tune", timeout=20)
                time.sleep(1.0)
                bridge.send_signal(signal.SIGSTOP)  # frozen: no answer, and its token stays (no FIN on the link)
                _, err = station.communicate(timeout=30)
            finally:
                bridge.send_signal(signal.SIGCONT)
                if station.poll() is None:
                    station.kill()
            (job,) = [p.name for p in (tmp_path / "jobs").iterdir()]
            said(bridge, "went silent")
            time.sleep(0.5)
            out = tmp_path / "outcome.json"
            rc = main(_station(ep, "f/r1", "jobs", "--result", job, "--json", str(out)))
        finally:
            s.close()
    assert station.returncode == 1, err
    assert f"edge tune {job}" in err and f"jobs --result {job}" in err, err
    assert "lease lapses" in err  # what becomes of the arm
    error = json.loads(out.read_text())["error"]
    assert rc == 0 and error["type"] == "ExperimentAborted" and error["stopped"] is True and "went silent" in error["message"]


@pytest.mark.parametrize("args,expect", [
    (["--result", "0123456789abcdef", "--json", "/dev/full"], "takes no output file"),
    (["--result", "0123456789abcdef", "--json", "{tmp}"], "directory"),
    (["--result", "0123456789abcdef", "--json", "{tmp}/fifo"], "named pipe"),
    (["--log", "0123456789abcdef", "--out", "{tmp}/fifo"], "named pipe"),
    (["--result", "zzz"], "job id"),
    (["--collect", "../etc"], "job id"),
    (["--result", "0123456789abcdef", "--json", "{tmp}/x", "--log", "0123456789abcdef", "--out", "{tmp}/x"], "share a file"),
])
def test_jobs_refuses_bad_outputs_and_job_ids_before_connecting(tmp_path: Path, capsys: Any, args: list[str],
                                                                expect: str) -> None:
    import threading

    os.mkfifo(tmp_path / "fifo")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in args]
    ep = endpoint(free_port())  # nobody there: a refusal must come before any connection
    # in process (the CLI's own entry, without a new interpreter's 2 s), in a thread so that a
    # regression that opens the fifo (and blocks) or connects (and waits) fails, not hangs
    box: dict[str, int] = {}
    run = threading.Thread(target=lambda: box.update(rc=main(_station(ep, "j/r1", "jobs", *argv))), daemon=True)
    run.start()
    run.join(15)
    assert not run.is_alive(), "jobs neither refused nor returned within 15 s"
    err = capsys.readouterr().err
    assert box["rc"] == 2, err
    assert expect in err and len(err.strip().splitlines()) == 1, err


def test_unknown_job_is_bad_input(tmp_path: Path, capsys: Any) -> None:
    ep = endpoint(free_port())
    with bridge_process(LTI, "j/r2", "--listen", ep, "--allow-commands", "--jobs-dir", str(tmp_path / "jobs")):
        s = raw_session(connect=(ep,))
        try:
            wait_alive(s, "j/r2")
            rc = main(_station(ep, "j/r2", "jobs", "--result", "0123456789abcdef"))
        finally:
            s.close()
    err = capsys.readouterr().err
    assert rc == 2 and "no job '0123456789abcdef' of yours" in err, err


def test_a_rogue_participant_cannot_crash_the_robots_listing(tmp_path: Path, capsys: Any) -> None:
    ep = endpoint(free_port())
    with bridge_process(LTI, "good/r1", "--listen", ep):
        rogue = raw_session(connect=(ep,))
        answers = {
            "rogue/a": (b'{"name": "x", "period": "fast"}', b'{"mode": 3, "lease": "nobody"}'),  # mistyped
            "rogue/b": (b"[" * 100_000 + b"]" * 100_000, b"{" * 50_000),  # 100 000 deep, broken
            "rogue/c": (b'{"name": "x", "joint_names": [], "period": 0, "limits": {}}', b'{"lease": {"client": 1}}'),
            "rogue/d": (b'{"period": 1e' + b"9" * 400 + b"}", b"\xff\xfe"),
        }
        ents = []
        for robot, (info, st) in answers.items():
            ents.append(rogue.liveliness().declare_token(f"urtune/{robot}/alive"))
            for leaf, body in (("info", info), ("status", st)):
                k = f"urtune/{robot}/{leaf}"
                ents.append(rogue.declare_queryable(k, lambda q, k=k, b=body: q.reply(k, b)))
        ents.append(rogue.liveliness().declare_token("urtune/good/r1/bridge/f0f0f0f0f0f0"))  # a fake second bridge
        try:
            wait_alive(rogue, "good/r1")
            time.sleep(0.2)
            rc = main(["robots", "--connect", ep, "--json", str(tmp_path / "robots.json")])
            out = capsys.readouterr()
            rc_text = main(["robots", "--connect", ep])
            text = capsys.readouterr().out
        finally:
            for e in ents:
                e.undeclare()
            rogue.close()
    assert rc == 0 and rc_text == 0, out.err
    listed = {r["robot"]: r for r in json.loads((tmp_path / "robots.json").read_text())}
    assert set(listed) == {"good/r1", *answers}
    assert listed["good/r1"]["info"]["name"] == "lti"
    for robot in answers:
        assert listed[robot]["info"] is None and "bad info reply" in listed[robot].get("problem", ""), (robot, listed[robot])
    assert "good/r1" in text and "WARNING: 2 bridges announce this ID" in text  # the fake duplicate is named
    assert all(f"{robot}" in text and "bad info reply" in text for robot in answers)


# -- the job store on its own (no zenoh) ------------------------------------------------------

def _store(root: Path, **kw: Any) -> Any:
    from urtune_bridge.jobs import JobStore

    return JobStore(root, **kw)


def _finished(store: Any, size: int = 0) -> Any:
    job = store.create({"joint": 2}, "st", "aa" * 32)
    store.finish(job, "done", {"result": {"pad": "x" * size}})
    return job


def test_the_store_drops_the_oldest_collected_by_bytes_and_never_an_uncollected_one(tmp_path: Path) -> None:
    from urtune_bridge.jobs import StoreFull

    store = _store(tmp_path / "jobs", max_jobs=100, max_bytes=9_000)
    a, b, c = (_finished(store, 3000) for _ in range(3))
    assert store.used_bytes() > 9000
    store.collect(b)
    store.collect(a)
    d = _finished(store, 3000)  # room: the oldest collected (a, finished first) is dropped
    assert store.get(a.id) is None and not (tmp_path / "jobs" / a.id).exists()
    assert store.get(b.id) and store.get(c.id) and store.get(d.id)
    e = _finished(store, 3000)  # b dropped next
    assert store.get(b.id) is None
    with pytest.raises(StoreFull, match="collect them"):  # c, d, e uncollected: never dropped
        store.create({}, "st")
    assert {j.id for j in store.jobs.values()} == {c.id, d.id, e.id}
    again = _store(tmp_path / "jobs", max_jobs=100, max_bytes=9_000)  # a restarted bridge knows the sizes
    assert again.used_bytes() == store.used_bytes() and set(again.jobs) == set(store.jobs)


def test_a_disk_that_fails_keeps_the_outcome_in_memory_until_collected(tmp_path: Path) -> None:
    store = _store(tmp_path / "jobs")
    job = store.create({"joint": 2}, "st", "aa" * 32)
    shutil.rmtree(job.dir)
    job.dir.write_text("a file now")
    store.finish(job, "done", {"result": {"pid": {"kp": 1.5}}})  # never raises
    assert not job.on_disk and "NotADirectoryError" in job.disk_error
    store.collect(job)
    assert json.loads(store.outcome(job))["result"]["pid"]["kp"] == 1.5  # still here: the disk never took it
    bad = tmp_path / "jobs" / "0123456789abcdef"
    bad.mkdir()
    (bad / "job.json").write_text("[" * 100_000)  # a corrupt record: skipped on load, no crash
    again = _store(tmp_path / "jobs")
    assert "0123456789abcdef" not in again.jobs


def test_an_unusable_jobs_directory_is_bad_input_at_start(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    r = subprocess.run(cli(*LTI, "bridge", "--robot", "x/r", "--listen", endpoint(free_port()),
                           "--jobs-dir", str(tmp_path / "f" / "jobs")), cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--jobs-dir" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_jobs_needs_no_commands_a_read_only_bridge_lists_reads_and_collects(tmp_path: Path, capsys: Any) -> None:
    """`jobs` only reads (issue 23, finding 8): an edge tune run under a bridge that allowed
    commands is listed, read and collected (the station's tune collected it already: again is
    no error) after the bridge is restarted read-only; the jobs lease it takes there can start
    no tune, command nothing, and its end stops nothing."""
    jobs = tmp_path / "jobs"
    ep = endpoint(free_port())
    with bridge_process(LTI, "ro/r1", "--listen", ep, "--allow-commands", "--jobs-dir", str(jobs)):
        s = raw_session(connect=(ep,))
        try:
            wait_alive(s, "ro/r1")
            assert main(_station(ep, "ro/r1", "-o", "edge=always", "tune", *short_args(tmp_path),
                                "--json", str(tmp_path / "edge.json"))) in (0, 3)
        finally:
            s.close()
    (job,) = [p.name for p in jobs.iterdir()]
    ep = endpoint(free_port())
    with bridge_process(LTI, "ro/r1", "--listen", ep, "--jobs-dir", str(jobs)) as bridge:  # read-only
        s = raw_session(connect=(ep,))
        try:
            wait_alive(s, "ro/r1")
            stops = status(s, "ro/r1")["counters"]["stops"]
            capsys.readouterr()
            rc_list = main(_station(ep, "ro/r1", "jobs"))
            listing = capsys.readouterr().out
            rc_result = main(_station(ep, "ro/r1", "jobs", "--result", job, "--json", str(tmp_path / "fetched.json")))

            async def start_and_command(d: ZenohDriver) -> tuple[bool, dict[str, Any]]:
                from urtune.messages import JointCommand

                ok, reply, _ = await d.tune_request({"op": "start", "spec": SPEC})
                assert d._signer is not None
                d._stream()
                payload = JointCommand(t=0.0, qd=(0.0, 0.3, 0.0, 0.0, 0.0, 0.0)).to_json()
                for _ in range(5):  # commands under the jobs lease: counted and dropped by the bridge
                    d._pub.put(payload, attachment=d._signer.attachment("command", payload, max(d._seq, 0)))
                await anyio.sleep(0.3)
                return ok, reply

            async def jobs_lease(d: ZenohDriver) -> Any:
                await d._acquire(observe_if_refused=False, jobs_only=True)
                return await start_and_command(d)

            async def as_jobs_station() -> Any:
                async with ZenohDriver(robot="ro/r1", connect=ep) as d:
                    return await jobs_lease(d)

            started, refusal = anyio.run(as_jobs_station)
            st = status(s, "ro/r1")
            rc_collect = main(_station(ep, "ro/r1", "jobs", "--collect", job))
        finally:
            s.close()
    err = capsys.readouterr().err
    assert rc_list == 0 and job in listing and "'done'" in listing, (listing, err)
    assert rc_result == 0, err
    edge, fetched = (json.loads((tmp_path / n).read_text()) for n in ("edge.json", "fetched.json"))
    assert fetched["pid"] == edge["pid"] and fetched["identification"] == edge["identification"]
    assert not started and refusal["error"] == "read_only", refusal
    counters = st.get("counters", {})
    assert counters["rejected_read_only"] >= 5 and counters["commands_accepted"] == 0, counters
    assert counters["stops"] == stops, counters  # a read-only bridge sends its robot nothing for a jobs lease
    assert rc_collect == 0 and json.loads((jobs / job / "job.json").read_text()).get("collected") is True, err
    assert "jobs (read-only) lease granted" in "".join(bridge.lines)
