"""Parallel sine tests of a coupled 2 × 2 plant (scipy entries, the closed loop simulated
here): each joint's P and dP/dω at its own ω̄ as its plant has them, the coupling taken out."""

import numpy as np
import pytest

from urtune.errors import IdentificationError
from urtune.method.coupled_sine import identify_coupled_sine
from urtune.method.identify import identify_closed_loop

from test_joint_survey import C, TS, closed_loop, coupled, survey, truth


def sines(omegas, amps, seconds=3.5):
    n = int(round(seconds / TS))
    k = np.arange(n)
    return np.column_stack([a * np.sin(w * TS * k) for w, a in zip(omegas, amps)])


@pytest.mark.parametrize("noise", [0.0, 1e-3])
def test_each_joint_gets_its_own_plant_at_its_frequency(noise):
    plant = coupled()
    _, matrix = survey(plant, noise=noise, seed=5)
    omegas, amps = [22.0, 31.0], [0.1, 0.1]
    w = sines(omegas, amps)
    e = closed_loop(plant, w, noise, seed=6)
    t = np.arange(w.shape[0]) * TS
    for i in range(2):
        fp, terms = identify_coupled_sine(t, w, e, i, omegas, amps, [C, C], matrix)
        P, dP = (x[0] for x in plant[i][i].response(omegas[i]))
        tol_P, tol_dP = (2e-3, 0.01) if noise == 0 else (0.01, 0.05)
        assert abs(fp.P - P) / abs(P) < tol_P
        assert abs(fp.dP - dP) / abs(dP) < tol_dP
        # the single-loop reading of the same record misses the coupling (the test can fail):
        # the effective plant with the other test loop closed is not the joint's own, the other
        # sine's transient is a sizeable part of the slope's sum, and on the raw error (the other
        # sine left in) the single-sine analysis never finds its transient's end
        assert abs(terms.P_effective - P) / abs(P) > 5 * tol_P
        assert abs(terms.dS_others) > 0.05 * abs(fp.dS)
        with pytest.raises(IdentificationError, match="not died out"):
            identify_closed_loop(t, w[:, i], e[:, i], omegas[i], C)
        # what the other loops take is the second-order term of the matrix
        Pm = truth(plant, [omegas[i]])[0]
        o = 1 - i
        q = Pm[i, o] * C * Pm[o, i] / (1 + C * Pm[o, o])
        assert abs(terms.q - q) < 0.05 * abs(q) + 0.01 * abs(P)


def test_sines_too_close_are_refused():
    plant = coupled()
    _, matrix = survey(plant)
    w = sines([22.0, 24.0], [0.1, 0.1])
    t = np.arange(w.shape[0]) * TS
    with pytest.raises(IdentificationError, match="closer than"):
        identify_coupled_sine(t, w, w * 0.5, 0, [22.0, 24.0], [0.1, 0.1], [C, C], matrix)
