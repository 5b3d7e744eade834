"""Issue 21, items 1, 2 and 5 in the method: margins certified only over the measured band,
the test gain chosen from the survey, and bounds that reach the other estimate — against an
independent truth (a scipy-built discrete plant and python-control's loop with the discrete
PID built from its difference equations)."""

import math

import control
import numpy as np
import pytest

from urtune.calibration import MARGIN_TOLERANCE
from urtune.method.certify import certified_margins, unmeasured_bound
from urtune.method.identify import FrequencyPoint
from urtune.method.pipeline import error_bound
from urtune.method.survey import fit_multisine, plan_multisine, sine_test_gain
from urtune.method.verdict import judge
from urtune.spec import TuneSpec

from conftest import DiscretePlant, survey_record

TS = 1 / 500


def _survey(plant, C=0.5, noise=1e-3, seed=0):
    ms, t, w, e = survey_record(plant, TS, C, noise, seed)
    return fit_multisine(t, w, e, 0.0, 0.0, ms, C)


def _control_pid(kp, ti, td, N=10.0, ts=TS):
    """The discrete PID of docs/method.md §4 written from its difference equations."""
    z = control.tf([1, 0], [1], ts)
    g, beta = td * N / (td + N * ts), td / (td + N * ts)
    return kp * (1 + (ts / ti) * z / (z - 1) + g * (1 - 1 / z) / (1 - beta / z))


def _true_margins(plant, kp, ti, td):
    """GM, and max |L| above w_lo, of the exact loop on a dense grid to Nyquist."""
    w = np.linspace(1.0, 0.999 * math.pi / TS, 20000)
    P, _ = plant.response(w)
    C = np.asarray(_control_pid(kp, ti, td)(np.exp(1j * w * TS)))
    L = P * C
    gm = math.inf
    im = L.imag
    for i in np.flatnonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0):
        f = im[i] / (im[i] - im[i + 1])
        re = L.real[i] + f * (L.real[i + 1] - L.real[i])
        if re < 0:
            gm = min(gm, -1 / re)
    return gm, w, np.abs(L)


@pytest.fixture
def resonant():
    """Issue 21's first example: num=90000, den=0.02,1.36,1818,90000, delay 4 ms (a resonance
    near 300 rad/s above the survey's main band)."""
    return DiscretePlant([90000.0], [0.02, 1.36, 1818.0, 90000.0], TS, delay_samples=2)


def test_the_survey_measures_above_its_main_band_up_to_a_good_fraction_of_nyquist():
    for ts, top in ((1 / 500, 1257.0), (1 / 125, 314.0)):
        ms = plan_multisine(ts, 0.1)
        assert ms.omega[-1] == pytest.approx(top, rel=1e-3)
        assert ms.omega[-1] >= 0.79 * math.pi / ts


def test_a_resonance_above_the_band_is_measured_and_bounds_the_loop(resonant):
    pic = _survey(resonant)
    assert pic.band[1] <= 202  # the interpolated band: the main tones only
    # the high tones see the resonance: |P| at 314 rad/s is measured within its noise
    k = int(np.argmin(np.abs(pic.tones.omega - 314.16)))
    P_true, _ = resonant.response(pic.tones.omega[k])
    assert abs(pic.tones.P[k] - P_true[0]) <= 3 * pic.tones.se_P[k]
    # the design the old extrapolation certified (issue 21: true GM 1.52, predicted ∞/6.8)
    kp, ti, td = 0.7206, 0.007069, 0.0008837
    m = certified_margins(pic, kp, ti, td, TS, 10.0)
    gm_true, w, L = _true_margins(resonant, kp, ti, td)
    assert gm_true < 1.6
    assert m.gm <= gm_true * 1.05  # never more than the truth allows
    assert m.gm < MARGIN_TOLERANCE * 2.0  # so the verdict rejects it
    # at every tone above the band the bound is above the true |L| (between two tones a
    # resonance sharper than their spacing can peak higher: docs/method.md says so)
    from urtune.method.pid import pid_response
    wt = pic.tones.omega[pic.tones.omega > pic.band[1]]
    C, _ = pid_response(kp, ti, td, wt, period=TS, n_filter=10.0)
    Lt = np.abs(C * resonant.response(wt)[0])
    assert np.all(np.abs(C) * unmeasured_bound(pic, wt) >= Lt)
    assert m.unmeasured_gain >= Lt.max()


def test_gm_is_never_infinite_only_because_the_band_ends(resonant):
    pic = _survey(resonant)
    m = certified_margins(pic, 0.1816, 0.003184, 0.000398, TS, 10.0)
    assert math.isfinite(m.gm) and m.band == pytest.approx((pic.omega[0], pic.band[1]))
    assert m.unmeasured_gain > 0 and m.w_unmeasured > pic.band[1]


