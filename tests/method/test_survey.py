"""The frequency survey and the predictions built on it, against independent truth: a
scipy-built discrete plant (its exact response, its step response by lfilter) and
python-control's closed loop."""

import math

import control
import numpy as np
import pytest
from scipy import signal

from urtune.method.predict import predict_steps, predicted_margins, simulate_steps
from urtune.method.survey import FrequencyPicture, fit_multisine, plan_multisine
from urtune.method.steps import step_metrics

from conftest import DiscretePlant

TS = 1 / 500


@pytest.fixture
def plant():
    """A velocity-servo-like plant: unit DC gain, 2nd order at 25 rad/s, 3 samples delay."""
    return DiscretePlant([625.0], [1.0, 30.0, 625.0], TS, delay_samples=3)


def _survey(plant, C=0.5, noise=0.0, seed=0):
    ms = plan_multisine(TS, 0.1)
    n = int(round(ms.duration / TS))
    t = np.arange(n) * TS
    fade = np.where(t < ms.base_period, 0.5 * (1 - np.cos(np.pi * t / ms.base_period)), 1.0)
    w = fade * np.array([ms.value(x) for x in t])
    e = plant.closed_loop_error(w, C)
    if noise:
        e = e + np.random.default_rng(seed).standard_normal(n) * noise
    return ms, t, w, e


def test_survey_tones_match_the_plant_exactly_without_noise(plant):
    ms, t, w, e = _survey(plant)
    pic = fit_multisine(t, w, e, 0.0, 0.0, ms, 0.5)
    P, _ = plant.response(pic.omega)
    # what is left is the fade-in's transient, not quite dead after one base period
    np.testing.assert_allclose(pic.P, P, rtol=1e-2, atol=5e-4)
    assert pic.omega.size >= 10 and pic.dc_gain == pytest.approx(abs(pic.P[0]), rel=1e-12)  # at rest: lowest tone


def test_picture_interpolates_between_tones_and_its_slope(plant):
    ms, t, w, e = _survey(plant)
    pic = fit_multisine(t, w, e, 1.0, 1.0, ms, 0.5)  # static gain measured: 1
    wq = np.array([18.0, 22.0, 31.0, 44.0])
    Pq, dPq = pic.response(wq)
    P, dP = plant.response(wq)
    # a resonant plant between tones 12.6 rad/s apart: a few per cent, the slope coarser
    assert np.max(np.abs(Pq - P) / np.abs(P)) < 0.035
    assert np.max(np.abs(dPq - dP) / np.abs(dP)) < 0.15
    # its own standard error of the slope, from the tones' errors and a tone left out, is not zero
    assert pic.slope_se(22.0) > 0


def test_noisy_tones_are_dropped_and_the_roll_off_never_rises():
    tones = np.array([10.0, 20.0, 40.0, 80.0, 160.0])
    P = 1 / (1 + 1j * tones / 20.0) ** 2
    se = np.array([1e-3, 1e-3, 1e-3, 1e-3, 1e-3])
    pic = FrequencyPicture(tones, P, se, 1.0)
    beyond, _ = pic.response(np.array([160.0, 320.0, 640.0]))
    assert abs(beyond[1]) < abs(beyond[0]) and abs(beyond[2]) < abs(beyond[1])
    assert abs(beyond[1]) == pytest.approx(abs(beyond[0]) / 4, rel=1e-9)  # 1/ω² beyond the band


