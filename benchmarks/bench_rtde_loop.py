"""CPU per 500 Hz RTDE cycle against `urtune emulate`, side by side: a plain blocking Python
socket loop (receive a package, send the input registers: the floor of any Python client),
ur_rtde's `RTDEReceiveInterface` (its C++ receive thread; receive only), and urtune's
`RtdeDriver` (receive + send, armed: the control program running, every check on).

Each client runs in a process of its own (its CPU time alone, `time.process_time`, over the
measured cycles only, after connecting and arming), in rounds A B C A B C … against one
emulator, so a drift in the host's load touches all three alike; medians are reported.
Latency is a data package's arrival to the command written (plain and urtune).

    python benchmarks/bench_rtde_loop.py [--seconds 10] [--rounds 3] [--json out.json]
        [--baseline OTHER_PYTHON]   # also urtune's driver as another checkout's interpreter imports it
        [--event-loop]              # also the receive through the event loop's socket primitive
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from emulator_process import start_emulator  # benchmarks/, the script's own directory

HOST = "127.0.0.41"
VARIANTS = ("plain", "ur_rtde", "urtune")
OPTIONAL = ("event_loop",)
OUTPUTS = ["timestamp", "actual_q", "actual_qd", "actual_current", "target_qd", "robot_mode", "safety_mode",
           "runtime_state", "joint_mode", "speed_scaling", "target_speed_fraction",
           "output_int_register_24", "output_int_register_25", "input_int_register_25"]
INPUTS = [f"input_double_register_{24 + i}" for i in range(6)] + ["input_int_register_24", "input_int_register_25"]


def _latency(lat: list[float]) -> dict[str, float]:
    lat = sorted(x * 1e3 for x in lat)
    if not lat:
        return {}
    return {"latency_ms_p50": lat[len(lat) // 2], "latency_ms_p99": lat[min(int(0.99 * len(lat)), len(lat) - 1)],
            "latency_ms_max": lat[-1]}


def plain(host: str, seconds: float) -> dict[str, Any]:
    """The floor: one blocking socket, the driver's recipes, receive → unpack → pack → send."""
    from urtune_rtde import protocol as p
    from urtune_rtde.protocol import PackageType as T

    sock = socket.create_connection((host, 30004), timeout=2.0)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    reader = p.PackageReader()
    pending: list[tuple[int, bytes]] = []

    def reply(ptype: int) -> bytes:
        while True:
            while pending:
                t, payload = pending.pop(0)
                if t == ptype:
                    return payload
            pending.extend(reader.feed(sock.recv(65536)))

    sock.sendall(p.encode(T.REQUEST_PROTOCOL_VERSION, p.encode_u16(2)))
    reply(T.REQUEST_PROTOCOL_VERSION)
    sock.sendall(p.encode(T.CONTROL_PACKAGE_SETUP_OUTPUTS, p.encode_setup_outputs(500.0, OUTPUTS)))
    rid, types = p.decode_setup_reply(reply(T.CONTROL_PACKAGE_SETUP_OUTPUTS))
    out = p.Recipe(rid, tuple(OUTPUTS), tuple(types))
    sock.sendall(p.encode(T.CONTROL_PACKAGE_SETUP_INPUTS, p.encode_names(INPUTS)))
    rid, types = p.decode_setup_reply(reply(T.CONTROL_PACKAGE_SETUP_INPUTS))
    inp = p.Recipe(rid, tuple(INPUTS), tuple(types))
    sock.sendall(p.encode(T.CONTROL_PACKAGE_START))
    reply(T.CONTROL_PACKAGE_START)
    n = int(seconds * 500)
    lat: list[float] = []
    hb = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        while not pending:
            pending.extend(reader.feed(sock.recv(65536)))
        arrival = time.perf_counter()
        v = out.unpack(pending.pop()[1])
        pending.clear()
        hb += 1
        w = 0.05 * math.sin(22.0 * v[0])
        sock.sendall(inp.pack([0.0, 0.0, 0.0, 0.0, 0.0, w, hb, 0]))
        lat.append(time.perf_counter() - arrival)
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    sock.close()
    return {"cycles": n, "cpu_s": cpu, "wall_s": wall, **_latency(lat)}


def ur_rtde(host: str, seconds: float) -> dict[str, Any]:
    """ur_rtde's receive interface: its own thread receives every package (58 variables)."""
    import rtde_receive

    r = rtde_receive.RTDEReceiveInterface(host)
    time.sleep(0.5)
    t_first = r.getTimestamp()
    t0, c0 = time.perf_counter(), time.process_time()
    time.sleep(seconds)
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    n = int(round((r.getTimestamp() - t_first) * 500)) or int(seconds * 500)
    r.disconnect()
    return {"cycles": n, "cpu_s": cpu, "wall_s": wall}


