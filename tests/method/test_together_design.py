"""Designs that hold together: on an analytic coupled 2×2 plant whose alone designs lose
their margins together, the redesign meets the target in both views — checked against
python-control (the other loop closed with `control.feedback`, the closed set's poles) —
with the least detuning; a decoupled plant keeps its designs; an impossible set says so."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from mimo_support import NF, TS, diag, matrix, pid_tf, plant, poles_outside

from urtune.method.predict import predicted_margins
from urtune.method.survey import FrequencyPicture, Tones
from urtune.method.together import band_grid, together_margins
from urtune.method.together_design import SCALES, JointDesign, MarginSpec, hold_together
from urtune.calibration import AUTO_MS_FACTOR
from urtune.method.verdict import _circle_ms

SPEC = MarginSpec(gm=2.0, pm_deg=45.0, ms=AUTO_MS_FACTOR * _circle_ms(2.0, 45.0), period=TS, n_filter=NF)
BAND = band_grid((5.0, 500.0), 600)
PIDS = [(2.5, 0.04, 0.005), (2.0, 0.04, 0.005)]


def _reference_margins(sys: control.StateSpace, pids, joint: int) -> tuple[float, float]:
    """python-control: the other loop closed by feedback, the broken loop's (GM, PM)."""
    other = pid_tf(*pids[1 - joint])
    K = diag(other if joint == 1 else None, other if joint == 0 else None)
    p_eff = control.feedback(sys, K)[joint, joint]
    gm, pm, *_ = control.stability_margins(control.ss(pid_tf(*pids[joint])) * p_eff, method="frd")
    return gm, pm


def test_decoupled_plant_keeps_the_alone_designs():
    P = matrix(plant(0.0), BAND)
    ad = hold_together(BAND, P, [JointDesign(i, *p) for i, p in enumerate(PIDS)], SPEC)
    assert ad.holds and ad.scales == (1.0, 1.0) and ad.changed == ()
    assert [d.gains for d in ad.designs] == PIDS


def test_coupled_plant_redesign_holds_together_by_python_control():
    sys = plant(1.0, 1.1, 1.1)
    P = matrix(sys, BAND)
    ad = hold_together(BAND, P, [JointDesign(i, *p) for i, p in enumerate(PIDS)], SPEC)
    # the alone designs fail together (python-control says so too) ...
    for j in (0, 1):
        _, pm = _reference_margins(sys, PIDS, j)
        assert pm < 30.0
        assert ad.before.together[j].pm_deg == pytest.approx(pm, abs=0.1)
    # ... the redesign holds: every loop meets the target with the other closed, the set is stable
    assert ad.holds and ad.changed
    final = [d.gains for d in ad.designs]
    for j in (0, 1):
        gm, pm = _reference_margins(sys, final, j)
        assert pm >= SPEC.pm_deg - 0.1 and gm >= SPEC.gm * 0.999
        assert ad.views[j].together.pm_deg == pytest.approx(pm, abs=0.1)
    assert poles_outside(sys, final) == 0 and ad.margins.stability.stable
    # each design slowed by one of the allowed factors: Kp·κ, Ti/κ, Td/κ
    for d, k, (kp, ti, td) in zip(ad.designs, ad.scales, PIDS):
        assert k in SCALES
        assert (d.kp, d.ti, d.td) == pytest.approx((kp * k, ti / k, td / k))


def test_the_redesign_is_the_least_detuning_that_holds():
    """Raising any scaled joint back by one step breaks the hold, and no set with fewer steps
    down in all holds."""
    sys = plant(1.0, 1.1, 1.1)
    P = matrix(sys, BAND)
    ad = hold_together(BAND, P, [JointDesign(i, *p) for i, p in enumerate(PIDS)], SPEC)
    steps = [SCALES.index(k) for k in ad.scales]

    def holds(idx) -> bool:
        pids = [(kp * SCALES[i], ti / SCALES[i], td / SCALES[i]) for (kp, ti, td), i in zip(PIDS, idx)]
        tm = together_margins(BAND, P, pids, period=TS, n_filter=NF, disk=False)
        return bool(tm.stability.stable) and all(SPEC.shortfall(m) <= 0 for m in tm.together)

    assert holds(steps)
    total = sum(steps)
    for a in range(len(SCALES)):
        for b in range(len(SCALES)):
            if a + b < total:
                assert not holds((a, b)), (a, b)


