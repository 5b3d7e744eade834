"""The whole arm at one pose on the Pinocchio sim (noise and friction on): the joint survey's
matrix against the simulator's own linear model, the robot time, the records, the CLI's
default and its --one-at-a-time escape."""

from __future__ import annotations

import json

import anyio
import numpy as np
import pytest

pytest.importorskip("pinocchio")

from urtune.engine.arm import tune_arm  # noqa: E402
from urtune.errors import SafetyError  # noqa: E402
from urtune.spec import TuneSpec  # noqa: E402
from urtune_sim import SimDriver  # noqa: E402


@pytest.fixture(scope="module")
def six():
    """Six joints together at paper1, and the simulator's truth at the start pose."""
    async def go():
        async with SimDriver() as d:
            res = await tune_arm(d, [TuneSpec(joint=j) for j in range(1, 7)])
            q0 = np.array(res[0].start_pose)
            held = d.linear_model(q0, joint=list(range(6)))  # all six tuned: every joint's friction out
            return res, held
    return anyio.run(go)


def test_matrix_is_the_simulators_within_its_band(six):
    res, lin = six
    M = res[0].arm.matrix
    om = np.array(M.omega)
    P = np.array(M.P_re) + 1j * np.array(M.P_im)
    se = np.array(M.se_P)
    Pt = lin.response_matrix(om)
    band = (om >= 15) & (om <= 80)
    err = np.abs(P - Pt)
    rel = err / np.abs(Pt)
    assert np.median(np.einsum("fii->fi", rel)[band]) < 0.05  # measured 3.5–4.4 %
    big = (np.abs(Pt) >= 0.1 * np.abs(np.einsum("fii->fi", Pt))[:, :, None]) & band[:, None, None]
    big &= ~np.eye(6, dtype=bool)[None]
    assert np.mean(rel[big] <= 0.15) >= 0.6  # measured 0.72–0.74: short of "every" (docs/benchmarks.md)
    # the standard errors describe the errors where a picture keeps the entry
    kept = se[band] <= 0.15 * np.abs(P[band])
    assert np.mean((err[band] <= 2.5 * se[band])[kept]) >= 0.85
    # the coupling is really there: the elbow answers the shoulder about as much as its own command
    f = int(np.argmin(np.abs(om - 25)))
    assert abs(P[f, 2, 1]) > 0.8 * abs(P[f, 2, 2])


def test_robot_time_counts_every_cycle_once(six):
    res, _ = six
    a = res[0].arm
    cycles = sum(len(tr["t"]) for tr in a.records.values())
    assert a.robot_time.cycles == cycles
    assert a.robot_time.total == pytest.approx(cycles * res[0].driver.period)
    assert sum(p.seconds for p in a.robot_time.phases) == pytest.approx(a.robot_time.total)
    assert a.robot_time.total < 25.0  # the arm's part of the ≤ 40 s budget (measured 16 s)
    for r in res:  # every joint moved the whole time: its motion time is the arm's
        assert r.motion_time == a.robot_time.total
        assert r.arm is not None and r.arm.joints == [1, 2, 3, 4, 5, 6]
    names = [p.phase for p in a.robot_time.phases]
    assert names[:4] == ["pre_roll", "position", "travel_out", "joint_survey"] and "arm_sines" in names


def test_joints_travel_within_the_excursion_and_return(six):
    res, _ = six
    a = res[0].arm
    q0 = np.array([res[0].start_pose[j] for j in range(6)])
    for name, tr in a.records.items():
        q = np.array(tr["q"])
        if q.size:
            assert np.max(np.abs(q - q0)) < 0.9 * 0.15, name
    end = np.array(a.records["return"]["q"][-1])
    assert np.max(np.abs(end - q0)) < 1e-3


def test_each_joint_has_its_own_entry_as_its_survey_and_its_point_near_the_truth(six):
    res, lin = six
    errs = []
    for k, r in enumerate(res):
        pic = r.survey.picture
        M = r.arm.matrix
        assert pic.omega == M.pictures[k][k].omega  # the joint's survey is its diagonal entry
        errs.append(r.truth.P_rel_error)
        assert r.identification.coupling["q"]  # how the coupling was taken out is recorded
    assert np.median(errs) < 0.15  # parallel sines: a few per cent to 30 % (docs/benchmarks.md)


def test_legs_that_would_leave_the_excursion_are_refused_before_motion():
    async def go():
        async with SimDriver() as d:
            specs = [TuneSpec(joint=j, offset=0.04, limits={"max_excursion": 0.1}) for j in (2, 3)]
            await tune_arm(d, specs)
    with pytest.raises(SafetyError, match="excursion"):
        anyio.run(go)


@pytest.mark.slow
def test_cli_tunes_several_joints_together_and_one_at_a_time_on_request(tmp_path, capsys):
    from urtune.app.cli import main

    out = tmp_path / "arm.json"
    rc = main(["--driver", "sim", "tune", "--joint", "2,3", "--step", "0", "--json", str(out)])
    assert rc in (0, 3)
    data = json.loads(out.read_text())
    assert [r["joint"] for r in data] == [2, 3] and all("arm" in r for r in data)
    assert "together" in capsys.readouterr().out
    out2 = tmp_path / "one.json"
    rc = main(["--driver", "sim", "tune", "--joint", "2,3", "--step", "0", "--one-at-a-time", "--json", str(out2)])
    assert rc in (0, 3)
    data = json.loads(out2.read_text())
    assert [r["joint"] for r in data] == [2, 3] and not any("arm" in r for r in data)
