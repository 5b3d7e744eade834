"""The paper's worked example (§3.5, eq. 50–59), from its measured quantities to its PID."""

import cmath
import math

import pytest

from urtune import kc_design, process_from_sensitivity

A_W, A_E, PHI_E = 5.0, 7.4, -0.33
A_EBAR = -0.109 + 0.0042j
OMEGA, C = 22.0, 15.0


def paper_point():
    S = A_E / A_W * cmath.exp(1j * PHI_E)  # eq. 56
    dS = 1j * A_EBAR / A_W  # eq. 55
    return S, dS


def test_sensitivity_and_process_to_printed_digits():
    S, dS = paper_point()
    assert round(S.real, 1) == 1.4 and round(S.imag, 2) == -0.48
    assert round(dS.real, 5) == -0.00084 and round(dS.imag, 4) == -0.0218
    P, dP = process_from_sensitivity(S, dS, C)  # corrected eq. 36 and 39
    # the paper truncates: P = −0.024 + 0.0145j, dP/dω = −3.86e-4 + 5.4e-4j
    assert math.trunc(P.real * 1e3) == -24 and math.trunc(P.imag * 1e4) == 145
    assert math.trunc(dP.real * 1e6) == -386 and math.trunc(dP.imag * 1e5) == 53  # 5.398e-4 → printed 5.4e-4
    assert abs(dP.imag - 5.4e-4) < 5e-7


def test_pid_matches_eq59():
    S, dS = paper_point()
    P, dP = process_from_sensitivity(S, dS, C)
    d = kc_design(P, dP, OMEGA, gm=2.0, pm_deg=45.0)
    assert d.kp == pytest.approx(9.42, rel=0.03)
    assert d.td == pytest.approx(0.21, rel=0.05)
    assert d.rule == "Ti = 4·Td" and d.ti == pytest.approx(4 * d.td)
    assert 40 < d.alpha_deg < 46
    assert abs(d.slope_mismatch_deg) < 1e-6


def test_printed_eq36_is_a_typo():
    """(1 − S)/(1 − C·S) does not give the paper's own eq. 57; (1 − S)/(C·S) does."""
    S, _ = paper_point()
    printed = (1 - S) / (1 - C * S)
    assert abs(printed - (-0.024 + 0.0145j)) > 0.01
