"""The typed TuneResult: lossless, the JSON shape of before kept, every key documented; the
slim levels; and a clean core (no import cycles, light schema modules, py.typed)."""

from __future__ import annotations

import copy
import inspect
import json
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import anyio
import pytest
from pydantic import BaseModel

import urtune
from urtune.results import SUMMARY_POINTS, Records, TuneResult, Validation, Verdict, slim_result

from result_shape import shape

ROOT = Path(__file__).resolve().parents[2]
MAIN_SHAPE = json.loads((ROOT / "tests" / "data" / "result_shape_main.json").read_text(encoding="utf-8"))


def _tune(driver_cls: Any, spec: urtune.TuneSpec) -> TuneResult:
    async def go() -> TuneResult:
        async with driver_cls() as d:
            return await urtune.tune(d, spec)

    return anyio.run(go)


@pytest.fixture(scope="module")
def runs(sim_default_tune: TuneResult) -> dict[str, TuneResult]:
    """The two runs the shape fixture was written from (on main, by the CLI): the sim's
    default tune, and an lti tune that finds no design (Td fixed far too long)."""
    from urtune_lti import LtiDriver

    return {"sim_default": sim_default_tune,
            "lti_no_design": _tune(LtiDriver, urtune.TuneSpec(third_condition="fixed_td", td=5.0))}


def test_the_runs_are_what_the_fixture_says(runs):
    assert runs["sim_default"].pid is not None and runs["sim_default"].validation is not None
    assert runs["lti_no_design"].pid is None and runs["lti_no_design"].verdict.reasons[0].startswith("no design")


@pytest.mark.parametrize("name", ["sim_default", "lti_no_design"])
def test_the_json_round_trips_through_the_model_unchanged(runs, name):
    out = runs[name].model_dump(mode="json")
    back = TuneResult.model_validate(out).model_dump(mode="json")
    assert back == out
    assert json.dumps(back) == json.dumps(out)  # 1 and 1.0 differ here: the value types survive too
    assert TuneResult.model_validate_json(runs[name].to_json()).model_dump(mode="json") == out


@pytest.mark.parametrize("name", ["sim_default", "lti_no_design"])
def test_the_json_has_the_key_paths_and_types_main_wrote(runs, name):
    """Same keys, same nesting, same JSON types as the result main's code wrote for the same
    run (tests/data/result_shape_main.json): the report, export and summary read it as before."""
    got = {k: "|".join(sorted(v)) for k, v in shape(runs[name].model_dump(mode="json")).items()}
    want = MAIN_SHAPE[name]
    assert sorted(set(want) - set(got)) == [], "keys lost"
    assert sorted(set(got) - set(want)) == [], "keys added (a deliberate new key belongs in the fixture)"
    assert {k: got[k] for k in want if got[k] != want[k]} == {}


def _undeclared(value: Any, path: str = "") -> list[str]:
    """Paths of keys a section holds without declaring them (its extras)."""
    found: list[str] = []
    if isinstance(value, BaseModel):
        extra = value.__pydantic_extra__ or {}
        found += [f"{path}.{k}" for k in extra]
        for name in type(value).model_fields:
            found += _undeclared(getattr(value, name), f"{path}.{name}")
        for k, v in extra.items():
            found += _undeclared(v, f"{path}.{k}")
    elif isinstance(value, dict):
        for k, v in value.items():
            found += _undeclared(v, f"{path}[{k!r}]")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            found += _undeclared(v, f"{path}[{i}]")
    return found


@pytest.mark.parametrize("name", ["sim_default", "lti_no_design"])
def test_every_key_a_tune_writes_is_a_declared_field(runs, name):
    assert _undeclared(runs[name]) == []


def test_sections_are_typed_models_with_attribute_access(runs):
    r = runs["sim_default"]
    d = r.model_dump(mode="json")
    assert r.identification.P.re == d["identification"]["P"]["re"]
    assert r.identification.error_bound.P_rel == d["identification"]["error_bound"]["P_rel"]
    assert r.pid.kp == d["pid"]["kp"] and r.pid.setpoint_weight.b == d["pid"]["setpoint_weight"]["b"]
    assert r.verdict.checks["predicted_gm"].passed is d["verdict"]["checks"]["predicted_gm"]["passed"]
    assert r.validation.pid.iae == d["validation"]["pid"]["iae"]
    assert r.truth.L_re == d["truth"]["L_re"] and r.omega_choice.candidates[0].omega == d["omega_choice"]["candidates"][0]["omega"]
    assert r.records.sine.e == d["records"]["sine"]["e"] and r.records.return_.t == d["records"]["return"]["t"]
    assert r.records.steps["pid"].y == d["records"]["steps"]["pid"]["y"]
    assert r.events[0].kind == d["events"][0]["kind"] == "info" and r.events[1].kind == "phase"  # the spec, then phases


