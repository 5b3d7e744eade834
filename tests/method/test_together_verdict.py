"""The verdict's together checks: a joint that passes alone and fails together is rejected
with the reason; a margin the band does not certify fails; an unstable set rejects every
joint; a decoupled set adds only passing checks."""

from __future__ import annotations

import math

import numpy as np
from mimo_support import NF, TS, matrix, plant

from urtune.method.together import band_grid, together_margins
from urtune.method.together_verdict import judge_together, together_checks
from urtune.method.verdict import judge
from urtune.spec import TuneSpec

SPEC = TuneSpec()
PIDS = [(2.5, 0.04, 0.005), (2.0, 0.04, 0.005)]
BAND = band_grid((5.0, 500.0), 600)
GOOD = judge(spec=SPEC, design={"slope_mismatch_deg": 0.0}, predicted={"gm": 4.0, "pm_deg": 50.0, "ms": 1.6},
             bound={"P_rel": 0.03, "dP_rel": 0.2}, survey_disagreement=0.02,
             validation={"default": {"iae": 0.005, "overshoot_pct": 10.0, "settling_time": 0.3},
                         "pid": {"iae": 0.004, "overshoot_pct": 9.0, "settling_time": 0.2}})


def _margins(coupling: float, pids=PIDS, band=BAND):
    return together_margins(band, matrix(plant(1.0, coupling, coupling), band), pids, period=TS, n_filter=NF)


def test_decoupled_set_passes_every_together_check():
    tm = _margins(0.0)
    for j in (0, 1):
        v = judge_together(GOOD, tm, j, SPEC)
        assert v["accepted"] and v["reasons"] == []
        assert {"together_gm", "together_pm", "together_ms", "set_stable"} <= set(v["checks"])
        assert v["checks"]["together_pm"]["value"] == tm.alone[j].pm_deg


def test_a_joint_that_passes_alone_and_fails_together_is_rejected():
    tm = _margins(1.1)
    assert tm.alone[0].pm_deg > 70 and tm.together[0].pm_deg < 30
    v = judge_together(GOOD, tm, 0, SPEC)
    assert GOOD["accepted"] and not v["accepted"]
    assert not v["checks"]["together_pm"]["passed"]
    assert v["checks"]["together_pm"]["value"] == tm.together[0].pm_deg
    assert any(r.startswith("together_pm") and "other tuned PIDs" in r for r in v["reasons"])
    assert v["checks"]["predicted_pm"]["passed"]  # the alone checks stay as they were


def test_an_unstable_set_rejects_every_joint():
    pids = [(kp * 1.5, ti, td) for kp, ti, td in PIDS]
    tm = _margins(0.9, pids)
    assert tm.stability.stable is False and tm.stability.unstable_poles == 2
    for j in (0, 1):
        c = together_checks(tm, j, SPEC)["set_stable"]
        assert not c["passed"] and c["value"] >= 1
        assert not judge_together(GOOD, tm, j, SPEC)["accepted"]


def test_a_set_the_band_cannot_decide_rejects_every_joint():
    pids = [(kp * 3.0, ti, td) for kp, ti, td in PIDS]
    tm = _margins(0.9, pids)
    assert tm.stability.stable is None
    c = together_checks(tm, 1, SPEC)["set_stable"]
    assert not c["passed"] and c["value"] is None and "cannot be decided" in c["what"]


def test_a_margin_the_band_does_not_certify_fails():
    band = band_grid((300.0, 600.0), 200)  # the loops cross over below it
    tm = _margins(0.0, band=band)
    assert math.isnan(tm.together[0].pm_deg)
    c = together_checks(tm, 0, SPEC)["together_pm"]
    assert not c["passed"] and c["value"] is None and "not certified" in c["what"]


def test_limits_are_the_alone_checks():
    tm = _margins(0.0)
    c = together_checks(tm, 0, SPEC)
    assert c["together_pm"]["limit"] == GOOD["checks"]["predicted_pm"]["limit"]
    assert c["together_gm"]["limit"] == GOOD["checks"]["predicted_gm"]["limit"]
    assert c["together_ms"]["limit"] == GOOD["checks"]["predicted_ms"]["limit"]
    assert np.isfinite(c["together_ms"]["value"])


