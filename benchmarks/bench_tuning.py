"""Tuning quality over a grid, judged as a user would: the simulator's true margins, the
identification error against the truth and the error bound's coverage, the verdict, and
the validation steps against the robot's own controller.

    python benchmarks/bench_tuning.py [--quick] [--workers 2] [--json out.json] [--family NAME]

Grid: poses (the paper's two configurations and two others) × payloads (0, 5, 10 kg) ×
joints 1–6 × rates (500, 125 Hz), the tuner's defaults, noise and friction on. --quick
takes the paper's poses, payload 0 and 10 kg, at 500 Hz only.

Families off the happy path (issue 21), `--family`:
  resonance  lti plants at 500 and 125 Hz, noise 1e-3: issue 21's own resonant plant; a fast
             servo 50/(s + 50) with a resonance above the band (300, 450 rad/s, ζ 0.05, 0.1); a joint
             velocity servo (25 rad/s, ζ 0.6, 6 ms) with a resonance in or above the band (60–450
             rad/s, ζ 0.05 and 0.1);
  damping    lti plants whose own mode is lightly damped (ζ 0.05 at 40, 0.1 at 60, 0.05 at 80
             rad/s), at 500 and 125 Hz, noise 1e-3 and 0;
  noise      the sim at noise 3e-3 and 1e-2, 500 and 125 Hz, joints 2, 3, 5 at paper2, three seeds each;
             a refusal's advice (a longer survey and its excursion) is followed, as a user would;
  seeds      the sim's paper2 elbow, seeds 0–5, at 500 and 125 Hz and latency 4: the Kp spread
             against the reported uncertainty (a seed is within when its Kp lies within twice its
             reported 1σ, pid.uncertainty.kp_rel_std, of the six seeds' median).
`--override '{"urtune.method.predict.ANCHOR_LEAD": 0}'` sets module constants in every worker
(a calibration sweep). Each row also says how the slope was taken, each slope estimate's error
against the truth, whether the tune measured again (`remeasured`) and which checks stayed
`uncertain`.
For the lti families "a safe design exists" is decided on the truth: some ω̄ of the automatic
scan's range whose KC design from the exact P and dP/dω (the discrete PID as it runs) has a
true GM ≥ 1.8, PM ≥ 40.5° and Ms ≤ 2.3.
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
            spec = {k: v for k, v in options.items() if not k.startswith("_")}
            r = (await urtune.tune(d, urtune.TuneSpec(joint=joint, **spec))).model_dump(mode="json")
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
        row.update(kp=pid.get("kp"), ti=pid.get("ti"), td=pid.get("td"), b=pid.get("b"), sim=sim,
                   kp_rel_std=(pid.get("uncertainty") or {}).get("kp_rel_std"))
        diag = r["identification"].get("diagnostics", {})
        row["slope_method"] = diag.get("slope_method")
        row["remeasured"] = len((r.get("remeasure") or {}).get("attempts", []))
        row["uncertain"] = [k for k, c in r["verdict"]["checks"].items() if c.get("decision") == "uncertain"]
        if t.get("dP"):  # each slope estimate's error against the truth
            tdP = complex(t["dP"]["re"], t["dP"]["im"])
            for k in ("dP_transient", "dP_survey"):
                if diag.get(k):
                    row[k + "_err"] = abs(complex(diag[k]["re"], diag[k]["im"]) - tdP) / abs(tdP)
                    row["se_" + k + "_rel"] = diag["se_" + k] / abs(tdP)
        return row

    try:
        return anyio.run(go)
    except Exception as exc:  # a failed run is a figure too
        advice = advised(str(exc))
        followed = int(options.get("_followed", 0))
        if advice and followed < 2:  # a refusal's advice is followed, as a user would (and again, once)
            row = one((pose, payload, joint, rate, seed, {**options, **advice, "_followed": followed + 1}, sim))
            return {**row, "advised": row.get("advised", advice), "refusal": str(exc)[:200],
                    "follows": row.get("follows", 0) + 1}
        return {"pose": pose, "payload": payload, "joint": joint, "rate": rate, "sim": sim, "error": str(exc)[:200]}


def advised(message: str) -> dict[str, Any]:
    """The spec fields a refusal's 'run again with --survey-periods K --max-excursion X' sets."""
    import re

    m = re.search(r"run again with --survey-periods (\d+)(?: --max-excursion ([0-9.]+))?", message)
    if not m:
        return {}
    out: dict[str, Any] = {"survey_periods": int(m.group(1))}
    if m.group(2):
        out["limits"] = {"max_excursion": float(m.group(2))}
    return out


