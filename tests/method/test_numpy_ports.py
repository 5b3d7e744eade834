"""The method's numpy-only spline, Brent and first-order filter routines give what scipy gives, to the last bit
(scipy is the independent truth here: the tune's path no longer imports it, so the KC
design, the survey picture and every figure built on them must not move)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.interpolate import CubicSpline as ScipySpline
from scipy.optimize import brentq, minimize_scalar
from scipy.signal import lfilter

from urtune.method.brent import brent_minimum, brent_root
from urtune.method.disturbance import ORDER, POLES, laguerre_columns
from urtune.method.spline import CubicSpline

BOUNDARIES = [((1, 0.0), "not-a-knot"), ("not-a-knot", "not-a-knot"), ((1, 0.7), (1, -2.0)), ("not-a-knot", (1, 1.5))]


@pytest.mark.parametrize("seed", range(8))
def test_the_spline_is_scipys_to_the_last_bit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(150):
        n = int(rng.integers(3, 70))
        x = np.concatenate([[0.0], np.cumsum(rng.uniform(0.01, 5.0, n - 1) * 10 ** rng.uniform(-1, 1.5))])
        y = rng.standard_normal(n) * 10 ** rng.uniform(-3, 3)
        at = np.concatenate([x, rng.uniform(0.0, x[-1], 100)])
        for start, end in BOUNDARIES:
            ours, theirs = CubicSpline(x, y, start, end), ScipySpline(x, y, bc_type=(start, end))
            for nu in (0, 1):
                assert np.array_equal(ours(at, nu), theirs(at, nu)), (n, start, end, nu)


def test_the_spline_interpolates_a_cubic_exactly() -> None:
    """Independent of scipy: not-a-knot reproduces any cubic (to rounding), clamped with
    the right end slopes too."""
    x = np.array([0.0, 0.3, 1.1, 1.7, 2.9, 4.0])
    cubic = np.polynomial.Polynomial([0.5, -1.0, 0.25, 0.125])
    at = np.linspace(0.0, 4.0, 41)
    s = CubicSpline(x, cubic(x))
    assert np.allclose(s(at), cubic(at), rtol=0, atol=1e-12)
    assert np.allclose(s(at, 1), cubic.deriv()(at), rtol=0, atol=1e-12)
    d = cubic.deriv()
    c = CubicSpline(x, cubic(x), (1, float(d(0.0))), (1, float(d(4.0))))
    assert np.allclose(c(at), cubic(at), rtol=0, atol=1e-12)


def test_bad_spline_input_says_what() -> None:
    with pytest.raises(ValueError, match="strictly increasing"):
        CubicSpline(np.array([0.0, 1.0, 1.0, 2.0]), np.zeros(4))
    with pytest.raises(ValueError, match="at least 3"):
        CubicSpline(np.array([0.0, 1.0]), np.zeros(2))


def _functions(rng: np.random.Generator):
    for _ in range(300):
        c = rng.standard_normal(5)
        k = rng.uniform(0.5, 8.0)
        yield lambda x, c=c: float(np.polyval(c, x))
        yield lambda x, c=c, k=k: math.sin(k * x + c[0]) + 0.3 * c[1] * x
        yield lambda x, c=c: math.atan(c[0] * (x - c[1])) + 1e-3 * c[2]


def test_the_root_is_brentqs_to_the_last_bit() -> None:
    rng = np.random.default_rng(3)
    compared = 0
    for f in _functions(rng):
        lo, hi = sorted(rng.uniform(-3, 3, 2))
        try:
            theirs = brentq(f, lo, hi, xtol=1e-13, rtol=4 * np.finfo(float).eps)
        except ValueError:  # no sign change
            assert brent_root(f, lo, hi, xtol=1e-13, rtol=4 * np.finfo(float).eps) is None
            continue
        ours = brent_root(f, lo, hi, xtol=1e-13, rtol=4 * np.finfo(float).eps)
        assert ours == theirs
        compared += 1
    assert compared > 100


def test_the_root_of_a_known_function() -> None:
    r = brent_root(lambda x: x * x - 2.0, 0.0, 2.0, xtol=1e-15, rtol=4 * np.finfo(float).eps)
    assert r is not None and abs(r - math.sqrt(2.0)) < 1e-15


def test_the_bounded_minimum_is_scipys_to_the_last_bit() -> None:
    rng = np.random.default_rng(4)
    for f in _functions(rng):
        lo, hi = sorted(rng.uniform(-3, 3, 2))
        m = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-13})
        x, fx = brent_minimum(f, lo, hi, xatol=1e-13)
        assert (x, fx) == (float(m.x), float(m.fun))
    # and where f is infinite in part of the interval (the KC dip's infeasible stretches)
    g = lambda x: math.inf if x < 0.2 else (x - 0.5) ** 2  # noqa: E731
    m = minimize_scalar(g, bounds=(0.0, 1.0), method="bounded", options={"xatol": 1e-13})
    assert brent_minimum(g, 0.0, 1.0, xatol=1e-13) == (float(m.x), float(m.fun))
    assert abs(brent_minimum(g, 0.0, 1.0, xatol=1e-13)[0] - 0.5) < 1e-7


@pytest.mark.parametrize("sparse", [True, False])
def test_the_laguerre_basis_is_lfilters_to_the_last_bit(sparse: bool) -> None:
    rng = np.random.default_rng(5)
    for _ in range(6):
        n = int(rng.integers(50, 6000))
        if sparse:  # a few late commands somewhere in the record, as a real-time run has them
            d = np.zeros(n)
            k = rng.integers(0, n, int(rng.integers(1, 20)))
            d[k] = 0.01 * rng.standard_normal(k.size)
        else:
            d = rng.standard_normal(n)
        for pole in POLES:
            a = math.exp(-pole * 0.002)
            x = lfilter([0.0, math.sqrt(1 - a * a)], [1.0, -a], d)
            ref = [x]
            for _ in range(ORDER - 1):
                x = lfilter([-a, 1.0], [1.0, -a], x)
                ref.append(x)
            assert np.array_equal(laguerre_columns(d, 0.002, pole), np.column_stack(ref))


def test_the_laguerre_basis_is_orthonormal() -> None:
    """Independent of scipy: the impulse responses of the basis are orthonormal (Heuberger)."""
    d = np.zeros(20000)
    d[0] = 1.0
    cols = laguerre_columns(d, 0.002, 8.0)
    assert np.allclose(cols.T @ cols, np.eye(ORDER), atol=1e-9)


@pytest.mark.slow
def test_a_default_tune_imports_no_scipy(tmp_path) -> None:
    """The tune's path is numpy-only on a virtual-time driver (scipy costs ≈0.8 s of CPU to
    import): a whole default sim tune in a fresh process leaves scipy unimported."""
    code = ("import sys, anyio, urtune\n"
            "from urtune_sim import SimDriver\n"
            "async def go():\n"
            "    async with SimDriver() as d:\n"
            "        return await urtune.tune(d, urtune.TuneSpec())\n"
            "r = anyio.run(go)\n"
            "assert r.pid is not None\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
