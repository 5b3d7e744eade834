"""Does each together step start from a settled travel? Every step of the together validation
against the same step taken from a long-settled travel at the same pose, on the Pinocchio sim.

    python benchmarks/bench_together_settle.py [--cases paper1:0:500,...] [--from-rest] [--json out.json]

Per case: the six-joint tune (`tune_arm` with its together stage, the tuner's defaults) gives
the PIDs the set runs together; then, noise off, the together steps run them as the tune does
— straight on from the travel the identification leaves the arm in, 0.06 rad out
(`together_steps_designing(..., moving=)`) — or, with --from-rest, from the start pose at
rest (`together_steps`, the public call every version has: how the arm ran them before #20's
robot-time work, after its mid return). For each of the twelve steps a fresh simulator moves
the arm to where that step began less LEAD s of travel, travels those LEAD s at the step's
velocity, and takes the step: the settled reference at (about) the same pose. Reported: each
step's IAE (relative), overshoot and cross-talk against its reference, the median and the
worst over the steps. The pose is matched to ~11 mrad (the servo's lag).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

CASES = ["paper1:0:500", "paper2:10:125", "folded:5:500", "reach:0:125"]
POSES = {"paper1": "paper1", "paper2": "paper2", "reach": "0,-60,-100,-110,90,0", "folded": "90,-130,120,-80,-90,45"}
LEAD = 4.0  # the reference's settled travel before its step, s (the sim's wrists creep for seconds after a start)


AWAY = [0.04, 0.04, 0.04, 0.04, -0.04, 0.04]  # the travel the identification's last sines leave the arm in


def one(case: str, from_rest: bool = False) -> dict[str, Any]:
    import anyio

    import urtune
    from urtune.engine.arm import tune_arm
    from urtune.engine.arm_loop import ArmLoop
    from urtune.engine.arm_motion import measure_baselines, travel_all
    from urtune.engine.together_stage import together_stage
    from urtune.engine import together_steps as steps_module
    from urtune.engine.together_steps import _step
    from urtune.method.pid import PID
    from urtune.spec import TRAVEL_RAMP
    from urtune_sim import SimDriver

    name, kg, hz = case.split(":")
    opts: dict[str, Any] = dict(pose=POSES[name], payload=float(kg), rate=float(hz))
    quiet = dict(opts, noise_std=0.0, encoder_bits=0)

    async def gains() -> list[dict[str, float]]:
        async with SimDriver(**opts) as d:
            res = await tune_arm(d, [urtune.TuneSpec(joint=j) for j in range(1, 7)], together=together_stage)
        rows = {r["joint"]: r for r in res[0].arm.model_dump(mode="json")["together"]["joints"]}
        return [rows[j] for j in range(1, 7)]

    g = anyio.run(gains)

    def pids(ts: float) -> list[Any]:
        return [PID(r["kp"], r["ti"], r["td"], ts, 10.0, -0.5, 0.5, b=r["b"], c=r["c"]) for r in g]

    async def chain() -> list[dict[str, Any]]:
        async with SimDriver(**quiet) as d:
            sess = ArmLoop(d, [urtune.TuneSpec(joint=j) for j in range(1, 7)], None)
            await sess.first()
            await measure_baselines(sess)
            if from_rest:
                out = await steps_module.together_steps(sess, pids(sess.ts), [0.04] * 6, step=0.05, duration=1.0,
                                                        holds=True)
            else:
                away = np.array(AWAY)
                await travel_all(sess, np.zeros(6), away, 1.4, "away", TRAVEL_RAMP)
                given = pids(sess.ts)
                out, _ = await steps_module.together_steps_designing(
                    sess, list(range(6)), lambda: "given", lambda _: (given, True), [0.04] * 6, step=0.05, duration=1.0,
                    moving=away)
            names = [n for n, _ in sess.phase_log]
            steps = []
            for r in out["joints"]:
                for mode in ("default", "pid"):
                    phase = f"together_{mode}_j{r['joint']}"
                    before = sess.arm_traces[names[names.index(phase) - 1]]
                    steps.append({"i": r["joint"] - 1, "mode": mode, "v": list(before.u[-1]),
                                  "q": (np.array(sess.arm_traces[phase].q[0]) - np.array(sess.q0)).tolist(),
                                  "metrics": r[mode]})
            return steps

    async def reference(st: dict[str, Any]) -> tuple[dict[str, Any], float]:
        async with SimDriver(**quiet) as d:
            sess = ArmLoop(d, [urtune.TuneSpec(joint=j, limits={"max_excursion": 1.0}) for j in range(1, 7)], None)
            await sess.first()
            await measure_baselines(sess)
            v = np.array(st["v"])
            target = np.array(st["q"]) - v * (TRAVEL_RAMP / 2 + LEAD)
            q0 = np.array(sess.q0)
            trace = sess.enter_arm("position")
            for _ in range(int(6.0 / sess.ts)):
                assert sess.state is not None
                e = np.array(sess.state.q) - q0 - target
                if np.max(np.abs(e)) < 1e-5 and np.max(np.abs(sess.measured_all(sess.state))) < 1e-3:
                    break
                await sess.cycle_all(np.clip(-3 * e, -0.1, 0.1), np.zeros(6), trace, sess.measured_all(sess.state))
            await travel_all(sess, np.zeros(6), np.zeros(6), 1.0, "rest", sess.ts)
            await travel_all(sess, np.zeros(6), v, LEAD, "lead", TRAVEL_RAMP)
            assert sess.state is not None
            miss = float(np.max(np.abs(np.array(sess.state.q) - q0 - np.array(st["q"]))))
            m = await _step(sess, st["i"], st["mode"], pids(sess.ts) if st["mode"] == "pid" else None, v, 0.05, 1.0,
                            "step")
            return m, miss

    rows = []
    for st in anyio.run(chain):
        ref, miss = anyio.run(reference, st)
        a = st["metrics"]
        rows.append({"joint": st["i"] + 1, "mode": st["mode"], "iae_pct": 100 * (a["iae"] / ref["iae"] - 1),
                     "overshoot_pts": a["overshoot_pct"] - ref["overshoot_pct"],
                     "crosstalk": a["crosstalk"] - ref["crosstalk"], "pose_miss": miss})
    return {"case": case, "from_rest": from_rest, "steps": rows}


def summary(results: list[dict[str, Any]]) -> str:
    lines = []
    every = []
    for r in results:
        s = r["steps"]
        every += s
        lines.append(f"  {r['case']:14s} " + "  ".join(
            f"{k} median {np.median([abs(x[k]) for x in s]):.2f} worst {max(abs(x[k]) for x in s):.2f}"
            for k in ("iae_pct", "overshoot_pts", "crosstalk")))
    for mode in ("default", "pid"):
        s = [x for x in every if x["mode"] == mode]
        lines.append(f"  all {mode:7s}      " + "  ".join(
            f"{k} median {np.median([abs(x[k]) for x in s]):.2f} worst {max(abs(x[k]) for x in s):.2f}"
            for k in ("iae_pct", "overshoot_pts", "crosstalk")))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", default=",".join(CASES), help="pose:kg:Hz,...")
    p.add_argument("--from-rest", action="store_true", help="the steps from the start pose at rest")
    p.add_argument("--json", help="write the rows as JSON")
    ns = p.parse_args(argv)
    results = [one(c, ns.from_rest) for c in ns.cases.split(",")]
    if ns.json:
        with open(ns.json, "w", encoding="utf-8") as f:
            json.dump(results, f)
    print("each together step against the same step from a settled travel at the same pose (|chain − reference|):")
    print(summary(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
