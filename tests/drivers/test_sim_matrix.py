"""The simulator's frequency-response matrix against open-loop sines run on the simulator
itself: the whole column of one commanded joint, coupling included, as a time-domain test
measures it (a least-squares sine fit that shares no code with the linearisation)."""

from __future__ import annotations

import json

import anyio
import numpy as np
import pytest

pytest.importorskip("pinocchio")

from urtune.messages import JointCommand  # noqa: E402
from urtune_lti import LtiDriver  # noqa: E402
from urtune_sim import SimDriver  # noqa: E402


def run(coro):
    return anyio.run(coro)


def fit(y: np.ndarray, omega_d: float, start: int) -> np.ndarray:
    """Least-squares a·sin + b·cos + c + d·k on each column of y[start:] → a + jb per column
    (the drift term takes a travelling joint's slow change of speed out)."""
    k = np.arange(start, y.shape[0])
    X = np.column_stack([np.sin(omega_d * k), np.cos(omega_d * k), np.ones(k.size), k / k[-1]])
    coef = np.linalg.lstsq(X, y[start:], rcond=None)[0]
    return coef[0] + 1j * coef[1]


def column_by_sine(commanded: int, omega: float, *, amp: float, periods: int, travel: dict[int, float] | None = None,
                   **opts) -> tuple[np.ndarray, np.ndarray]:
    """Every joint's measured velocity per unit sine on `commanded`'s velocity command
    (the joints in `travel` first settle at their travel velocity, the others get 0), and
    the pose in the middle of the fitted window (travelling, the plant changes with it)."""
    travel = travel or {}

    async def go() -> tuple[np.ndarray, np.ndarray]:
        drv = SimDriver(**{"noise_std": 0.0, **opts})
        async with drv:
            ts = drv.info.period
            lead = int(1.0 / ts)
            n = int(periods * 2 * np.pi / (omega * ts))
            u = np.zeros((lead + n, 6))
            for j, v in travel.items():
                u[:, j] = v
            u[lead:, commanded] += amp * np.sin(omega * ts * np.arange(n))
            ys, qs = [], []
            s = await drv.read()
            for row in u:
                ys.append(s.qd)
                qs.append(s.q)
                await drv.write(JointCommand(s.t, tuple(float(x) for x in row)))
                s = await drv.read()
            y = np.array(ys)[lead:]
            return fit(y, omega * ts, n // 2) / amp, np.array(qs[lead + (3 * n) // 4])
    return run(go)


def matrix(joints, omega, *, frictionless: bool, q: np.ndarray | None = None, **opts) -> np.ndarray:
    """The driver's truth matrix at the start pose (or at pose q)."""
    async def go() -> np.ndarray:
        drv = SimDriver(**opts)
        async with drv:
            await drv.read()
            if q is not None:
                lin = drv.linear_model(q, joint=list(joints), frictionless=frictionless)
                return lin.response_matrix(np.atleast_1d(omega), list(joints))
            return await drv.true_response_matrix(joints, np.atleast_1d(omega), frictionless=frictionless)
    return run(go)


@pytest.mark.parametrize("rate,commanded,omega", [(500.0, 1, 15.0), (500.0, 2, 25.0), (125.0, 1, 22.0)])
def test_frictionless_matrix_column_matches_a_sine_on_the_sim(rate, commanded, omega):
    """Friction off in the simulator itself: a small sine on one joint's command moves all
    six; each answer is the truth's column entry (coupling included) within 0.5 % of the
    largest entry of the column."""
    measured, _ = column_by_sine(commanded, omega, amp=0.01, periods=30, coulomb=0.0, encoder_bits=0, rate=rate)
    P = matrix(range(6), omega, frictionless=True, rate=rate)[0][:, commanded]
    scale = np.abs(P).max()
    assert np.abs(measured - P).max() < 5e-3 * scale
    # the test can fail: the coupling is real (the elbow and wrist1 answer the shoulder)
    assert np.abs(P[[2, 3]]).min() > 0.2 * abs(P[commanded]) if commanded == 1 else True
    # and a column of the wrong joint is far off
    wrong = matrix(range(6), omega, frictionless=True, rate=rate)[0][:, 0]
    assert np.abs(measured - wrong).max() > 0.1 * scale


def test_held_matrix_is_what_the_joint_survey_sees():
    """Friction on: the shoulder and elbow travel one way (their friction a constant torque),
    the other joints are held (their static friction stiff). A sine on the shoulder answers
    in both joints as the held matrix says, and not as the frictionless one does."""
    omega = 22.0
    measured, q = column_by_sine(1, omega, amp=0.01, periods=12, travel={1: 0.05, 2: 0.05})
    measured = measured[[1, 2]]
    held = matrix([1, 2], omega, frictionless=False, q=q)[0][:, 0]
    moving = matrix([1, 2], omega, frictionless=True, q=q)[0][:, 0]
    err = np.abs(measured - held) / np.abs(held)
    assert err.max() < 0.01
    assert (np.abs(measured - moving) / np.abs(moving)).max() > 0.025  # 4 % here: the wrists' stiction


def test_matrix_agrees_with_the_single_joint_truth_and_the_variants_nest():
    """A 1×1 matrix is the single-joint truth; with all six tuned nothing is held, so the
    two variants coincide; a sub-matrix of the frictionless 6×6 is the frictionless n×n."""
    w = np.array([8.0, 22.0, 60.0])

    async def go():
        drv = SimDriver(pose="paper2", payload=5.0)
        async with drv:
            await drv.read()
            one = await drv.true_response_matrix([2], w)
            single, _ = await drv.true_response(2, w)
            six_held = await drv.true_response_matrix(range(6), w)
            six_free = await drv.true_response_matrix(range(6), w, frictionless=True)
            sub = await drv.true_response_matrix([4, 1], w, frictionless=True)
            return one, single, six_held, six_free, sub
    one, single, six_held, six_free, sub = run(go)
    np.testing.assert_allclose(one[:, 0, 0], single, rtol=1e-12)
    np.testing.assert_allclose(six_held, six_free, rtol=1e-12)
    np.testing.assert_allclose(sub, six_free[:, [4, 1]][:, :, [4, 1]], rtol=1e-12)


def test_bad_joint_lists_are_refused():
    async def go(joints):
        async with SimDriver() as drv:
            await drv.read()
            await drv.true_response_matrix(joints, [22.0])
    for joints in ([], [1, 1], [6], [-1]):
        with pytest.raises(ValueError, match="distinct indices"):
            run(lambda joints=joints: go(joints))


def test_lti_matrix_is_diagonal():
    async def go():
        async with LtiDriver() as drv:
            P, _ = await drv.true_response(0, np.array([5.0, 22.0]))
            M = await drv.true_response_matrix([1, 3, 4], np.array([5.0, 22.0]))
            return P, M
    P, M = run(go)
    for k in range(2):
        np.testing.assert_allclose(M[k], P[k] * np.eye(3), rtol=1e-12, atol=0)


def test_cli_response_matrix_text_and_json(tmp_path, capsys):
    from urtune.app.cli import main

    path = tmp_path / "m.json"
    assert main(["--driver", "sim", "response", "--matrix", "--joint", "2,3", "--omega", "25",
                 "--json", str(path)]) == 0
    text = capsys.readouterr().out
    assert "2 shoulder" in text and "3 elbow" in text and "held" in text
    data = json.loads(path.read_text())
    got = np.array([[complex(z["re"], z["im"]) for z in row] for row in data["P"]])
    np.testing.assert_allclose(got, matrix([1, 2], 25.0, frictionless=False)[0], rtol=1e-12)
    assert data["joints"] == [2, 3]
    assert data["coupling"][1] == pytest.approx(abs(got[1, 0]) / abs(got[1, 1]))
    assert main(["--driver", "sim", "response", "--matrix", "--sweep", "--points", "5", "--json", str(path)]) == 0
    sweep = json.loads(path.read_text())["sweep"]
    assert np.asarray(sweep["P_re"]).shape == (5, 6, 6)


@pytest.mark.parametrize("argv,match", [
    (["--frictionless"], "--frictionless"),
    (["--matrix", "--joint", "2,2"], "given twice"),
    (["--matrix", "--joint", "2,knee"], "--joint"),
])
def test_cli_response_matrix_bad_input_exits_2(argv, match, capsys):
    from urtune.app.cli import main

    assert main(["--driver", "sim", "response", *argv]) == 2
    assert match in capsys.readouterr().err