def test_the_held_view_is_judged_too():
    """A joint whose own (held) picture is stiffer than the matrix's diagonal: its design
    fails held though it holds together, and is scaled until it meets the target there."""
    sys = plant(0.0)
    P = matrix(sys, BAND)
    tones = np.array([12.6, 25.1, 37.7, 50.3, 62.8, 75.4, 88.0, 100.5, 125.7, 150.8, 175.9, 201.1])
    # what the joint sees with the others held: more gain and more lag than the matrix says
    stiff = 2.0 * matrix(sys, tones)[:, 0, 0] * np.exp(-1j * tones * 0.004)
    # the survey's high tones too (issue 21: the margins are certified only where measured)
    high = np.array([251.3, 314.2, 402.1, 502.7, 628.3, 804.2, 1005.3, 1256.6])
    stiff_high = 2.0 * matrix(sys, high)[:, 0, 0] * np.exp(-1j * high * 0.004)
    every = np.concatenate([tones, high])
    every_P = np.concatenate([stiff, stiff_high])
    picture = FrequencyPicture(tones, stiff, 1e-4 * np.abs(stiff), 2.0, Tones(every, every_P, 1e-4 * np.abs(every_P)))
    designs = [JointDesign(0, *PIDS[0], picture=picture), JointDesign(1, *PIDS[1])]
    held_before = predicted_margins(picture, *PIDS[0], TS, NF)
    assert SPEC.shortfall(held_before) > 0
    ad = hold_together(BAND, P, designs, SPEC)
    assert ad.holds and ad.scales[0] < 1.0 and ad.scales[1] == 1.0
    held_after = predicted_margins(picture, *ad.designs[0].gains, TS, NF)
    assert SPEC.shortfall(held_after) == 0 and ad.views[0].held == held_after


def test_a_set_that_cannot_hold_on_the_band_says_so():
    """Measured only above 60 rad/s: the scaled loops cross over below the band, where nothing
    certifies them, so no scaling holds; the result says which joints fall short."""
    sys = plant(1.0, 1.3, 1.3)
    band = band_grid((60.0, 500.0), 400)
    ad = hold_together(band, matrix(sys, band), [JointDesign(i, *p) for i, p in enumerate(PIDS)], SPEC)
    assert not ad.holds
    assert any("no scaling" in n for n in ad.notes)
    assert any(math.isnan(v.together.pm_deg) or SPEC.shortfall(v.together) > 0 for v in ad.views)


def test_mismatched_designs_are_refused():
    with pytest.raises(ValueError, match="designs are given"):
        hold_together(BAND, np.ones((BAND.size, 2, 2)), [JointDesign(0, *PIDS[0])], SPEC)


def test_the_record_is_the_results_together_section():
    from urtune.results import TogetherMargins

    sys = plant(1.0, 1.1, 1.1)
    ad = hold_together(BAND, matrix(sys, BAND), [JointDesign(i, *p) for i, p in enumerate(PIDS)], SPEC)
    rec = TogetherMargins.model_validate(ad.to_dict())
    dumped = rec.model_dump(mode="json")
    assert dumped == ad.to_dict() | {"joints": dumped["joints"]}
    for row, d, v in zip(dumped["joints"], ad.designs, ad.views):
        assert row["kp"] == d.kp and row["together"]["pm_deg"] == v.together.pm_deg and row["certified"]
    assert dumped["stability"]["stable"] is True and dumped["holds"] is True


class _Matrix:
    """The coupled plant as a measured matrix (MatrixLike)."""

    joints = (1, 2)
    band = (5.0, 500.0)

    def __init__(self, sys):
        self.sys = sys

    def response(self, w):
        return matrix(self.sys, np.atleast_1d(w))


