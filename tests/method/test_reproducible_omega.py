"""The automatic ω̄ chosen by a rule noise barely moves (a fixed scan grid, the flat region of
the predicted IAE, the phase anchor), the picture of repeated surveys averaged tone by tone,
the better-founded slope kept when the two disagree, and which uncertain margins measuring
again can settle — checked against analytic plants (scipy's discrete ZOH transfer functions)
and formulas written out here."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from urtune.calibration import ANCHOR_LEAD, AUTO_OMEGA_MIN, MIN_PM_ERROR, OMEGA_SCAN_RATIO
from urtune.method.identify import FrequencyPoint
from urtune.method.pipeline import choose_test_omega, combine_slope
from urtune.method.predict import phase_anchor, scan_grid
from urtune.method.repeat import average_pictures
from urtune.method.survey import FrequencyPicture, Tones, fit_multisine
from urtune.method.verdict import uncertain_margins
from urtune.spec import TuneSpec

from conftest import DiscretePlant, survey_record

TS = 1 / 500


def _joint():
    """A velocity-controlled joint like the simulated UR10's elbow: 625/(s² + 30 s + 625), 6 ms delay."""
    return DiscretePlant([625.0], [1.0, 30.0, 625.0], TS, delay_samples=3)


def _survey(plant, noise=1e-3, seed=0, C=0.5):
    ms, t, w, e = survey_record(plant, TS, C, noise, seed)
    return fit_multisine(t, w, e, 0.0, 0.0, ms, C)


def test_the_scan_grid_is_the_same_points_whatever_the_band():
    a, b = scan_grid(12.566, 33.5), scan_grid(12.566, 41.9)
    assert np.array_equal(a, b[:a.size])  # a tone more or less in the band adds points, never moves them
    assert np.allclose(b[1:] / b[:-1], 2 ** (1 / 16), rtol=1e-12)
    k = round(math.log(2) / math.log(OMEGA_SCAN_RATIO))
    assert b[k] == pytest.approx(2 * AUTO_OMEGA_MIN, rel=1e-12)  # 25.1 rad/s: the 125 Hz scan's usual top
    assert a[0] >= 12.566 * (1 - 1e-9) and a[-1] <= 33.5


def test_the_phase_anchor_is_where_the_analytic_phase_reaches_its_target():
    plant = _joint()
    w = np.geomspace(5.0, 120.0, 60)  # a dense, exact picture: the interpolation's own error negligible
    P, _ = plant.response(w)
    pic = FrequencyPicture(w, P, np.full(w.size, 1e-9), 1.0, Tones(w, P, np.full(w.size, 1e-9)))
    target = math.radians(-180.0 + 45.0 - ANCHOR_LEAD)

    def phase(x: float) -> float:  # unwrapped from low frequency up
        return float(np.unwrap(np.angle(plant.response(np.geomspace(0.1, x, 2000))[0]))[-1])

    exact = brentq(lambda x: phase(x) - target, 10.0, 100.0)
    assert phase_anchor(pic, 45.0, 10.0, 100.0) == pytest.approx(exact, rel=2e-3)
    assert phase_anchor(pic, 45.0, 10.0, 0.5 * exact) is None  # the phase does not reach it in the range


def test_the_choice_barely_moves_with_the_noise_of_the_survey():
    """Six noise realisations of the same survey (noise 1e-3, the default) of a joint whose
    phase anchor lies inside the flat region (a 16 ms delay): ω̄ is the anchor itself every
    time, within ±3 % of the noise-free picture's (the old rule, the lowest predicted IAE at
    the margins' edge, spread ±2 scan steps, ±9 %, on the simulated elbow)."""
    plant, spec = DiscretePlant([625.0], [1.0, 30.0, 625.0], TS, delay_samples=8), TuneSpec()
    ref = choose_test_omega(spec, _survey(plant, noise=0.0), TS)
    assert ref.anchor is not None and ref.omega == ref.anchor
    for seed in range(6):
        c = choose_test_omega(spec, _survey(plant, seed=seed), TS)
        assert c.omega == c.anchor and "inside that region" in c.reason
        assert c.omega == pytest.approx(ref.omega, rel=0.03)


