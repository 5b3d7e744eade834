"""Paired sines of a coupled 2 × 2 plant at once (scipy entries, the closed loop simulated
here): each joint's P and dP/dω at its own ω̄ as its plant has them, the coupling taken out."""

import numpy as np
import pytest

from urtune.errors import IdentificationError
from urtune.method.coupled_sine import assign_omegas, identify_paired_sines, plan_pairs

from test_joint_survey import C, TS, closed_loop, coupled, survey, truth


@pytest.mark.parametrize("noise", [0.0, 1e-3])
def test_each_joint_gets_its_own_plant_at_its_frequency(noise):
    plant = coupled()
    _, matrix = survey(plant, noise=noise, seed=5)
    pairs = plan_pairs([22.5, 30.0], [0.05, 0.05], 3.5)
    w = pairs.samples(TS)
    e = closed_loop(plant, w, noise, seed=6)
    t = np.arange(w.shape[0]) * TS
    for i in range(2):
        fp, terms = identify_paired_sines(t, w, e, i, pairs, [C, C], matrix)
        P, dP = (x[0] for x in plant[i][i].response(pairs.omega[i]))
        tol_P, tol_dP = (3e-3, 0.02) if noise == 0 else (0.02, 0.08)
        assert abs(fp.P - P) / abs(P) < tol_P
        assert abs(fp.dP - dP) / abs(dP) < tol_dP
        # the joint's plant with the other test loop closed is not its own: the coupling's
        # second-order term (from the matrix) is what tells them apart (the test can fail)
        Pm = truth(plant, pairs.tones[i])
        o = 1 - i
        for j in range(2):
            q = Pm[j, i, o] * C * Pm[j, o, i] / (1 + C * Pm[j, o, o])
            assert abs(terms.q[j] - q) < 0.1 * abs(q) + 2e-3
            P_own = Pm[j, i, i]
            assert abs(terms.P_effective[j] - P_own) / abs(P_own) > 0.015  # 3–5 % here
        assert fp.se_P > 0 and fp.se_dP > 0


def test_pairs_share_a_grid_and_never_a_tone():
    got = assign_omegas([25.0, 25.0, 26.0, 24.0], [(15.0, 60.0)] * 4)
    tones = sorted(x for w in got for x in (w - 2.5, w + 2.5))
    assert len(set(tones)) == 8 and min(np.diff(tones)) >= 2.5 - 1e-9
    assert got[0] == 25.0  # the first keeps its choice
    with pytest.raises(IdentificationError, match="apart"):
        plan_pairs([22.5, 24.0], [0.05, 0.05], 3.5)  # 24 ± 2.5 comes within 1.5 rad/s of 22.5 ± 2.5
