"""MCAP logs and replay: recorder cost per 500 Hz cycle, replay speed, file size.

    python benchmarks/bench_mcap.py [--quick]

1. Recorder cost: the calls the engine makes per cycle (state + command, and + reference)
   into an McapRecorder writing a real file, driver time advancing 2 ms per cycle, so chunk
   flushes (every 0.5 s) and zstd compression are included, amortised. Per-cycle µs as the
   median of repeated 60 s sessions; p99/max single-cycle latency shows the flush stall.
   Side by side: each compression, and a generic dataclasses.asdict encoder instead of the
   messages' own explicit `to_json`.
2. Replay speed: a sim tune recorded, then replayed through the same `urtune.tune`:
   cycles/s and × real time, next to the sim driver running the same tune in virtual time.
3. File size per minute of session (a real tune, and the synthetic 500 Hz stream).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import anyio

from urtune.messages import JointCommand, JointState, Reference
from urtune.engine.taps import TapSet, TappedDriver
from urtune_mcap import McapRecorder
from urtune_mcap.log import SessionLog


def _states(n: int) -> list[tuple[JointState, JointCommand, Reference]]:
    out = []
    for k in range(n):
        t = k * 0.002
        q = tuple(0.1 * i + 0.01 * math.sin(3.1 * t + i) for i in range(6))
        qd = tuple(0.05 * math.sin(22.0 * t + i) + 1e-4 * math.cos(977.0 * t * (i + 1)) for i in range(6))
        eff = tuple(10.0 * i + math.sin(5.0 * t + i) for i in range(6))
        cmd = tuple(0.5 * v if i == 1 else 0.0 for i, v in enumerate(qd))
        out.append((JointState(t, q, qd, eff), JointCommand(t, cmd), Reference(t, 1, 0.1 * math.sin(22.0 * t), "sine")))
    return out


def _generic(message: object) -> bytes:
    return json.dumps(dataclasses.asdict(message), separators=(",", ":")).encode()  # type: ignore[call-overload]


class _PlainRecorder(McapRecorder):
    """The same recorder with a generic `dataclasses.asdict` encoder instead of the
    messages' explicit `to_json` (what the core used before it was made fast)."""

    def state(self, state: JointState) -> None:
        self._add("state", state.t, _generic(state))

    def command(self, command: JointCommand) -> None:
        self._add("command", command.t, _generic(command))

    def reference(self, reference: Reference) -> None:
        self._add("reference", reference.t, _generic(reference))


class _McapPackageWriter:
    """The `mcap` package's Writer behind the recorder's writer interface."""

    def __init__(self, stream, compression: str, chunk_size: int) -> None:  # type: ignore[no-untyped-def]
        from mcap.writer import CompressionType, Writer

        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self.w = Writer(stream, chunk_size=chunk_size, compression=comp)

    def start(self, profile: str, library: str) -> None:
        self.w.start(profile=profile, library=library)

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        return self.w.register_schema(name, encoding, data)

    def add_channel(self, topic: str, enc: str, sid: int) -> int:
        return self.w.register_channel(topic, enc, sid)

    def add_metadata(self, name: str, data: dict) -> None:  # type: ignore[type-arg]
        self.w.add_metadata(name, data)

    def add(self, cid: int, t: int, data: bytes, seq: int = 0) -> None:
        self.w.add_message(cid, t, data, t, seq)

    def flush(self) -> None:
        self.w.flush()

    def finish(self) -> None:
        self.w.finish()


class _PackageRecorder(McapRecorder):
    """The recorder writing through the `mcap` package's Writer."""

    def _make_writer(self, stream):  # type: ignore[no-untyped-def]
        return _McapPackageWriter(stream, self.compression, self.chunk_size)


def _record(cls: type, path: Path, msgs: list, compression: str, with_ref: bool,
            background: bool = True) -> tuple[float, list[int], int]:
    from urtune.messages import DriverInfo, JointLimits

    info = DriverInfo("bench", ("a", "b", "c", "d", "e", "f"), 0.002,
                      JointLimits((3.0,) * 6, (40.0,) * 6, (300.0,) * 6, (-6.3,) * 6, (6.3,) * 6))
    rec = cls(path, compression=compression, background=background)
    rec.open(info, {"command": "bench", "driver": "bench"})
    lat: list[int] = []
    flush_lat: list[int] = []
    clock = time.perf_counter_ns
    t_start = clock()
    for s, c, r in msgs:
        f0 = rec.flushes
        t0 = clock()
        rec.state(s)
        rec.command(c)
        if with_ref:
            rec.reference(r)
        dt = clock() - t0
        lat.append(dt)
        if rec.flushes != f0:  # this cycle closed a chunk
            flush_lat.append(dt)
    total = clock() - t_start
    rec.close()
    return total / len(msgs) / 1e3, lat, path.stat().st_size, flush_lat


