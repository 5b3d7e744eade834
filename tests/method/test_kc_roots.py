"""The KC solver without silent fallbacks: every tangency is found and
listed (checked against an independent brute-force 0.01° scan, tests/kc_bruteforce.py), no
degenerate or non-tangent design is ever returned, a failure says which way to move ω̄ (checked
against a true plant), results agree with the pre-#9 solver (tests/kc_old_solver.py) where it
found a true tangency, and the discrete design is vectorised."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

import kc_bruteforce as bf
import kc_old_golden
import kc_old_solver as old
from urtune import DesignError, kc_design
from urtune.method.kc import KCDesignError, degenerate_reason, design_uncertainty, forbidden_circle

PAPER_P, PAPER_DP, PAPER_W = -0.024 + 0.0145j, -3.86e-4 + 5.4e-4j, 22.0


def _roots(P, dP, w, **kw):
    """Every tangency the solver lists, whether or not it returns a design."""
    try:
        return list(kc_design(P, dP, w, **kw).roots)
    except KCDesignError as exc:
        return list(exc.roots_deg)


def _random_cases(seed: int, n: int, period: float | None):
    """Plants P(jω̄) = ρ·e^{jφ} with slopes dP/dω = P·(a + jb) (d ln|P|/dω, d∠P/dω), spread
    wide enough to give none, one, two and three tangencies and split feasible arcs."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        phi, rho, w = rng.uniform(-240, -120), 10 ** rng.uniform(-2, 0), rng.uniform(5, 60)
        if period is not None and w * period > 3:
            continue
        a, b = rng.uniform(-0.3, 0.1), rng.uniform(-0.2, 0.05)
        P = rho * np.exp(1j * np.radians(phi))
        out.append((complex(P), complex(P * (a + 1j * b)), float(w)))
    return out


# Hard cases found by searching: two tangencies (ideal), three tangencies, roots in two
# feasible arcs separated by an infeasible stretch (discrete, 500 and 125 Hz).
_THREE = (0.1 * np.exp(1j * np.radians(-223)), 0.1 * np.exp(1j * np.radians(-223)) * (-0.65 - 0.01j) / 13.0, 13.0)
_HARD = [
    (_THREE[0], _THREE[1], _THREE[2], None),
    (0.1 * np.exp(1j * np.radians(-223)), 0.1 * np.exp(1j * np.radians(-223)) * (-1.2 - 0.01j) / 13.0, 13.0, None),
    (-0.04791026386025487 + 0.012859283984322446j, 0.0015507606871566608 - 0.00024824998848566976j, 28.47147777065055, 0.002),
    (-0.012421013555635208 + 0.002687626269405079j, 0.0020421274190324137 + 0.00011648704197586226j, 5.2670833488849205, 0.002),
    (-0.051667945860233336 + 0.010012272680381107j, 0.001979308054453607 + 0.00012086831970475474j, 15.20105529492887, 0.008),
]


@pytest.mark.parametrize("period", [None, 0.002, 0.008])
def test_every_root_of_a_brute_force_scan_is_listed(period):
    cases = _random_cases(11, 10 if period else 40, period) + [c[:3] for c in _HARD if c[3] == period]
    multi = 0
    for P, dP, w in cases:
        truth = bf.scan(P, dP, w, period=period)
        listed = _roots(P, dP, w, period=period)
        for r in truth:
            assert any(abs(r - m) < 0.02 for m in listed), (P, dP, w, truth, listed)
        # and every listed root is a true tangency by the independent evaluation
        if listed:
            e = bf.evaluate(P, dP, w, np.array(listed), period=period)
            ok = e["ok"]
            assert np.all(np.abs(e["ang"][ok]) < 1e-6), (P, dP, w, listed, e["ang"])
        multi += len(truth) >= 2
    assert multi >= 1  # the set exercises several tangencies


def test_three_tangencies_and_the_clockwise_choice():
    P, dP, w = _THREE
    truth = bf.scan(P, dP, w)
    assert len(truth) == 3
    d = kc_design(P, dP, w)
    assert len(d.roots) == 3 and all(abs(a - b) < 0.02 for a, b in zip(truth, d.roots))
    # the rule: the first (smallest α) tangency where the loop moves clockwise round −1 as ω
    # grows, i.e. dL/dω against the circle's direction of increasing α; else the first
    e = bf.evaluate(P, dP, w, np.array(d.roots))
    clockwise = [a for a, cw in zip(d.roots, e["clockwise"]) if cw]
    assert d.alpha_deg == (clockwise or list(d.roots))[0]
    assert "3 tangency angles" in d.notes[0]


