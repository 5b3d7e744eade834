"""The design and check side of tuning the arm as one system, over a grid of simulated arms:
each joint tuned alone (today's one-at-a-time path), the designs judged and redesigned on the
joint survey's matrix (here the simulator's own matrix as the joint survey sees it — the
tuned joints travelling, the others held — so this measures the design and the checks, not
the survey), the together checks, the together steps on the simulator, and the truth's
together margins (every joint's friction out). Prints a markdown table for docs/benchmarks.md
(redesign: "ω̄ x" a joint's KC design redone at its effective plant at ω̄ = x rad/s, "×κ" the
alone design slowed by κ, "-" the alone design kept).

    python benchmarks/bench_together.py [--quick] [--json out.json] [--summary] [--no-weights]
                                        [--cache DIR] [--case K ...]
    python benchmarks/bench_together.py --arm [--case K ...] [--seed S ...] [--json out.json]

`--arm` runs the user's path instead: `urtune --driver sim tune --joint 1,2,3,4,5,6` (the joint
survey's measured matrix, the together stage, the verdicts) over ARM_GRID.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import anyio
import numpy as np

from urtune import TuneSpec, tune
from urtune.engine.arm_motion import measure_baselines, return_all
from urtune.engine.arm_loop import ArmLoop
from urtune.engine.together_steps import together_steps
from urtune.engine.together_truth import together_truth
from urtune.method.pid import PID
from urtune.method.survey import FrequencyPicture
from urtune.method.together_design import JointDesign, design_arm
from urtune.method.together_verdict import judge_joint

#: The survey's band (its tones: 4π … 64π rad/s).
BAND = (4 * math.pi, 64 * math.pi)

GRID = [
    {"pose": "paper1"}, {"pose": "paper2"},
    {"pose": "0,-70,-100,-60,90,0", "payload": 5.0},
    {"pose": "paper2", "payload": 10.0},
    {"pose": "paper1", "rate": 125.0},
    {"pose": "paper2", "payload": 10.0, "rate": 125.0},
    {"pose": "0,-70,-100,-60,90,0", "payload": 10.0, "rate": 125.0},
    {"pose": "30,-100,-60,-110,90,0", "payload": 2.0},
]


class TruthMatrix:
    """The simulator's matrix as the joint survey sees it (every joint asked for travelling in
    it, the others held), on the survey's band, of the joints that have a design (a joint whose
    design was rejected alone runs no PID, but it moved in the survey)."""

    def __init__(self, driver: Any, surveyed: list[int], joints: list[int]) -> None:
        self.driver, self.surveyed, self.joints, self.band = driver, list(surveyed), tuple(joints), BAND
        self.idx = [self.surveyed.index(j) for j in joints]

    def response(self, omega: Any) -> np.ndarray:
        full = np.asarray(self.driver.true_response_matrix_sync(self.surveyed, omega))
        return full[:, self.idx][:, :, self.idx]


def _picture(r: dict[str, Any]) -> FrequencyPicture | None:
    s = r.get("survey")
    if not s:
        return None
    p = s["picture"]
    return FrequencyPicture(np.array(p["omega"]), np.array(p["P_re"]) + 1j * np.array(p["P_im"]), np.array(p["se_P"]),
                            float(p["dc_gain"]))


def _cache_path(opts: dict[str, Any], cache: str | None) -> str | None:
    """Where a case's single-joint tunes are kept in `cache` (None: not kept)."""
    import hashlib
    import os

    if not cache:
        return None
    os.makedirs(cache, exist_ok=True)
    return os.path.join(cache, hashlib.sha1(json.dumps(opts, sort_keys=True).encode()).hexdigest()[:12] + ".json")


def _load(path: str | None) -> list[dict[str, Any]] | None:
    import os

    if path is None or not os.path.exists(path):
        return None
    with open(path) as f:
        out: list[dict[str, Any]] = json.load(f)
    return out


def _store(path: str | None, results: list[dict[str, Any]]) -> None:
    if path is not None:
        with open(path, "w") as f:
            json.dump(results, f)