def test_an_unset_optional_key_stays_absent_and_a_null_stays_null():
    m = {"overshoot_pct": 1.0, "rise_time": None, "settling_time": None, "iae": 0.5, "final_error": 0.0}
    v = Validation.model_validate({"step": 0.05, "default": m, "pid": None})
    assert v.model_dump() == {"step": 0.05, "default": m, "pid": None}  # no travelling, skipped, band_pct
    v = Validation.model_validate({"step": 0.05, "default": m, "pid": None, "skipped": None})
    assert v.model_dump()["skipped"] is None
    assert "beats_default" not in Verdict.model_validate({"accepted": False, "reasons": ["x"], "checks": {}}).model_dump()
    trace = {"t": [0.0], "w": [0.0], "y": [0.0], "u": [0.0]}
    rec = Records.model_validate({"return": trace, "validate_pid": trace})  # a partial record's phase names too
    assert rec.return_ is not None and rec.model_dump() == {"return": trace, "validate_pid": trace}


def test_a_newer_results_unknown_keys_are_kept():
    v = {"step": 0.05, "default": {"overshoot_pct": 1.0, "rise_time": None, "settling_time": None, "iae": 0.5,
                                   "final_error": 0.0, "later": [1, 2]}, "pid": None, "new": {"a": 1}}
    assert Validation.model_validate(v).model_dump() == v


def _properties(schema: dict[str, Any]) -> list[tuple[str, str, dict[str, Any]]]:
    out = [("TuneResult", k, p) for k, p in schema["properties"].items()]
    for name, d in schema["$defs"].items():
        out += [(name, k, p) for k, p in d.get("properties", {}).items()]
    return out


def test_the_result_schema_describes_every_field():
    schema = urtune.messages.result_json_schema()
    assert schema["title"] == "urtune.TuneResult"
    props = _properties(schema)
    assert len(props) > 150
    assert [(m, k) for m, k, p in props if not p.get("description")] == []
    assert set(schema["properties"]) >= {"spec", "driver", "baseline", "identification", "pid", "verdict", "survey",
                                         "omega_choice", "validation", "truth", "records", "events", "notes", "timing"}
    defs = schema["$defs"]
    assert set(defs["Complex"]["properties"]) == {"re", "im"}
    assert defs["Verdict"]["properties"]["checks"]["additionalProperties"] == {"$ref": "#/$defs/Check"}
    assert set(defs["Check"]["required"]) == {"value", "limit", "passed", "what"}
    assert "rad/s" in defs["Identification"]["properties"]["omega"]["description"]


def test_the_spec_record_mirrors_tunespec():
    """The result's spec section declares exactly TuneSpec's fields, described alike."""
    from urtune.results import LimitsRecord, SpecRecord
    from urtune.spec import Limits, TuneSpec

    for record, model in ((SpecRecord, TuneSpec), (LimitsRecord, Limits)):
        assert list(record.model_fields) == list(model.model_fields)
        differ = {k: (f.description, record.model_fields[k].description) for k, f in model.model_fields.items()
                  if k != "limits" and f.description != record.model_fields[k].description}
        assert differ == {}


def test_slim_levels_validate_and_shrink(runs):
    full = runs["sim_default"].model_dump(mode="json")
    before = copy.deepcopy(full)
    levels = {lv: slim_result(full, lv) for lv in ("full", "summary", "none")}
    assert full == before  # the input is left alone
    sizes = {lv: len(json.dumps(d)) for lv, d in levels.items()}
    assert sizes["full"] > sizes["summary"] > sizes["none"]
    assert sizes["none"] < 50_000
    assert levels["full"] == full
    for lv, d in levels.items():
        assert TuneResult.model_validate(d).model_dump(mode="json") == d, lv
    none = levels["none"]
    assert none["records"] == {} and none["events"] == full["events"]
    assert "L_re" not in none["truth"] and none["truth"]["pm_deg"] == full["truth"]["pm_deg"]
    assert {k: v for k, v in none.items() if k not in ("records", "truth")} == \
        {k: v for k, v in full.items() if k not in ("records", "truth")}


