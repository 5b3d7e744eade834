"""The verdict: each check decides on its own measured value, exit 3 for a rejected design,
and on the simulated arm the verdict agrees with the truth it never sees."""

import json
import math

import anyio
import pytest

import urtune
from urtune.app.cli import main
from urtune.spec import TuneSpec
from urtune.method.verdict import beats_default, judge

SPEC = TuneSpec()
GOOD_PID = {"slope_mismatch_deg": 0.0}
GOOD_PRED = {"gm": 4.0, "pm_deg": 50.0, "ms": 1.6}
GOOD_BOUND = {"P_rel": 0.03, "dP_rel": 0.2}
GOOD_VAL = {"default": {"iae": 0.005, "overshoot_pct": 10.0, "settling_time": 0.3},
            "pid": {"iae": 0.004, "overshoot_pct": 9.0, "settling_time": 0.2}}


def _judge(**over):
    kw = dict(spec=SPEC, design=GOOD_PID, predicted=GOOD_PRED, bound=GOOD_BOUND, survey_disagreement=0.02,
              validation=GOOD_VAL)
    kw.update(over)
    return judge(**kw)


def test_all_good_is_accepted_and_beats_the_default():
    v = _judge()
    assert v["accepted"] and v["reasons"] == [] and v["beats_default"] is True
    assert all(c["passed"] for c in v["checks"].values())


@pytest.mark.parametrize("over,check", [
    ({"predicted": {**GOOD_PRED, "pm_deg": 40.0}}, "predicted_pm"),
    ({"predicted": {**GOOD_PRED, "gm": 1.7}}, "predicted_gm"),
    ({"predicted": {**GOOD_PRED, "ms": 2.8}}, "predicted_ms"),
    ({"design": {"slope_mismatch_deg": 5.0}}, "slope_mismatch"),
    ({"bound": {"P_rel": 0.25, "dP_rel": 0.2}}, "P_error_bound"),
    ({"bound": {"P_rel": 0.03, "dP_rel": 2.4}}, "dP_error_bound"),
    ({"survey_disagreement": 0.2}, "survey_agreement"),
    ({"validation": {**GOOD_VAL, "pid": {**GOOD_VAL["pid"], "iae": 0.007}}}, "iae_vs_default"),
    ({"validation": {**GOOD_VAL, "pid": {**GOOD_VAL["pid"], "overshoot_pct": 30.0}}}, "overshoot_vs_default"),
    ({"validation": {**GOOD_VAL, "pid": {**GOOD_VAL["pid"], "settling_time": None}}}, "settles"),
])
def test_each_failed_check_rejects_with_its_value_and_limit(over, check):
    v = _judge(**over)
    assert not v["accepted"]
    assert not v["checks"][check]["passed"]
    assert [c for c, r in v["checks"].items() if not r["passed"]] == [check]
    assert len(v["reasons"]) == 1 and v["reasons"][0].startswith(check)


def test_a_design_that_does_not_beat_the_default_can_still_meet_its_specification():
    worse = {**GOOD_VAL, "pid": {**GOOD_VAL["pid"], "iae": 0.0052}}  # 4 % worse: within resolution
    v = _judge(validation=worse)
    assert v["accepted"] and v["beats_default"] is False
    assert beats_default({**GOOD_VAL, "pid": {**GOOD_VAL["pid"], "overshoot_pct": 15.5}}) is False
    assert beats_default(None) is None


def test_no_design_is_rejected_with_the_reason():
    v = judge(spec=SPEC, design=None, predicted=None, bound=None, survey_disagreement=None, validation=None,
              design_error="no tangency: try a lower omega")
    assert not v["accepted"] and "no tangency" in v["reasons"][0]


def test_the_circle_ms_limit():
    from urtune.method.verdict import _circle_ms

    assert _circle_ms(2.0, 45.0) == pytest.approx(2.0, rel=1e-9)  # 1/(R − (Cc − 1)) = 1/0.5


def test_cli_exits_3_for_a_rejected_design_and_writes_the_result(tmp_path, capsys):
    """A plant and ω̄ with no tangency (the KC design is degenerate or refused): exit 3, the
    summary says REJECTED and why, the JSON holds the verdict."""
    out = tmp_path / "r.json"
    rc = main(["--driver", "lti", "-o", "num=1", "-o", "den=0.02,1", "-o", "delay=0.03", "tune", "--omega", "18",
               "--periods", "12", "--step", "0", "--json", str(out)])
    r = json.loads(out.read_text())
    assert rc == 3 and not r["verdict"]["accepted"] and r["verdict"]["reasons"]
    assert "REJECTED" in capsys.readouterr().out


@pytest.mark.parametrize("joint,pose", [(2, "paper1"), (5, "paper2"), (3, "paper2")])
def test_on_the_sim_an_accepted_design_meets_its_true_margins_and_bounds_cover(joint, pose):
    """The verdict never sees the truth; when it accepts, the truth agrees (true PM ≥ 0.9·45°,
    GM ≥ 0.9·2) and the printed error bound covers the true error of P."""
    async def go():
        async with urtune_sim().SimDriver(pose=pose, seed=joint) as d:
            return await urtune.tune(d, TuneSpec(joint=joint))

    r = anyio.run(go)
    t = r.truth
    assert t.P_rel_error <= r.identification.error_bound.P_rel
    assert t.P_rel_error < 0.05
    if r.verdict.accepted:
        assert t.pm_deg >= 0.9 * 45.0 and t.gm >= 0.9 * 2.0
        # the margin predicted from the measured picture: within ±5° of the truth on the grid (p5–p95)
        assert r.verdict.checks["predicted_pm"].value == pytest.approx(t.pm_deg, abs=8.0)
    assert r.omega_choice and r.omega == r.omega_choice.omega and math.isfinite(r.omega)


def urtune_sim():
    import urtune_sim

    return urtune_sim
