"""The truth's together margins on the simulated arm: the set's stability agrees with the
closed loop's poles (the simulator's linear model and the PIDs as state space, python-control),
the broken loop's margins with python-control's on the loop closed by `control.feedback`, and
a decoupled plant (lti) gives together = alone; a driver without truth gives none."""

from __future__ import annotations

import anyio
import control
import numpy as np
import pytest
from mimo_support import pid_tf

from urtune.engine.together_truth import together_truth
from urtune.results import TogetherTruth
from urtune_lti import LtiDriver

JOINTS = [1, 2]  # shoulder and elbow: the strongest coupling at the paper's pose
GAINS = [(1.93, 0.101, 0.0127), (1.82, 0.092, 0.0115)]  # their alone designs at paper1 (500 Hz)


def _truth(driver_factory, joints, gains):
    async def main():
        async with driver_factory() as d:
            t = await together_truth(d, joints, gains, period=d.info.period, n_filter=10.0)
            lin = d.linear_model(joint=None, frictionless=True) if hasattr(d, "linear_model") else None
            return t, lin, d.info.period
    return anyio.run(main)


def _plant(lin, joints, ts):
    return control.ss(lin.A, lin.B[:, joints], lin.C[joints], np.zeros((len(joints), len(joints))), ts)


def _controllers(gains, ts):
    assert ts == 0.002  # mimo_support's PID is written out at 500 Hz
    return control.append(*[control.ss(pid_tf(*g)) for g in gains])


@pytest.mark.parametrize("scale", [1.0, 2.0, 2.5])
def test_sim_truth_stability_and_margins_agree_with_python_control(scale):
    from urtune_sim import SimDriver

    gains = [(kp * scale, ti, td) for kp, ti, td in GAINS]
    t, lin, ts = _truth(SimDriver, JOINTS, gains)
    TogetherTruth.model_validate(t)
    G = _plant(lin, JOINTS, ts)
    closed = control.feedback(G * _controllers(gains, ts), np.eye(2))
    outside = int(np.sum(np.abs(closed.poles()) > 1 + 1e-9))
    assert (outside > 0) is (scale > 2.2)  # ×2.5 is unstable: both branches are checked
    assert t["stability"]["unstable_poles"] == outside and t["stability"]["stable"] is (outside == 0)
    if outside:
        return
    for k in range(2):
        other = control.ss(pid_tf(*gains[1 - k]))
        zero = control.ss([], [], [], [[0.0]], ts)
        K = control.append(other, zero) if k == 1 else control.append(zero, other)
        p_eff = control.feedback(G, K)[k, k]
        L = control.ss(pid_tf(*gains[k])) * p_eff
        # python-control's margins of its own frequency response (on the state space directly
        # its 'frd' method samples too coarsely for this 42-state loop)
        w = np.logspace(-1, np.log10(0.98 * np.pi / ts), 3000)
        gm, pm, *_ = control.stability_margins(control.frd(np.asarray(control.frequency_response(L, w).complex).ravel(), w))
        assert t["joints"][k]["together"]["pm_deg"] == pytest.approx(pm, abs=0.1)
        assert t["joints"][k]["together"]["gm"] == pytest.approx(gm, rel=3e-3)
    # the coupling takes the margins away together
    assert t["joints"][0]["together"]["pm_deg"] < t["joints"][0]["alone"]["pm_deg"] - 20


def test_lti_truth_together_equals_alone():
    t, _, _ = _truth(LtiDriver, [1, 3], [(0.4, 0.05, 0.006), (0.5, 0.05, 0.006)])
    for row in t["joints"]:
        assert row["together"] == row["alone"]
    assert t["stability"]["stable"] is True


def test_no_truth_without_the_capability():
    class Blind(LtiDriver):
        async def connect(self):
            await super().connect()
            i = self._info
            self._info = type(i)(i.name, i.joint_names, i.period, i.limits,
                                 tuple(c for c in i.capabilities if c != "truth"), i.model, i.extra)

    t, _, _ = _truth(Blind, [1, 2], GAINS)
    assert t is None