def test_together_weights_keep_the_margins_and_a_given_b():
    """b is chosen on the predicted together step (at most TOGETHER_OVERSHOOT of overshoot, the
    lowest IAE; c = 0), the gains and so the margins stay; a spec's b is kept; the predicted
    steps are recorded."""
    from urtune.method.together_design import together_weights
    from urtune.method.together_search import TOGETHER_OVERSHOOT
    from urtune.spec import TuneSpec

    m = _Matrix(plant(1.0, 1.1, 1.1))
    ad = hold_together(BAND, matrix(m.sys, BAND), [JointDesign(i, *p) for i, p in enumerate(PIDS)], SPEC)
    wt = together_weights(m, ad, TuneSpec(), TS, 0.5, 20.0)
    assert [d.gains for d in wt.designs] == [d.gains for d in ad.designs]
    assert all(0.0 <= d.b <= 1.0 and d.c == 0.0 for d in wt.designs)
    for d, p in zip(wt.designs, wt.predicted):
        assert p["b"] == d.b and p["pid"]["overshoot_pct"] <= TOGETHER_OVERSHOOT + 1e-9
        assert p["pid"]["iae"] > 0 and p["default"]["iae"] > 0
    given = together_weights(m, ad, TuneSpec(b=0.6), TS, 0.5, 20.0)
    assert [(d.b, d.c) for d in given.designs] == [(d.b, d.c) for d in ad.designs]
    assert [d.gains for d in given.designs] == [d.gains for d in ad.designs]
    rows = given.to_dict()["joints"]
    assert all(r["predicted"]["b"] == d.b for r, d in zip(rows, ad.designs))


def test_redesign_at_the_effective_plants_holds_by_python_control_and_is_faster():
    """On the coupled 2×2 plant whose alone designs fail together: the set `design_arm` makes
    (slowed, then redesigned at the effective plants) meets the target on python-control's
    loop-at-a-time margins and closed-loop poles; every redesigned joint's PID is the KC design
    at its effective plant at its ω̄ (python-control's effective plant, not ours); and its
    predicted together steps are faster than those of the slowed set it started from."""
    from urtune.method.kc import forbidden_circle
    from urtune.method.together_design import design_arm
    from urtune.method.together_predict import StepBatch, StepMatrix
    from urtune.spec import TuneSpec

    sys = plant(1.0, 1.1, 1.1)
    m = _Matrix(sys)
    spec = TuneSpec()
    slowed = design_arm(m, [JointDesign(j, *p) for j, p in zip(m.joints, PIDS)], spec, TS)  # no limits: no search
    ad = design_arm(m, [JointDesign(j, *p) for j, p in zip(m.joints, PIDS)], spec, TS, (0.5, 20.0))
    assert slowed.holds and ad.holds and any(w is not None for w in ad.omegas)
    final = [d.gains for d in ad.designs]
    for j in (0, 1):
        gm, pm = _reference_margins(sys, final, j)
        assert pm >= 0.999 * SPEC.pm_deg and gm >= 0.999 * SPEC.gm
    assert poles_outside(sys, final) == 0
    cc, radius = forbidden_circle(spec.gm, spec.pm)
    for j, w in enumerate(ad.omegas):
        if w is None:
            continue
        # a KC design at ω̄ (Ti = ti_ratio·Td) on its effective plant as the set was when it
        # joined: with python-control's effective plant of the final set its loop at ω̄ is
        # still near the circle it was placed tangent to
        kp, ti, td = final[j]
        assert ti == pytest.approx(spec.ti_ratio * td, rel=1e-9)
        other = pid_tf(*final[1 - j])
        p_eff = control.feedback(sys, diag(other if j == 1 else None, other if j == 0 else None))[j, j]
        L = complex(np.asarray(control.frequency_response(control.ss(pid_tf(*final[j])) * p_eff, [w]).complex).ravel()[0])
        assert abs(abs(L + cc) - radius) < 0.1 * radius
    batch = StepBatch(StepMatrix(m), period=TS, n_filter=NF, duration=1.0, step=0.05, v_limit=0.5, a_limit=20.0)

    def iae(arm, j):
        y = batch.pid_steps(batch.effective([d.gains for d in arm.designs], j)[:, None], [arm.designs[j].gains],
                            [(arm.designs[j].b, 0.0)])[:, 0]
        return float(np.sum(np.abs(1 - y)))

    assert sum(np.log(iae(ad, j)) for j in (0, 1)) < sum(np.log(iae(slowed, j)) for j in (0, 1)) - 0.05
    rows = ad.to_dict()["joints"]
    assert [r.get("omega") for r in rows] == list(ad.omegas)
    assert any("redesigned at the effective plant" in n for n in ad.notes)
