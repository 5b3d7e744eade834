"""A summary a non-specialist can read — the verdict first, the PID with
units, form, Ts, N and setpoint weights, where and how it runs, then the technical details
each with its meaning; numbers rounded to what is significant (no float noise)."""

from __future__ import annotations

import json
import re
import pytest

from urtune.app.cli import main
from urtune.app.summary import complex_text, format_kc, sig


@pytest.fixture(scope="module")
def lti_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, dict]:
    """A noise-free lti tune: its printed summary and its result JSON."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("s") / "r.json"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
        assert main(["--driver", "lti", "tune", "--json", str(out), "--records", "none"]) == 0
    return buf.getvalue(), json.loads(out.read_text())


def test_the_verdict_comes_first_in_one_line(lti_run):
    text, r = lti_run
    first = text.splitlines()[0]
    assert first.startswith("joint 2 (shoulder) on lti: ACCEPTED") and r["verdict"]["accepted"]


def test_the_sections_come_in_order(lti_run):
    text, _ = lti_run
    marks = ["ACCEPTED", "the tuned PID", "where it runs", "validation:", "details"]
    where = [text.index(m) for m in marks]
    assert where == sorted(where)


def test_the_gains_have_units_and_three_significant_digits(lti_run):
    text, r = lti_run
    pid = r["pid"]
    shapes = {"kp": r"Kp = (\S+) +proportional gain, \(rad/s\) of command per \(rad/s\) of velocity error",
              "ti": r"Ti = (\S+) s +integral time", "td": r"Td = (\S+) s +derivative time",
              "ki": r"Ki = Kp/Ti = (\S+) 1/s: \(rad/s\) per rad of integrated error",
              "kd": r"Kd = Kp·Td = (\S+) s: \(rad/s\) per \(rad/s²\)"}
    for key, shape in shapes.items():
        m = re.search(shape, text)
        assert m, (key, shape)
        shown = m.group(1)
        assert len(shown.lstrip("-0.").replace(".", "")) == 3, (key, shown)
        assert float(shown) == pytest.approx(pid[key], rel=5e-3), key  # 3 digits: within half a unit of the last


def test_form_period_filter_and_setpoint_weights_are_stated(lti_run):
    text, r = lti_run
    pid = r["pid"]
    assert "ISA" in text and "d(c·r − y)/dt" in text and "derivative acts on the measurement" in text
    assert "Ts = 2 ms" in text and "500 Hz" in text and f"N = {pid['n_filter']:g}" in text
    assert f"b = {pid['b']:g}, c = {pid['c']:g}" in text and "setpoint weights" in text
    assert f"third condition {pid['rule']}" in text


def test_where_and_how_the_pid_runs(lti_run):
    text, _ = lti_run
    block = text[text.index("where it runs"):text.index("validation:")]
    assert "outer velocity loop" in block and "on the PC" in block
    assert "velocity reference r and the measured velocity y" in block and "rad/s" in block
    assert "speedj over RTDE" in block and "every Ts (2 ms)" in block
    assert "UR's own servo gains cannot be changed" in block
    assert "limited to ±0.5 rad/s" in block  # the default --max-velocity


def test_details_say_what_each_quantity_means(lti_run):
    text, _ = lti_run
    details = text[text.index("details"):]
    meaning = {"S(jω̄)": "sensitivity", "dS/dω": "slope", "P(jω̄)": "frequency response", "dP/dω": "changes with frequency",
               "K = ": "transient", "; bias ": "constant part", "centre −1.81, radius 1.31": "gain margin 2 and phase margin 45°",
               "α = ": "along it"}
    for what, words in meaning.items():
        line = next(ln for ln in details.splitlines() if what in ln)
        assert words in line, (what, line)
    assert "slope mismatch < 0.01°" in details  # an exact tangency, not "+2.54e-14°"


def test_no_float_noise_is_printed(lti_run):
    """The lti plant is noise-free: its noise, bias, slope mismatch and final error are
    rounding noise (1e-12 .. 1e-14) in the JSON, and must not be printed as numbers."""
    text, r = lti_run
    assert r["identification"]["diagnostics"]["noise_std"] < 1e-9 and abs(r["pid"]["slope_mismatch_deg"]) < 1e-9
    assert not re.search(r"\de-(0[5-9]|1\d)", text), re.findall(r"\S*\de-(?:0[5-9]|1\d)\S*", text)
    assert "noise: none measurable" in text
    for token in re.findall(r"[-+]?\d+\.\d+", text):
        assert len(token.lstrip("+-").replace(".", "").lstrip("0")) <= 5, token  # never 17 digits


def test_measured_numbers_follow_their_error_bounds():
    # 5 % → 3 significant digits, 20 % → 2; the modulus sets the common resolution of both parts
    assert complex_text({"re": -0.3224216, "im": -0.2948438}, 3) == "-0.322-0.295j"
    assert complex_text({"re": 0.003116, "im": 0.034253}, 2) == "+0.003+0.034j"
    assert [sig(x) for x in (0.09630491, 18.336598, 1.7659045, 0.0120381, 0.09999)] == ["0.0963", "18.3", "1.77", "0.0120", "0.100"]


def test_a_rejected_design_says_why_first(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[driver.lti]\nnum = [1.0]\nden = [0.02, 1.0]\ndelay = 0.03\n[tune]\nomega = 18.0\nperiods = 12\n')
    assert main(["--driver", "lti", "--config", str(cfg), "tune"]) == 3
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "joint 2 (shoulder) on lti: REJECTED — do not use this PID as it is:"
    assert lines[1].startswith("  - no design: ") and "try a higher test frequency" in lines[1]


def test_kc_summary_echoes_the_point_and_gives_four_digits():
    text = format_kc({"omega": 22.0, "P": {"re": -0.024, "im": 0.0145}, "dP": {"re": -3.86e-4, "im": 5.4e-4},
                      "pid": {"kp": 9.5641, "ti": 0.83081, "td": 0.207703, "ki": 11.512, "kd": 1.98648, "rule": "Ti = 4·Td",
                              "gm": 2.0, "pm_deg": 45.0, "Cc": 1.81066, "R": 1.31066, "alpha_deg": 43.22,
                              "L": {"re": -0.8556, "im": -0.8976}, "slope_mismatch_deg": 5.9e-15, "period": None}})
    assert "P(jω̄) = -0.024+0.0145j, dP/dω = -0.000386+0.00054j s" in text
    assert "Kp = 9.564 " in text and "Ti = 0.8308 s" in text and "Td = 0.2077 s" in text
    assert "centre −1.8107, radius 1.3107" in text and "slope mismatch < 0.01°" in text and "e-15" not in text


def _lti_tune(spec):
    import anyio
    import urtune
    from urtune_lti import LtiDriver

    async def go():
        async with LtiDriver() as d:
            return await urtune.tune(d, spec)

    return anyio.run(go)


@pytest.fixture(scope="module")
def lti_rejected():
    """A real lti tune whose verdict rejects it (no design: Td fixed far too long)."""
    import urtune

    return _lti_tune(urtune.TuneSpec(third_condition="fixed_td", td=5.0))


def test_fleet_summaries_label_every_line(lti_rejected):
    from urtune.app.summary import format_tune

    res = lti_rejected.model_copy(update={"robot": "c/r1"})
    lines = [ln for ln in format_tune(res, "[c/r1] ").splitlines() if ln]
    assert len(lines) > 5 and all(ln.startswith("[c/r1] ") for ln in lines)
    assert lines[0] == "[c/r1] joint 2 (shoulder) on lti: REJECTED — do not use this PID as it is:"
    assert lines[1].startswith("[c/r1]   - no design: ") and "[c/r1]   no PID was designed (see the reasons above)" in lines


def test_validate_runs_a_saved_pid_with_its_setpoint_weights(tmp_path, capsys):
    saved = tmp_path / "pid.json"
    saved.write_text(json.dumps({"joint": 2, "pid": {"kp": 0.9954, "ti": 0.02233, "td": 0.002792, "b": 0.75, "c": 0.0}}))
    assert main(["--driver", "lti", "validate", "--pid", str(saved), "--json", str(tmp_path / "v.json")]) == 0
    text = capsys.readouterr().out
    v = json.loads((tmp_path / "v.json").read_text())
    assert v["pid"]["b"] == 0.75 and v["pid"]["c"] == 0.0  # what ran is what was saved
    assert text.startswith("joint 2: PID Kp = 0.995 (rad/s)/(rad/s), Ti = 0.0223 s, Td = 0.00279 s, b = 0.75, c = 0")
    assert "robot's own" in text and "overshoot" in text
