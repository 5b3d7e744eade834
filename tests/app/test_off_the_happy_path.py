"""Issue 21's findings, with its commands as written: each run through the CLI in this
process, its result read back and held to the driver's truth (the lti driver's exact
sampled response; the sim's linearised one), which the verdict never sees."""

from __future__ import annotations

import json
import math
import re

import pytest

from hardening_support import run_main


def _tune(tmp_path, *argv: str):
    out = tmp_path / "r.json"
    run = run_main([*argv, "--json", str(out), "--records", "none"])
    result = json.loads(out.read_text()) if out.exists() else None
    return run, result


def _safe(truth) -> bool:
    return truth["gm"] is not None and truth["gm"] >= 1.8 and truth["pm_deg"] >= 40.5


def test_finding1_a_resonance_above_the_band_is_never_certified(tmp_path):
    # true GM 1.52, Ms 5.6 when the old picture said GM ∞ or 4–6.9
    run, r = _tune(tmp_path, "--driver", "lti", "-o", "num=90000", "-o", "den=0.02,1.36,1818,90000", "-o",
                   "delay=0.004", "-o", "noise_std=0.001", "tune")
    assert run.code in (0, 3), run.err
    if r["verdict"]["accepted"]:
        assert _safe(r["truth"])
    pred = (r["pid"] or {}).get("predicted")
    if pred is not None:
        assert pred["gm"] is not None and math.isfinite(pred["gm"])  # never ∞ because the band ends
        assert pred["band"][1] > 100 and pred["unmeasured_gain"] > 0
        check = r["verdict"]["checks"]["unmeasured_gain"]
        assert "rad/s" in check["what"] and "1/ω" in check["what"]
    # the survey measured the resonance: tones up to 0.8 of Nyquist
    assert max(r["survey"]["picture"]["tones"]["omega"]) > 0.79 * math.pi * 500


def test_finding2_an_unstable_test_loop_is_caught_and_the_gain_lowered(tmp_path):
    run, r = _tune(tmp_path, "--driver", "lti", "-o", "num=3600", "-o", "den=1,12,3600", "-o", "delay=0.01", "tune")
    assert run.code in (0, 3), run.err  # no velocity-limit abort (exit 1) any more
    tg = r["test_gain"]
    assert tg["surveys_given_up"] and tg["survey"] < 0.5 and tg["sine"] <= tg["survey"]
    assert r["identification"]["controller_gain"] == pytest.approx(tg["sine"])
    if r["verdict"]["accepted"]:
        assert _safe(r["truth"])


def test_finding2_a_lightly_damped_mode_without_noise_gets_no_wrong_advice(tmp_path):
    run, r = _tune(tmp_path, "--driver", "lti", "-o", "num=1600", "-o", "den=1,4,1600", "-o", "delay=0.008", "-o",
                   "noise_std=0", "tune")
    assert "raise --amplitude" not in run.err + run.out
    assert run.code in (0, 3), run.err
    assert r["test_gain"]["sine"] < 0.5
    if r["verdict"]["accepted"]:
        assert _safe(r["truth"])


def test_finding5_a_disagreement_the_bound_covers_is_a_rejection_not_a_quarter(tmp_path):
    # the transient's slope 209 % off, the survey's near: the old bound added a quarter of the
    # gap (25 %) and the PID overshot 145 %. The bound now reaches the survey's slope, which is
    # past what a design may rest on; the truth here is the friction-free linearisation, which
    # Coulomb friction this strong moves away from both measurements
    run, r = _tune(tmp_path, "-o", "coulomb=3", "tune", "--joint", "6")
    assert run.code == 3, run.err
    terms = r["identification"]["error_bound_terms"]
    assert terms["dP_rel"] >= terms["survey_gap_dP_rel"] > 1.0
    assert not r["verdict"]["checks"]["dP_error_bound"]["passed"]


def test_finding5_the_bounds_cover_the_truth_where_the_joint_is_linear(tmp_path):
    run, r = _tune(tmp_path, "-o", "seed=1", "tune", "--joint", "3", "--pose=paper2")
    assert run.code in (0, 3), run.err
    terms = r["identification"]["error_bound_terms"]
    assert terms["dP_rel"] >= terms["survey_gap_dP_rel"] and terms["P_rel"] >= terms["survey_gap_P_rel"]
    assert r["truth"]["bound_covers_P"] and r["truth"]["bound_covers_dP"]
    if r["verdict"]["accepted"]:
        assert _safe(r["truth"])


