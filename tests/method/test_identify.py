"""Single-sine identification against exact discrete-time truth (scipy-built plants)."""

import math

import numpy as np
import pytest

from urtune import IdentificationError, identify_closed_loop, identify_open_loop

from conftest import DiscretePlant, rel, sine

PLANTS = {
    "fopdt": ([2.0], [0.05, 1.0], 0.01),
    "second_order": ([400.0], [1.0, 16.0, 400.0], 0.004),
    "lag_lead": ([0.2, 1.0], [0.02, 0.3, 1.0], 0.0),
}


@pytest.mark.parametrize("rate", [125.0, 500.0])
@pytest.mark.parametrize("plant", sorted(PLANTS))
@pytest.mark.parametrize("omega,periods", [(22.0, 30), (17.3, 24.37), (9.1, 12.6)])
def test_closed_loop_exact_on_sampled_data(rate, plant, omega, periods):
    num, den, delay = PLANTS[plant]
    ts = 1 / rate
    P = DiscretePlant(num, den, ts, int(round(delay / ts)))
    C = 0.5
    n = int(periods * 2 * math.pi / omega / ts)
    w = sine(n, omega, ts, 0.1)
    e = P.closed_loop_error(w, C)
    t = np.arange(n) * ts
    fp = identify_closed_loop(t, w, e, omega, C)
    P_true, dP_true = P.response(omega)
    assert rel(fp.P, P_true[0]) < 1e-6
    assert rel(fp.dP, dP_true[0]) < 1e-6
    S_true = 1 / (1 + C * P_true[0])
    assert rel(fp.S, S_true) < 1e-6


@pytest.mark.parametrize("rate,min_bias", [(500.0, 0.02), (125.0, 0.10)])
def test_paper_continuous_slope_is_biased_on_sampled_data(rate, min_bias):
    ts = 1 / rate
    P = DiscretePlant([2.0], [0.05, 1.0], ts, int(round(0.01 / ts)))
    n = int(30 * 2 * math.pi / 22 / ts)
    w = sine(n, 22.0, ts, 0.1)
    e = P.closed_loop_error(w, 0.5)
    t = np.arange(n) * ts
    ours = identify_closed_loop(t, w, e, 22.0, 0.5)
    paper = identify_closed_loop(t, w, e, 22.0, 0.5, slope_method="continuous")
    truth = P.response(22.0)[1][0]
    assert rel(ours.dP, truth) < 1e-6
    assert rel(paper.dP, truth) > min_bias  # design notes: ~4 % at 500 Hz, ~17 % at 125 Hz
    assert rel(paper.P, ours.P) < 1e-12  # the steady state is the same; only the slope differs


def test_pre_roll_of_zeros_is_detected(fopdt500):
    ts = fopdt500.ts
    n, pre = 4000, 123
    w = sine(n, 22.0, ts, 0.1, pre=pre)
    e = fopdt500.closed_loop_error(w, 0.5)
    fp = identify_closed_loop(np.arange(n + pre) * ts, w, e, 22.0, 0.5)
    assert fp.start == pre
    P_true, dP_true = fopdt500.response(22.0)
    assert rel(fp.P, P_true[0]) < 1e-6 and rel(fp.dP, dP_true[0]) < 1e-6


def test_open_loop_exact(fopdt500):
    ts = fopdt500.ts
    n = 3000
    u = sine(n, 13.0, ts, 0.2)
    y = fopdt500.open_loop(u) + 0.03  # constant bias on the output
    fp = identify_open_loop(np.arange(n) * ts, u, y, 13.0)
    P_true, dP_true = fopdt500.response(13.0)
    assert fp.S is None and fp.dS is None
    assert rel(fp.P, P_true[0]) < 1e-6 and rel(fp.dP, dP_true[0]) < 1e-6
    assert fp.bias == pytest.approx(0.03, abs=1e-9)


def test_noise_and_bias_accuracy_and_predicted_errors(fopdt500):
    """σ = 1 % of A white measurement noise, 30 periods at 500 Hz (issue targets)."""
    ts, C, A, omega = fopdt500.ts, 0.5, 0.1, 22.0
    n = int(30 * 2 * math.pi / omega / ts)
    w = sine(n, omega, ts, A)
    t = np.arange(n) * ts
    P_true, dP_true = (v[0] for v in fopdt500.response(omega))
    eP, edP, seP, sedP = [], [], [], []
    for seed in range(60):
        noise = 0.01 * A * np.random.default_rng(seed).standard_normal(n)
        # the loop feeds the noisy measurement back: e = S·(w − noise), plus a constant
        # bias (a disturbance present long before the test, so already at steady state)
        e = fopdt500.closed_loop_error(w - noise, C) + 0.004
        fp = identify_closed_loop(t, w, e, omega, C)
        eP.append(rel(fp.P, P_true))
        edP.append(rel(fp.dP, dP_true))
        seP.append(fp.se_P / abs(P_true))
        sedP.append(fp.se_dP / abs(dP_true))
    rms_P, rms_dP = np.sqrt(np.mean(np.square(eP))), np.sqrt(np.mean(np.square(edP)))
    assert rms_P <= 0.003
    assert rms_dP <= 0.05
    # the estimator's own standard errors are of the right size (within a factor 2)
    assert 0.5 < np.median(seP) / rms_P < 2.0
    assert 0.5 < np.median(sedP) / rms_dP < 2.0


def test_bad_records_raise_clear_errors(fopdt500):
    ts = fopdt500.ts
    t = np.arange(1000) * ts
    with pytest.raises(IdentificationError, match="zero"):
        identify_closed_loop(t, np.zeros(1000), np.zeros(1000), 22.0, 0.5)
    w = sine(1000, 22.0, ts, 0.1)
    with pytest.raises(IdentificationError, match="not A·sin"):
        identify_closed_loop(t, w, w, 30.0, 0.5)
    with pytest.raises(IdentificationError, match="too short"):
        identify_closed_loop(t[:200], w[:200], w[:200], 22.0, 0.5)
    t2 = t.copy()
    t2[500] += 0.3 * ts
    with pytest.raises(IdentificationError, match="equally spaced"):
        identify_closed_loop(t2, w, w, 22.0, 0.5)
    with pytest.raises(IdentificationError, match="lengths"):
        identify_closed_loop(t, w, w[:-1], 22.0, 0.5)


def test_a_transient_that_never_dies_is_refused():
    """A lightly damped loop (ζ = 0.025) over 10 periods: the estimate would be 90 % wrong."""
    ts = 1 / 500
    P = DiscretePlant([400.0], [1.0, 1.0, 400.0], ts)
    n = int(10 * 2 * math.pi / 9.0 / ts)
    w = sine(n, 9.0, ts, 0.1)
    e = P.closed_loop_error(w, 0.5)
    with pytest.raises(IdentificationError, match="not died out"):
        identify_closed_loop(np.arange(n) * ts, w, e, 9.0, 0.5)
    # given enough periods it settles and is exact again
    n = int(160 * 2 * math.pi / 9.0 / ts)
    w = sine(n, 9.0, ts, 0.1)
    fp = identify_closed_loop(np.arange(n) * ts, w, P.closed_loop_error(w, 0.5), 9.0, 0.5)
    assert rel(fp.P, P.response(9.0)[0][0]) < 1e-6
