"""Together margins against an independent python-control MIMO reference: an analytic 2×2
plant with coupling, discretised, the other loop closed with `control.feedback`, the broken
loop's margins from `control.stability_margins`; the set's stability against the closed
loop's poles; the disk margin against an exact μ for 2×2; and hand-checked cases (a
decoupled plant: together = alone)."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from mimo_support import NF, TS, diag, matrix, pid_tf, plant, poles_outside

from urtune.method.margins import loop_margins
from urtune.method.pid import pid_response
from urtune.method.together import (band_grid, controller_matrix, disk_margin, effective_plant, set_stability,
                                    together_margins)

PIDS = [(2.5, 0.04, 0.005), (2.0, 0.04, 0.005)]  # alone PM ≈ 79°, together ≈ 46°


def test_discrete_pid_written_out_matches_pid_response():
    w = np.logspace(0, 2.8, 50)
    ref = np.asarray(control.frequency_response(pid_tf(*PIDS[0]), w).complex).ravel()
    mine, _ = pid_response(*PIDS[0], w, period=TS, n_filter=NF)
    assert np.allclose(mine, ref, rtol=1e-10)


@pytest.mark.parametrize("joint", [0, 1])
def test_effective_plant_and_margins_match_control_feedback(joint):
    sys = plant()
    other = 1 - joint
    Kss = diag(pid_tf(*PIDS[0]) if other == 0 else None, pid_tf(*PIDS[1]) if other == 1 else None)
    closed = control.feedback(sys, Kss)  # u = r − K·y: the other loop closed, this one open
    p_eff_ref = closed[joint, joint]
    w = band_grid((1.0, 0.98 * math.pi / TS), 900)
    P = matrix(sys, w)
    C = controller_matrix(PIDS, w, period=TS, n_filter=NF)
    mine = effective_plant(P, C, joint)
    ref = np.asarray(control.frequency_response(p_eff_ref, w).complex).ravel()
    assert np.allclose(mine, ref, rtol=1e-7, atol=1e-10)
    # the broken loop's margins: python-control on C_i·P_eff,i versus ours on the grid (its
    # frequency-response method: the polynomial one is ill-conditioned at this order)
    L_ref = control.ss(pid_tf(*PIDS[joint])) * p_eff_ref
    gm, pm, sm, wg, wp, _ = control.stability_margins(L_ref, method="frd")
    m = together_margins(w, P, PIDS, period=TS, n_filter=NF).together[joint]
    assert m.pm_deg == pytest.approx(pm, abs=0.05)
    assert m.w_pm == pytest.approx(wp, rel=2e-3)
    assert m.gm == pytest.approx(gm, rel=2e-3)
    assert m.w_gm == pytest.approx(wg, rel=2e-3)
    assert 1 / m.ms == pytest.approx(sm, rel=2e-3)  # stability margin: the distance to −1
    # and the coupling matters here: together differs from alone
    alone = together_margins(w, P, PIDS, period=TS, n_filter=NF).alone[joint]
    assert abs(alone.pm_deg - m.pm_deg) > 1.0


def test_decoupled_plant_together_equals_alone():
    sys = plant(coupling=0.0)
    w = band_grid((1.0, 1000.0), 800)
    P = matrix(sys, w)
    tm = together_margins(w, P, PIDS, period=TS, n_filter=NF)
    for a, t in zip(tm.alone, tm.together):
        assert t.pm_deg == pytest.approx(a.pm_deg, abs=1e-9)
        assert t.ms == pytest.approx(a.ms, rel=1e-12)
        assert (t.gm == a.gm) or t.gm == pytest.approx(a.gm, rel=1e-12)
    assert tm.stability.stable is True
    # decoupled: the simultaneous disk margin is the worse of the two SISO disk margins
    siso = []
    for i in range(2):
        L = control.ss(pid_tf(*PIDS[i])) * control.ss(sys[i, i])
        dm, _, _ = control.disk_margins(L, w)
        siso.append(dm)
    assert tm.disk.alpha == pytest.approx(min(siso), rel=1e-3)


@pytest.mark.parametrize("scale", [0.5, 1.0, 1.2, 1.5, 3.0])
def test_set_stability_agrees_with_the_closed_loop_poles(scale):
    """Gains scaled up until the set goes unstable: the generalized Nyquist count on the
    grid (its ends closed by the stated assumptions) gives the closed loop's unstable poles."""
    sys = plant()
    pids = [(kp * scale, ti, td) for kp, ti, td in PIDS]
    w = band_grid((0.05, 0.999 * math.pi / TS), 6000)
    P = matrix(sys, w)
    C = controller_matrix(pids, w, period=TS, n_filter=NF)
    st = set_stability(w, P, C)
    want = poles_outside(sys, pids)
    if st.stable is None:  # the loop gain at the top must then really be ≥ 1
        assert st.top_gain >= 1.0
        return
    assert st.unstable_poles == want
    assert st.stable is (want == 0)


