"""Zenoh bridge over loopback: the state→command round trip at 500 Hz (p50, p99), the
lock-step cycle rate against the same driver run locally, the wall time of tuning a
fleet of N = 1, 2, 4, 8 sim bridges from one station (behind one zenoh router), and edge
execution: the station's CPU per real-time robot and the fleet wall time for N = 1, 2, 4,
8, 16 edge tunes, and remote real-time tunes of an RTDE-emulated robot under CPU load
against direct RTDE tunes.

    python benchmarks/bench_zenoh.py [--quick] [--fleet-driver sim|lti] [--skip-fleet]
                                     [--only edge-fleet|edge-rtde|edge-poll] [--edge-ns 1,2,4,8,16]

The round trip is measured by the bridge itself: from publishing state k to the arrival
of the command answering it (the client reads, runs a P controller, writes). Everything
talks to 127.0.0.2 only (never 127.0.0.1 nor port 7447), explicit endpoints, scouting off.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import anyio

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
#: The loopback address the benchmark binds and connects on.
HOST = "127.0.0.2"


def _port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def _ep(port: int) -> str:
    return f"tcp/{HOST}:{port}"


@contextlib.contextmanager
def _bridges(specs: list[tuple[list[str], str, list[str]]]) -> Iterator[list[subprocess.Popen[bytes]]]:
    procs = [
        subprocess.Popen([PY, "-m", "urtune", *drv, "bridge", "--robot", robot, *args], cwd=ROOT,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for drv, robot, args in specs
    ]
    try:
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def _session(**kw: Any) -> Any:
    from urtune_wire.session import SessionOptions, open_session

    return open_session(SessionOptions(**kw))


ROUTER = """
import json, sys, time, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"router"')
c.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("scouting/gossip/enabled", "false")
s = zenoh.open(c)
print("up", flush=True)
sys.stdin.read()  # until the benchmark closes our stdin
"""


@contextlib.contextmanager
def _router(endpoint: str) -> Iterator[None]:
    """A zenoh router in its own process (as on a real plant network)."""
    p = subprocess.Popen([PY, "-c", ROUTER, endpoint], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == "up"
        yield
    finally:
        if p.stdin:
            p.stdin.close()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()


def _wait_alive(s: Any, robots: list[str], timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    pending = set(robots)
    while pending and time.monotonic() < deadline:
        for r in list(pending):
            if any(x.ok is not None for x in s.liveliness().get(f"urtune/{r}/alive", timeout=0.5)):
                pending.discard(r)
        time.sleep(0.05)
    if pending:
        raise SystemExit(f"bridges not up: {sorted(pending)}")


def _status(s: Any, robot: str) -> dict[str, Any]:
    for r in s.get(f"urtune/{robot}/status", timeout=2):
        return json.loads(r.ok.payload.to_bytes())
    raise SystemExit("no status")


def round_trip(seconds: float, mode: str, via_router: bool) -> dict[str, Any]:
    """A real-time 500 Hz lti bridge; the client answers every state with a P command."""
    from urtune.messages import JointCommand
    from urtune_zenoh import ZenohDriver

    bport, rport = _port(), _port()
    if via_router:
        bridge_args, connect = ["--connect", _ep(rport)], _ep(rport)
    else:
        bridge_args, connect = ["--listen", _ep(bport)], _ep(bport)
    with contextlib.ExitStack() as stack:
        if via_router:
            stack.enter_context(_router(_ep(rport)))
        stack.enter_context(_bridges([(["--driver", "lti", "-o", "realtime=true"], "bench/rt", [*bridge_args, "--allow-commands"])]))
        s = _session(mode="client" if via_router else "peer", connect=(connect,))  # a peer retries until the bridge is up
        _wait_alive(s, ["bench/rt"])

        async def run() -> dict[str, Any]:
            async with ZenohDriver(robot="bench/rt", connect=connect, mode=mode) as drv:
                t_end = time.monotonic() + seconds
                n = 0
                while time.monotonic() < t_end:
                    st = await drv.read()
                    u = 0.5 * (0.05 - st.qd[1])
                    await drv.write(JointCommand(st.t, (0.0, u, 0.0, 0.0, 0.0, 0.0)))
                    n += 1
                await anyio.sleep(0.05)
                stat = _status(s, "bench/rt")
                return {"cycles": n, "dropped": drv.dropped_states, **stat["round_trip"],
                        "rate_hz": n / seconds}

        out = anyio.run(run)
        s.close()
    return out


def lockstep_rate(cycles: int, driver: list[str]) -> dict[str, float]:
    """Cycles per second of a remote lock-step driver versus the same driver in process."""
    from urtune.messages import JointCommand
    from urtune.engine.registry import DRIVERS, load
    from urtune_zenoh import ZenohDriver

    port = _port()
    with _bridges([(driver, "bench/ls", ["--listen", _ep(port), "--allow-commands"])]):
        s = _session(mode="peer", connect=(_ep(port),))
        _wait_alive(s, ["bench/ls"])
        s.close()

        async def loop(drv: Any) -> float:
            async with drv:
                st = await drv.read()
                t0 = time.perf_counter()
                for _ in range(cycles):
                    await drv.write(JointCommand(st.t, (0.0, 0.01, 0.0, 0.0, 0.0, 0.0)))
                    st = await drv.read()
                return cycles / (time.perf_counter() - t0)

        remote = anyio.run(loop, ZenohDriver(robot="bench/ls", connect=_ep(port)))
    local = anyio.run(loop, load(DRIVERS, driver[1])())
    return {"remote_hz": remote, "local_hz": local}


def fleet(ns: list[int], driver: str, periods: int) -> list[dict[str, Any]]:
    """Wall time of `urtune --driver zenoh --robot 'fleet/*' tune` with N bridges up."""
    rows = []
    t0 = time.perf_counter()
    subprocess.run([PY, "-m", "urtune", "--driver", driver, "tune", "--periods", str(periods), "--json", os.devnull],
                   cwd=ROOT, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    local = time.perf_counter() - t0
    for n in ns:
        rport = _port()
        robots = [f"fleet/r{i}" for i in range(n)]
        with _router(_ep(rport)), _bridges([(["--driver", driver], r, ["--connect", _ep(rport), "--allow-commands"]) for r in robots]):
            probe = _session(mode="client", connect=(_ep(rport),))
            _wait_alive(probe, robots)
            probe.close()
            out = ROOT / f".bench_fleet_{n}.json"
            t0 = time.perf_counter()
            rc = subprocess.call([PY, "-m", "urtune", "--driver", "zenoh", "--robot", "fleet/*", "--connect", _ep(rport),
                                  "tune", "--periods", str(periods), "--json", str(out)],
                                 cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            wall = time.perf_counter() - t0
            res = json.loads(out.read_text())
            out.unlink()
            res = res if isinstance(res, list) else [res]
            ok = sum(1 for r in res if "pid" in r)
        rows.append({"n": n, "wall_s": wall, "ok": ok, "rc": rc, "local_single_s": local})
    return rows


#: runs the CLI with the heavy imports done before the clock starts, so the CPU figure is
#: the run's own (zenoh's threads included: process time counts every thread)
STATION = """
import json, sys, time
import numpy, scipy.signal, pydantic, zenoh
import urtune.app.cli, urtune.engine.experiment, urtune.method.identify, urtune_zenoh, urtune_bridge.bridge
c0, w0 = time.process_time(), time.perf_counter()
rc = urtune.app.cli.main(sys.argv[2:])
cpu, wall = time.process_time() - c0, time.perf_counter() - w0
with open(sys.argv[1], "w") as fh:
    json.dump({"rc": rc, "cpu_s": cpu, "wall_s": wall}, fh)
