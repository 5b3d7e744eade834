"""The setpoint weights (b, c) are chosen by a stated rule, never by the last bit of the
arithmetic: weights the limits make equivalent tie, and a tie goes to the smallest c, then
the largest b (issue: a fresh install printed c = 0.5 where another printed c = 0)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from urtune.messages import DriverInfo
from urtune.calibration import TIE
from urtune.method.predict import _pick, choose_weights
from urtune.method.survey import FrequencyPicture
from urtune.spec import load_spec


def _row(iae: float, overshoot: float) -> dict[str, float]:
    return {"iae": iae, "overshoot_pct": overshoot}


GRID = [(0.85, 0.0), (0.85, 0.5), (0.9, 0.0)]
DEFAULT = _row(0.1, 12.0)


@pytest.mark.parametrize("sign", [-1, 1])
def test_a_last_bit_difference_is_a_tie_that_goes_to_c_zero(sign: int) -> None:
    iae = 0.0818
    rows = [_row(iae, 10.8), _row(iae * (1 + sign * 4e-16), 10.8), _row(0.095, 10.0)]
    k, _ = _pick(rows, DEFAULT, GRID)
    assert GRID[k] == (0.85, 0.0)


def test_a_real_difference_still_decides() -> None:
    rows = [_row(0.0818, 10.8), _row(0.0818 * (1 - 100 * TIE), 10.8), _row(0.095, 10.0)]
    k, _ = _pick(rows, DEFAULT, GRID)
    assert GRID[k] == (0.85, 0.5)


def test_a_row_on_the_overshoot_limit_is_in_whatever_its_last_bit() -> None:
    own = 12.0
    limit = own - 1.5
    rows = [_row(0.0818, math.nextafter(limit, math.inf)), _row(0.0819, limit), _row(0.09, 5.0)]
    k, _ = _pick(rows, _row(0.1, own), GRID)
    assert GRID[k] == (0.85, 0.0)


@pytest.fixture(scope="module")
def default_tune(sim_default_tune) -> dict:
    """The default sim tune (the session's shared one), as `tune --json` writes it."""
    return sim_default_tune.model_dump(mode="json")


def test_the_default_tune_weights_do_not_move_with_the_last_bits(default_tune: dict) -> None:
    """On the default sim tune the velocity clamp cuts off c's kick: every c gives the same
    steps to the last bits. Perturbing the picture by 1e-13 (what another BLAS or scipy build
    does) must not move the choice, and the tie goes to c = 0."""
    d = default_tune
    s, p = d["survey"]["picture"], d["pid"]
    spec = load_spec(d["spec"])
    lim = spec.effective_limits(DriverInfo.from_json(json.dumps(d["driver"]).encode()))
    args = (p["kp"], p["ti"], p["td"], p["period"], p["n_filter"], spec.step_duration, spec.step,
            lim["velocity"], lim["acceleration"])
    P = np.array(s["P_re"]) + 1j * np.array(s["P_im"])
    rng = np.random.default_rng(0)
    chosen = set()
    for _ in range(6):
        wiggle = 1 + 1e-13 * rng.standard_normal(P.size)
        pic = FrequencyPicture(np.array(s["omega"]), P * wiggle, np.array(s["se_P"]), s["dc_gain"])
        w = choose_weights(pic, *args)
        chosen.add((w["b"], w["c"]))
    assert chosen == {(p["b"], 0.0)}
    assert p["c"] == 0.0