async def _alone(d: Any, opts: dict[str, Any], joints: list[int], cache: str | None) -> list[dict[str, Any]]:
    """Each joint tuned alone (today's one-at-a-time path), or its results from `cache`."""
    path = _cache_path(opts, cache)
    cached = _load(path)
    if cached is not None:
        return cached
    results = [(await tune(d, TuneSpec(joint=j + 1))).model_dump(mode="json") for j in joints]
    _store(path, results)
    return results


async def case(opts: dict[str, Any], weights: bool = True, cache: str | None = None) -> dict[str, Any]:
    from urtune_sim import SimDriver

    joints = list(range(6))
    async with SimDriver(**opts) as d:
        ts = d.info.period
        results = await _alone(d, opts, joints, cache)
        spec = TuneSpec()
        alone_ok = [r["verdict"]["accepted"] and r["pid"] is not None for r in results]
        designed = [j for j, ok in zip(joints, alone_ok) if ok]
        out: dict[str, Any] = {"case": opts, "alone_accepted": sum(alone_ok)}
        if len(designed) < 2:
            return out | {"skipped": "fewer than two joints accepted alone"}
        des = [JointDesign(j, r["pid"]["kp"], r["pid"]["ti"], r["pid"]["td"], r["pid"]["b"], r["pid"]["c"], _picture(r))
               for j, r in zip(joints, results) if r["verdict"]["accepted"] and r["pid"] is not None]
        t0 = time.perf_counter()
        lim = spec.effective_limits(d.info)
        ad = design_arm(TruthMatrix(d, joints, designed), des, spec, ts,
                        (lim["velocity"], lim["acceleration"]) if weights else None)
        out["design_seconds"] = time.perf_counter() - t0
        sess = ArmLoop(d, [TuneSpec(joint=j + 1) for j in designed], None)
        await sess.first()
        await measure_baselines(sess)
        pids = [PID(x.kp, x.ti, x.td, ts, spec.n_filter, -lim["velocity"], lim["velocity"], b=x.b, c=x.c)
                for x, lim in zip(ad.designs, sess.arm_limits)]
        val = await together_steps(sess, pids, [0.04] * len(designed), step=spec.step, duration=spec.step_duration,
                                   holds=ad.holds)
        await return_all(sess)
        steps = {row["joint"]: row for row in val["joints"]}
        verdicts = []
        for j, v, w in zip(designed, ad.views, ad.omegas or [None] * len(designed)):
            r = results[j]
            row = steps.get(j + 1)
            agreement = r["verdict"]["checks"].get("survey_agreement", {}).get("value")
            verdicts.append(judge_joint(spec, joint=j, design=r["pid"], predicted=(v.held or v.moving).to_dict(),
                                        bound=r["identification"]["error_bound"], survey_disagreement=agreement,
                                        step=None if row is None else {"step": spec.step, **row}, margins=ad.margins,
                                        redesigned=w))
        truth_alone = await together_truth(d, designed, [(r["pid"]["kp"], r["pid"]["ti"], r["pid"]["td"])
                                                         for j, r in zip(joints, results) if j in designed],
                                           period=ts, n_filter=spec.n_filter)
        truth = await together_truth(d, designed, [x.gains for x in ad.designs], period=ts, n_filter=spec.n_filter)
    assert truth is not None and truth_alone is not None
    rows = []
    for k, j in enumerate(designed):
        tt, ta, v = truth["joints"][k]["together"], truth_alone["joints"][k]["together"], verdicts[k]
        step = val["joints"][k] if val["joints"] else {}
        rows.append({"joint": j + 1, "scale": ad.scales[k], "omega": (ad.omegas or [None] * len(designed))[k],
                     "accepted": v["accepted"],
                     "true_pm_alone_designs": ta["pm_deg"], "true_pm": tt["pm_deg"], "true_gm": tt["gm"],
                     "pred_pm": ad.views[k].together.pm_deg, "beats": step.get("beats_default"),
                     "iae_ratio": (step["pid"]["iae"] / step["default"]["iae"]) if step else None,
                     "reasons": v["reasons"]})
    arm = {"joints": [j + 1 for j in designed], "together": ad.to_dict(), "validation": val, "together_truth": truth}
    return out | {"holds": ad.holds, "joints": rows, "true_stable": truth["stability"]["stable"], "arm": arm}