def test_roots_in_feasible_arcs_separated_by_an_infeasible_stretch():
    P, dP, w, period = _HARD[2]
    d = kc_design(P, dP, w, period=period)
    assert len(d.roots) == 2
    between = np.linspace(d.roots[0], d.roots[1], 400)
    assert not np.all(bf.evaluate(P, dP, w, between, period=period)["ok"])  # a gap between them
    truth = bf.scan(P, dP, w, period=period)
    assert len(truth) == 2 and all(abs(a - b) < 0.02 for a, b in zip(truth, d.roots))


@pytest.mark.parametrize("grid_deg", [0.1, 0.5])
@pytest.mark.parametrize("dw", [1e-6, 1e-5])
def test_near_double_roots_are_both_listed(grid_deg, dw):
    """A family where two tangencies merge (at a·ω̄ ≈ −1.043999): just before, they are
    0.03° (dw = 1e-6) or 0.1° (dw = 1e-5) apart, inside one cell of the coarse scan."""
    P, w = 0.1 * np.exp(1j * np.radians(-223)), 13.0
    aw = -1.0439991813055254 - dw
    dP = P * (aw - 0.01j) / w
    truth = bf.scan(P, dP, w, step_deg=0.001)
    assert len(truth) == 2 and truth[1] - truth[0] < 0.12
    listed = _roots(P, dP, w, grid_deg=grid_deg)
    assert len(listed) == 2
    assert all(abs(a - b) < 2e-3 for a, b in zip(truth, listed))


def test_no_design_is_ever_degenerate_or_off_tangency():
    """Over random plants, both forms: a design is an exact tangency with a usable PID, and a
    refusal lists what it found."""
    designs = refusals = 0
    for period in (None, 0.002):
        for P, dP, w in _random_cases(5, 60 if period is None else 25, period):
            try:
                d = kc_design(P, dP, w, period=period)
            except KCDesignError as exc:
                refusals += 1
                assert exc.kind in ("infeasible", "no_tangency", "degenerate")
                assert exc.omega_direction in (-1, 0, 1)
                continue
            designs += 1
            assert abs(d.slope_mismatch_deg) < 1e-6
            assert degenerate_reason(d.kp, d.ti, d.td, w) is None
            assert d.alpha_deg in d.roots
            e = bf.evaluate(P, dP, w, np.array([d.alpha_deg]), period=period)
            assert e["kp"][0] == pytest.approx(d.kp, rel=1e-6) and e["td"][0] == pytest.approx(d.td, rel=1e-6)
    assert designs > 10 and refusals > 5


@pytest.mark.parametrize("period", [None, 0.002])
def test_agrees_with_the_old_solver_where_it_found_a_true_tangency(period):
    """Against the frozen old solver's answers (tests/kc_old_golden.py: computed once from
    tests/kc_old_solver.py, their cases checked to be these)."""
    golden = kc_old_golden.load()[str(period)]
    cases = old_solver_cases(period)
    assert [g["case"] for g in golden] == [kc_old_golden.case_key(P, dP, w, period) for P, dP, w in cases]
    compared = 0
    for (P, dP, w), g in zip(cases, golden):
        o = g["answer"]
        if "error" in o or o["no_exact_tangency"]:
            continue
        try:
            d = kc_design(P, dP, w, period=period)
        except KCDesignError as exc:
            # the old solver's choice was degenerate; the new one says so
            assert exc.kind == "degenerate"
            assert degenerate_reason(o["kp"], o["ti"], o["td"], w) is not None
            continue
        if abs(d.alpha_deg - o["alpha_deg"]) > 1e-6:
            # a different choice only because the old one missed a root or chose a degenerate one
            assert len(d.roots) > len(o["roots"]) or degenerate_reason(o["kp"], o["ti"], o["td"], w) is not None
            continue
        compared += 1
        for new, ref in ((d.kp, o["kp"]), (d.ti, o["ti"]), (d.td, o["td"]), (d.alpha_deg, o["alpha_deg"])):
            assert new == pytest.approx(ref, rel=1e-9)
    assert compared >= (40 if period is None else 7)


def old_solver_cases(period):
    """The cases compared with the old solver (tests/kc_old_golden.py writes its answers)."""
    return _random_cases(3, 80 if period is None else 16, period) + [c[:3] for c in _HARD if c[3] == period]


