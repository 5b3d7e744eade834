"""The joint survey against an analytic coupled 2 × 2 plant: each entry a scipy-discretised
transfer function, the closed loop with the P test controller on both joints simulated here
sample by sample from the entries' difference equations (no code shared with the fit)."""

import math

import numpy as np
import pytest

from urtune.errors import IdentificationError
from urtune.method.joint_survey import fit_joint_multisine, plan_joint_multisine
from urtune.method.survey import FrequencyPicture

from conftest import DiscretePlant

TS = 1 / 500
C = 0.5


def coupled(k12: float = 0.3, k21: float = 0.8) -> list[list[DiscretePlant]]:
    """Two velocity servos (25 and 30 rad/s, 2 samples of delay) coupled through their
    accelerations (a derivative-like coupling: no static part, like an arm's inertia)."""
    return [[DiscretePlant([625.0], [1.0, 30.0, 625.0], TS, 2),
             DiscretePlant([k12 * 25.0, 0.0], [1.0, 30.0, 625.0], TS, 2)],
            [DiscretePlant([k21 * 30.0, 0.0], [1.0, 36.0, 900.0], TS, 2),
             DiscretePlant([900.0], [1.0, 36.0, 900.0], TS, 2)]]


def truth(plant, omega) -> np.ndarray:
    n = len(plant)
    return np.stack([np.stack([plant[i][m].response(omega)[0] for m in range(n)], axis=-1) for i in range(n)], axis=1)


def closed_loop(plant, w: np.ndarray, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """e = w − y (y measured with white noise) with u_i = C·e_i on every joint; each entry's
    output from its own difference equation (b[0] = 0: the loop is explicit)."""
    n = len(plant)
    N = w.shape[0]
    rng = np.random.default_rng(seed)
    y_part = np.zeros((n, n, N))
    u = np.zeros((n, N))
    e = np.zeros((N, n))
    for k in range(N):
        for i in range(n):
            for m in range(n):
                p = plant[i][m]
                acc = 0.0
                for j in range(1, p.b.size):
                    if k - j >= 0:
                        acc += p.b[j] * u[m, k - j]
                for j in range(1, p.a.size):
                    if k - j >= 0:
                        acc -= p.a[j] * y_part[i, m, k - j]
                y_part[i, m, k] = acc / p.a[0]
        y = y_part[:, :, k].sum(axis=1) + noise * rng.standard_normal(n)
        e[k] = w[k] - y
        u[:, k] = C * e[k]
    return e


def survey(plant, noise=0.0, seed=0):
    ms = plan_joint_multisine(2, TS, 0.01, controller_gain=C)
    w = ms.samples(TS)
    e = closed_loop(plant, w, noise, seed)
    t = np.arange(w.shape[0]) * TS
    return ms, fit_joint_multisine(t, w, e, np.zeros(2), np.zeros(2), ms, C, joints=[1, 2])


def test_plan_interleaves_disjoint_tones_and_scales_the_motion():
    ms = plan_joint_multisine(3, TS, 0.01)
    w0 = 2 * math.pi / ms.base_period
    assert ms.base_period == pytest.approx(1.5)
    sets = [set(np.rint(w / w0).astype(int)) for w in ms.omega]
    assert not (sets[0] & sets[1] or sets[0] & sets[2] or sets[1] & sets[2])
    for m, s in enumerate(sets):  # joint m on the lines ≡ m (mod n): one line of every group
        assert {k % 3 for k in s} == {m}
        np.testing.assert_allclose(ms.omega[m] / w0, np.rint(ms.omega[m] / w0), atol=1e-9)
    # whole base periods for at least MIN_FIT, after the lead-in
    assert ms.periods * ms.base_period >= 1.5 and ms.duration == pytest.approx(ms.lead_in + ms.periods * ms.base_period)
    x = ms.samples(TS)
    assert x.shape == (int(round(ms.duration / TS)), 3)
    assert abs(x[0]).max() == 0.0  # faded in from zero
    np.testing.assert_allclose(x[400], ms.value(400 * TS), rtol=1e-12)
    with pytest.raises(IdentificationError, match="at least 2"):
        plan_joint_multisine(1, TS, 0.01)


def test_matrix_of_a_coupled_plant_without_noise():
    plant = coupled()
    ms, mp = survey(plant)
    Pt = truth(plant, mp.omega)
    band = (mp.omega >= 10) & (mp.omega <= 100)
    err = np.abs(mp.P - Pt) / np.abs(Pt)
    assert err[band][:, [0, 1], [0, 1]].max() < 0.01  # both diagonal entries
    big = np.abs(Pt) >= 0.1 * np.abs(np.einsum("fii->fi", Pt))[:, :, None]
    assert err[band][big[band]].max() < 0.015
    assert mp.joints == (1, 2) and mp.P.shape == (mp.omega.size, 2, 2)
    # each entry's picture is the single-joint survey's kind, and interpolates between its tones
    for i in range(2):
        for m in range(2):
            assert isinstance(mp.picture(i, m), FrequencyPicture)
    wq = np.array([22.0, 33.0])
    np.testing.assert_allclose(mp.response(wq)[:, 0, 0], truth(plant, wq)[:, 0, 0], rtol=0.03)


def test_matrix_with_noise_is_within_its_standard_errors():
    plant = coupled()
    _, mp = survey(plant, noise=1e-3, seed=3)
    Pt = truth(plant, mp.omega)
    band = (mp.omega >= 10) & (mp.omega <= 80)
    err = np.abs(mp.P - Pt)
    rel = err / np.abs(Pt)
    diag = rel[band][:, [0, 1], [0, 1]]
    assert np.median(diag) < 0.03  # measured 0.7–1.1 % over seeds
    big = (np.abs(Pt) >= 0.1 * np.abs(np.einsum("fii->fi", Pt))[:, :, None]) & band[:, None, None]
    assert np.mean(rel[big] <= 0.15) >= 0.9
    # the standard errors describe the errors: most within 2.5 se, and not vacuously wide
    z = err[band] / mp.se_P[band]
    assert np.mean(z <= 2.5) >= 0.9
    assert np.median(mp.se_P[band][:, [0, 1], [0, 1]] / np.abs(Pt[band][:, [0, 1], [0, 1]])) < 0.1


@pytest.mark.filterwarnings("ignore:Badly conditioned filter coefficients")
def test_a_decoupled_plant_has_no_coupling_above_the_noise():
    plant = coupled(0.0, 0.0)
    _, mp = survey(plant, noise=1e-3, seed=1)
    band = (mp.omega >= 10) & (mp.omega <= 80)
    off = np.abs(mp.P[band][:, [0, 1], [1, 0]])
    assert np.mean(off <= 2.5 * mp.se_P[band][:, [0, 1], [1, 0]]) >= 0.85
    assert np.median(off / np.abs(mp.P[band][:, [0, 1], [0, 1]])) < 0.05


def test_bad_records_are_refused():
    ms = plan_joint_multisine(2, TS, 0.01)
    n = int(round(ms.duration / TS))
    t = np.arange(n) * TS
    w = ms.samples(TS)
    with pytest.raises(IdentificationError, match="finite"):
        fit_joint_multisine(t, w, np.full((n, 2), np.nan), np.zeros(2), np.zeros(2), ms, C)
    with pytest.raises(IdentificationError, match="expected"):
        fit_joint_multisine(t, w, np.zeros((n, 3)), np.zeros(2), np.zeros(2), ms, C)