#: The user's path over a grid (`--arm`): (pose, payload kg, rate Hz), six joints tuned together.
ARM_GRID = [("paper1", 0.0, 500.0), ("paper2", 0.0, 500.0), ("paper1", 10.0, 125.0), ("paper2", 10.0, 125.0),
            ("0,-60,-100,-110,90,0", 5.0, 500.0), ("90,-130,120,-80,-90,45", 5.0, 125.0),
            ("0,-60,-100,-110,90,0", 10.0, 125.0), ("90,-130,120,-80,-90,45", 0.0, 500.0)]


def arm_case(pose: str, payload: float, rate: float, seed: int) -> dict[str, Any]:
    """One six-joint tune as `urtune --driver sim tune --joint 1,2,3,4,5,6` runs it (the joint
    survey, the together stage, its verdicts); per joint: accepted, beats together, the true
    together margins."""
    from urtune.engine.arm import tune_arm
    from urtune.engine.together_stage import together_stage
    from urtune_sim import SimDriver

    async def run() -> dict[str, Any]:
        async with SimDriver(pose=pose, payload=payload, rate=rate, seed=seed) as d:
            t0 = time.perf_counter()
            res = await tune_arm(d, [TuneSpec(joint=j) for j in range(1, 7)], together=together_stage)
            wall = time.perf_counter() - t0
        dumped = [r.model_dump(mode="json") for r in res]
        arm = dumped[0]["arm"]
        truth = {row["joint"]: row["together"] for row in (arm.get("together_truth") or {}).get("joints", [])}
        steps = {row["joint"]: row for row in (arm.get("validation") or {}).get("joints", [])}
        together = {row["joint"]: row for row in (arm.get("together") or {}).get("joints", [])}
        joints = []
        for r in dumped:
            j = r["joint"]
            st, tt, tg = steps.get(j), truth.get(j) or {}, together.get(j) or {}
            joints.append({"joint": j, "accepted": r["verdict"]["accepted"], "reasons": r["verdict"]["reasons"],
                           "beats": None if st is None else st["beats_default"],
                           "iae_ratio": None if st is None or not st["pid"] else st["pid"]["iae"] / st["default"]["iae"],
                           "true_pm": tt.get("pm_deg"), "true_gm": tt.get("gm"), "omega": tg.get("omega"),
                           "scale": tg.get("scale")})
        return {"case": {"pose": pose, "payload": payload, "rate": rate, "seed": seed}, "wall_s": wall,
                "robot_s": arm["robot_time"]["total"], "joints": joints}

    return anyio.run(run)


def arm_main(args: argparse.Namespace) -> None:
    """`--arm`: the user's path over ARM_GRID (or `--case`), each seed of `--seed`."""
    cases = [ARM_GRID[k] for k in args.case] if args.case else ARM_GRID
    done = []
    for pose, payload, rate in cases:
        for seed in args.seed or [0]:
            r = arm_case(pose, payload, rate, seed)
            done.append(r)
            acc = [j for j in r["joints"] if j["accepted"]]
            print(json.dumps(r["case"]), f"robot {r['robot_s']:.1f} s, wall {r['wall_s']:.0f} s, accepted {len(acc)}/6, "
                  f"beat {sum(bool(j['beats']) for j in acc)}", file=sys.stderr)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(done, f, indent=1)
    print("| case | seed | joint | redesign | accepted | together IAE / robot's own | beats | true PM / GM together | "
          "reason |")
    print("|---|---|---|---|---|---|---|---|---|")
    joints = []
    for r in done:
        c = r["case"]
        name = f"{c['pose']}, {c['payload']:g} kg, {c['rate']:g} Hz"
        for j in r["joints"]:
            joints.append(j)
            how = (f"ω̄ {j['omega']:.3g}" + (f" ×{j['scale']:g}" if j["scale"] not in (None, 1.0) else "")
                   if j["omega"] is not None else "-" if j["scale"] in (None, 1.0) else f"×{j['scale']:g}")
            print(f"| {name} | {c['seed']} | {j['joint']} | {how} | {'yes' if j['accepted'] else 'no'} | "
                  f"{_f(j['iae_ratio'], '.2f')} | {'yes' if j['beats'] else 'no'} | {_f(j['true_pm'])}° / "
                  f"{_f(j['true_gm'], '.2f')} | {(j['reasons'][0].split()[0] if j['reasons'] else '')} |")
    acc = [j for j in joints if j["accepted"]]
    unsafe = [j for j in acc if (j["true_pm"] or 0.0) < 40.5 or (j["true_gm"] or math.inf) < 1.8]
    beats = sum(bool(j["beats"]) for j in acc)
    print(f"\njoints {len(joints)}; accepted {len(acc)} ({len(acc) / max(len(joints), 1):.0%}); beat the robot's own "
          f"together {beats} ({beats / max(len(acc), 1):.0%} of accepted); accepted with true together PM < 40.5° or "
          f"GM < 1.8: {len(unsafe)}; robot time per six-joint tune: median "
          f"{np.median([r['robot_s'] for r in done]):.1f} s")