def test_predicted_steps_match_scipy_and_python_control(plant):
    """The inverse-FFT steps of the picture: the plant alone (the robot's own controller)
    against lfilter; the PID loop against python-control's discrete closed loop."""
    ms, t, w, e = _survey(plant)
    pic = fit_multisine(t, w, e, 1.0, 1.0, ms, 0.5)
    kp, ti, td, nf = 1.2, 0.09, 0.012, 10.0
    tt, y_def, ys = predict_steps(pic, kp, ti, td, TS, nf, 1.0, np.array([1.0]))
    ref = signal.lfilter(plant.b, plant.a, np.ones(tt.size))
    assert np.max(np.abs(y_def - ref)) < 0.04  # the picture below its lowest tone is interpolated
    # the discrete PID of urtune.method.pid as a transfer function, built here from its formulas
    beta = td / (td + nf * TS)
    g = td * nf / (td + nf * TS)
    integ = control.tf([TS / ti, 0.0], [1.0, -1.0], TS)  # (Ts/Ti)·z/(z − 1)
    deriv = control.tf([g, -g], [1.0, -beta], TS)  # g·(1 − z⁻¹)/(1 − β·z⁻¹) = g·(z − 1)/(z − β)
    C = kp * (1 + integ + deriv)
    # P(z) = B(z⁻¹)/A(z⁻¹), equal lengths: the same coefficients in descending powers of z
    Pz = control.tf(plant.b.tolist(), plant.a.tolist(), TS)
    Cr = kp * (1 + integ)  # the reference path with b = 1, c = 0 (derivative on the measurement)
    T = control.feedback(Pz, C) * Cr  # y = P·C_r/(1 + P·C)·r
    _, y_ref = control.forced_response(T, T=tt, U=np.ones(tt.size))
    assert np.max(np.abs(ys[0] - y_ref)) < 0.04


def test_simulated_steps_equal_the_linear_prediction_when_no_limit_binds(plant):
    ms, t, w, e = _survey(plant)
    pic = fit_multisine(t, w, e, 1.0, 1.0, ms, 0.5)
    kp, ti, td, nf = 1.2, 0.09, 0.012, 10.0
    tt, y_lin_def, y_lin = predict_steps(pic, kp, ti, td, TS, nf, 1.0, np.array([0.6]))
    ts2, y_def, ys = simulate_steps(pic, kp, ti, td, TS, nf, 1.0, [(0.6, 0.0)], 1e9, 1e9)
    np.testing.assert_allclose(ys[0][5:], y_lin[0][5:], atol=5e-3)
    np.testing.assert_allclose(y_def[5:], y_lin_def[5:], atol=5e-3)
    # an acceleration limit slows the rise: IAE grows
    _, y_cut, _ = simulate_steps(pic, kp, ti, td, TS, nf, 1.0, [], 1e9, 0.01)
    assert step_metrics(ts2, y_cut, 1.0, 0.0)["iae"] > step_metrics(ts2, y_def, 1.0, 0.0)["iae"]


def test_predicted_margins_match_python_control_on_the_true_plant(plant):
    ms, t, w, e = _survey(plant)
    pic = fit_multisine(t, w, e, 1.0, 1.0, ms, 0.5)
    kp, ti, td, nf = 1.2, 0.09, 0.012, 10.0
    m = predicted_margins(pic, kp, ti, td, TS, nf)
    wgrid = np.logspace(-1, math.log10(0.98 * math.pi / TS), 4000)
    from urtune.method.pid import pid_response

    P, _ = plant.response(wgrid)
    C, _ = pid_response(kp, ti, td, wgrid, period=TS, n_filter=nf)
    L = P * C
    gm, pm, _, _ = control.margin(np.abs(L), np.degrees(np.unwrap(np.angle(L))), wgrid)
    assert m.pm_deg == pytest.approx(pm, abs=1.5)
    assert m.gm == pytest.approx(gm, rel=0.08)


def test_a_recorded_picture_reads_back_as_the_picture_it_was():
    import numpy as np

    from urtune.method.survey import FrequencyPicture
    from urtune.results import Picture

    w = np.array([12.566, 25.13, 37.7, 50.27])
    P = 1 / (1 + 0.05j * w)  # a first-order lag: |P| falls, the phase lags
    rec = {"omega": w.tolist(), "P_re": P.real.tolist(), "P_im": P.imag.tolist(), "se_P": [1e-3] * 4, "dc_gain": 1.0}
    for form in (rec, Picture.model_validate(rec)):
        pic = FrequencyPicture.from_record(form)
        assert pic is not None and pic.band == (12.566, 50.27)
        np.testing.assert_allclose(pic.response(25.13)[0], 1 / (1 + 0.05j * 25.13), rtol=1e-12)
    for broken in (None, {}, {**rec, "se_P": [1e-3] * 3}, {**rec, "P_re": [0.0] * 4, "P_im": [0.0] * 4},
                   {**rec, "omega": [1.0], "P_re": [1.0], "P_im": [0.0], "se_P": [0.0]}, {k: v for k, v in rec.items() if k != "dc_gain"}):
        assert FrequencyPicture.from_record(broken) is None
