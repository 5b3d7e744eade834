"""Measuring again by itself: a tune whose predicted PM is within its own error of its limit
surveys once more (same multisine, gain and travel), averages the pictures and decides —
within the announced envelope and the excursion, its robot time counted, what it did in the
result. The case is one of the default grid's (paper1, 5 kg, shoulder, 125 Hz): rejected
for a predicted PM of 42.5° ± 6.9° against the 42.75° limit while its true PM is 47°."""

from __future__ import annotations

import anyio
import pytest

from urtune import TuneSpec, tune
from urtune_sim import SimDriver

UNCERTAIN = dict(pose="paper1", payload=5.0, rate=125.0, seed=553)


class Watched(SimDriver):
    """The sim, counting the commands it ran and keeping every joint position it gave."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.commands = 0
        self.q_seen: list[tuple[float, ...]] = []

    async def read(self):
        state = await super().read()
        self.q_seen.append(tuple(state.q))
        return state

    async def write(self, command):
        self.commands += 1
        await super().write(command)


def _tune(spec: TuneSpec, **sim):
    async def go():
        async with Watched(**sim) as d:
            return await tune(d, spec), d

    return anyio.run(go)


@pytest.fixture(scope="module")
def remeasured():
    return _tune(TuneSpec(joint=2), **UNCERTAIN)


def test_an_uncertain_margin_is_measured_again_and_decided(remeasured):
    r, _ = remeasured
    assert r.remeasure is not None
    first = r.remeasure.attempts[0]
    assert first.uncertain == ["predicted_pm"]  # the case is the one asked for: uncertain at first
    assert first.error_before["predicted_pm"] > 5.0  # ±6.9°: the sine and the first survey disagreed by 9 %
    assert first.error_after["predicted_pm"] < 0.75 * first.error_before["predicted_pm"]
    assert "survey 2" in first.remedy and r.remeasure.decided
    assert any("within its own error of its limit" in n for n in r.notes)
    pm = r.verdict.checks["predicted_pm"]
    assert pm.passed and r.verdict.accepted  # decided on the better picture: accepted, and safe
    assert r.truth.pm_deg >= 40.5 and r.truth.gm >= 1.8
    assert abs(pm.value - r.truth.pm_deg) < abs(42.53 - r.truth.pm_deg)  # the averaged picture is nearer the truth


def test_the_repeat_is_counted_and_stays_inside_what_was_announced(remeasured):
    r, d = remeasured
    ts = r.driver.period
    records = r.records.model_dump()
    assert "survey2" in records and "resurvey_out" in records and "resurvey_end" in records
    assert len(records["survey2"]["t"]) == len(records["survey"]["t"])  # the survey ran again, whole
    assert r.motion_time == pytest.approx(d.commands * ts)  # robot time: every cycle driven, the repeat's too
    repeat = sum(len(records[k]["t"]) for k in ("resurvey_out", "survey2", "resurvey_end", "resurvey_fit", "design2"))
    assert r.remeasure.attempts[0].robot_time == pytest.approx(repeat * ts, abs=1e-9)
    # within the announcement, and the joint never past 90 % of its excursion
    assert r.envelope.measured_velocity <= r.envelope.peak_velocity
    far = max(abs(q[1] - r.start_pose[1]) for q in d.q_seen)
    assert far <= 0.9 * r.spec.limits.max_excursion


def test_a_clear_decision_is_not_measured_again():
    r, _ = _tune(TuneSpec(joint=3), pose="paper2", seed=0)
    decisions = {k: c.decision for k, c in r.verdict.checks.items() if k.startswith("predicted_")}
    assert set(decisions.values()) == {"clear"}
    assert r.remeasure is None and "survey2" not in r.records.model_dump()