def urtune(host: str, seconds: float, secondary_port: int) -> dict[str, Any]:
    """urtune's driver, armed, a small sine on the wrist (what a test does per cycle)."""
    import anyio

    from urtune.messages import JointCommand
    from urtune_rtde import RtdeDriver

    async def go() -> dict[str, Any]:
        d = RtdeDriver(host=host, secondary_port=secondary_port)  # the defaults a tune runs with
        async with d:
            s = await d.read()
            await d.write(JointCommand(s.t, (0.0,) * 6))  # arm: the control program starts
            s = await d.read()
            d.latencies.clear()
            n = int(seconds / d.info.period)
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(n):
                w = 0.05 * math.sin(22.0 * s.t)
                await d.write(JointCommand(s.t, (0.0, 0.0, 0.0, 0.0, 0.0, w)))
                s = await d.read()
                if s.fault:
                    raise RuntimeError(s.fault)
            cpu, wall = time.process_time() - c0, time.perf_counter() - t0
            st = d.stats()
        return {"cycles": n, "cpu_s": cpu, "wall_s": wall, "missed": st["missed_cycles"], "late": st["late_cycles"],
                **_latency(list(d.latencies))}

    return anyio.run(go)


def event_loop(host: str, seconds: float, secondary_port: int) -> dict[str, Any]:
    """The design not taken, for comparison: urtune's driver with its receive waiting in the
    event loop (`anyio.wait_readable` on the non-blocking socket, a cancel scope for the
    deadline) instead of blocking in the kernel."""
    import anyio

    from urtune_rtde.client import RtdeClient

    async def receive(self: RtdeClient, *, newest: bool = False) -> list[Any]:
        values = self._take(newest)
        while values is None:
            try:
                self._fill(0.0)
            except TimeoutError:
                with anyio.fail_after(self.deadline):
                    await anyio.wait_readable(self.sock)
                continue
            values = self._take(newest)
        return values

    RtdeClient.receive = receive  # type: ignore[method-assign]
    return urtune(host, seconds, secondary_port)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="measured seconds per client and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=None)
    ap.add_argument("--baseline", metavar="PYTHON", help="also run urtune's driver with this interpreter "
                    "(another checkout's venv: before/after side by side)")
    ap.add_argument("--event-loop", action="store_true", help="also urtune's driver receiving through the event "
                    "loop's socket primitive (the design not taken)")
    ap.add_argument("--variant", choices=VARIANTS + OPTIONAL, help=argparse.SUPPRESS)  # one client, in this process
    ap.add_argument("--secondary-port", type=int, default=0, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.variant:
        res = {"plain": lambda: plain(HOST, a.seconds), "ur_rtde": lambda: ur_rtde(HOST, a.seconds),
               "urtune": lambda: urtune(HOST, a.seconds, a.secondary_port),
               "event_loop": lambda: event_loop(HOST, a.seconds, a.secondary_port)}[a.variant]()
        print(json.dumps(res))
        return 0
    variants = [(v, sys.executable) for v in VARIANTS] + ([("event_loop", sys.executable)] if a.event_loop else [])
    variants += [("urtune", a.baseline)] if a.baseline else []
    label = {i: "baseline" if python != sys.executable else v for i, (v, python) in enumerate(variants)}
    runs: dict[str, list[dict[str, Any]]] = {label[i]: [] for i in range(len(variants))}
    with tempfile.TemporaryDirectory() as tmp:
        proc, ports = start_emulator(tmp, HOST, "--backend", "kinematic", "--dashboard-port", "0")
        try:
            for r in range(a.rounds):
                for i, (v, python) in enumerate(variants):
                    out = subprocess.run([python, __file__, "--variant", v, "--seconds", str(a.seconds),
                                          "--secondary-port", str(ports["secondary_port"])],
                                         capture_output=True, text=True, timeout=a.seconds * 4 + 60)
                    if out.returncode:
                        raise RuntimeError(f"{label[i]}: {out.stderr[-2000:]}")
                    res = json.loads(out.stdout.strip().splitlines()[-1])
                    res["cpu_us_per_cycle"] = res["cpu_s"] / res["cycles"] * 1e6
                    runs[label[i]].append(res)
                    print(f"  round {r + 1} {label[i]:8s} {res['cpu_us_per_cycle']:6.0f} µs CPU/cycle"
                          + (f", latency p50 {res['latency_ms_p50']:.3f} ms p99 {res['latency_ms_p99']:.3f} ms"
                             if "latency_ms_p50" in res else ""), flush=True)
        finally:
            proc.send_signal(2)
            proc.communicate(timeout=30)
    load = os.getloadavg()
    summary = {v: {k: statistics.median(x[k] for x in rs) for k in rs[0] if isinstance(rs[0][k], (int, float))}
               for v, rs in runs.items()}
    print(f"CPU per 500 Hz cycle against the emulator, median of {a.rounds} rounds of {a.seconds:g} s "
          f"(load average {load[0]:.1f} on {os.cpu_count()} cores):")
    for v in runs:
        s = summary[v]
        lat = (f"   latency p50 {s['latency_ms_p50']:.3f} ms, p99 {s['latency_ms_p99']:.3f} ms"
               if "latency_ms_p50" in s else "   (receive only)")
        print(f"  {v:8s} {s['cpu_us_per_cycle']:6.0f} µs{lat}")
    if a.json:
        Path(a.json).write_text(json.dumps({"summary": summary, "runs": runs, "load": load}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