def test_finding6_the_automatic_omega_has_the_neighbours_the_docs_promise(tmp_path):
    # `-o command_filter=0`: ω̄ landed on the scan's top point (134 rad/s); the docs now say what
    # the rule is — every neighbour the scan has meets the specification too
    run, r = _tune(tmp_path, "-o", "command_filter=0", "tune")
    assert run.code in (0, 3), run.err
    cands = r["omega_choice"]["candidates"]
    k = min(range(len(cands)), key=lambda i: abs(cands[i]["omega"] - r["omega"]))
    for n in (k - 1, k + 1):
        if 0 <= n < len(cands):
            assert cands[n].get("shortfall", 1.0) <= 0.0


def _covered(r) -> bool:
    t, b = r["truth"], r["identification"]["error_bound"]
    return t["P_rel_error"] <= b["P_rel"] and t["dP_rel_error"] <= b["dP_rel"]


@pytest.mark.parametrize("rate", ["500", "125"])
def test_finding3_noise_of_3e3_runs_to_a_verdict_within_the_announced_envelope(tmp_path, rate):
    # 3e-3 rad/s of noise: every tune exited 1 with "only 0–2 tones … raise --amplitude"
    run, r = _tune(tmp_path, "-o", "noise_std=0.003", "-o", f"rate={rate}", "tune")
    assert run.code in (0, 3), run.err
    assert "raise --amplitude" not in run.err
    plan = [e for e in r["events"] if e["message"] == "survey plan"]
    assert plan and sum(w < 70 for w in plan[0]["data"]["multisine"]["omega"]) == 5  # the noise's tones, not the spec's 12
    assert "noise" in r["test_gain"]["reason"]
    assert _covered(r)
    env = r["envelope"]
    assert env["measured_velocity"] <= env["peak_velocity"] + 1e-12
    if r["verdict"]["accepted"]:
        assert _safe(r["truth"])


def _advised(err: str) -> list[str]:
    """The flags a refusal advises ('run again with --flag value …'), as argv."""
    m = re.search(r"run again with ((?:--[a-z-]+ [0-9.]+ ?)+)", err)
    assert m, err
    return m.group(1).split()


@pytest.mark.parametrize("rate", ["500", "125"])
def test_finding3_noise_of_1e2_is_refused_before_motion_and_the_advice_works(tmp_path, rate):
    """The default tune at 10× the default noise: refused after the pre-roll, before anything
    travelled, with the survey's length and the excursion it needs; run with those flags, the
    tune runs to a verdict whose bounds cover the truth, and accepts nothing unsafe."""
    argv = ("-o", "noise_std=0.01", "-o", f"rate={rate}", "tune")
    run, r = _tune(tmp_path, *argv)
    assert run.code == 1 and "refused before the survey, nothing moved" in run.err
    assert set(r["records"]) <= {"pre_roll"}  # it moved nothing: no travel, no survey
    flags = _advised(run.err)
    assert flags[0] == "--survey-periods" and "--max-excursion" in flags
    run, r = _tune(tmp_path, *argv, *flags)
    assert run.code in (0, 3), run.err
    assert r["spec"]["survey_periods"] == int(flags[1])
    assert _covered(r)
    env = r["envelope"]
    assert env["measured_velocity"] <= env["peak_velocity"] + 1e-12
    if r["verdict"]["accepted"]:
        assert _safe(r["truth"])


def test_finding3_a_longer_survey_refused_for_its_excursion_is_told_the_excursion_that_works(tmp_path):
    """A survey longer than the default excursion holds is refused before motion (exit 2) with
    the excursion it needs — not "lower step", which would not help — and runs with it."""
    run, _ = _tune(tmp_path, "tune", "--survey-periods", "12")
    assert run.code == 2 and "lower step" not in run.err
    m = re.search(r"raise max_excursion to ([0-9.]+)", run.err)
    assert m, run.err
    run, r = _tune(tmp_path, "tune", "--survey-periods", "12", "--max-excursion", m.group(1))
    assert run.code in (0, 3), run.err
    assert r["spec"]["survey_periods"] == 12 and len(r["survey"]["multisine"]["omega"]) >= 12
    assert r["envelope"]["measured_velocity"] <= r["envelope"]["peak_velocity"] + 1e-12
