"""KC design checked with python-control: the loop sits on the forbidden circle at ω̄ and
its Nyquist slope is tangent there; margins of the resulting loop are sane."""

import math

import control
import pytest

from urtune import DesignError, forbidden_circle, kc_design
from urtune.method.pid import pid_response


def test_forbidden_circle_passes_through_gm_and_pm_points():
    for gm, pm in [(2.0, 45.0), (3.0, 60.0), (1.7, 30.0)]:
        cc, r = forbidden_circle(gm, pm)
        assert abs(abs(-1 / gm + cc) - r) < 1e-12
        p = -math.cos(math.radians(pm)) - 1j * math.sin(math.radians(pm))
        assert abs(abs(p + cc) - r) < 1e-12
    cc, r = forbidden_circle(2.0, 45.0)
    assert cc == pytest.approx(1.8107, abs=1e-4) and r == pytest.approx(1.3107, abs=1e-4)


@pytest.fixture
def plant():
    """P(s) = 2/((0.05 s + 1)(0.01 s + 1))·Padé(0.01 s): python-control evaluates it."""
    num, den = control.pade(0.01, 3)
    return control.tf([2.0], [0.05, 1.0]) * control.tf([1.0], [0.01, 1.0]) * control.tf(num, den)


def _at(sys, w):
    return complex(sys(1j * w))


@pytest.mark.parametrize("omega", [15.0, 22.0, 35.0])
def test_ideal_design_is_tangent_on_the_circle(plant, omega):
    h = 1e-5
    P = _at(plant, omega)
    dP = (_at(plant, omega + h) - _at(plant, omega - h)) / (2 * h)
    d = kc_design(P, dP, omega)
    assert d.kp > 0 and d.ti > 0 and d.td > 0
    pid = control.tf([d.kp * d.td * d.ti, d.kp * d.ti, d.kp], [d.ti, 0])  # Kp(1 + 1/(Ti s) + Td s)
    L = plant * pid
    Lw = _at(L, omega)
    assert abs(Lw - d.L) < 1e-6
    assert abs(abs(Lw + d.Cc) - d.R) < 1e-6  # on the circle
    dL = (_at(L, omega + h) - _at(L, omega - h)) / (2 * h)
    normal = Lw + d.Cc  # radial direction: tangency ⇔ dL ⟂ radius
    cosang = (dL * normal.conjugate()).real / (abs(dL) * abs(normal))
    assert abs(cosang) < 1e-5


def test_discrete_design_places_the_discrete_loop_on_the_circle(plant):
    omega, ts = 22.0, 0.002
    h = 1e-5
    P = _at(plant, omega)
    dP = (_at(plant, omega + h) - _at(plant, omega - h)) / (2 * h)
    d = kc_design(P, dP, omega, period=ts, n_filter=10)
    C, _ = pid_response(d.kp, d.ti, d.td, omega, period=ts, n_filter=10)
    assert abs(complex(C) * P - d.L) < 1e-9
    assert abs(abs(d.L + d.Cc) - d.R) < 1e-9
    assert abs(d.slope_mismatch_deg) < 1e-6


def test_third_conditions(plant):
    omega = 15.0
    h = 1e-5
    P = _at(plant, omega)
    dP = (_at(plant, omega + h) - _at(plant, omega - h)) / (2 * h)
    d = kc_design(P, dP, omega, third_condition="fixed_td", td=0.01)
    assert d.td == 0.01 and "Td fixed" in d.rule
    d2 = kc_design(P, dP, omega, third_condition="ti_ratio", ti_ratio=6.0)
    assert d2.ti == pytest.approx(6 * d2.td)


def test_infeasible_spec_says_what_to_try():
    with pytest.raises(DesignError, match="higher test frequency"):
        kc_design(1.0 + 0j, 0j, 22.0)  # no lag at all
    with pytest.raises(DesignError, match="gm"):
        kc_design(1.0 + 0j, 0j, 22.0, gm=0.5)
    assert issubclass(DesignError, ValueError)


def test_design_margins_close_to_targets(plant):
    """For this smooth plant the KC PID (with a fast derivative filter) gives margins near
    the specification, as python-control computes them."""
    omega = 15.0
    h = 1e-5
    P = _at(plant, omega)
    dP = (_at(plant, omega + h) - _at(plant, omega - h)) / (2 * h)
    d = kc_design(P, dP, omega)
    tf = d.td / 50
    pid = control.tf([d.kp * (d.td * d.ti + tf * d.ti), d.kp * (d.ti + tf), d.kp], [d.ti * tf, d.ti, 0])
    gm, pm, *_ = control.stability_margins(plant * pid)
    assert pm == pytest.approx(45.0, abs=6.0)
    assert gm > 1.8


def test_design_uncertainty_matches_a_linearised_propagation():
    """Monte Carlo spread of the KC PID vs first-order propagation through finite differences."""
    from urtune.method.kc import design_uncertainty

    P, dP, w = -0.2547 - 0.4374j, -0.0079 + 0.0387j, 22.0
    se_P, se_dP = 0.0008, 0.0018
    base = kc_design(P, dP, w)
    h = 1e-6
    grads = []
    for dz in (h, 1j * h):
        for which in ("P", "dP"):
            a = kc_design(P + (dz if which == "P" else 0), dP + (dz if which == "dP" else 0), w)
            grads.append(((a.kp - base.kp) / h, which))
    # each real component has variance se²/2
    lin = math.sqrt(sum((g * (se_P if which == "P" else se_dP)) ** 2 / 2 for g, which in grads)) / base.kp
    mc = design_uncertainty(P, dP, w, se_P, se_dP, samples=400)
    assert mc["infeasible_fraction"] == 0
    assert mc["kp_rel_std"] == pytest.approx(lin, rel=0.25)
    again = design_uncertainty(P, dP, w, se_P, se_dP, samples=400)
    assert again == mc  # deterministic (a replay reproduces it)


def test_negative_derivative_filter_is_refused():
    with pytest.raises(DesignError, match="n_filter"):
        kc_design(-0.024 + 0.0145j, -3.86e-4 + 5.4e-4j, 22.0, period=0.002, n_filter=-3)


def test_loop_margins_agree_with_python_control():
    """urtune.loop_margins on a sampled loop vs python-control's stability_margins."""
    import numpy as np

    from urtune import loop_margins

    ts = 0.002
    num, den = control.pade(0.02, 4)
    loop = control.tf([2.0], [0.05, 1.0]) * control.tf(num, den) * control.tf([1.5, 6.0], [1.0, 0.0])  # PI 1.5 + 6/s
    L = control.c2d(loop, ts, "zoh")
    w = np.logspace(-1, np.log10(0.98 * np.pi / ts), 6000)
    Lw = np.array([complex(L(np.exp(1j * x * ts))) for x in w])
    m = loop_margins(w, Lw)
    gm, pm, _sm, wpc, wgc, _wsm = control.stability_margins(L)
    assert np.isfinite(gm) and np.isfinite(pm)
    assert m.gm == pytest.approx(gm, rel=2e-3)
    assert m.pm_deg == pytest.approx(pm, abs=0.1)
    assert m.w_pm == pytest.approx(wgc, rel=2e-3) and m.w_gm == pytest.approx(wpc, rel=2e-3)
    assert m.ms == pytest.approx(np.max(np.abs(1 / (1 + Lw))), rel=1e-12)
