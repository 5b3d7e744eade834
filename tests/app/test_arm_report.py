"""The arm's summary and report page from a real arm section: the together design on the
analytic coupled 2×2 plant and the together steps run on the lti driver; the coupling at
crossover against the plant's own |P_ij/P_ii|, the page and its plots written."""

from __future__ import annotations

import re

import anyio
import numpy as np
import pytest
from mimo_support import TS, matrix, plant

from urtune.app.arm_report import crossover_coupling, matrix_data, together_step_data, write_arm_report
from urtune.app.arm_summary import format_arm
from urtune.engine.arm_motion import measure_baselines
from urtune.engine.arm_loop import ArmLoop
from urtune.engine.together_steps import together_steps
from urtune.method.pid import PID
from urtune.method.together import band_grid
from urtune.method.together_design import JointDesign, design_arm
from urtune.results import TogetherMargins, TogetherValidation
from urtune.spec import TuneSpec
from urtune_lti import LtiDriver

PIDS = [(2.5, 0.04, 0.005), (2.0, 0.04, 0.005)]


class Matrix:
    """The coupled plant as a measured matrix (MatrixLike)."""

    joints = (1, 2)
    band = (5.0, 500.0)

    def __init__(self):
        self.sys = plant(1.0, 1.1, 1.1)

    def response(self, w):
        return matrix(self.sys, np.atleast_1d(w))


@pytest.fixture(scope="module")
def arm():
    m = Matrix()
    ad = design_arm(m, [JointDesign(j, *p) for j, p in zip(m.joints, PIDS)], TuneSpec(), TS)
    grid = band_grid(m.band, 80)
    P = m.response(grid)

    async def steps():
        async with LtiDriver() as d:
            sess = ArmLoop(d, [TuneSpec(joint=j + 1) for j in m.joints], None)
            await sess.first()
            await measure_baselines(sess)
            pids = [PID(x.kp, x.ti, x.td, sess.ts, 10.0, -0.5, 0.5, b=x.b) for x in ad.designs]
            val = await together_steps(sess, pids, [0.0, 0.0], step=0.05, duration=0.5, holds=ad.holds)
            return val, {k: v.to_dict() for k, v in sess.arm_traces.items()}

    val, traces = anyio.run(steps)
    section = {"joints": [2, 3], "together": ad.to_dict(), "validation": val,
               "matrix": {"joints": [2, 3], "omega": grid.tolist(), "P_re": P.real.tolist(), "P_im": P.imag.tolist(),
                          "se_P": (1e-3 * np.abs(P)).tolist()},
               "robot_time": {"total": 12.5, "cycles": 6250, "phases": [{"phase": "joint_survey", "seconds": 2.0}]}}
    section["together"] = TogetherMargins.model_validate(section["together"]).model_dump(mode="json")
    section["validation"] = TogetherValidation.model_validate(section["validation"]).model_dump(mode="json")
    return section, traces, ad, m


def test_summary_shows_together_next_to_alone(arm):
    section, _, ad, _ = arm
    text = format_arm(section, {2: "shoulder", 3: "elbow"})
    for v in ad.views:
        assert re.search(rf"PM +{v.together.pm_deg:.0f}°", text) and re.search(rf"PM +{v.moving.pm_deg:.0f}°", text)
    assert "2 shoulder" in text and "the whole set: stable" in text
    assert "together validation" in text and "beat the robot's own controller together" in text
    assert any(f"×{k:g}" in text for k in ad.scales if k != 1.0)
    assert "robot time of the arm tune: 12.5 s" in text


def test_coupling_at_crossover_is_the_plants_own(arm):
    section, _, ad, m = arm
    c = crossover_coupling(section)
    for i in range(2):
        wc = ad.views[i].together.w_pm
        P = m.response(np.array([wc]))[0]
        want = np.abs(P[i]) / abs(P[i, i])
        assert c["ratio"][i] == pytest.approx(want, rel=0.02)  # the record's grid is coarser
    assert np.allclose(np.diag(c["ratio"]), 1.0)


def test_matrix_and_steps_data(arm):
    section, traces, _, m = arm
    d = matrix_data(section)
    assert d["P"].shape == (80, 2, 2) and d["joints"] == [2, 3]
    steps = together_step_data(section, traces)
    assert [s["joint"] for s in steps] == [2, 3]
    for s in steps:
        assert s["default"]["y"].shape[1] == 2 and s["pid"]["t"][0] == 0.0
        assert np.max(s["pid"]["w"]) == pytest.approx(0.05)


def test_the_page_and_its_plots(arm, tmp_path):
    section, traces, _, _ = arm
    page = write_arm_report(section, tmp_path, traces)
    for name in ("matrix.png", "coupling.png", "together_steps.png"):
        assert (tmp_path / name).stat().st_size > 5000
        assert name in page.read_text()
    assert "together margins" in page.read_text()


def test_missing_parts_are_left_out(tmp_path):
    page = write_arm_report({"joints": [2], "together": None}, tmp_path)
    assert page.exists() and not (tmp_path / "matrix.png").exists()
    assert crossover_coupling({}) is None and together_step_data({"joints": [2]}, {}) == []