def test_paper_point_ideal_and_discrete():
    """The paper's point: the ideal PID gives eq. 59's Kp and Td; the discrete PID as it runs
    (500 Hz, N = 10) has no tangency, and the refusal says to go lower, because the PID
    would need more phase lead than a filtered discrete derivative gives there."""
    from urtune import process_from_sensitivity

    S, dS = 7.4 / 5.0 * np.exp(-0.33j), 1j * (-0.109 + 0.0042j) / 5.0  # eq. 55–56
    P, dP = process_from_sensitivity(S, dS, 15.0)  # the untruncated eq. 57–58
    d = kc_design(P, dP, PAPER_W)
    assert d.kp == pytest.approx(9.45, abs=0.01) and d.td == pytest.approx(0.210, abs=1e-3)
    for point in ((P, dP), (PAPER_P, PAPER_DP)):  # untruncated and as printed
        with pytest.raises(KCDesignError) as info:
            kc_design(*point, PAPER_W, period=0.002, n_filter=10)
        assert info.value.omega_direction == -1
    exc = info.value
    assert isinstance(exc, DesignError) and exc.kind == "no_tangency"
    assert exc.omega_direction == -1 and "lower test frequency" in str(exc)
    assert exc.roots_deg == ()
    # independent facts behind the direction: the needed lead exceeds what the discrete PID can
    # give (Ti = 4·Td, any Td), and the plant's lag grows with ω
    cc, R = bf.circle(2.0, 45.0)
    a = np.radians(np.linspace(10, 90, 50))
    need = np.angle((-cc + R * np.exp(-1j * a)) / PAPER_P)
    p = np.logspace(-5, 2, 2000)
    lead = np.angle(bf._discrete_F(p, 4 * p, PAPER_W, 0.002, 10.0)).max()
    assert np.all(need > lead)
    assert (PAPER_DP / PAPER_P).imag < 0
    # with a fast enough derivative filter the tangency is back (N = 100)
    assert kc_design(PAPER_P, PAPER_DP, PAPER_W, period=0.002, n_filter=100).roots


def _plant(delay: float, poles: list[float]):
    num, den = control.pade(delay, 5)
    sys = control.tf([2.0], [1.0]) * control.tf(num, den)
    for p in poles:
        sys = sys * control.tf([1.0], [p, 1.0])
    return sys


def _point(sys, w: float, h: float = 1e-5) -> tuple[complex, complex]:
    return complex(sys(1j * w)), (complex(sys(1j * (w + h))) - complex(sys(1j * (w - h)))) / (2 * h)


@pytest.mark.parametrize(
    "poles,delay,omega,period",
    [([0.05, 0.01], 0.01, 5.0, None), ([0.05, 0.01], 0.01, 13.0, 0.002), ([0.3, 0.05], 0.02, 80.0, None),
     ([0.3, 0.05], 0.02, 55.0, 0.002), ([0.3, 0.05], 0.02, 130.0, 0.008), ([0.3, 0.05], 0.02, 2.0, None)],
)
def test_direction_leads_to_a_design_on_the_true_plant(poles, delay, omega, period):
    """Following omega_direction in 10 % steps on the true plant (exact P, dP/dω from
    python-control at each new ω̄) reaches a design."""
    sys = _plant(delay, poles)
    P, dP = _point(sys, omega)
    with pytest.raises(KCDesignError) as info:
        kc_design(P, dP, omega, period=period)
    direction = info.value.omega_direction
    assert direction in (-1, 1)
    w = omega
    for _ in range(25):
        w *= 1.1 if direction > 0 else 1 / 1.1
        if period is not None and w * period >= math.pi:
            break
        try:
            kc_design(*_point(sys, w), w, period=period)
            return
        except KCDesignError:
            continue
    pytest.fail(f"moving ω̄ {'up' if direction > 0 else 'down'} from {omega} never gave a design")


def test_no_lag_says_higher_and_infeasible():
    with pytest.raises(KCDesignError, match="higher test frequency") as info:
        kc_design(1.0 + 0j, 0j, 22.0)
    assert info.value.kind == "infeasible" and info.value.omega_direction == 1