def one_lti(case: tuple[str, dict[str, Any], dict[str, Any]]) -> dict[str, Any]:
    """Tune one lti plant and read its truth, and whether a safe design exists for it."""
    import anyio
    import numpy as np

    import urtune
    from urtune.method.kc import kc_design
    from urtune.method.margins import loop_margins
    from urtune.method.pid import pid_response
    from urtune_lti import LtiDriver

    name, options, spec = case

    async def go() -> dict[str, Any]:
        async with LtiDriver(**options) as d:
            exists = await _safe_design_exists(d, urtune.TuneSpec(**spec), np, kc_design, loop_margins, pid_response)
            t0 = time.perf_counter()
            try:
                r = (await urtune.tune(d, urtune.TuneSpec(**spec))).model_dump(mode="json")
            except Exception as exc:  # a refusal is a figure too
                return {"name": name, "rate": options.get("rate", 500.0), "error": str(exc)[:200],
                        "safe_exists": exists}
            wall = time.perf_counter() - t0
        t = r["truth"] or {}
        pid = r["pid"] or {}
        return {"name": name, "rate": options.get("rate", 500.0), "omega": r["omega"],
                "accepted": r["verdict"]["accepted"], "reasons": r["verdict"]["reasons"],
                "true_gm": t.get("gm"), "true_pm": t.get("pm_deg"), "true_ms": t.get("ms"),
                "P_err": t.get("P_rel_error"), "P_bound": r["identification"]["error_bound"]["P_rel"],
                "dP_err": t.get("dP_rel_error"), "dP_bound": r["identification"]["error_bound"]["dP_rel"],
                "pred": pid.get("predicted"), "kp": pid.get("kp"), "test_gain": r.get("test_gain"),
                "margins_passed": bool(pid) and all(c["passed"] for k, c in r["verdict"]["checks"].items()
                                                    if k.startswith("predicted_") or k == "unmeasured_gain"),
                "safe_exists": exists, "wall_s": wall}

    return anyio.run(go)


async def _safe_design_exists(d: Any, spec: Any, np: Any, kc_design: Any, loop_margins: Any, pid_response: Any) -> bool:
    """Some ω̄ in the automatic scan's range whose KC design on the exact plant is safe."""
    ts = d.info.period
    w = np.geomspace(spec.auto_omega_min(), 0.2 * math.pi / ts, 40)
    P, dP = await d.true_response(0, w)
    grid = np.linspace(0.5, 0.999 * math.pi / ts, 6000)
    Pg, _ = await d.true_response(0, grid)
    for wi, Pi, dPi in zip(w, P, dP):
        try:
            k = kc_design(complex(Pi), complex(dPi), float(wi), period=ts, gm=spec.gm, pm_deg=spec.pm,
                          ti_ratio=spec.ti_ratio, n_filter=spec.n_filter)
        except Exception:
            continue
        C, _ = pid_response(k.kp, k.ti, k.td, grid, period=ts, n_filter=spec.n_filter)
        m = loop_margins(grid, Pg * C)
        if m.gm >= GM_MIN and m.pm_deg >= PM_MIN and m.ms <= 2.3:
            return True
    return False


def lti_cases(family: str) -> list[tuple[str, dict[str, Any], dict[str, Any]]]:
    """The lti plants of a family (see the module's docstring)."""
    cases = []
    for rate in (500.0, 125.0):
        if family == "resonance":
            # issue 21's own plant (true GM 1.52, Ms 5.6 with the design the old picture certified)
            cases.append(("issue 21: 90000/(0.02s³+1.36s²+1818s+90000)", dict(
                num=[90000.0], den=[0.02, 1.36, 1818.0, 90000.0], delay=0.004, noise_std=1e-3, rate=rate,
                seed=len(cases)), {}))
            for wr in (300.0, 450.0):  # a fast servo 50/(s + 50) with a resonance above the band
                for z in (0.05, 0.1):
                    den3 = list(np.polymul([1.0 / 50, 1.0], [1.0 / wr**2, 2 * z / wr, 1.0]))
                    cases.append((f"fast res {wr:g} ζ{z:g}", dict(num=[1.0], den=den3, delay=0.004, noise_std=1e-3,
                                                                   rate=rate, seed=len(cases)), {}))
            for wr in (60.0, 120.0, 300.0, 450.0):
                for z in (0.05, 0.1):
                    # a joint velocity servo 625/(s² + 30s + 625) (25 rad/s, ζ 0.6, like the simulated
                    # UR10's) with a resonance wr, ζ z on top: num/den highest power first
                    den = [1.0 / 625, 30.0 / 625, 1.0]
                    res = [1.0 / wr**2, 2 * z / wr, 1.0]
                    den3 = list(np.polymul(den, res))
                    cases.append((f"res {wr:g} ζ{z:g}", dict(num=[1.0], den=den3, delay=0.006, noise_std=1e-3,
                                                              rate=rate, seed=len(cases)), {}))
        elif family == "damping":
            for wn, z, delay in ((40.0, 0.05, 0.008), (60.0, 0.1, 0.01), (80.0, 0.05, 0.01)):
                for noise in (1e-3, 0.0):
                    cases.append((f"ζ{z:g} at {wn:g}, noise {noise:g}",
                                  dict(num=[wn**2], den=[1.0, 2 * z * wn, wn**2], delay=delay, noise_std=noise,
                                       rate=rate, seed=len(cases)), {}))
    return cases


