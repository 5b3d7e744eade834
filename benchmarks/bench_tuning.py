"""Tuning quality over a grid, judged as a user would: the simulator's true margins, the
identification error against the truth and the error bound's coverage, the verdict, and
the validation steps against the robot's own controller.

    python benchmarks/bench_tuning.py [--quick] [--workers 2] [--json out.json]

Grid: poses (the paper's two configurations and two others) × payloads (0, 5, 10 kg) ×
joints 1–6 × rates (500, 125 Hz), the tuner's defaults, noise and friction on. --quick
takes the paper's poses, payload 0 and 10 kg, at 500 Hz only.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from typing import Any

POSES = {"paper1": "paper1", "paper2": "paper2", "reach": "0,-60,-100,-110,90,0", "folded": "90,-130,120,-80,-90,45"}
PM_MIN, GM_MIN = 0.9 * 45.0, 0.9 * 2.0


def one(case: tuple[str, float, int, float, int, dict[str, Any], dict[str, Any]]) -> dict[str, Any]:
    """Tune one case on the sim and read the truth beside the verdict."""
    import anyio

    import urtune
    from urtune_sim import SimDriver

    pose, payload, joint, rate, seed, options, sim = case

    async def go() -> dict[str, Any]:
        async with SimDriver(pose=POSES[pose], payload=payload, rate=rate, seed=seed, **sim) as d:
            t0 = time.perf_counter()
            r = (await urtune.tune(d, urtune.TuneSpec(joint=joint, **options))).model_dump(mode="json")
            wall = time.perf_counter() - t0
        t, v = r["truth"] or {}, r["validation"] or {}
        row: dict[str, Any] = {"pose": pose, "payload": payload, "joint": joint, "rate": rate, "omega": r["omega"],
                               "accepted": r["verdict"]["accepted"], "reasons": r["verdict"]["reasons"],
                               "true_gm": t.get("gm"), "true_pm": t.get("pm_deg"), "true_ms": t.get("ms"),
                               "P_err": t.get("P_rel_error"), "P_bound": r["identification"]["error_bound"]["P_rel"],
                               "dP_err": t.get("dP_rel_error"), "dP_bound": r["identification"]["error_bound"]["dP_rel"],
                               "motion_s": r["motion_time"], "wall_s": wall,
                               "bound_terms": r["identification"].get("error_bound_terms"),
                               "pred": (r["pid"] or {}).get("predicted"), "beats": r["verdict"].get("beats_default"),
                               "late_samples": r["identification"].get("diagnostics", {}).get("disturbed_samples", 0),
                               "slope_disturbed": r["identification"].get("diagnostics", {}).get("slope_disturbed", False)}
        if v.get("pid"):
            d_, p_ = v["default"], v["pid"]
            row.update(def_os=d_["overshoot_pct"], pid_os=p_["overshoot_pct"], def_iae=d_["iae"], pid_iae=p_["iae"])
        pid = r["pid"] or {}
        row.update(kp=pid.get("kp"), ti=pid.get("ti"), td=pid.get("td"), b=pid.get("b"))
        return row

    try:
        return anyio.run(go)
    except Exception as exc:  # a failed run is a figure too
        return {"pose": pose, "payload": payload, "joint": joint, "rate": rate, "error": str(exc)[:200]}


def _beats(r: dict[str, Any]) -> bool:
    return (r.get("pid_iae") is not None and r["pid_iae"] < r["def_iae"]
            and r["pid_os"] <= r["def_os"] + 5.0)


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in rows if "error" not in r]
    acc = [r for r in ok if r["accepted"]]
    unsafe = [r for r in acc if (r["true_pm"] is not None and r["true_pm"] < PM_MIN)
              or (r["true_gm"] is not None and r["true_gm"] < GM_MIN)]
    cover = [r for r in ok if r["P_err"] is not None]
    paper = [r for r in ok if r["pose"] in ("paper1", "paper2") and r["payload"] == 0 and r["joint"] in (2, 3)
             and r["rate"] == 500.0]
    return {
        "cases": len(rows), "failed": len(rows) - len(ok), "accepted": len(acc),
        "accepted_frac": len(acc) / max(len(rows), 1),
        "accepted_unsafe": len(unsafe),
        "P_within_5pct": sum(r["P_err"] < 0.05 for r in cover) / max(len(cover), 1),
        "P_bound_coverage": sum(r["P_err"] <= r["P_bound"] for r in cover) / max(len(cover), 1),
        "dP_bound_coverage": sum(r["dP_err"] <= r["dP_bound"] for r in cover) / max(len(cover), 1),
        "beats_default_of_accepted": sum(_beats(r) for r in acc) / max(len(acc), 1),
        "paper_j23_pid_os_le_default_and_lower_iae": sum(
            r.get("pid_iae") is not None and r["pid_os"] <= r["def_os"] and r["pid_iae"] < r["def_iae"] for r in paper),
        "paper_cases": len(paper),
        "with_late_commands": sum(r.get("late_samples", 0) > 0 for r in ok),
        "slope_from_survey_only": sum(bool(r.get("slope_disturbed")) for r in ok),
        "median_motion_s": sorted(r["motion_s"] for r in ok)[len(ok) // 2] if ok else None,
        "median_wall_s": sorted(r["wall_s"] for r in ok)[len(ok) // 2] if ok else None,
    }


def _f(x: Any, fmt: str) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def table(rows: list[dict[str, Any]]) -> str:
    head = ("| pose | kg | joint | Hz | ω̄ | verdict | true GM | true PM° | P err % | P bound % | "
            "dP err % | dP bound % | OS def/PID % | IAE PID/def |")
    lines = [head, "|" + "---|" * 14]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['pose']} | {r['payload']:g} | {r['joint']} | {r['rate']:g} | failed: {r['error'][:60]} |")
            continue
        iae = r["pid_iae"] / r["def_iae"] if r.get("pid_iae") is not None and r.get("def_iae") else None
        os_ = f"{_f(r.get('def_os'), '.0f')}/{_f(r.get('pid_os'), '.0f')}"
        lines.append(
            f"| {r['pose']} | {r['payload']:g} | {r['joint']} | {r['rate']:g} | {r['omega']:.1f} | "
            f"{'accept' if r['accepted'] else 'reject'} | {_f(r['true_gm'], '.2f')} | {_f(r['true_pm'], '.1f')} | "
            f"{_f(r['P_err'] * 100, '.1f')} | {_f(r['P_bound'] * 100, '.1f')} | {_f(r['dP_err'] * 100, '.1f')} | "
            f"{_f(r['dP_bound'] * 100, '.1f')} | {os_} | {_f(iae, '.2f')} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", help="write every row and the summary as JSON")
    ap.add_argument("--spec", default="{}", help="TuneSpec fields as JSON, e.g. '{\"ti_ratio\": 6}'")
    ap.add_argument("--sim", default="{}", help="sim driver options as JSON, e.g. '{\"stall_rate\": 0.5}' (client pauses)")
    a = ap.parse_args()
    poses = ["paper1", "paper2"] if a.quick else list(POSES)
    payloads = [0.0, 10.0] if a.quick else [0.0, 5.0, 10.0]
    rates = [500.0] if a.quick else [500.0, 125.0]
    options = json.loads(a.spec)
    sim = json.loads(a.sim)
    cases = [(p, m, j, r, 7 * i, options, sim) for i, (p, m, j, r) in enumerate(
        (p, m, j, r) for r in rates for p in poses for m in payloads for j in range(1, 7))]
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(a.workers) as pool:
        rows = pool.map(one, cases, chunksize=1)
    s = summarise(rows)
    print(table(rows))
    print()
    for k, v in s.items():
        print(f"{k}: {v:.3g}" if isinstance(v, float) else f"{k}: {v}")
    print(f"grid wall time {time.perf_counter() - t0:.0f} s with {a.workers} workers")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"rows": rows, "summary": s}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
