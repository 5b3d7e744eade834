"""The transient length K is chosen from the data so that the slope is unbiased: on the
default simulated UR10 (Coulomb friction leaves a small, slow tail in the transient) the
noisy estimates of dP/dω average to the noise-free one."""

import anyio
import numpy as np
import pytest

import urtune
from urtune_sim import SimDriver

# the record this test was built for: 30 periods of A = 0.1 rad/s at rest (the travelling default
# sine is shorter and smaller; its transient-only slope is combined with the survey's)
SPEC = urtune.TuneSpec(omega=22.0, offset=0.0, survey=False, periods=30, step=0, return_to_start=False,
                       discrete_design=False)


async def _identify(**options):
    async with SimDriver(**options) as d:
        r = await urtune.tune(d, SPEC, truth=False)  # the truth is not what is tested: not computed
    # the transient's own estimate (tune combines it with the survey's slope; K is about this one)
    dg = r.identification.diagnostics
    z = dg.dP_transient or r.identification.dP
    se = dg.se_dP_transient or dg.se_dP
    return complex(z.re, z.im), se, dg.transient_length


@pytest.mark.slow
def test_noisy_slope_estimates_are_unbiased_against_the_noise_free_one():
    async def main():
        ref, _, _ = await _identify(noise_std=0.0)
        got = [await _identify(seed=s) for s in range(10)]
        return ref, got

    ref, got = anyio.run(main)
    dP = np.array([g[0] for g in got])
    se = float(np.median([g[1] for g in got]))
    # a K cut one period short (the tail lost in noise) biases dP/dω by about 4 standard errors
    # of the mean here; the coherence test on each block keeps the bias at the noise level
    assert abs(dP.mean() - ref) < 2.5 * se / np.sqrt(len(dP))
    assert sum(g[2] > 143 for g in got) >= 8