def test_an_arm_joint_is_judged_on_the_pid_it_runs_and_its_together_step():
    from urtune.method.together_verdict import judge_joint

    tm = _margins(0.0)
    kw = dict(joint=0, design={"slope_mismatch_deg": 0.0}, bound={"P_rel": 0.03, "dP_rel": 0.2},
              survey_disagreement=0.02, margins=tm)
    good = {"step": 0.05, "default": {"iae": 0.005, "overshoot_pct": 10.0}, "pid": {"iae": 0.004, "overshoot_pct": 9.0,
                                                                                   "settling_time": 0.2}}
    v = judge_joint(SPEC, predicted=tm.alone[0].to_dict(), step=good, **kw)
    assert v["accepted"] and v["checks"]["predicted_pm"]["value"] == tm.alone[0].pm_deg
    slow = {**good, "pid": {**good["pid"], "iae": 0.006}}  # 1.2× the robot's own, together
    v = judge_joint(SPEC, predicted=tm.alone[0].to_dict(), step=slow, **kw)
    assert not v["accepted"] and v["reasons"][0].startswith("iae_vs_default")
    skipped = {"step": 0.05, "default": {}, "pid": None, "skipped": "not run"}
    v = judge_joint(SPEC, predicted=tm.alone[0].to_dict(), step=skipped, **kw)
    assert not v["accepted"] and "not run" in v["reasons"]


def test_a_redesigned_joint_is_not_judged_on_the_sine_point_it_no_longer_runs():
    """A joint redesigned at its effective plant: the sine point's checks (its error bounds,
    the alone design's tangency) are left out — a point 30 % uncertain no longer rejects it —
    while the survey's agreement with the sine test and every together check stay."""
    from urtune.method.together_verdict import POINT_CHECKS, judge_joint

    tm = _margins(0.0)
    step = {"step": 0.05, "default": {"iae": 0.005, "overshoot_pct": 10.0},
            "pid": {"iae": 0.004, "overshoot_pct": 9.0, "settling_time": 0.2}}
    kw = dict(joint=0, design={"slope_mismatch_deg": 2.0}, bound={"P_rel": 0.3, "dP_rel": 2.5},
              predicted=tm.alone[0].to_dict(), step=step, margins=tm)
    alone = judge_joint(SPEC, survey_disagreement=0.02, **kw)
    assert not alone["accepted"] and {"slope_mismatch", "P_error_bound", "dP_error_bound"} <= {
        r.split()[0] for r in alone["reasons"]}
    redesigned = judge_joint(SPEC, survey_disagreement=0.02, redesigned=30.0, **kw)
    assert redesigned["accepted"] and not set(POINT_CHECKS) & set(redesigned["checks"])
    assert {"survey_agreement", "together_pm", "together_gm", "set_stable", "iae_vs_default"} <= set(redesigned["checks"])
    disagrees = judge_joint(SPEC, survey_disagreement=0.3, redesigned=30.0, **kw)
    assert not disagrees["accepted"] and disagrees["reasons"][0].startswith("survey_agreement")


def test_a_null_together_margin_says_what_it_is():
    """Unknowns said as unknowns (issue 23): a together GM without a phase crossover in a band
    that ends low passes only with that statement beside its null; a PM the band does not
    certify fails with `unknown`, never silently."""
    low = band_grid((5.0, 12.0), 200)  # below every loop's phase crossover
    L = matrix(plant(1.0, 0.0, 0.0), low)[:, 0, 0]  # the decoupled loop's plant: its phase, read directly
    assert np.all(np.angle(L) > -np.pi / 2)  # a lag plant: with the PID, never −180° over this band
    tm = _margins(0.0, band=low)
    assert math.isinf(tm.together[0].gm)
    gm = together_checks(tm, 0, SPEC)["together_gm"]
    assert gm["passed"] and gm["value"] is None and "no phase crossover" in gm["no_crossing"]
    high = band_grid((300.0, 600.0), 200)
    pm = together_checks(_margins(0.0, band=high), 0, SPEC)["together_pm"]
    assert not pm["passed"] and pm["value"] is None and "not certified" in pm["unknown"]
    assert "unknown" not in together_checks(_margins(0.0), 0, SPEC)["together_pm"]  # a number needs no statement
