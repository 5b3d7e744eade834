"""RTDE driver against `urtune emulate` (a subprocess, loopback) at 500 Hz: latency from a
data package's arrival to the command being written (p50, p99, max), missed and late
cycles, and the encode/decode time per package. With `--tunes N`: N whole direct tunes
(`urtune --driver rtde tune`) against the emulator at grace 0, optionally while `--load K`
CPU-bound jobs run, reporting how many finished and the late/missed cycles per phase
(`--design-thread` computes the design in a thread instead of the forked child, to compare).

    python benchmarks/bench_rtde.py [--seconds 60] [--quick] [--backend sim|kinematic]
    python benchmarks/bench_rtde.py --tunes 5 --load 2 [--design-thread]
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

import anyio

from emulator_process import start_emulator  # benchmarks/, the script's own directory

from urtune.messages import JointCommand
from urtune_rtde import RtdeDriver
from urtune_rtde.protocol import PackageReader, Recipe
from urtune_rtde.variables import outputs_for

HOST = "127.0.0.40"
#: extra RTDE driver options for the whole tunes (--driver-option KEY=VALUE)
EXTRA: list[str] = []


def codec_times() -> dict[str, float]:
    """µs per pack / unpack for the driver's recipe and a 58-variable (ur_rtde-like) one."""
    out5 = outputs_for((5, 11))
    ours = ["timestamp", "actual_q", "actual_qd", "actual_current", "target_qd", "robot_mode", "safety_mode",
            "runtime_state", "joint_mode", "speed_scaling", "output_int_register_24", "output_int_register_25"]
    big = [n for n in out5 if not n.startswith(("output_bit_register_", "input_"))][:58]
    res = {}
    for name, names in (("driver recipe", ours), ("58 variables", big)):
        r = Recipe(1, tuple(names), tuple(out5[n] for n in names))
        vals = r.unpack(r.pack([_zero(out5[n]) for n in names])[3:])
        pkg = r.pack(vals)
        payload = pkg[3:]
        n = 20000
        res[f"{name}: encode µs"] = timeit.timeit(lambda: r.pack(vals), number=n) / n * 1e6  # noqa: B023  (timed at once)
        res[f"{name}: decode µs"] = timeit.timeit(lambda: r.unpack(payload), number=n) / n * 1e6  # noqa: B023
        reader = PackageReader()
        res[f"{name}: split+decode µs"] = timeit.timeit(
            lambda: [r.unpack(p) for _, p in reader.feed(pkg)], number=n) / n * 1e6  # noqa: B023
        res[f"{name}: bytes"] = len(pkg)
    return res


def _zero(t: str):
    return {"VECTOR3D": (0.0,) * 3, "VECTOR6D": (0.0,) * 6, "VECTOR6INT32": (0,) * 6,
            "VECTOR6UINT32": (0,) * 6, "DOUBLE": 0.0, "BOOL": False}.get(t, 0)


async def loop(seconds: float, secondary_port: int) -> dict:
    d = RtdeDriver(host=HOST, secondary_port=secondary_port)
    async with d:
        s = await d.read()
        await d.write(JointCommand(s.t, (0.0,) * 6))  # arm (program upload) before measuring
        s = await d.read()
        d.latencies.clear()
        d.missed = 0
        assert d.rtde is not None
        d.rtde.late = 0
        n = int(seconds / d.info.period)
        t0 = time.perf_counter()
        for _ in range(n):
            w = 0.05 * math.sin(22.0 * s.t)  # a small sine on the wrist, like a test
            await d.write(JointCommand(s.t, (0.0, 0.0, 0.0, 0.0, 0.0, w)))
            s = await d.read()
            if s.fault:
                raise RuntimeError(s.fault)
        wall = time.perf_counter() - t0
        st = d.stats()
    st.update(cycles=n, wall_s=wall, realtime_ratio=wall / (n * d.info.period))
    return st


def _emulator(tmp: str, backend: str) -> tuple[subprocess.Popen, dict]:
    return start_emulator(tmp, HOST, "--backend", backend, "--dashboard-port", "0")