"""


def _station(argv: list[str], tag: str) -> dict[str, Any]:
    """Run the station CLI in a child; its in-run CPU and wall, and the whole process's CPU."""
    out = ROOT / f".bench_station_{tag}.json"
    p = subprocess.Popen([PY, "-c", STATION, str(out), *argv], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, ru = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    d = json.loads(out.read_text())
    out.unlink()
    d["process_cpu_s"] = ru.ru_utime + ru.ru_stime
    return d


def edge_fleet(ns: list[int], rate: int, periods: int, edge: str = "auto") -> list[dict[str, Any]]:
    """N lti bridges served in real time (paced to the wall clock at `rate` Hz) behind one
    router; one station tunes them all (`--robot 'edge/*'`), at the edge or (edge=never)
    cycle by cycle from the station."""
    import tempfile

    rows = []
    for n in ns:
        rport = _port()
        robots = [f"edge/r{i}" for i in range(n)]
        with tempfile.TemporaryDirectory() as tmp, _router(_ep(rport)), \
                _bridges([(["--driver", "lti", "-o", f"rate={rate}", "--no-record"], r,
                           ["--connect", _ep(rport), "--allow-commands", "--realtime", "--jobs-dir", f"{tmp}/{i}"])
                          for i, r in enumerate(robots)]):
            probe = _session(mode="client", connect=(_ep(rport),))
            _wait_alive(probe, robots)
            probe.close()
            res_path = ROOT / f".bench_edge_{n}.json"
            d = _station(["--driver", "zenoh", "--robot", "edge/*", "--connect", _ep(rport), "-o", f"edge={edge}",
                          "tune", "--periods", str(periods), "--json", str(res_path)], f"fleet{n}")
            res = json.loads(res_path.read_text()) if res_path.exists() else []
            res_path.unlink(missing_ok=True)
        res = res if isinstance(res, list) else [res]
        d.update(n=n, ok=sum(1 for r in res if "pid" in r), kps=[r["pid"]["kp"] for r in res if "pid" in r],
                 errors=[r.get("error", r.get("aborted", ""))[:80] for r in res if "pid" not in r],
                 cpu_per_robot=d["cpu_s"] / (d["wall_s"] * n), process_cpu_per_robot=d["process_cpu_s"] / (d["wall_s"] * n))
        rows.append(d)
    return rows


HOG = "while True: pass"
#: the emulated arm's options (`--emu-noise off`: noise and Coulomb friction off, as in
#: tests/drivers/test_rtde_interop.py, so the spread left is the transport's and the host's)
EMU_OPTS: list[str] = []
#: under two CPU hogs on a shared 2-core machine the emulator (a Python process at 500 Hz)
#: takes longer than the defaults to arm its program and now and then pauses a package for
#: over 100 ms; both paths, direct and at the edge, get the same allowance
RTDE_OPTS = ["-o", "arm_timeout=15", "-o", "connect_timeout=15", "-o", "package_timeout=0.5"]
#: a fixed test frequency and no multisine survey: the comparison is of the transport, not
#: of the method's choice of ω̄ (whose survey the emulated noise sometimes refuses)
# a fixed ω̄ (the comparison is of the path, not of the choice of ω̄) and room in the excursion
# for the sine to start again when its transient runs late commands
RTDE_SPEC = {"omega": 22.0, "limits": {"max_excursion": 0.3}}
RTDE_TUNE: list[str] = []  # set by edge_rtde: ["--spec", <a file holding RTDE_SPEC>]


def edge_rtde(runs: int, hogs: int, host: str = "127.0.0.51", old_path: bool = True) -> dict[str, Any]:
    """`urtune emulate` as the robot; `runs` direct RTDE tunes, then a bridge on the robot
    and `runs` remote tunes from a station through it (at the edge), all while `hogs`
    CPU-bound processes run; optionally one remote tune the old way (cycle by cycle)."""
    import tempfile

    emu = subprocess.Popen([PY, "-m", "urtune", *EMU_OPTS, "emulate", "--bind", host, "--quiet"], cwd=ROOT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    load = [subprocess.Popen([PY, "-c", HOG]) for _ in range(hogs)]
    out: dict[str, Any] = {"direct": [], "edge": [], "old": []}

    def tune(argv: list[str], tag: str) -> dict[str, Any]:
        path = ROOT / f".bench_rtde_{tag}.json"
        d = _station([*argv, "tune", "--yes", *RTDE_TUNE, "--json", str(path)], tag)
        res = json.loads(path.read_text()) if path.exists() else {}
        path.unlink(missing_ok=True)
        d["kp"] = (res.get("pid") or {}).get("kp") if isinstance(res, dict) else None
        d["reasons"] = [x[:70] for x in (res.get("verdict") or {}).get("reasons", [])] if isinstance(res, dict) else []
        d["late_sine"] = ((res.get("identification") or {}).get("diagnostics") or {}).get("disturbed_samples") \
            if isinstance(res, dict) else None
        d["error"] = (res.get("aborted") or res.get("error") or "") if isinstance(res, dict) else ""
        return d

    try:
        time.sleep(3.0)  # the emulator is up
        with tempfile.TemporaryDirectory() as tmp:
            spec = Path(tmp) / "spec.json"
            spec.write_text(json.dumps(RTDE_SPEC))
            RTDE_TUNE[:] = ["--spec", str(spec)]
            for i in range(runs):  # interleaved, so the machine's drift hits both paths alike
                # both paths record the session (a real robot is recorded by default; the edge records next to it)
                out["direct"].append(tune(["--driver", "rtde", "--host", host, "--record", f"{tmp}/direct{i}.mcap", *RTDE_OPTS],
                                          f"direct{i}"))
                print(f"  direct {i}: {out['direct'][-1]}", file=sys.stderr, flush=True)
                port = _port()
                with _bridges([(["--driver", "rtde", "--host", host, *RTDE_OPTS], "bench/ur",
                                ["--listen", _ep(port), "--allow-commands", "--jobs-dir", f"{tmp}/jobs"])]):
                    probe = _session(mode="peer", connect=(_ep(port),))
                    _wait_alive(probe, ["bench/ur"])
                    probe.close()
                    station = ["--driver", "zenoh", "--robot", "bench/ur", "--connect", _ep(port)]
                    out["edge"].append(tune(station, f"edge{i}"))
                    print(f"  edge {i}: {out['edge'][-1]}", file=sys.stderr, flush=True)
                    if old_path and i == runs - 1:
                        out["old"].append(tune([*station, "-o", "edge=never"], "old"))
                        print(f"  old path: {out['old'][-1]}", file=sys.stderr, flush=True)
    finally:
        for p in [*load, emu]:
            p.send_signal(signal.SIGTERM)
        for p in [*load, emu]:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    return out


def edge_poll(periods: int, driver: list[str]) -> dict[str, Any]:
    """A lock-step bridge runs a virtual-time edge tune (`-o edge=always`); a station asks
    for the job's outcome over and over while it computes: the request round trip shows
    whether the bridge's serving loop keeps answering (it runs the tune off that loop)."""
    import tempfile

    from urtune.spec import TuneSpec
    from urtune_zenoh import ZenohDriver

    port = _port()
    with tempfile.TemporaryDirectory() as tmp, \
            _bridges([(driver, "bench/poll", ["--listen", _ep(port), "--allow-commands", "--jobs-dir", tmp])]):
        s = _session(connect=(_ep(port),))
        try:
            _wait_alive(s, ["bench/poll"])
        finally:
            s.close()
        state_before = os.environ.get("XDG_STATE_HOME")
        os.environ["XDG_STATE_HOME"] = tmp  # the station's owner keys: not the user's

        async def run() -> dict[str, Any]:
            async with ZenohDriver(robot="bench/poll", connect=_ep(port), timeout=5.0) as d:
                await d._acquire(observe_if_refused=False)
                ok, reply, _ = await d.tune_request({"op": "start", "spec": TuneSpec(periods=periods, step=0).model_dump(mode="json")})
                edge, rtts, state, t0 = d.edge_client(), [], "running", time.monotonic()
                while state == "running":
                    t = time.monotonic()
                    state = (await edge.outcome(reply["job"]))["state"]
                    rtts.append(time.monotonic() - t)
                return {"tune_s": time.monotonic() - t0, "polls": len(rtts), "p50_ms": statistics.median(rtts) * 1e3,
                        "p99_ms": sorted(rtts)[int(0.99 * (len(rtts) - 1))] * 1e3, "max_ms": max(rtts) * 1e3, "state": state}

        try:
            return anyio.run(run)
        finally:
            if state_before is None:
                os.environ.pop("XDG_STATE_HOME", None)
            else:
                os.environ["XDG_STATE_HOME"] = state_before


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--fleet-driver", default="sim", choices=("sim", "lti"))
    ap.add_argument("--skip-fleet", action="store_true")
    ap.add_argument("--only", choices=("edge-fleet", "edge-rtde", "edge-poll"), help="run only this part")
    ap.add_argument("--edge-ns", default="1,2,4,8,16", help="fleet sizes for the edge benchmark")
    ap.add_argument("--edge-rate", type=int, default=500, help="control rate of the edge fleet's robots, Hz")
    ap.add_argument("--emu-noise", choices=("on", "off"), default="on", help="the RTDE emulator's noise and Coulomb friction")
    a = ap.parse_args()
    if a.emu_noise == "off":
        EMU_OPTS[:] = ["-o", "noise_std=0", "-o", "coulomb=0"]
    if a.only == "edge-fleet":
        return _print_edge_fleet(a)
    if a.only == "edge-rtde":
        return _print_edge_rtde(a)
    if a.only == "edge-poll":
        return _print_edge_poll(a)
    secs = 3.0 if a.quick else 10.0
    reps = 1 if a.quick else 3
    print(f"state→command round trip, real-time lti bridge at 500 Hz, {secs:g} s per run, median of {reps} runs")
    print("| path | p50 ms | p99 ms | max ms | cycles/s | states skipped |")
    print("|---|---|---|---|---|---|")
    for label, mode, router in (("direct, client mode", "client", False), ("direct, peer mode", "peer", False),
                                ("via a zenoh router", "client", True)):
        runs = [round_trip(secs, mode, router) for _ in range(reps)]
        med = {k: statistics.median(r[k] for r in runs) for k in ("p50_ms", "p99_ms", "max_ms", "rate_hz", "dropped")}
        print(f"| {label} | {med['p50_ms']:.3f} | {med['p99_ms']:.3f} | {med['max_ms']:.2f} | {med['rate_hz']:.0f} | {med['dropped']:.0f} |", flush=True)
    cycles = 2000 if a.quick else 10000
    print(f"\nlock-step cycle rate, {cycles} cycles (read+write), remote over loopback vs local, median of {reps}")
    print("| driver | remote cycles/s | local cycles/s | local/remote |")
    print("|---|---|---|---|")
    for drv in (["--driver", "lti"], ["--driver", "sim"]):
        runs = [lockstep_rate(cycles, drv) for _ in range(reps)]
        r, l = statistics.median(x["remote_hz"] for x in runs), statistics.median(x["local_hz"] for x in runs)
        print(f"| {drv[1]} | {r:.0f} | {l:.0f} | {l / r:.1f} |", flush=True)
    if not a.skip_fleet:
        periods = 6 if a.quick else 30
        ns = [1, 2, 4] if a.quick else [1, 2, 4, 8]
        print(f"\nfleet tuning wall time: `urtune --driver zenoh --robot 'fleet/*' tune --periods {periods}`, "
              f"N {a.fleet_driver} bridges behind one router (all on this 2-core machine)")
        print("| N | wall s | robots tuned | wall / N | local single tune s |")
        print("|---|---|---|---|---|")
        for row in fleet(ns, a.fleet_driver, periods):
            print(f"| {row['n']} | {row['wall_s']:.1f} | {row['ok']}/{row['n']} | {row['wall_s'] / row['n']:.1f} | "
                  f"{row['local_single_s']:.1f} |", flush=True)
    _print_edge_fleet(a)
    _print_edge_rtde(a)
    _print_edge_poll(a)
    return 0


def _print_edge_poll(a: argparse.Namespace) -> int:
    reps = 1 if a.quick else 3
    print(f"\nrequests answered during a virtual-time edge tune (lock-step bridge, -o edge=always): a station asks for "
          f"the outcome back to back while the tune computes; median of {reps} runs; load average {os.getloadavg()[0]:.2f}")
    print("| driver | periods | tune s | requests answered while running | p50 ms | p99 ms | max ms |")
    print("|---|---|---|---|---|---|---|")
    for drv, periods in ((["--driver", "lti"], 200), (["--driver", "sim"], 30)):
        runs = [edge_poll(periods, drv) for _ in range(reps)]
        med = {k: statistics.median(r[k] for r in runs) for k in ("tune_s", "polls", "p50_ms", "p99_ms", "max_ms")}
        print(f"| {drv[1]} | {periods} | {med['tune_s']:.1f} | {med['polls']:.0f} | {med['p50_ms']:.1f} | "
              f"{med['p99_ms']:.1f} | {med['max_ms']:.0f} |", flush=True)
    return 0


def _print_edge_fleet(a: argparse.Namespace) -> int:
    ns = [int(x) for x in a.edge_ns.split(",")] if not a.quick else [1, 2]
    periods = 6 if a.quick else 30
    print(f"\nedge tunes: `urtune --driver zenoh --robot 'edge/*' tune --periods {periods}`, N lti bridges served in real "
          f"time at {a.edge_rate} Hz behind one router (all on this 2-core machine); station CPU = the run's process "
          "time (imports excluded) / (wall × N)")
    print("| N | path | wall s | wall / wall(N=1) | robots tuned | station CPU per robot | whole process, per robot |")
    print("|---|---|---|---|---|---|---|")
    base = None
    for row in edge_fleet(ns, a.edge_rate, periods):
        base = base or row["wall_s"]
        print(f"| {row['n']} | edge | {row['wall_s']:.2f} | {row['wall_s'] / base:.2f} | {row['ok']}/{row['n']} | "
              f"{100 * row['cpu_per_robot']:.2f} % | {100 * row['process_cpu_per_robot']:.2f} % |"
              + (f" {row['errors']}" if row["errors"] else ""), flush=True)
    for row in edge_fleet([1], a.edge_rate, periods, edge="never"):
        print(f"| {row['n']} | cycle by cycle (edge=never) | {row['wall_s']:.2f} | {row['wall_s'] / (base or 1):.2f} | "
              f"{row['ok']}/{row['n']} | {100 * row['cpu_per_robot']:.2f} % | {100 * row['process_cpu_per_robot']:.2f} % |"
              + (f" {row['errors']}" if row["errors"] else ""), flush=True)
    return 0


def _print_edge_rtde(a: argparse.Namespace) -> int:
    runs = 1 if a.quick else 3
    print(f"\nRTDE-emulated robot, {runs} direct tunes and {runs} remote tunes through its bridge (at the edge), "
          "interleaved, and one the old way (cycle by cycle), with two CPU-bound processes running; "
          f"load average before: {os.getloadavg()[0]:.2f}; emulator options: {' '.join(EMU_OPTS) or 'defaults'}")
    out = edge_rtde(runs, 2)
    kps = [r["kp"] for r in out["direct"] if r["kp"]]
    ref = statistics.median(kps) if kps else float("nan")
    print("| run | exit | Kp | Kp vs median direct | wall s | station CPU s | late sine samples | verdict |")
    print("|---|---|---|---|---|---|---|---|")
    for kind in ("direct", "edge", "old"):
        for i, r in enumerate(out[kind]):
            kp = f"{r['kp']:.4f}" if r["kp"] else "-"
            dev = f"{100 * (r['kp'] / ref - 1):+.1f} %" if r["kp"] else (r["error"][:60] or "failed")
            why = "; ".join(r.get("reasons") or []) or ("accepted" if r["rc"] == 0 else "-")
            print(f"| {kind} {i + 1} | {r['rc']} | {kp} | {dev} | {r['wall_s']:.1f} | {r['cpu_s']:.2f} | "
                  f"{r.get('late_sine')} | {why} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