def test_set_stability_from_a_band_only():
    """On a band that stops where σ̄(L) < 1 the count is the same as on the full circle; on a
    band that stops where the loop gain is still above 1 the criterion says it cannot decide."""
    sys = plant()
    full = band_grid((0.05, 0.999 * math.pi / TS), 6000)
    band = band_grid((10.0, 400.0), 2000)
    for pids in (PIDS, [(kp * 3.0, ti, td) for kp, ti, td in PIDS]):
        a = set_stability(full, matrix(sys, full), controller_matrix(pids, full, period=TS, n_filter=NF))
        b = set_stability(band, matrix(sys, band), controller_matrix(pids, band, period=TS, n_filter=NF))
        if b.stable is not None:
            assert b.unstable_poles == a.unstable_poles
    low = band_grid((10.0, 30.0), 200)
    c = set_stability(low, matrix(sys, low), controller_matrix(PIDS, low, period=TS, n_filter=NF))
    assert c.stable is None and "cannot be decided" in c.reason


def _mu_exact_2x2(M: np.ndarray) -> float:
    """μ(M) for two complex scalar blocks: max over unitary diagonal U of ρ(M·U) (exact for
    complex blocks), a brute-force scan of the relative phase."""
    th = np.linspace(0, 2 * math.pi, 1441)
    rho = [np.max(np.abs(np.linalg.eigvals(M @ np.diag([1.0, np.exp(1j * t)])))) for t in th]
    return float(max(rho))


def test_disk_margin_matches_an_exact_mu_on_the_coupledplant():
    sys = plant()
    w = band_grid((20.0, 400.0), 60)  # the peak of μ lies in here
    P = matrix(sys, w)
    C = controller_matrix(PIDS, w, period=TS, n_filter=NF)
    dm = disk_margin(w, P, C)
    S = np.linalg.inv(np.eye(2)[None] + C[:, :, None] * P)
    mu = [_mu_exact_2x2(S[k] - 0.5 * np.eye(2)) for k in range(w.size)]
    alpha = 1 / max(mu)
    assert dm.alpha == pytest.approx(alpha, rel=2e-3)
    assert 0.2 < dm.alpha < 0.5  # the coupling takes it well below either loop's own (> 0.6)
    assert dm.gm == pytest.approx((2 + dm.alpha) / (2 - dm.alpha))
    assert dm.pm_deg == pytest.approx(math.degrees(2 * math.atan(dm.alpha / 2)))


def test_single_joint_matrix_is_the_siso_loop():
    sys = plant()
    w = band_grid((1.0, 1000.0), 1000)
    P = matrix(sys, w)[:, :1, :1]
    tm = together_margins(w, P, PIDS[:1], period=TS, n_filter=NF)
    C, _ = pid_response(*PIDS[0], w, period=TS, n_filter=NF)
    ref = loop_margins(w, P[:, 0, 0] * C)
    assert tm.together[0] == ref and tm.alone[0] == ref


def test_bad_shapes_are_refused():
    w = band_grid((1.0, 10.0), 5)
    with pytest.raises(ValueError, match="shape"):
        effective_plant(np.zeros((5, 2, 3)), np.zeros((5, 2)), 0)
    with pytest.raises(ValueError, match="one PID per joint"):
        together_margins(w, np.ones((5, 2, 2)), PIDS[:1], period=TS, n_filter=NF)
    with pytest.raises(ValueError, match="band"):
        band_grid((10.0, 1.0))


def test_a_matrix_is_sampled_from_its_measured_points():
    class Measured:
        band = (10.0, 100.0)
        omega = np.array([10.0, 20.0, 50.0, 100.0])
        P = np.array([[[1.0 + 1j]], [[2.0 - 1j]], [[0.5j]], [[-1.0]]])

        def response(self, w):  # a picture that would say otherwise: never read
            return np.zeros((np.size(w), 1, 1), complex)

    from urtune.method.together import sample_matrix

    w, P = sample_matrix(Measured(), 7)
    assert w[0] == pytest.approx(10.0) and w[-1] == pytest.approx(100.0)
    assert P[0, 0, 0] == pytest.approx(1 + 1j) and P[-1, 0, 0] == pytest.approx(-1.0)
    k = int(np.argmin(np.abs(w - np.sqrt(10.0 * 100.0))))  # log-midway between 20 and 50: exactly interpolated
    f = (np.log(w[k]) - np.log(20.0)) / (np.log(50.0) - np.log(20.0))
    assert P[k, 0, 0] == pytest.approx((1 - f) * (2 - 1j) + f * 0.5j)

    class Picture:
        band = (10.0, 100.0)

        def response(self, w):
            return np.full((np.size(w), 1, 1), 3.0 + 0j)

    assert np.all(sample_matrix(Picture(), 5)[1] == 3.0)


def test_the_together_pm_spread_follows_the_measurement_noise():
    """Redrawn with its standard errors, the together PM spreads in proportion to them (small
    noise: linear), and a decoupled loop's together PM spreads like its own alone."""
    from urtune.method.together import together_pm_spread

    sys = plant()
    w = band_grid((5.0, 500.0), 120)

    class Measured:
        band = (5.0, 500.0)
        omega = w
        P = matrix(sys, w)

        def __init__(self, rel):
            self.se_P = rel * np.abs(self.P)

    small = together_pm_spread(Measured(0.002), PIDS, period=TS, n_filter=NF, draws=24)
    big = together_pm_spread(Measured(0.004), PIDS, period=TS, n_filter=NF, draws=24)
    for a, b in zip(small, big):
        assert 0 < a and b / a == pytest.approx(2.0, rel=0.25)
    assert together_pm_spread(object(), PIDS, period=TS, n_filter=NF) is None
