"""The simulator's Pinocchio model against independent hand calculations (paper Figs. 2–3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

from urtune_sim.analysis import gravity_and_inertia  # noqa: E402
from urtune_sim.model import build_model, cylinder_inertia  # noqa: E402
from urtune_sim.params import MODELS, get_params  # noqa: E402

G = 9.81
P10 = get_params("ur10")


def dh_frames(p, q):
    """Independent numpy DH forward kinematics: the 4×4 frames 0..6 (frame 0 = base)."""
    T = [np.eye(4)]
    for i in range(6):
        c, s = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(p.alpha[i]), math.sin(p.alpha[i])
        A = np.array([[c, -s * ca, s * sa, p.a[i] * c],
                      [s, c * ca, -c * sa, p.a[i] * s],
                      [0.0, sa, ca, p.d[i]],
                      [0.0, 0.0, 0.0, 1.0]])
        T.append(T[-1] @ A)
    return T


def hand_gravity(p, q):
    """Holding torques g_i = g·Σ_{k≥i} m_k [z_{i−1} × (p_k − o_{i−1})]_z from the DH frames."""
    T = dh_frames(p, q)
    coms = [(T[k + 1] @ np.r_[p.com[k], 1.0])[:3] for k in range(6)]
    out = np.zeros(6)
    for i in range(6):
        z, o = T[i][:3, 2], T[i][:3, 3]
        out[i] = G * sum(p.mass[k] * np.cross(z, coms[k] - o)[2] for k in range(i, 6))
    return out


def hand_m11(p, q):
    """M11 = Σ_k m_k·r⊥² + z0ᵀ R_k I_k R_kᵀ z0 (parallel-axis theorem about the base axis)."""
    T = dh_frames(p, q)
    total = 0.0
    for k in range(6):
        R = T[k + 1][:3, :3]
        c = (T[k + 1] @ np.r_[p.com[k], 1.0])[:3]
        radius, length, axis = p.cylinder[k]
        Ic = R @ cylinder_inertia(p.mass[k], radius, length, axis) @ R.T
        total += p.mass[k] * (c[0] ** 2 + c[1] ** 2) + Ic[2, 2]
    return total


def planar_g(p, q2, q3):
    """Planar two-link formula: links 2 and 3 at their CoMs along the arm, wrist links as
    one point mass at the wrist-1 joint (q2 from the horizontal, a2, a3 < 0)."""
    c2 = (p.a[1] + p.com[1][0]) * math.cos(q2)
    e = p.a[1] * math.cos(q2)
    c3 = (p.a[2] + p.com[2][0]) * math.cos(q2 + q3)
    w = p.a[2] * math.cos(q2 + q3)
    mw = sum(p.mass[3:])
    g3 = G * (p.mass[2] * c3 + mw * w)
    g2 = G * (p.mass[1] * c2 + p.mass[2] * (e + c3) + mw * (e + w))
    return g2, g3  # holding torques (same sign convention as pinocchio: axis z_{i-1})


def test_forward_kinematics_zero_pose_is_ur_zero():
    model = build_model(P10)
    data = model.createData()
    pin.forwardKinematics(model, data, np.zeros(6))
    pin.updateFramePlacements(model, data)
    tool = data.oMf[model.getFrameId("link6")].translation
    # UR zero pose: arm stretched along −x; y = −(d4 + d6); z = d1 − d5
    np.testing.assert_allclose(tool, [P10.a[1] + P10.a[2], -(P10.d[3] + P10.d[5]), P10.d[0] - P10.d[4]], atol=1e-12)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_gravity_matches_independent_dh_calculation(name):
    p = get_params(name)
    model = build_model(p)
    data = model.createData()
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 6)
        g = pin.computeGeneralizedGravity(model, data, q)
        np.testing.assert_allclose(g, hand_gravity(p, q), atol=1e-9)


def test_m11_matches_parallel_axis_calculation():
    model = build_model(P10)
    data = model.createData()
    rng = np.random.default_rng(2)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 6)
        M = pin.crba(model, data, q)
        assert M[0, 0] == pytest.approx(hand_m11(P10, q), rel=1e-10)


def test_fig2_gravity_ranges_match_paper_and_planar_formula():
    r = gravity_and_inertia("ur10", 37)
    g2, g3 = r["g2"], r["g3"]
    # antisymmetric ranges, as the paper's Fig. 2
    assert g2.max() == pytest.approx(-g2.min(), rel=1e-9)
    assert g3.max() == pytest.approx(-g3.min(), rel=1e-9)
    # the paper reads "about ±100 N·m" and "±40 N·m" off surface plots; UR's published
    # masses/CoMs give the stretched-arm load below, so allow 25 % and 10 %
    assert 100.0 * 0.95 <= g2.max() <= 100.0 * 1.25
    assert 40.0 * 0.9 <= g3.max() <= 40.0 * 1.1
    # the stretched horizontal arm by hand (planar formula at q2 = q3 = 0)
    g2_flat, g3_flat = planar_g(P10, 0.0, 0.0)
    assert abs(g2_flat) == pytest.approx(g2.max(), abs=4.0)
    assert abs(g3_flat) == pytest.approx(g3.max(), abs=4.0)
    # everywhere on the grid: the wrist links' offsets from the wrist-1 joint bound the
    # planar formula's error: g·Σ m_k·|offset_k| ≤ 3.9 N·m for the UR10
    bound = G * (P10.mass[3] * np.linalg.norm(P10.com[3])
                 + P10.mass[4] * (P10.d[4] + np.linalg.norm(P10.com[4]))
                 + P10.mass[5] * (P10.d[4] + P10.d[5] + np.linalg.norm(P10.com[5])))
    assert bound < 4.0
    for i, a in enumerate(r["q2"]):
        for k, b in enumerate(r["q3"]):
            p2, p3 = planar_g(P10, a, b)
            assert abs(g2[i, k] - p2) <= bound + 1e-9
            assert abs(g3[i, k] - p3) <= bound + 1e-9


def test_fig3_m11_varies_strongly_with_pose():
    r = gravity_and_inertia("ur10", 37)
    m11 = r["m11"]
    # folded arm vs stretched arm: an order of magnitude (paper Fig. 3)
    assert m11.max() / m11.min() > 10.0
    # stretched arm by hand: point masses at their horizontal radii dominate
    q = np.deg2rad([-80.0, 0.0, 0.0, -80.0, 260.0, -90.0])
    assert m11[18, 18] == pytest.approx(hand_m11(P10, q), rel=1e-10)
    assert 10.0 < m11.max() < 15.0


def test_payload_adds_its_gravity_at_the_flange():
    base = build_model(P10)
    loaded = build_model(P10, payload=5.0)
    q = np.zeros(6)  # stretched along −x: lever of the flange = |a2| + |a3|
    g0 = pin.computeGeneralizedGravity(base, base.createData(), q)
    g1 = pin.computeGeneralizedGravity(loaded, loaded.createData(), q)
    assert g1[1] - g0[1] == pytest.approx(-5.0 * G * (abs(P10.a[1]) + abs(P10.a[2])), rel=1e-9)


def test_armature_adds_reflected_motor_inertia_to_diagonal():
    arm = np.array(P10.gear_ratio) ** 2 * np.array(P10.motor_inertia)
    a = build_model(P10)
    b = build_model(P10, armature=arm)
    q = np.deg2rad([-80.0, -45.0, -50.0, -80.0, 260.0, -90.0])
    Ma = pin.crba(a, a.createData(), q)
    Mb = pin.crba(b, b.createData(), q)
    np.testing.assert_allclose(np.diag(Mb - Ma), arm, rtol=1e-12)
    assert arm[1] == pytest.approx(101**2 * 1.2e-4)


def _erd_ur10_urdf():
    """The UR10 URDF of the pip package example-robot-data, if installed (else None)."""
    from importlib import metadata

    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        return None
    for f in dist.files or ():
        if str(f).endswith("ur_description/urdf/ur10_robot.urdf"):
            return dist.locate_file(f)
    return None


def test_agrees_with_an_independent_published_ur10_model():
    """Cross-check against ROS-Industrial's UR10 URDF (as shipped by example-robot-data):
    different mass data (its upper arm 12.93 kg, forearm 3.87 kg, cylinder CoMs), so the
    agreement is of the magnitudes: the joint-2 load within 3 %, M11 within 15 %, and the
    joint-3 load within 25 % (its forearm is lighter and its CoM nearer the elbow)."""
    path = _erd_ur10_urdf()
    if path is None:
        pytest.skip("example-robot-data is not installed")
    ref = pin.buildModelFromUrdf(str(path))
    ours = build_model(P10)
    grid = np.linspace(-np.pi, np.pi, 25)

    def ranges(model):
        data = model.createData()
        q = np.deg2rad([-80.0, -45.0, -50.0, -80.0, 260.0, -90.0])
        g2, g3, m11 = [], [], []
        for a in grid:
            for b in grid:
                q[1], q[2] = a, b
                g = pin.computeGeneralizedGravity(model, data, q)
                g2.append(abs(g[1]))
                g3.append(abs(g[2]))
                m11.append(pin.crba(model, data, q)[0, 0])
        return max(g2), max(g3), max(m11)

    (r2, r3, rm), (o2, o3, om) = ranges(ref), ranges(ours)
    assert o2 == pytest.approx(r2, rel=0.03)
    assert o3 == pytest.approx(r3, rel=0.25)
    assert om == pytest.approx(rm, rel=0.15)