def test_summary_traces_are_true_samples_of_the_full_ones(runs):
    full = runs["sim_default"].model_dump(mode="json")
    summary = slim_result(full, "summary")["records"]
    traces = [(k, v) for k, v in full["records"].items() if k != "steps"] + \
        [(f"steps.{k}", v) for k, v in full["records"]["steps"].items()]
    assert any(len(v["t"]) > SUMMARY_POINTS for _, v in traces)  # something to decimate
    for name, tr in traces:
        got = summary[name] if "." not in name else summary["steps"][name.split(".", 1)[1]]
        assert set(got) == set(tr), name
        n = min(len(tr["t"]), SUMMARY_POINTS)
        assert all(len(a) == n for a in got.values()), name
        assert got["t"][0] == tr["t"][0] and got["t"][-1] == tr["t"][-1]
        at = {t: i for i, t in enumerate(tr["t"])}  # each kept sample is the full record's at that time
        for key, arr in got.items():
            assert [tr[key][at[t]] for t in got["t"]] == arr, (name, key)
    t = slim_result(full, "summary")["truth"]
    assert len(t["omega"]) == len(t["L_re"]) == SUMMARY_POINTS and t["omega"][-1] == full["truth"]["omega"][-1]


def test_slim_refuses_an_unknown_level():
    with pytest.raises(ValueError, match="none, summary or full"):
        slim_result({}, "tiny")  # type: ignore[arg-type]


def test_the_public_names_are_one_class():
    from urtune import results
    from urtune.engine import experiment

    assert urtune.TuneResult is experiment.TuneResult is results.TuneResult
    assert urtune.slim_result is results.slim_result


def test_tune_is_a_coroutine_and_says_so():
    assert inspect.iscoroutinefunction(urtune.tune) and inspect.iscoroutinefunction(urtune.validate)
    assert "await urtune.tune(" in urtune.tune.__doc__ and "anyio.run(" in urtune.tune.__doc__
    assert "coroutine" in urtune.__doc__ and "await urtune.tune(" in urtune.__doc__


def _example(doc: str) -> str:
    """The indented code block after 'e.g.' in a docstring."""
    lines = doc.split("e.g.", 1)[1].splitlines()[1:]
    indent = min(len(ln) - len(ln.lstrip()) for ln in lines if ln.strip())
    block = []
    for ln in lines:
        if ln.strip() and len(ln) - len(ln.lstrip()) < indent + 4:
            break
        block.append(ln)
    return textwrap.dedent("\n".join(block))


@pytest.mark.parametrize("where", ["urtune", "urtune.tune"])
def test_the_coroutine_example_runs_as_written(where):
    import urtune_lti

    code = _example(urtune.__doc__ if where == "urtune" else urtune.tune.__doc__)
    assert "await urtune.tune(" in code and "anyio.run(" in code
    ns: dict[str, Any] = {"anyio": anyio, "urtune": urtune, "urtune_lti": urtune_lti}
    exec(compile(code, f"<{where} docstring>", "exec"), ns)
    assert isinstance(ns["result"], TuneResult) and ns["result"].joint_name == "shoulder"


def test_format_validation_error_lives_in_errors_and_keeps_its_old_names():
    from pydantic import BaseModel, Field, ValidationError

    from urtune import errors, inputs
    from urtune.engine import driver

    assert errors.format_validation_error is inputs.format_validation_error is driver.format_validation_error
    assert errors.one_line is inputs.one_line and errors.shorten is inputs.shorten

    class M(BaseModel):
        periods: int = Field(ge=4, le=500)

    with pytest.raises(ValidationError) as exc:
        M(periods=2)
    assert errors.format_validation_error(exc.value, prefix="spec ", model=M) == \
        "spec periods: Input should be greater than or equal to 4 (allowed: 4 ≤ periods ≤ 500); got 2"


def _run(code: str) -> dict[str, Any]:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    return json.loads(out.stdout)


def test_the_schema_modules_load_without_numpy_or_scipy():
    got = _run("import json, sys, urtune.results, urtune.messages, urtune.errors\n"
               "s = urtune.messages.result_json_schema()\n"
               "print(json.dumps({'heavy': sorted(m for m in ('numpy', 'scipy') if m in sys.modules), "
               "'engine': sorted(m for m in sys.modules if m in ('urtune.engine.experiment', 'urtune.method.identify', "
               "'urtune.method.kc')), "
               "'defs': len(s['$defs'])}))")
    assert got["heavy"] == [] and got["engine"] == [] and got["defs"] > 20


def test_the_errors_module_imports_nothing_at_all():
    got = _run("import json, sys, urtune.errors\n"
               "print(json.dumps(sorted(m for m in sys.modules if m.startswith(('pydantic', 'numpy', 'urtune.')))))")
    assert got == ["urtune.errors"]


def test_py_typed_markers_are_shipped():
    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    data = pyproject.split("[tool.setuptools.package-data]")[1].split("\n[")[0]
    assert '"py.typed"' in data
    for pkg in ["urtune", *(f"{d}/{p.name}" for d in ("drivers", "plugins") for p in (ROOT / d).glob("urtune_*"))]:
        assert (ROOT / pkg / "py.typed").is_file(), pkg
