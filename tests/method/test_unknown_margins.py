"""Issue 23, finding 6: a margin that is not a number is said as what it is — a GM without a
phase crossover in the measured band stated as such (and then the certified GM is the survey's
bound above the band), an unknown as unknown with why — and the verdict never passes an
unknown. The loops are checked against python-control's discrete PID on the exact plant."""

import math

import control
import numpy as np
import pytest

from urtune.method.certify import certified_margins
from urtune.method.margins import loop_margins
from urtune.method.survey import FrequencyPicture, fit_multisine
from urtune.method.together import band_margins
from urtune.method.verdict import judge
from urtune.results import Check, Margins
from urtune.spec import TuneSpec

from conftest import DiscretePlant, survey_record

TS = 1 / 500
SPEC = TuneSpec()
GOOD = dict(design={"slope_mismatch_deg": 0.0}, bound={"P_rel": 0.03, "dP_rel": 0.2}, survey_disagreement=0.02,
            validation=None)


def _control_pid(kp, ti, td, N=10.0, ts=TS):
    """The discrete PID of docs/method.md §4 from its difference equations (python-control)."""
    z = control.tf([1, 0], [1], ts)
    g, beta = td * N / (td + N * ts), td / (td + N * ts)
    return kp * (1 + (ts / ti) * z / (z - 1) + g * (1 - 1 / z) / (1 - beta / z))


def _survey(plant, C=0.5):
    ms, t, w, e = survey_record(plant, TS, C, 1e-4)
    return fit_multisine(t, w, e, 0.0, 0.0, ms, C)


def test_no_phase_crossover_in_the_band_is_stated_and_the_certified_gm_is_the_bound():
    """A first-order servo without delay: the exact loop's phase stays above −180° over the
    whole measured band (python-control), so the certified GM cannot come from a crossing:
    it is 1/max|L| above the band, and the margins say there was no phase crossover in it."""
    plant = DiscretePlant([2.0], [0.05, 1.0], TS)
    pic = _survey(plant)
    kp, ti, td = 1.0, 0.05, 0.006
    lo, top = 0.3, pic.band[1]
    w = np.logspace(math.log10(lo), math.log10(top), 2000)
    L = plant.response(w)[0] * np.asarray(_control_pid(kp, ti, td)(np.exp(1j * w * TS)))
    assert np.all(np.unwrap(np.angle(L)) > -math.pi)  # the truth: no phase crossover in the band
    m = certified_margins(pic, kp, ti, td, TS, 10.0)
    d = m.to_dict()
    assert d["no_crossing"] == {"gm": f"no phase crossover in the measured band up to {top:.3g} rad/s"}
    assert m.gm == pytest.approx(1 / m.unmeasured_gain, rel=1e-12) and m.w_gm == m.w_unmeasured > top
    Margins.model_validate(d)  # the statement is part of the schema
    v = judge(spec=SPEC, predicted=d, **GOOD)
    c = v["checks"]["predicted_gm"]
    assert c["passed"] and c["no_crossing"] == d["no_crossing"]["gm"] and "unknown" not in c


def test_a_gain_crossover_above_the_measured_band_is_unknown_and_never_passes():
    """A picture that ends at 5 rad/s and a PID whose exact loop still has |L| > 1 there
    (python-control): the phase margin is not known — the verdict rejects it, says why and
    what would certify it, and the JSON check carries the why."""
    plant = DiscretePlant([2.0], [0.05, 1.0], TS, delay_samples=5)
    tones = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    P = plant.response(tones)[0]
    pic = FrequencyPicture(tones, P, 1e-4 * np.abs(P), 2.0)
    kp, ti, td = 1.0, 0.05, 0.006
    L5 = complex(plant.response(np.array([5.0]))[0][0] * _control_pid(kp, ti, td)(np.exp(5j * TS)))
    assert abs(L5) > 1  # the truth: the gain crossover lies above the band
    m = certified_margins(pic, kp, ti, td, TS, 10.0).to_dict()
    assert m["pm_deg"] is None and "the crossover lies outside the band" in m["unknown"]["pm_deg"]
    v = judge(spec=SPEC, predicted=m, **GOOD)
    c = v["checks"]["predicted_pm"]
    assert not c["passed"] and c["value"] is None and c["unknown"] == m["unknown"]["pm_deg"]
    assert not v["accepted"]
    (why,) = [r for r in v["reasons"] if r.startswith("predicted_pm")]
    assert why.startswith("predicted_pm unknown (no gain crossover in the measured band") and "not certified —" in why
    Check.model_validate(c)


@pytest.mark.parametrize("predicted,check", [
    ({"gm": None, "pm_deg": 50.0, "ms": 1.6}, "predicted_gm"),  # a null GM with no statement: not a pass
    ({"gm": 4.0, "pm_deg": None, "ms": 1.6}, "predicted_pm"),  # the finding: None was read as ∞
    ({"gm": 4.0, "pm_deg": 50.0, "ms": None}, "predicted_ms"),
    ({"gm": None, "pm_deg": 50.0, "ms": 1.6, "no_crossing": {"gm": "no phase crossover in 1–9 rad/s"},
      "unknown": {"gm": "the loop's response is not finite on the grid"}}, "predicted_gm"),  # unknown wins
])
def test_an_unknown_margin_is_never_counted_as_passed(predicted, check):
    v = judge(spec=SPEC, predicted=predicted, **GOOD)
    c = v["checks"][check]
    assert not v["accepted"] and not c["passed"] and c["value"] is None and c["unknown"]
    assert any(r.startswith(f"{check} unknown (") and "not certified" in r for r in v["reasons"])


def test_a_gm_without_a_phase_crossover_passes_stated_as_such():
    pred = {"gm": None, "pm_deg": 50.0, "ms": 1.6, "no_crossing": {"gm": "no phase crossover in 12.6–119 rad/s"}}
    v = judge(spec=SPEC, predicted=pred, **GOOD)
    assert v["accepted"] and v["checks"]["predicted_gm"]["no_crossing"] == "no phase crossover in 12.6–119 rad/s"


def test_without_a_survey_the_margins_are_not_certified():
    v = judge(spec=SPEC, predicted=None, **GOOD)
    assert "predicted_gm" not in v["checks"] and "no survey" in v["not_certified"]


def test_band_margins_say_why_a_pm_is_not_certified():
    """The arm's band margins (NaN PM when |L| is below 1 at the band's bottom) carry why;
    a loop without a phase crossover says where it was searched."""
    w = np.logspace(1, 2, 200)
    L = 0.5 * np.exp(-1j * 0.5 * np.ones_like(w)) * (10 / w)  # |L| 0.5 at 10 rad/s, phase −29°
    m = band_margins(w, L).to_dict()
    assert m["pm_deg"] is None and "not certified over the band searched, 10–100 rad/s" in m["unknown"]["pm_deg"]
    assert m["no_crossing"] == {"gm": "no phase crossover in 10–100 rad/s"}
    assert "pm_deg" not in m["no_crossing"]
    full = loop_margins(w, 3 * L).to_dict()  # crosses |L| = 1 in the band: a number
    assert full["pm_deg"] is not None and "unknown" not in full