def test_the_unmeasured_check_rejects_with_its_band_and_assumption():
    spec = TuneSpec()
    design = {"kp": 1.0, "ti": 0.1, "td": 0.01, "slope_mismatch_deg": 0.0}
    pred = {"gm": 5.0, "pm_deg": 50.0, "ms": 1.5, "band": [12.6, 201.0], "unmeasured_gain": 0.6}
    v = judge(spec=spec, design=design, predicted=pred, bound={"P_rel": 0.02, "dP_rel": 0.1},
              survey_disagreement=0.01, validation=None)
    c = v["checks"]["unmeasured_gain"]
    assert not v["accepted"] and not c["passed"] and c["limit"] == pytest.approx(1 / (MARGIN_TOLERANCE * 2.0))
    assert "201" in c["what"] and "1/ω" in c["what"]
    assert "12.6–201 rad/s" in v["checks"]["predicted_gm"]["what"]
    pred["unmeasured_gain"] = 0.3
    v = judge(spec=spec, design=design, predicted=pred, bound={"P_rel": 0.02, "dP_rel": 0.1},
              survey_disagreement=0.01, validation=None)
    assert v["accepted"]


def test_unmeasured_bound_follows_the_tones_and_keeps_a_resonance_they_show(resonant):
    pic = _survey(resonant)
    w = np.array([230.0, 314.16, 360.0, 1400.0])
    B = unmeasured_bound(pic, w)
    P, _ = resonant.response(w)
    assert B[1] >= abs(P[1])  # the resonance the tone shows is kept in the bound
    assert B[3] < B[1]  # and beyond the top tone the assumed roll-off


def test_a_lightly_damped_mode_lowers_the_sine_test_gain_until_the_loop_has_margin():
    # issue 21 item 2: ζ 0.1 at 60 rad/s, 10 ms: at C = 0.25 the test loop's |S| peaks near 5.4
    plant = DiscretePlant([3600.0], [1.0, 12.0, 3600.0], TS, delay_samples=5)
    pic = _survey(plant, C=0.25, noise=1e-3)
    C, why = sine_test_gain(pic, 0.25)
    assert C < 0.25 and "lowered" in why
    # python-control: the closed test loop at the chosen gain is stable with margin
    P = control.tf(plant.b, plant.a, TS)
    T = control.feedback(C * P, 1)
    assert np.max(np.abs(control.poles(T))) < 0.999
    w = np.linspace(1.0, 0.999 * math.pi / TS, 5000)
    S = 1 / (1 + C * plant.response(w)[0])
    assert np.max(np.abs(S)) < 2.5


def test_a_well_damped_plant_keeps_the_spec_test_gain():
    plant = DiscretePlant([625.0], [1.0, 30.0, 625.0], TS, delay_samples=3)
    C, why = sine_test_gain(_survey(plant), 0.5)
    assert C == 0.5 and "survey's gain" in why


def test_the_bound_reaches_the_other_estimate_whichever_is_right():
    # issue 21 item 5: transient and survey slopes 71 % apart; the bound must reach the survey's
    class Pic:
        def response(self, w):
            return np.array(1.0 + 0.0j), np.array(-0.01 - 0.01j)

    dPt = -0.0171 - 0.0171j  # the transient's, kept (they disagree by > 3σ)
    fp = FrequencyPoint(omega=20.0, P=1.0 + 0.0j, dP=dPt, se_P=1e-3, se_dP=1e-4, dP_transient=dPt)
    bound, _ = error_bound(fp, Pic())
    # the truth is the survey's: the true relative error is |dPt − dPs|/|dPs| = 71 %
    assert bound["dP_rel"] >= abs(dPt - (-0.01 - 0.01j)) / abs(-0.01 - 0.01j)
    # and if the transient is right, its own error is zero: covered too
    fp2 = FrequencyPoint(omega=20.0, P=1.1 + 0.0j, dP=dPt, se_P=1e-3, se_dP=1e-4, dP_transient=dPt)
    b2, _ = error_bound(fp2, Pic())
    assert b2["P_rel"] >= abs(1.1 - 1.0) / 1.0


def test_a_margin_within_its_own_error_of_the_limit_is_uncertain_not_clear():
    # issue 21 item 6: predicted PM 39–42.7° against true 43–46°; the error is part of the check
    spec = TuneSpec()
    design = {"kp": 1.0, "ti": 0.1, "td": 0.01, "slope_mismatch_deg": 0.0}
    bound = {"P_rel": 0.04, "dP_rel": 0.1}

    def verdict(pm):
        pred = {"gm": 5.0, "pm_deg": pm, "ms": 1.5, "band": [12.6, 201.0], "unmeasured_gain": 0.1}
        return judge(spec=spec, design=design, predicted=pred, bound=bound, survey_disagreement=0.05,
                     validation=None)

    near = verdict(41.5)  # 1.25° under the 42.75° limit; its error asin(0.05) = 2.9°
    c = near["checks"]["predicted_pm"]
    assert not c["passed"] and c["decision"] == "uncertain" and c["uncertainty"] == pytest.approx(2.866, abs=0.01)
    assert "uncertain — " in near["reasons"][0] and "measure again" in near["reasons"][0]
    # and ω̄ was automatic: the advice no longer says to try omega auto
    assert "try omega auto" not in near["reasons"][0]
    far = verdict(35.0)
    assert far["checks"]["predicted_pm"]["decision"] == "clear" and "uncertain" not in far["reasons"][0]
    assert verdict(50.0)["checks"]["predicted_pm"]["decision"] == "clear"