def tunes(n: int, load: int, design_thread: bool, backend: str, paper: bool = False) -> dict:
    """N direct tunes against a grace-0 emulator while `load` busy loops run (`paper`: the
    paper's test at rest at ω̄ = 22 rad/s, without the frequency survey)."""
    import os
    import statistics

    env = dict(os.environ, **({"URTUNE_DESIGN_THREAD": "1"} if design_thread else {}))
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(load)]
    runs = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            proc, ports = _emulator(tmp, backend)
            config: list[str] = []
            if paper:
                (Path(tmp) / "paper.toml").write_text("[tune]\nomega = 22.0\nsurvey = false\noffset = 0.0\n")
                config = ["--config", str(Path(tmp) / "paper.toml")]
            try:
                for i in range(n):
                    out = Path(tmp) / f"r{i}.json"
                    t0 = time.perf_counter()
                    r = subprocess.run([sys.executable, "-m", "urtune", *config, "--driver", "rtde", "--host", HOST,
                                        "--secondary-port", str(ports["secondary_port"]), *EXTRA, "--no-record", "tune",
                                        "--yes", "--json", str(out)], capture_output=True, text=True, env=env)
                    res = json.loads(out.read_text()) if out.exists() else {}
                    timing = res.get("timing", {})
                    pid = res.get("pid") or {}
                    rounds = [((res.get("validation") or {}).get(m) or {}).get("round", 1) for m in ("default", "pid")]
                    runs.append({"rc": r.returncode, "wall_s": time.perf_counter() - t0,
                                 "sine_restarts": sum(k.startswith("sine_late") for k in res.get("records", {})),
                                 "repeated_rounds": max(rounds) - 1,
                                 "kp": pid.get("kp"), "ti": pid.get("ti"), "td": pid.get("td"), "omega": res.get("omega"),
                                 "late_sine_samples": (res.get("identification") or {}).get("diagnostics", {}).get("disturbed_samples"),
                                 "phases": timing.get("phases", {}),
                                 "why": r.stderr.strip().splitlines()[-1][:160] if r.returncode else ""})
                    print(f"  tune {i + 1}: exit {r.returncode}, Kp {runs[-1]['kp']}, ω̄ {runs[-1]['omega']}, "
                          f"sine restarts {runs[-1]['sine_restarts']}, repeated validation rounds "
                          f"{runs[-1]['repeated_rounds']}, late/missed "
                          + ", ".join(f"{k} {v['late']}/{v['missed']}" for k, v in runs[-1]["phases"].items())
                          + (f"  ({runs[-1]['why']})" if runs[-1]["why"] else ""), flush=True)
            finally:
                proc.send_signal(2)
                emu_log = proc.communicate(timeout=30)[1]
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    phases = sorted({k for r in runs for k in r["phases"]})
    med = {k: {"late": statistics.median(r["phases"][k]["late"] for r in runs if k in r["phases"]),
               "cycles": statistics.median(r["phases"][k]["cycles"] for r in runs if k in r["phases"])}
           for k in phases}
    return {"finished": sum(r["rc"] in (0, 3) for r in runs), "accepted": sum(r["rc"] == 0 for r in runs),
            "sine_restarts": sum(r["sine_restarts"] for r in runs),
            "tunes_with_restart": sum(r["sine_restarts"] > 0 for r in runs),
            "repeated_rounds": sum(r["repeated_rounds"] for r in runs),
            "tunes_with_repeat": sum(r["repeated_rounds"] > 0 for r in runs),
            "load_average": os.getloadavg()[0],
            "runs": n, "load_jobs": load, "test": "paper (ω̄ 22, no survey)" if paper else "default",
            "design": "thread" if design_thread else "forked child", "median_late_per_phase": med,
            "emulator": emu_log.strip().splitlines()[-1] if emu_log.strip() else "", "detail": runs}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--quick", action="store_true", help="10 s instead of 60 s")
    ap.add_argument("--backend", default="sim")
    ap.add_argument("--json", default=None)
    ap.add_argument("--tunes", type=int, default=0, help="run this many whole direct tunes instead of the loop")
    ap.add_argument("--load", type=int, default=0, help="CPU-bound jobs running meanwhile (with --tunes)")
    ap.add_argument("--design-thread", action="store_true", help="design in a thread, not the forked child")
    ap.add_argument("--paper", action="store_true", help="the paper's test at rest (ω̄ 22 rad/s, no survey)")
    ap.add_argument("--driver-option", action="append", default=[], metavar="KEY=VALUE",
                    help="RTDE driver option for the whole tunes, e.g. realtime_priority=0 (repeatable)")
    a = ap.parse_args()
    EXTRA[:] = [x for kv in a.driver_option for x in ("-o", kv)]
    if a.tunes:
        res = tunes(a.tunes, a.load, a.design_thread, a.backend, a.paper)
        print(f"{res['finished']}/{res['runs']} direct tunes finished (exit 0 or 3: a result with its verdict; "
              f"{res['accepted']} accepted) with {res['load_jobs']} CPU-bound jobs, {res['test']} test, "
              f"design in a {res['design']}; {res['tunes_with_restart']} restarted the sine ({res['sine_restarts']} "
              f"restarts), {res['tunes_with_repeat']} repeated a validation round ({res['repeated_rounds']} rounds); "
              f"load average at the end {res['load_average']:.1f}; median late cycles per phase:")
        for k, v in res["median_late_per_phase"].items():
            print(f"  {k:18s} {v['late']:g} of {v['cycles']:g}")
        print(f"  {res['emulator']}")
        if a.json:
            Path(a.json).write_text(json.dumps(res, indent=2))
        return 0
    seconds = 10.0 if a.quick else a.seconds
    with tempfile.TemporaryDirectory() as tmp:
        proc, ports = start_emulator(tmp, HOST, "--backend", a.backend)
        try:
            st = anyio.run(loop, seconds, ports["secondary_port"])
        finally:
            proc.send_signal(2)
            emu_log = proc.communicate(timeout=20)[1]
    st["emulator"] = emu_log.strip().splitlines()[-1] if emu_log.strip() else ""
    st.update(codec_times())
    print(f"RTDE loop against the emulator ({a.backend}), {seconds:g} s at 500 Hz = {st['cycles']} cycles:")
    for k, v in st.items():
        print(f"  {k:32s} {v:.4g}" if isinstance(v, float) else f"  {k:32s} {v}")
    if a.json:
        Path(a.json).write_text(json.dumps(st, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