def test_a_degenerate_tangency_is_rejected_not_returned():
    """An exact tangency whose PID is a differentiator with a vestigial P (ω̄·Td ≈ 322)."""
    P, dP, w = -0.0069313047290407576 + 0.010156784989437955j, 0.0023761249344398066 - 0.0008572358251240648j, 52.76446582918182
    truth = bf.scan(P, dP, w)
    assert len(truth) == 1
    e = bf.evaluate(P, dP, w, np.array(truth))
    assert w * e["td"][0] > 100  # independently: the tangency's Td is absurd at this ω̄
    with pytest.raises(KCDesignError, match="pure differentiator") as info:
        kc_design(P, dP, w)
    assert info.value.kind == "degenerate" and info.value.roots_deg == pytest.approx(truth, abs=0.02)
    # the old solver returned a non-tangent fallback here (mismatch −0.4°) and exited 0
    assert any("no exact tangency" in n for n in old.kc_design(P, dP, w).notes)


def test_degenerate_rule():
    assert degenerate_reason(9.45, 0.84, 0.21, 22.0) is None  # the paper's design
    assert "pure integrator" in degenerate_reason(1e-4, 1e-5, 2.5e-6, 22.0)  # ω̄·Ti = 2.2e-4
    assert "pure differentiator" in degenerate_reason(0.01, 40.0, 10.0, 22.0)  # ω̄·Td = 220
    assert "no integral action" in degenerate_reason(1.0, 1e4, 0.0, 22.0)
    assert "not a positive PID" in degenerate_reason(-1.0, 1.0, 0.1, 22.0)


def test_the_old_pure_integrator_fallback_is_now_an_error():
    """At ∠P ≈ −44° no tangency exists and the old solver returned a near-pure
    integrator (Kp = 6e-5, ω̄·Ti = 9e-6, 18° off tangency) as a design; now it is refused."""
    P, dP, w = 0.14368316884431118 - 0.13832560690541018j, 0.0017908864739527317 + 0.0012398278266919395j, 37.001506484864024
    o = old.kc_design(P, dP, w)
    assert o.kp < 1e-4 and w * o.ti < 1e-4 and any("no exact tangency" in n for n in o.notes)
    assert bf.scan(P, dP, w) == []
    with pytest.raises(KCDesignError) as info:
        kc_design(P, dP, w)
    assert info.value.kind == "no_tangency" and info.value.omega_direction in (-1, 1)
    assert ("higher" if info.value.omega_direction > 0 else "lower") + " test frequency" in str(info.value)


def test_design_uncertainty_counts_points_without_tangency():
    """Near the edge of feasibility some perturbed points have no tangency: they count as
    infeasible, the others give the spread (the count checked one design at a time)."""
    sys = _plant(0.01, [0.05, 0.01])
    w = 15.4
    P, dP = _point(sys, w)
    base = kc_design(P, dP, w)
    assert base.kp > 0
    se_P, se_dP = 0.02 * abs(P), 0.2 * abs(dP)
    mc = design_uncertainty(P, dP, w, se_P, se_dP, samples=40, seed=1)
    rng = np.random.default_rng(1)
    z = (rng.standard_normal((40, 2)) + 1j * rng.standard_normal((40, 2))) / math.sqrt(2)
    failed = 0
    for zp, zd in z:
        try:
            kc_design(P + se_P * zp, dP + se_dP * zd, w)
        except DesignError:
            failed += 1
    assert 0 < failed < 40
    assert mc["infeasible_fraction"] == pytest.approx(failed / 40)
    assert mc["kp_rel_std"] is not None


def test_discrete_design_is_vectorised(monkeypatch):
    """No scalar sweep: the whole discrete design makes a few dozen array calls to
    pid_response, not the old tens of thousands."""
    import urtune.method.kc as kc

    calls = []
    real = kc.pid_response

    def counting(*a, **k):
        calls.append(np.size(a[3]) if len(a) > 3 else 1)
        return real(*a, **k)

    monkeypatch.setattr(kc, "pid_response", counting)
    sys = _plant(0.01, [0.05, 0.01])
    d = kc.kc_design(*_point(sys, 22.0), 22.0, period=0.002)
    assert d.kp > 0 and len(calls) < 100


def test_impossible_margins_are_refused():
    for gm, pm in ((2.0, 60.0), (1.2, 60.0), (1.5, 80.0)):
        assert math.cos(math.radians(pm)) <= 1 / gm + 1e-12
        with pytest.raises(KCDesignError, match="cos"):
            forbidden_circle(gm, pm)
        with pytest.raises(DesignError):
            kc_design(PAPER_P, PAPER_DP, PAPER_W, gm=gm, pm_deg=pm)
