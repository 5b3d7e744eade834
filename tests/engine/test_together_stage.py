"""The together stage inside an arm tune (`tune_arm(..., together=together_stage)`), on the
simulated arm: every designed joint's verdict gains the together checks, and one that fails
them is rejected with the reason; an accepted joint's true together margins (the simulator's
model, every joint's friction out, never seen by the verdict) meet the specification's 0.9; the
together steps run with every PID and feed the verdict's step checks; a slowed design says so;
on lti (six independent joints) together equals alone."""

from __future__ import annotations

import anyio
import pytest

from urtune.app.arm_summary import format_arm
from urtune.engine.arm import tune_arm
from urtune.engine.together_stage import together_stage
from urtune.results import TogetherMargins, TogetherTruth, TogetherValidation
from urtune.spec import TuneSpec
from urtune_lti import LtiDriver


def _run(factory, joints):
    async def main():
        async with factory() as d:
            return await tune_arm(d, [TuneSpec(joint=j) for j in joints], together=together_stage)
    return [r.model_dump(mode="json") for r in anyio.run(main)]


@pytest.fixture(scope="module")
def sim_arm():
    from urtune_sim import SimDriver

    return _run(SimDriver, [2, 3, 4])  # shoulder, elbow, wrist1: coupled at the paper's pose


def test_every_verdict_has_the_together_checks_and_the_set_holds(sim_arm):
    arm = sim_arm[0]["arm"]
    together = TogetherMargins.model_validate(arm["together"])
    designed = [r for r in sim_arm if r["pid"] is not None]  # a joint without a design keeps its verdict
    assert [j.joint for j in together.joints] == [r["joint"] for r in designed] and len(designed) >= 2
    for r in designed:
        checks = r["verdict"]["checks"]
        assert {"together_gm", "together_pm", "together_ms", "set_stable"} <= set(checks)
        assert checks["set_stable"]["passed"] is together.stability.stable
        failed = [k for k in ("together_gm", "together_pm", "together_ms", "set_stable") if not checks[k]["passed"]]
        assert not (failed and r["verdict"]["accepted"])  # a joint that fails together is rejected
        assert all(any(reason.startswith(k) for reason in r["verdict"]["reasons"]) for k in failed)
    # the truth (never seen by the verdict) agrees: every accepted joint holds its margins together
    truth = TogetherTruth.model_validate(arm["together_truth"])
    for r, t in zip(designed, truth.joints):
        if r["verdict"]["accepted"]:
            assert t.together.pm_deg >= 0.9 * 45.0 and (t.together.gm is None or t.together.gm >= 1.8)
    assert truth.stability.stable


def test_the_together_steps_ran_with_every_pid(sim_arm):
    arm = sim_arm[0]["arm"]
    val = TogetherValidation.model_validate(arm["validation"])
    designed = [r for r in sim_arm if r["pid"] is not None]
    assert [s.joint for s in val.joints] == [r["joint"] for r in designed]
    for s in val.joints:
        assert s.pid is not None and s.pid.iae is not None and s.default.crosstalk is not None
    # the verdict's step checks come from the together steps
    for r, s in zip(designed, val.joints):
        assert r["verdict"]["checks"]["iae_vs_default"]["value"] == pytest.approx(s.pid.iae / s.default.iae)
    assert "together validation" in format_arm(arm)


def test_slowed_designs_say_so(sim_arm):
    together = sim_arm[0]["arm"]["together"]
    for row in together["joints"]:
        if row["scale"] != 1.0:
            assert any(f"joint {row['joint']} slowed ×{row['scale']:g}" in n for n in together["notes"])
            # the joint's pid section is the PID it runs together: the alone design slowed, Kp·κ, Ti/κ
            r = next(x for x in sim_arm if x["joint"] == row["joint"])
            assert (r["pid"]["kp"], r["pid"]["ti"], r["pid"]["td"]) == (row["kp"], row["ti"], row["td"])
            note = next(n for n in r["pid"]["notes"] if n.startswith(f"slowed by κ = {row['scale']:g}"))
            alone_kp = float(note.split("alone: Kp ")[1].split(",")[0])
            assert row["kp"] == pytest.approx(alone_kp * row["scale"], rel=1e-3)
            assert r["pid"]["ki"] == pytest.approx(row["kp"] / row["ti"])


@pytest.mark.slow
def test_lti_together_equals_alone():
    res = _run(LtiDriver, [2, 3])
    arm = res[0]["arm"]
    for row in arm["together"]["joints"]:
        assert row["scale"] == 1.0
        assert row["together"]["pm_deg"] == pytest.approx(row["alone"]["pm_deg"], abs=1e-6)
    for row in arm["validation"]["joints"]:
        assert row["pid"]["crosstalk"] < 1e-3
    assert all(r["verdict"]["checks"]["together_pm"]["passed"] for r in res)