def _f(x: Any, spec: str = ".1f") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="the first two cases only")
    ap.add_argument("--json", help="write every case's rows (and its arm section) here")
    ap.add_argument("--summary", action="store_true", help="print the first case's arm summary (docs/cli.md)")
    ap.add_argument("--no-weights", action="store_true", help="keep the alone setpoint weights (b = 1 where slowed)")
    ap.add_argument("--cache", help="keep (and reuse) each case's single-joint tunes in this directory")
    ap.add_argument("--case", type=int, action="append", help="run only these cases of the grid (0-based; repeatable)")
    ap.add_argument("--arm", action="store_true", help="the user's path instead: six-joint sim tunes (tune_arm with "
                    "the together stage) over ARM_GRID")
    ap.add_argument("--seed", type=int, action="append", help="with --arm: the simulator's noise seeds (repeatable)")
    args = ap.parse_args()
    if args.arm:
        arm_main(args)
        return
    cases = [GRID[k] for k in args.case] if args.case else GRID[:2] if args.quick else GRID
    done = []
    for opts in cases:
        t0 = time.perf_counter()
        r = anyio.run(case, opts, not args.no_weights, args.cache)
        r["seconds"] = time.perf_counter() - t0
        done.append(r)
        print(json.dumps(r["case"]), f"{r['seconds']:.0f} s", file=sys.stderr)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(done, f, indent=1)
    if args.summary and done and "arm" in done[0]:
        from urtune.messages import UR_JOINT_NAMES
        from urtune.app.arm_summary import format_arm

        print(format_arm(done[0]["arm"], {k + 1: n for k, n in enumerate(UR_JOINT_NAMES)}))
    print("| case | joint | redesign | accepted | true PM, alone designs together | true PM / GM together | "
          "predicted PM together | together IAE / robot's own | beats |")
    print("|---|---|---|---|---|---|---|---|---|")
    unsafe = accepted = total = beats = 0
    for r in done:
        name = ", ".join(f"{k}={v}" for k, v in r["case"].items())
        for row in r.get("joints", []):
            total += 1
            accepted += bool(row["accepted"])
            if row["accepted"] and ((row["true_pm"] or 0) < 40.5 or (row["true_gm"] or math.inf) < 1.8):
                unsafe += 1
            beats += bool(row["accepted"] and row["beats"])
            how = (f"ω̄ {row['omega']:.3g}" if row.get("omega") is not None else
                   "-" if row["scale"] == 1 else "×" + format(row["scale"], "g"))
            print(f"| {name} | {row['joint']} | {how} | "
                  f"{'yes' if row['accepted'] else 'no'} | {_f(row['true_pm_alone_designs'])}° | "
                  f"{_f(row['true_pm'])}° / {_f(row['true_gm'], '.2f')} | {_f(row['pred_pm'])}° | "
                  f"{_f(row['iae_ratio'], '.2f')} | {row['beats']} |")
    alone = sum(r["alone_accepted"] for r in done)
    print(f"\njoints accepted alone: {alone} of {6 * len(done)}; judged together: {total}; accepted together: "
          f"{accepted} ({accepted / max(total, 1):.0%}); accepted with true together PM < 40.5° or GM < 1.8: {unsafe}; "
          f"accepted that beat the robot's own controller together: {beats} ({beats / max(accepted, 1):.0%})")


if __name__ == "__main__":
    main()
