"""The whole arm at one pose, over a grid: the joint survey's matrix against the simulator's
truth, each joint's identification at ω̄, the verdicts, and the robot time.

    python benchmarks/bench_arm.py [--quick] [--workers 2] [--json out.json] [--one-at-a-time] [--no-together]

Grid: poses (the paper's two configurations and two others) × payloads (0, 5, 10 kg) ×
rates (500, 125 Hz), six joints tuned together (`urtune.engine.arm.tune_arm`), the tuner's
defaults, noise and friction on. --quick: paper1 and paper2, 0 and 10 kg, both rates.
--one-at-a-time runs the same cases through `urtune.tune` joint by joint (today's path) for
the robot time and identification side by side. The arm runs with its together stage (the
together design and validation, `urtune.engine.together_stage`), as `urtune tune` does, so
the robot time is a whole six-joint tune's; --no-together stops after the identification
and the alone designs.

Matrix accuracy: the measured matrix on its grid against the truth with the tuned joints
travelling and the others held (all six tuned: every joint's friction out), within the band
that matters (15–80 rad/s): the diagonal's relative error (median over the grid, joints and
cases), and each off-diagonal entry whose true |P_ij| ≥ 0.1·|P_ii| (the fraction within 15 %,
and the 90th percentile) — every such (entry, frequency) where the entry has a picture.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from typing import Any

import numpy as np

POSES = {"paper1": "paper1", "paper2": "paper2", "reach": "0,-60,-100,-110,90,0", "folded": "90,-130,120,-80,-90,45"}
BAND = (15.0, 80.0)


def one(case: tuple[str, float, float, int, bool, bool]) -> dict[str, Any]:
    """Tune six joints at one pose on the sim; the matrix and every joint against the truth."""
    import anyio

    import urtune
    from urtune.engine.arm import tune_arm
    from urtune.engine.together_stage import together_stage
    from urtune_sim import SimDriver

    pose, payload, rate, seed, alone, together = case
    specs = [urtune.TuneSpec(joint=j) for j in range(1, 7)]

    async def arm() -> dict[str, Any]:
        async with SimDriver(pose=POSES[pose], payload=payload, rate=rate, seed=seed) as d:
            t0 = time.perf_counter()
            res = await tune_arm(d, specs, together=together_stage if together else None)
            wall = time.perf_counter() - t0
            q0 = np.array(res[0].start_pose)
            lin = d.linear_model(q0, joint=list(range(6)))
            a = res[0].arm
            assert a is not None
            M = a.matrix
            om = np.array(M.omega)
            P = np.array(M.P_re) + 1j * np.array(M.P_im)
            Pt = lin.response_matrix(om)
        err = np.abs(P - Pt) / np.abs(Pt)
        band = (om >= BAND[0]) & (om <= BAND[1])
        diag = [float(x) for i in range(6) for x in err[band, i, i]]
        has = np.array([[M.pictures[i][m] is not None for m in range(6)] for i in range(6)])
        big = (np.abs(Pt) >= 0.1 * np.abs(np.einsum("fii->fi", Pt))[:, :, None]) & band[:, None, None]
        big &= ~np.eye(6, dtype=bool)[None] & has[None]
        joints = []
        for r in res:
            t = r.truth
            joints.append({"joint": r.joint, "omega": r.omega, "accepted": r.verdict.accepted,
                           "reasons": r.verdict.reasons[:1], "P_err": t.P_rel_error if t else None,
                           "dP_err": t.dP_rel_error if t else None,
                           "true_pm_moving": t.pm_deg if t else None, "true_gm_moving": t.gm if t else None})
        arm_dump = a.model_dump(mode="json")
        steps = [{"joint": s["joint"], "beats": s["beats_default"],
                  **{f"{c}_{m}": (s[c] or {}).get(m) for c in ("default", "pid")
                     for m in ("iae", "overshoot_pct", "settling_time", "crosstalk")}}
                 for s in (arm_dump.get("validation") or {}).get("joints", [])]
        excursion = max(float(np.max(np.abs(np.asarray(tr["q"]) - q0))) for tr in a.records.values() if len(tr["q"]))
        return {"pose": pose, "payload": payload, "rate": rate, "robot_s": a.robot_time.total, "wall_s": wall,
                "cycles_s": a.robot_time.cycles / rate, "excursion": excursion, "steps": steps,
                "phases": [(p.phase, p.seconds) for p in a.robot_time.phases],
                "diag_err": diag, "offdiag_err": [float(x) for x in err[big]], "joints": joints}

    async def one_by_one() -> dict[str, Any]:
        async with SimDriver(pose=POSES[pose], payload=payload, rate=rate, seed=seed) as d:
            t0 = time.perf_counter()
            joints, robot = [], 0.0
            for s in specs:
                r = await urtune.tune(d, s)
                robot += r.motion_time  # every cycle of the joint's run, counted once
                t = r.truth
                joints.append({"joint": r.joint, "omega": r.omega, "accepted": r.verdict.accepted,
                               "P_err": t.P_rel_error if t else None, "dP_err": t.dP_rel_error if t else None})
            return {"pose": pose, "payload": payload, "rate": rate, "robot_s": robot,
                    "wall_s": time.perf_counter() - t0, "joints": joints}

    try:
        return anyio.run(one_by_one if alone else arm)
    except Exception as exc:  # a failed run is a figure too
        return {"pose": pose, "payload": payload, "rate": rate, "error": f"{type(exc).__name__}: {exc}"}


def _pct(x: list[float], q: float) -> float:
    return float(np.percentile(x, q)) if x else math.nan


def summary(rows: list[dict[str, Any]]) -> str:
    ok = [r for r in rows if "error" not in r]
    lines = [f"{len(rows)} cases, {len(rows) - len(ok)} failed"]
    for r in rows:
        if "error" in r:
            lines.append(f"  {r['pose']:7s} {r['payload']:4.0f} kg {r['rate']:4.0f} Hz  FAILED: {r['error'][:100]}")
            continue
        acc = sum(j["accepted"] for j in r["joints"])
        line = (f"  {r['pose']:7s} {r['payload']:4.0f} kg {r['rate']:4.0f} Hz  robot {r['robot_s']:5.1f} s  "
                f"accepted {acc}/6  P err med {np.median([j['P_err'] for j in r['joints']]):.3f}  "
                f"dP err med {np.median([j['dP_err'] for j in r['joints']]):.3f}")
        if r.get("steps"):
            line += f"  beats {sum(bool(x['beats']) for x in r['steps'])}/{len(r['steps'])}  excursion {r['excursion']:.3f} rad"
        if "diag_err" in r:
            line += (f"  matrix diag med {np.median(r['diag_err']):.3f}  coupled ≤15 % "
                     f"{np.mean(np.array(r['offdiag_err']) <= 0.15) if r['offdiag_err'] else math.nan:.2f}")
        lines.append(line)
    if ok:
        joints = [j for r in ok for j in r["joints"]]
        lines.append(f"robot time per six-joint tune: median {np.median([r['robot_s'] for r in ok]):.1f} s, "
                     f"max {max(r['robot_s'] for r in ok):.1f} s")
        steps = [x for r in ok for x in r.get("steps", [])]
        if steps:
            ratio = [x["pid_iae"] / x["default_iae"] for x in steps if x["pid_iae"] and x["default_iae"]]
            lines.append(f"together steps: {sum(bool(x['beats']) for x in steps)}/{len(steps)} beat the robot's own "
                         f"controller; IAE PID/own median {np.median(ratio):.3f}; largest excursion "
                         f"{max(r['excursion'] for r in ok):.3f} rad")
        lines.append(f"accepted {sum(j['accepted'] for j in joints)}/{len(joints)}; P error median "
                     f"{np.median([j['P_err'] for j in joints]):.4f}, dP/dω error median "
                     f"{np.median([j['dP_err'] for j in joints]):.3f}")
        if "diag_err" in ok[0]:
            d = [x for r in ok for x in r["diag_err"]]
            o = [x for r in ok for x in r["offdiag_err"]]
            lines.append(f"matrix, {BAND[0]:g}–{BAND[1]:g} rad/s: diagonal error median {np.median(d):.4f} "
                         f"(90 % {_pct(d, 90):.3f}); coupled entries (|P_ij| ≥ 0.1·|P_ii|) within 15 %: "
                         f"{np.mean(np.array(o) <= 0.15):.2f} of {len(o)} (90 % {_pct(o, 90):.3f})")
            pm = [j["true_pm_moving"] for j in joints if j["accepted"] and j["true_pm_moving"] is not None]
            if pm:
                lines.append(f"accepted joints' true PM alone (others moving, open): min {min(pm):.1f}°, "
                             f"median {np.median(pm):.1f}°")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", help="write the rows as JSON")
    p.add_argument("--one-at-a-time", action="store_true", help="today's path, joint by joint")
    p.add_argument("--no-together", action="store_true", help="the arm without its together stage")
    p.add_argument("--cases", help="only these cases: pose:kg:Hz,... (e.g. paper1:0:500,reach:10:125)")
    ns = p.parse_args(argv)
    poses = ["paper1", "paper2"] if ns.quick else list(POSES)
    payloads = [0.0, 10.0] if ns.quick else [0.0, 5.0, 10.0]
    cases = [(pose, m, rate, 0, ns.one_at_a_time, not ns.no_together)
             for pose in poses for m in payloads for rate in (500.0, 125.0)]
    if ns.cases:
        want = {(c.split(":")[0], float(c.split(":")[1]), float(c.split(":")[2])) for c in ns.cases.split(",")}
        cases = [c for c in cases if (c[0], c[1], c[2]) in want]
    t0 = time.perf_counter()
    with mp.Pool(ns.workers) as pool:
        rows = pool.map(one, cases)
    if ns.json:
        with open(ns.json, "w", encoding="utf-8") as f:
            json.dump(rows, f)
    print(summary(rows))
    print(f"wall {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
