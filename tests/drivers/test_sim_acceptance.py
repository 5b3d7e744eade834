"""`tune` in the sim identifies the model's exact response; the
`response` and `sweep` commands; the CLI end to end with --json and --report."""

from __future__ import annotations

import json

import anyio
import numpy as np
import pytest

pytest.importorskip("pinocchio")

import urtune  # noqa: E402
from urtune.app.cli import main  # noqa: E402
from urtune.spec import TuneSpec  # noqa: E402
from urtune_sim import SimDriver  # noqa: E402


def cplx(d: dict) -> complex:
    return complex(d["re"], d["im"])


def tune_and_truth(joint: int, **opts):
    """The tune, the truth P at the start pose (where P is reported) and the truth dP/dω at
    the pose where the sine started (the travelling joint's slope is measured there)."""
    async def go():
        drv = SimDriver(**opts)
        async with drv:
            res = await urtune.tune(drv, TuneSpec(joint=joint, step=0.0))
            w = np.array([res.identification.omega])
            P, _ = drv.true_response_sync(joint - 1, w)
            q = np.array(res.start_pose)
            q[joint - 1] = res.records.sine.q[0]
            _, dP = drv.linear_model(q, joint - 1).response(joint - 1, w)
            return res.model_dump(mode="json"), complex(P[0]), complex(dP[0])
    return anyio.run(go)


@pytest.mark.parametrize("rate", [500.0, 125.0])
@pytest.mark.parametrize("joint", [2, 3])
def test_identified_P_and_dP_match_the_truth_without_noise_and_friction(joint, rate):
    res, P, dP = tune_and_truth(joint, noise_std=0.0, coulomb=0.0, rate=rate)
    Pi, dPi = cplx(res["identification"]["P"]), cplx(res["identification"]["dP"])
    assert abs(Pi - P) / abs(P) < 0.01
    assert abs(dPi - dP) / abs(dP) < 0.05
    # the truth the engine recorded is the same model's
    assert cplx(res["truth"]["P"]) == pytest.approx(P, rel=1e-3)
    assert res["truth"]["gm"] > 1.0 and 0.0 < res["truth"]["pm_deg"] < 90.0


@pytest.mark.parametrize("joint", [1, 2, 3, 5])
def test_with_default_noise_and_friction_the_error_is_small_and_bounded(joint):
    """Defaults: seeded noise 1e-3 rad/s and 20 % of the Coulomb friction left after the
    controller's compensation. The joint travels one way through the test, so its friction
    is a constant torque: P is within a few per cent of the truth, inside the error bound."""
    res, P, _ = tune_and_truth(joint)
    Pi = cplx(res["identification"]["P"])
    err = abs(Pi - P) / abs(P)
    assert err < 0.05
    assert err < res["identification"]["error_bound"]["P_rel"]


def test_response_command_prints_the_driver_truth(tmp_path, capsys):
    path = tmp_path / "r.json"
    assert main(["--driver", "sim", "-o", "rate=125", "response", "--joint", "3", "--omega", "15",
                 "--sweep", "--points", "20", "--json", str(path)]) == 0
    out = json.loads(path.read_text())
    assert out["period"] == pytest.approx(1 / 125) and out["joint_name"] == "elbow"

    async def truth():
        drv = SimDriver(rate=125)
        async with drv:
            return drv.true_response_sync(2, np.array([15.0]))
    P, dP = anyio.run(truth)
    assert cplx(out["P"]) == pytest.approx(complex(P[0]), rel=1e-12)
    assert cplx(out["dP"]) == pytest.approx(complex(dP[0]), rel=1e-12)
    assert len(out["sweep"]["omega"]) == 20
    assert "elbow" in capsys.readouterr().out


def test_response_rejects_bad_input():
    assert main(["--driver", "sim", "response", "--joint", "9"]) == 2
    assert main(["--driver", "sim", "response", "--omega", "5000"]) == 2
    assert main(["--driver", "sim", "-o", "rate=5", "response"]) == 2


def test_sweep_writes_table_and_heat_map(tmp_path):
    js, rep = tmp_path / "s.json", tmp_path / "rep"
    assert main(["--driver", "sim", "-o", "noise_std=0", "sweep", "--joint", "3", "--grid", "2",
                 "--q2=-120,-60", "--q3=-100,-40", "--json", str(js), "--report", str(rep)]) == 0
    out = json.loads(js.read_text())
    assert out["grid"] == {"q2_deg": [-120.0, -60.0], "q3_deg": [-100.0, -40.0]}
    assert len(out["table"]) == 4
    for row in out["table"]:
        assert "error" not in row
        assert row["kp"] > 0 and row["ti"] > 0 and row["td"] > 0
        assert row["gm"] > 1.0 and row["ms"] >= 1.0
    png = (rep / "sweep.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20000
    assert "sweep.png" in (rep / "index.html").read_text()


def test_tune_end_to_end_with_json_and_report(tmp_path):
    js, rep = tmp_path / "t.json", tmp_path / "rep"
    assert main(["--driver", "sim", "tune", "--pose", "paper2", "--yes", "--json", str(js), "--report", str(rep)]) == 0
    res = json.loads(js.read_text())
    assert res["joint"] == 2 and res["pid"]["kp"] > 0
    assert np.rad2deg(res["start_pose"]) == pytest.approx([35, -102, -75, 90, -120, 110], abs=1e-9)
    assert res["truth"]["L_re"] and res["validation"]["pid"]["rise_time"] > 0
    page = (rep / "index.html").read_text()
    for name in ("nyquist.png", "sine.png", "steps.png"):
        assert name in page and (rep / name).stat().st_size > 5000
