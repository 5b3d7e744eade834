"""File fuzz: a spec, config or pid file of the wrong shape or with a bad value is refused
with exit 2 and one line naming the problem, and nothing connects (a real robot's driver
aimed at a TCP probe never opens a connection).

Each generated file is a valid one with one thing broken (a field's value replaced by a
wrong type or an out-of-range number, an unknown key, the whole document replaced by a
non-object), or random bytes; the broken field is known, so the test asserts it is named.
"""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from hardening_support import Probe, run_main

#: TuneSpec fields → values that are wrong for them (from docs/cli.md: types and ranges)
SPEC_BAD: dict[str, list] = {
    "joint": [True, False, 0, 7, -1, 2.5, "", "shoulders", "٣", [2], {"a": 1}, None],
    "omega": [True, 0, -1, 201, 1e308, "fast", "nan", [22], None, {}],
    "amplitude": [True, 0, 1e-300, 1.5, "x", [], None],
    "periods": [True, 3, 501, 4.5, "many"],
    "test_gain": [True, 0, 1e-300, 51, 1e308, "x", None],
    "gm": [True, 1, 0.5, 11, "x", None],
    "pm": [True, 0, 90, 95, -5, "x", None],
    "ti_ratio": [True, 0, 1e-300, 101, "x", None],
    "ti": [True, 0, 1e-300, 101, "x"],
    "td": [True, -1, 1e-300, 11, "x"],
    "step": [True, -0.1, 1.5, "x", None],
    "limits": [5, "x", [1, 2], True, {"max_velocity": True}, {"max_velocity": 0}, {"bogus": 1},
               {"max_excursion": 2}],
    "third_condition": [True, 5, "fixed", "", None],
    "no_such_field": [1],
}
NON_OBJECTS = [[1, 2, 3], [], 5, "spec", None, True, 1.5]


@pytest.fixture(scope="module")
def probe():
    p = Probe()
    yield p
    p.close()


def _check(r, probe, *names: str) -> None:
    assert r.code == 2, (r.code, r.err)
    assert len(r.err_lines) == 1, r.err
    assert len(r.err) < 700, r.err
    if names:
        assert any(n in r.err for n in names), (names, r.err)
    assert probe.drain() == 0, "something connected"


@st.composite
def broken_spec(draw):
    if draw(st.integers(0, 9)) == 0:
        return None, draw(st.sampled_from(NON_OBJECTS))
    doc = {"joint": 2, "omega": 22.0, "amplitude": 0.1, "periods": 30}
    field = draw(st.sampled_from(sorted(SPEC_BAD)))
    doc[field] = draw(st.sampled_from(SPEC_BAD[field]))
    return field, doc


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=broken_spec(), wrapped=st.booleans())
def test_a_broken_spec_file_is_refused_naming_the_field(probe, tmp_path_factory, case, wrapped):
    field, doc = case
    path = tmp_path_factory.mktemp("spec") / "spec.json"
    path.write_text(json.dumps({"spec": doc} if wrapped else doc))  # a spec, or a saved result holding one
    r = run_main([*probe.argv(), "tune", "--spec", str(path)])
    _check(r, probe, *([field] if field else ["must be an object"]))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


@st.composite
def broken_config(draw):
    """(what must be named, TOML text) for a config with one thing wrong."""
    kind = draw(st.sampled_from(["driver", "tune", "tune field", "driver option", "top", "driver_name"]))
    if kind == "driver":
        v = draw(st.sampled_from([5, "rtde", [1], True, 1.5]))
        return "driver", f"driver = {_toml_value(v)}\n"
    if kind == "tune":
        v = draw(st.sampled_from([5, "x", [1, 2], True]))
        return "tune", f"tune = {_toml_value(v)}\n"
    if kind == "tune field":
        field = draw(st.sampled_from(sorted(k for k in SPEC_BAD if k not in ("joint",))))
        v = draw(st.sampled_from([x for x in SPEC_BAD[field] if x is not None]))
        return field, f"[tune]\n{field} = {_toml_value(v)}\n"
    if kind == "driver option":
        # (not host, ports or connect_timeout: the probe's flags override those)
        key, v = draw(st.sampled_from([("arm_timeout", True), ("arm_timeout", float("nan")),
                                       ("arm_timeout", 0), ("watchdog", float("inf")), ("bogus", 1),
                                       ("max_velocity", [1, 2]), ("register_base", 99), ("model", 5),
                                       ("max_effort", [1, 2, 3, 4, 5, float("nan")])]))
        return key, f"[driver.rtde]\n{key} = {_toml_value(v)}\n"
    if kind == "driver_name":
        return "driver_name", f"driver_name = {_toml_value(draw(st.sampled_from([5, True, [1], ''])))}\n"
    key = draw(st.sampled_from(["drivers", "spec", "Tune", "x"]))
    return key, f"{key} = 1\n"


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=broken_config())
def test_a_broken_config_file_is_refused_naming_the_key(probe, tmp_path_factory, case):
    name, text = case
    path = tmp_path_factory.mktemp("cfg") / "c.toml"
    path.write_text(text)
    r = run_main(["--config", str(path), *probe.argv(), "tune"])
    _check(r, probe, name)


PID_BAD = {
    "kp": [True, 0, -1, 1e300, 1e-300, float("inf"), "x", None, [1]],
    "ti": [True, 0, 1e-300, 1e300, "x", None],
    "td": [True, -1, 1e300, "x", None],
}


@st.composite
def broken_pid(draw):
    if draw(st.integers(0, 6)) == 0:
        return None, draw(st.sampled_from(NON_OBJECTS + [{"pid": 5}, {"pid": [1]}]))
    pid = {"kp": 1.0, "ti": 0.5, "td": 0.1}
    field = draw(st.sampled_from(sorted(PID_BAD)))
    if draw(st.booleans()):
        pid[field] = draw(st.sampled_from(PID_BAD[field]))
    else:
        del pid[field]
    return field, ({"joint": 2, "pid": pid} if draw(st.booleans()) else pid)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=broken_pid())
def test_a_broken_pid_file_is_refused_naming_the_gain(probe, tmp_path_factory, case):
    field, doc = case
    path = tmp_path_factory.mktemp("pid") / "pid.json"
    path.write_text(json.dumps(doc))  # NaN/Infinity written as JSON's extensions, as Python reads them
    r = run_main([*probe.argv(), "validate", "--pid", str(path)])
    _check(r, probe, *([field] if field else ["--pid"]))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(blob=st.binary(max_size=200), which=st.sampled_from(["spec.json", "spec.toml", "config", "pid"]))
def test_random_bytes_as_any_input_file_are_refused(probe, tmp_path_factory, blob, which):
    try:
        parsed = json.loads(blob)
    except (ValueError, UnicodeDecodeError):
        parsed = None
    assume(not isinstance(parsed, (dict, list)))  # an object could be valid: that is not this test
    path = tmp_path_factory.mktemp("blob") / ("x.toml" if which in ("spec.toml", "config") else "x.json")
    path.write_bytes(blob)
    if which in ("spec.toml", "config"):
        import tomllib

        try:
            doc = tomllib.loads(blob.decode())
        except (ValueError, UnicodeDecodeError):
            doc = None
        assume(doc != {})  # an empty TOML file is a valid (empty) config or spec
    if which == "config":
        argv = ["--config", str(path), *probe.argv(), "tune"]
    elif which == "pid":
        argv = [*probe.argv(), "validate", "--pid", str(path)]
    else:
        argv = [*probe.argv(), "tune", "--spec", str(path)]
    r = run_main(argv)
    _check(r, probe)