def bench_recorder(quick: bool) -> None:
    seconds = 20 if quick else 60
    reps = 3 if quick else 5
    msgs = _states(seconds * 500)
    print(f"1. recorder cost per 500 Hz cycle ({seconds} s sessions, {len(msgs)} cycles, median of {reps}; "
          f"cycle budget 2000 µs)\n")
    print("| recorded per cycle | writer | encoder | compression | µs/cycle (median) | % of 2 ms | p99 µs | chunk-closing cycle µs "
          "(median) | MB/min |")
    print("|---|---|---|---|---|---|---|---|---|")
    variants = [(McapRecorder, "lean + writer thread", "fast", c, True) for c in ("zstd", "lz4", "none")]
    variants += [(McapRecorder, "lean, in the loop", "fast", "zstd", False),
                 (_PackageRecorder, "mcap package Writer, in the loop", "fast", "zstd", False),
                 (_PlainRecorder, "lean + writer thread", "asdict", "zstd", True)]
    with tempfile.TemporaryDirectory() as d:
        for with_ref in (False, True):
            for cls, writer, enc, comp, bg in variants:
                if True:
                    runs = [_record(cls, Path(d) / "b.mcap", msgs, comp, with_ref, bg) for _ in range(reps)]
                    med = statistics.median(r[0] for r in runs)
                    lat = sorted(runs[len(runs) // 2][1])
                    p99 = lat[int(0.99 * len(lat))] / 1e3
                    mx = statistics.median(v for r in runs for v in r[3]) / 1e3
                    size = statistics.median(r[2] for r in runs) / seconds * 60 / 1e6
                    what = "state + command + reference" if with_ref else "state + command"
                    print(f"| {what} | {writer} | {enc} | {comp} | {med:.1f} | {med / 20:.2f} % | {p99:.0f} | {mx:.0f} | {size:.1f} |")
    print()


def _tune(driver) -> float:  # type: ignore[no-untyped-def]
    from urtune import tune
    from urtune.spec import TuneSpec

    async def go() -> None:
        async with driver:
            spec = driver.suggested_spec() or {}
            await tune(driver, TuneSpec(**spec))

    t0 = time.perf_counter()
    anyio.run(go)
    return time.perf_counter() - t0


def bench_replay(quick: bool) -> None:
    from urtune_replay import ReplayDriver
    from urtune_sim import SimDriver

    reps = 3 if quick else 5
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "sim.mcap"
        sim_times, rec_times = [], []
        for _ in range(reps):
            sim_times.append(_tune(SimDriver()))
            drv = TappedDriver(SimDriver(), TapSet([McapRecorder(path)]), {"command": "tune", "driver": "sim"})
            rec_times.append(_tune(drv))
        log = SessionLog.load(path)
        n, dur, size = len(log.states), log.duration, path.stat().st_size
        load_times, replay_times = [], []
        for _ in range(reps):
            t0 = time.perf_counter()
            SessionLog.load(path)
            load_times.append(time.perf_counter() - t0)
            replay_times.append(_tune(ReplayDriver(log=path)))
    sim_t, rec_t = statistics.median(sim_times), statistics.median(rec_times)
    rep_t, load_t = statistics.median(replay_times), statistics.median(load_times)
    print(f"2. replay speed: the default sim tune ({n} cycles, {dur:.2f} s of driver time), median of {reps}\n")
    print("| run | wall s | cycles/s | × real time |")
    print("|---|---|---|---|")
    print(f"| sim driver, virtual time, not recorded | {sim_t:.3f} | {n / sim_t:,.0f} | {dur / sim_t:.1f} |")
    print(f"| sim driver, recorded to MCAP | {rec_t:.3f} | {n / rec_t:,.0f} | {dur / rec_t:.1f} |")
    print(f"| replay driver (load + tune) | {rep_t:.3f} | {n / rep_t:,.0f} | {dur / rep_t:.1f} |")
    print(f"| of which: loading and decoding the log | {load_t:.3f} | {n / load_t:,.0f} | {dur / load_t:.1f} |")
    loop_t = max(rep_t - load_t, 1e-9)
    print(f"| of which: the replayed tune loop | {loop_t:.3f} | {n / loop_t:,.0f} | {dur / loop_t:.1f} |")
    print(f"\nrecording overhead on the sim tune: {(rec_t - sim_t) / n * 1e6:.1f} µs/cycle; "
          f"replay/sim wall-time ratio {rep_t / sim_t:.2f}\n")
    print(f"3. file size: the sim tune log is {size / 1e6:.2f} MB for {dur:.2f} s → {size / dur * 60 / 1e6:.1f} MB per minute "
          f"of session (state, command, reference at 500 Hz, events, result with its raw records)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    print(f"python {sys.version.split()[0]}\n")
    bench_recorder(a.quick)
    bench_replay(a.quick)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
