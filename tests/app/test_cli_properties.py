"""Property: any out-of-range or malformed option value exits 2 with one line naming the
option, and nothing connects (a real robot's driver, pointed at a TCP probe, never opens a
connection) — so nothing can move.

The allowed ranges below are written from docs/cli.md, independently of the models that
enforce them; a value just outside a documented bound must be refused.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hardening_support import Probe, run_main

#: option → (kind, low, high, low_open, high_open), from docs/cli.md
TUNE_OPTIONS: dict[str, tuple[str, float, float, bool, bool]] = {
    "--omega": ("float", 0.0, 200.0, True, False),
    "--amplitude": ("float", 1e-3, 1.0, False, False),
    "--periods": ("int", 4, 500, False, False),
    "--test-gain": ("float", 1e-3, 50.0, False, False),
    "--gm": ("float", 1.0, 10.0, True, False),
    "--pm": ("float", 0.0, 90.0, True, True),
    "--ti-ratio": ("float", 0.1, 100.0, False, False),
    "--ti": ("float", 1e-3, 100.0, False, False),
    "--td": ("float", 1e-4, 10.0, False, False),
    "--step": ("float", 0.0, 1.0, False, False),
    "--step-duration": ("float", 0.05, 10.0, True, False),
    "--max-velocity": ("float", 0.0, 3.2, True, False),
    "--max-excursion": ("float", 0.0, 1.0, True, False),
}
KC_OPTIONS = {
    "--omega": ("float", 0.0, 1e4, True, False),
    "--period": ("float", 1e-5, 1.0, False, False),
    "--n-filter": ("float", 2.0, 100.0, False, False),
    "--gm": ("float", 1.0, 10.0, True, False),
    "--pm": ("float", 0.0, 90.0, True, True),
    "--ti-ratio": ("float", 0.1, 100.0, False, False),
}
KC_POINT = ["--P=-0.024+0.0145j", "--dP=-3.86e-4+5.4e-4j"]

MALFORMED = st.one_of(
    st.sampled_from(["", " ", "abc", "1,2", "nan", "NaN", "-nan", "inf", "-inf", "Infinity", "1e400", "-1e400",
                     "٣", "²", "1..2", "0x10", "true", "false", "None", "1 2", "--", "1e", "½"]),
    st.text(min_size=1, max_size=40).filter(lambda s: not _parses(s) and s.strip().lower() != "auto"),
)  # ('auto' is a valid --omega)


def _parses(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def _outside(kind: str, lo: float, hi: float, lo_open: bool, hi_open: bool) -> st.SearchStrategy[str]:
    """Numbers just or far outside [lo, hi] (an open bound's value itself is outside)."""
    if kind == "int":
        return st.one_of(st.integers(max_value=int(lo) - 1), st.integers(min_value=int(hi) + 1)).map(str) | \
            st.sampled_from([f"{lo + 0.5}", "4.0e0", "1e2"])
    below = st.floats(max_value=lo, exclude_max=not lo_open, allow_nan=False, allow_infinity=False)
    above = st.floats(min_value=hi, exclude_min=not hi_open, allow_nan=False, allow_infinity=False)
    edges = [math.nextafter(lo, -math.inf) if not lo_open else lo, math.nextafter(hi, math.inf) if not hi_open else hi,
             -1e308, 1e308, -lo - 1.0]
    return st.one_of(below, above, st.sampled_from(edges)).map(repr)


def _bad_values(spec: tuple[str, float, float, bool, bool]) -> st.SearchStrategy[str]:
    return st.one_of(MALFORMED, _outside(*spec))


@pytest.fixture(scope="module")
def probe():
    p = Probe()
    yield p
    p.close()


def _check(r, probe, option: str) -> None:
    assert r.code == 2, (r.code, r.err)
    assert len(r.err_lines) == 1, r.err
    assert len(r.err) < 600, r.err
    name = option.lstrip("-")
    assert option in r.err or name in r.err or name.replace("-", "_") in r.err, r.err
    assert probe.drain() == 0, "something connected"


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_bad_tune_option_exits_2_in_one_line_and_connects_nothing(probe, data):
    option = data.draw(st.sampled_from(sorted(TUNE_OPTIONS)))
    value = data.draw(_bad_values(TUNE_OPTIONS[option]))
    r = run_main([*probe.argv(), "tune", f"{option}={value}"])
    _check(r, probe, option)


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_bad_kc_option_exits_2_in_one_line(probe, data):
    option = data.draw(st.sampled_from(sorted(KC_OPTIONS)))
    value = data.draw(_bad_values(KC_OPTIONS[option]))
    argv = ["kc", *KC_POINT, f"{option}={value}"]
    if option != "--omega":
        argv.append("--omega=22")
    r = run_main(argv)
    _check(r, probe, option)


NAMES = ("base", "shoulder", "elbow", "wrist1", "wrist2", "wrist3")
GOOD_JOINT = st.sampled_from([*NAMES, "1", "2", "3", "4", "5", "6"])
BAD_JOINT = st.one_of(
    st.sampled_from(["0", "7", "-1", "2.0", "٣", "²", "true", "shoulders", "joint2", "1e0", "+2"]),
    st.text(min_size=1, max_size=12).filter(lambda s: s.strip().lower() not in NAMES and "," not in s
                                            and not (s.strip().isascii() and s.strip().isdigit())),
)


@st.composite
def bad_joint_lists(draw):
    kind = draw(st.sampled_from(["bad item", "empty item", "twice"]))
    items = draw(st.lists(GOOD_JOINT, min_size=1, max_size=3, unique_by=lambda j: (NAMES.index(j) + 1) if j in NAMES else int(j)))
    if kind == "bad item":
        items.insert(draw(st.integers(0, len(items))), draw(BAD_JOINT))
    elif kind == "empty item":
        items.insert(draw(st.integers(0, len(items))), draw(st.sampled_from(["", " "])))
    else:
        items.append(items[0])
    return ",".join(items)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(joint=bad_joint_lists())
def test_a_bad_joint_list_exits_2_and_connects_nothing(probe, joint):
    r = run_main([*probe.argv(), "tune", f"--joint={joint}"])
    _check(r, probe, "--joint")


SIM_OPTIONS = {  # -o KEY=VALUE of the sim driver: (low, high) per value, from docs/simulator.md
    "rate": ("float", 50.0, 2000.0, False, False),
    "noise_std": ("float", 0.0, 1.0, False, False),
    "payload": ("float", 0.0, 20.0, False, False),
    "servo_bandwidth": ("float", 0.0, 200.0, True, False),
}
SIM_LISTS = {"gear_ratio": (1.0, 1000.0), "motor_inertia": (1e-6, 1e-2), "viscous": (0.0, 200.0),
             "coulomb_torque": (0.0, 200.0), "torque_limit": (1.0, 5000.0)}


@st.composite
def bad_sim_option(draw):
    if draw(st.booleans()):
        key = draw(st.sampled_from(sorted(SIM_OPTIONS)))
        return key, draw(_bad_values(SIM_OPTIONS[key]))
    key = draw(st.sampled_from(sorted(SIM_LISTS)))
    lo, hi = SIM_LISTS[key]
    good = [repr(draw(st.floats(lo, hi))) for _ in range(6)]
    bad = draw(st.one_of(MALFORMED.filter(lambda s: s.strip() and "," not in s),
                         _outside("float", lo, hi, False, False)))
    good[draw(st.integers(0, 5))] = bad
    n = draw(st.sampled_from([6, 6, 6, 5, 7]))
    return key, ",".join((good + good)[:n])


@settings(max_examples=40, deadline=None)
@given(opt=bad_sim_option())
def test_a_bad_sim_option_exits_2_before_the_model_is_built(opt):
    key, value = opt
    r = run_main(["--driver", "sim", "-o", f"{key}={value}", "status"])
    assert r.code == 2, (r.code, r.err)
    assert len(r.err_lines) == 1 and key in r.err, r.err
    assert "robot mode" not in r.out  # status printed nothing: the driver never connected
