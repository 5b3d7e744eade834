"""Issue 21's findings, with its commands as written: each run through the CLI in this
process, its result read back and held to the driver's truth (the lti driver's exact
sampled response; the sim's linearised one), which the verdict never sees."""

from __future__ import annotations

import json
import math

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


def test_finding3_noise_raises_the_test_gain_within_the_announced_envelope(tmp_path):
    # 3e-3 rad/s of noise: every tune exited 1 with "only 0–2 tones … raise --amplitude"
    run, r = _tune(tmp_path, "-o", "noise_std=0.003", "tune", "--joint", "3")
    assert "raise --amplitude" not in run.err
    survey = [e for e in r["events"] if e["kind"] == "phase" and e["message"].startswith("frequency survey")]
    assert survey and "C=0.5," not in survey[0]["message"]  # the gain was raised for the noise
    if "aborted" in r:  # still too noisy within the announcement: the refusal names the cause
        assert "standard error" in r["aborted"] and "residual" in r["aborted"]
        return
    tg = r["test_gain"]
    assert tg["survey"] > 0.5 and "noise" in tg["reason"]
    assert max(abs(u) for u in r["records"]["survey"]["u"]) <= r["envelope"]["command_velocity"] + 1e-12
    if r["verdict"]["accepted"]:
        assert _safe(r["truth"])