def test_beyond_the_flat_region_the_anchor_picks_the_nearest_candidate_of_it():
    """A joint whose anchor (−150° at ≈ 42 rad/s) lies above the frequencies that meet the
    margins: ω̄ is the candidate of the flat region nearest it — the rule re-applied here
    to the recorded candidates (margins with 2 % to spare and both neighbours too, IAE
    within 20 % of the lowest)."""
    plant, spec = _joint(), TuneSpec()
    for seed in range(3):
        c = choose_test_omega(spec, _survey(plant, seed=seed), TS)
        rows = [r for r in c.candidates if not r.get("anchor")]
        ok = [r.get("iae") is not None and r["gm"] >= 1.02 * spec.gm and r["pm_deg"] >= 1.02 * spec.pm for r in rows]
        inner = [ok[i] and (i == 0 or ok[i - 1]) and (i == len(ok) - 1 or ok[i + 1]) for i in range(len(ok))]
        best = min(r["iae"] for r, g in zip(rows, inner) if g)
        flat = [r["omega"] for r, g in zip(rows, inner) if g and r["iae"] <= 1.2 * best]
        assert c.anchor is not None and c.anchor > max(flat)
        assert c.omega == max(flat)


def test_two_surveys_average_to_the_inverse_variance_mean():
    plant = _joint()
    a, b = _survey(plant, seed=1, noise=2e-3), _survey(plant, seed=2, noise=2e-3)
    avg = average_pictures([a, b])
    ta, tb = a.tones, b.tones
    wa, wb = 1 / ta.se_P**2, 1 / tb.se_P**2
    assert np.allclose(avg.tones.P, (wa * ta.P + wb * tb.P) / (wa + wb), rtol=1e-12)
    assert np.allclose(avg.tones.se_P, (wa + wb) ** -0.5, rtol=1e-12)
    assert avg.dc_gain == pytest.approx((a.dc_gain + b.dc_gain) / 2)
    # against the analytic plant: the average's errors are its standard errors' size
    kept = avg.omega
    true, _ = plant.response(kept)
    z = np.abs(avg.P - true) / avg.se_P
    assert np.mean(z < 3.0) >= 0.9, z
    assert avg.omega.size >= min(a.omega.size, b.omega.size)  # a tone too noisy once may be kept
    assert average_pictures([a]) is a


def _point(dP, se_dP, omega=28.0):
    P = complex(-0.36, -0.36)
    return FrequencyPoint(omega=omega, P=P, dP=dP, controller_gain=0.5, se_P=1e-3, se_dP=se_dP)


def test_when_the_slopes_disagree_the_one_with_the_smaller_error_is_kept():
    plant = _joint()
    pic = _survey(plant, noise=0.0)
    _, dPs = pic.response(28.0)
    se_s = pic.slope_se(28.0)
    wrong = complex(dPs) * 2.1  # the transient 110 % off (issue 21's seed 1 at paper2's elbow)
    assert abs(wrong - complex(dPs)) > 3 * math.hypot(0.3 * abs(complex(dPs)), se_s) and se_s < 0.3 * abs(complex(dPs))
    noisy = combine_slope(_point(wrong, se_dP=0.3 * abs(complex(dPs))), pic)  # its own error larger than the survey's
    assert noisy.dP == complex(dPs) and "survey only (disagree)" in noisy.slope_method
    assert noisy.dP_transient == wrong
    sure = combine_slope(_point(wrong, se_dP=0.1 * se_s), pic)  # a transient far better founded than the survey
    assert sure.dP == wrong and sure.slope_method.endswith("transient only")
    near = combine_slope(_point(complex(dPs) * 1.01, se_dP=se_s), pic)  # within the noise: combined
    assert near.slope_method.endswith("+survey") and abs(near.dP - complex(dPs)) < abs(0.01 * complex(dPs))


def test_only_an_error_measuring_again_can_narrow_asks_for_it():
    def verdict(**checks):
        return {"checks": {k: {"decision": d, "uncertainty": u} for k, (d, u) in checks.items()}}

    assert uncertain_margins(verdict(predicted_pm=("uncertain", 4.0))) == ["predicted_pm"]
    # the PM's floor is what neither measurement sees: a repeat cannot narrow it
    assert uncertain_margins(verdict(predicted_pm=("uncertain", MIN_PM_ERROR))) == []
    assert uncertain_margins(verdict(predicted_pm=("clear", 4.0), predicted_gm=("uncertain", 0.2),
                                     predicted_ms=("uncertain", 0.1))) == ["predicted_gm", "predicted_ms"]