def sim_family_cases(family: str) -> list[tuple[str, float, int, float, int, dict[str, Any], dict[str, Any]]]:
    """The sim cases of the noise and seeds families."""
    cases = []
    if family == "noise":
        for noise in (3e-3, 1e-2):
            for rate in (500.0, 125.0):
                for j in (2, 3, 5):
                    for seed in range(3):
                        cases.append(("paper2", 0.0, j, rate, 11 * len(cases) + seed, {}, {"noise_std": noise}))
    elif family == "seeds":
        for rate, sim in ((500.0, {}), (125.0, {}), (500.0, {"latency": 4})):
            for seed in range(6):
                cases.append(("paper2", 0.0, 3, rate, seed, {}, dict(sim)))
    return cases


def summarise_family(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Accepted, unsafe accepts, accepted where a safe design exists, refusals."""
    ok = [r for r in rows if "error" not in r]
    acc = [r for r in ok if r["accepted"]]
    unsafe = [r for r in acc if (r["true_pm"] is not None and r["true_pm"] < PM_MIN)
              or (r["true_gm"] is not None and r["true_gm"] < GM_MIN)]
    exists = [r for r in rows if r.get("safe_exists", True)]
    certified = [r for r in ok if r.get("margins_passed") and ((r["true_pm"] is not None and r["true_pm"] < PM_MIN)
                                                                or (r["true_gm"] is not None and r["true_gm"] < GM_MIN))]
    return {"cases": len(rows), "refused": len(rows) - len(ok), "accepted": len(acc), "accepted_unsafe": len(unsafe),
            "margins_certified_unsafe": len(certified),
            "safe_design_exists": len(exists),
            "accepted_where_safe_exists": sum(1 for r in exists if "error" not in r and r["accepted"]),
            "P_bound_coverage": sum(r["P_err"] <= r["P_bound"] for r in ok if r.get("P_err") is not None)
            / max(sum(r.get("P_err") is not None for r in ok), 1),
            "dP_bound_coverage": sum(r["dP_err"] <= r["dP_bound"] for r in ok if r.get("dP_err") is not None)
            / max(sum(r.get("dP_err") is not None for r in ok), 1)}


def summarise_noise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per noise and rate: cases, refused before motion with advice (then followed), run to a
    verdict, accepted, unsafe accepts, P and dP/dω bound coverage, median robot time (s)."""
    import statistics

    out: dict[str, Any] = {}
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(f"{r['sim']['noise_std']:g} at {r['rate']:g} Hz", []).append(r)
    for name, g in groups.items():
        ok = [r for r in g if "error" not in r]
        acc = [r for r in ok if r["accepted"]]
        cov = [r for r in ok if r.get("P_err") is not None]
        out[name] = {
            "cases": len(g), "advised": sum(1 for r in g if r.get("advised")), "verdicts": len(ok),
            "accepted": len(acc),
            "unsafe": sum(1 for r in acc if r["true_pm"] < PM_MIN or r["true_gm"] < GM_MIN),
            "P_cover": f"{sum(r['P_err'] <= r['P_bound'] for r in cov)}/{len(cov)}",
            "dP_cover": f"{sum(r['dP_err'] <= r['dP_bound'] for r in cov)}/{len(cov)}",
            "motion_s": statistics.median(r["motion_s"] for r in ok) if ok else None,
            "survey_periods": sorted({r["advised"]["survey_periods"] for r in g if r.get("advised")}),
            "followed_twice": sum(1 for r in g if r.get("follows", 0) > 1),
            "errors": [r["error"][:80] for r in g if "error" in r],
        }
    return out


def summarise_seeds(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per group of seeds: the relative spread of Kp (std/mean) and how many seeds' Kp lie
    within twice their reported 1σ of the group's median."""
    import statistics

    out: dict[str, Any] = {}
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(f"{r['rate']:g} Hz{' latency ' + str(r['sim']['latency']) if r['sim'].get('latency') else ''}",
                          []).append(r)
    within = total = 0
    for name, g in groups.items():
        kps = [r["kp"] for r in g if r.get("kp")]
        if len(kps) < 2:
            out[name] = {"designs": len(kps)}
            continue
        med = statistics.median(kps)
        inside = sum(1 for r in g if r.get("kp") and abs(r["kp"] - med) <= 2 * r["kp_rel_std"] * r["kp"])
        within += inside
        total += len(kps)
        out[name] = {"designs": len(kps), "kp_rel_spread": statistics.pstdev(kps) / statistics.mean(kps),
                     "kp_within_2sigma": inside, "omega": [round(r["omega"], 1) for r in g],
                     "accepted": sum(1 for r in g if r["accepted"]),
                     "reported_kp_rel_std_median": statistics.median(r["kp_rel_std"] for r in g if r.get("kp"))}
    out["kp_within_reported"] = within / max(total, 1)
    return out


def _override(values: dict[str, float]) -> None:
    """A calibration sweep (`--override`): set module constants (``"urtune.method.predict.ANCHOR_LEAD"``)
    in this worker before it tunes."""
    import importlib

    for name, value in values.items():
        module, attr = name.rsplit(".", 1)
        mod = importlib.import_module(module)
        if not hasattr(mod, attr):
            raise SystemExit(f"--override: {module} has no {attr}")
        setattr(mod, attr, value)


def _pool(a: argparse.Namespace) -> Any:
    overrides = json.loads(a.override)
    return mp.get_context("spawn").Pool(a.workers, initializer=_override, initargs=(overrides,))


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
    ap.add_argument("--override", default="{}",
                    help="module constants for a calibration sweep, as JSON, e.g. '{\"urtune.method.predict.ANCHOR_LEAD\": 0}'")
    ap.add_argument("--family", choices=["default", "resonance", "damping", "noise", "seeds"], default="default",
                    help="the default grid, or a family off the happy path (issue 21)")
    a = ap.parse_args()
    if a.family != "default":
        return family_main(a)
    poses = ["paper1", "paper2"] if a.quick else list(POSES)
    payloads = [0.0, 10.0] if a.quick else [0.0, 5.0, 10.0]
    rates = [500.0] if a.quick else [500.0, 125.0]
    options = json.loads(a.spec)
    sim = json.loads(a.sim)
    cases = [(p, m, j, r, 7 * i, options, sim) for i, (p, m, j, r) in enumerate(
        (p, m, j, r) for r in rates for p in poses for m in payloads for j in range(1, 7))]
    t0 = time.perf_counter()
    with _pool(a) as pool:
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


def family_main(a: argparse.Namespace) -> int:
    """Run one family (see the module's docstring) and print its rows and summary."""
    t0 = time.perf_counter()
    with _pool(a) as pool:
        if a.family in ("resonance", "damping"):
            rows = pool.map(one_lti, lti_cases(a.family), chunksize=1)
        else:
            rows = pool.map(one, sim_family_cases(a.family), chunksize=1)
    if a.family in ("resonance", "damping"):
        for r in rows:
            if "error" in r:
                print(f"| {r['name']} | {r['rate']:g} | refused: {r['error'][:90]} | safe design exists: {r['safe_exists']} |")
                continue
            print(f"| {r['name']} | {r['rate']:g} | {r['omega']:.1f} | {'accept' if r['accepted'] else 'reject'} | "
                  f"{_f(r['true_gm'], '.2f')} | {_f(r['true_pm'], '.1f')} | {_f(r['true_ms'], '.2f')} | "
                  f"{_f((r['pred'] or {}).get('gm'), '.2f')} | {_f((r['test_gain'] or {}).get('sine'), '.3g')} | "
                  f"{r['safe_exists']} | {'; '.join(x.split(' (')[0] for x in r['reasons'])[:80]} |")
        s = summarise_family(rows)
    else:
        print(table(rows))
        s = summarise(rows) | summarise_family(rows)
        if a.family == "seeds":
            s |= summarise_seeds(rows)
        if a.family == "noise":
            s |= summarise_noise(rows)
    print()
    for k, v in s.items():
        print(f"{k}: {v:.3g}" if isinstance(v, float) else f"{k}: {v}")
    print(f"{a.family} wall time {time.perf_counter() - t0:.0f} s with {a.workers} workers")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"rows": rows, "summary": s}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
