"""The common-pole rational fit against responses built here from known poles (python-control)."""

import control
import numpy as np
import pytest

from urtune.errors import IdentificationError
from urtune.method.rational import ResponseData, choose_order, fit_common_poles


def responses():
    """Four responses of one 4th-order system (two resonances, common poles), as
    python-control evaluates them."""
    den = np.polymul([1.0, 8.0, 400.0], [1.0, 30.0, 2500.0])
    nums = ([1.0e6], [400.0, 0.0], [2.0, 50.0, 3.0e4], [-1.0, 0.0, 0.0])
    return [control.tf(num, den) for num in nums]


def test_interleaved_values_of_one_system_give_it_everywhere():
    systems = responses()
    grids = [np.linspace(5.0 + 2.0 * k, 120.0 + 2.0 * k, 14) for k in range(4)]  # each its own frequencies
    data = [ResponseData(w, np.asarray(sys(1j * w)), np.full(w.size, 1e-6)) for sys, w in zip(systems, grids)]
    fit = fit_common_poles(data, 4)
    poles = np.sort_complex(fit.poles * fit.scale)
    np.testing.assert_allclose(poles, np.sort_complex(np.roots(np.polymul([1, 8, 400], [1, 30, 2500]))), rtol=1e-6)
    wq = np.linspace(6.0, 115.0, 50)
    val, se = fit.evaluate(wq)
    for k, sys in enumerate(systems):
        np.testing.assert_allclose(val[k], sys(1j * wq), rtol=1e-6, atol=1e-8)


def test_noise_is_reflected_in_the_standard_errors_and_the_order_chosen():
    systems = responses()
    rng = np.random.default_rng(2)
    sigma = 0.01
    data = []
    for sys in systems:
        w = np.geomspace(5.0, 150.0, 30)
        v = np.asarray(sys(1j * w))
        noise = sigma * (rng.standard_normal(w.size) + 1j * rng.standard_normal(w.size)) / np.sqrt(2)
        data.append(ResponseData(w, v + noise, np.full(w.size, sigma)))
    fit = choose_order(data)
    assert fit.order == 4  # the fewest poles the noise allows is the true number
    assert fit.chi2_dof == pytest.approx(1.0, abs=0.35)
    wq = np.geomspace(6.0, 140.0, 40)
    val, se = fit.evaluate(wq)
    err = np.abs(val - np.array([np.asarray(s(1j * wq)) for s in systems]))
    assert np.mean(err <= 2.5 * se) >= 0.9
    assert np.median(se) < sigma  # the model averages the noise down


def test_bad_data_is_refused():
    w = np.array([1.0, 2.0, 3.0])
    with pytest.raises(IdentificationError, match="standard errors"):
        fit_common_poles([ResponseData(w, np.ones(3, complex), np.zeros(3))], 2)
    with pytest.raises(IdentificationError, match="positive"):
        fit_common_poles([ResponseData(-w, np.ones(3, complex), np.ones(3))], 2)
