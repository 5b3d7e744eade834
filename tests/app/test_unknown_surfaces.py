"""Issue 23, finding 6 on every surface: the summary, the report page, the export header and
the JSON say a margin the same way — a GM without a phase crossover in the measured band as
"no phase crossover in the measured band up to X rad/s" (never "inf", "-" or "—"), an unknown
as "unknown (why)" — and the verdict never passes an unknown."""

from __future__ import annotations

import json
import re

import pytest

from urtune.app.cli import main
from urtune.app.summary import format_tune
from urtune.results import TuneResult


@pytest.fixture(scope="module")
def saved(sim_default_tune, tmp_path_factory):
    path = tmp_path_factory.mktemp("unknowns") / "r.json"
    path.write_text(sim_default_tune.to_json())
    return path


def test_the_sim_default_gm_is_the_bound_and_every_surface_says_so(sim_default_tune, saved, tmp_path, capsys):
    """The sim's default tune has no phase crossover in its measured band (its certified GM is
    the survey's bound above it): the statement names the band's top, the picture's last tone."""
    r = sim_default_tune
    top = max(r.survey.picture.omega)
    said = f"no phase crossover in the measured band up to {top:.3g} rad/s"
    assert r.pid.predicted.no_crossing == {"gm": said}
    assert r.verdict.checks["predicted_gm"].no_crossing == said and r.verdict.checks["predicted_gm"].passed
    assert r.pid.predicted.w_gm == r.pid.predicted.w_unmeasured > top  # the GM is read above the band
    text = format_tune(r)
    (line,) = [x for x in text.splitlines() if "predicted with the PID as it runs" in x]
    assert f"gain margin {r.pid.predicted.gm:.2g} ({said}: 1/max|L| the survey cannot exclude above it" in line
    from urtune.app.report import write_report

    page = write_report(r, tmp_path / "rep").read_text()
    assert said in page
    assert main(["export", str(saved), "--format", "ros2"]) == 0
    header = capsys.readouterr().out
    assert said in header and "inf" not in re.sub(r"\binfo\b", "", header)


def _with_unknown_pm(r: TuneResult) -> TuneResult:
    d = json.loads(r.to_json())
    why = "no gain crossover in the measured band: |L| never crosses 1 in 0.3–50.3 rad/s"
    d["pid"]["predicted"].update(pm_deg=None, w_pm=None, unknown={"pm_deg": why})
    d["verdict"]["checks"]["predicted_pm"].update(value=None, passed=False, unknown=why)
    d["verdict"]["accepted"] = False
    d["verdict"]["reasons"] = [f"predicted_pm unknown ({why}; limit 42.8): not certified — …"]
    return TuneResult.model_validate(d)


def test_an_unknown_margin_reads_unknown_with_why_on_the_summary_and_the_report(sim_default_tune, tmp_path):
    r = _with_unknown_pm(sim_default_tune)
    why = r.pid.predicted.unknown["pm_deg"]
    text = format_tune(r)
    assert f"phase margin unknown ({why})" in text and "REJECTED" in text
    assert "phase margin -" not in text
    from urtune.app.report import write_report

    page = write_report(r, tmp_path / "rep").read_text()
    assert f"unknown ({why})" in page
    row = re.search(r"predicted from the measured picture: GM, PM \(deg\), Ms</t[hd]><td>([^<]*)<", page)
    assert row and "—" not in row.group(1)


def test_the_summary_says_what_was_asked_and_what_the_verdict_accepts(sim_default_tune):
    """--pm 45 is designed for with 2 % to spare and accepted down to 95 % of it (42.75°), GM 2
    down to 1.9: the summary says both, and the figures are the verdict's own limits."""
    r = sim_default_tune
    text = format_tune(r)
    assert r.verdict.checks["predicted_pm"].limit == pytest.approx(0.95 * 45.0)
    assert r.verdict.checks["predicted_gm"].limit == pytest.approx(0.95 * 2.0)
    assert ("  margins: designed for GM 2, PM 45° (with 2 % to spare on the measured picture: GM ≥ 2.04, PM ≥ 45.9°,"
            " Ms ≤ 2.10), accepted down to GM 1.9, PM 42.75°, Ms ≤ 2.3") in text
    assert text.splitlines()[1].startswith("  margins: designed for")  # right under the verdict


def test_the_limits_applied_are_the_tighter_ones_and_say_whose(tmp_path, capsys):
    """The lti driver declares 0.3 rad/s, the spec 0.5: the run applies 0.3 (the driver's) —
    the summary says so, and the PID's output limit and the envelope's command cap are it."""
    out = tmp_path / "r.json"
    rc = main(["--driver", "lti", "-o", "max_velocity=0.3", "--no-record", "tune", "--json", str(out)])
    text = capsys.readouterr().out
    r = TuneResult.model_validate_json(out.read_text())
    assert rc == 0 and r.spec.limits.max_velocity == 0.5 and r.driver.limits.velocity[1] == 0.3
    assert ("limits applied to joint 2 (the tighter of the spec's and the driver's own; enforced while it moved): "
            "velocity ±0.3 rad/s (the driver's; spec 0.5), acceleration ±20 rad/s² (spec; driver 40), "
            "excursion ±0.15 rad from the start pose (spec)") in text
    assert "limited to ±0.3 rad/s" in text
    assert r.envelope.command_velocity <= 0.3


def test_a_gm_without_any_phase_crossover_reads_as_the_statement_never_inf(sim_default_tune):
    """A null GM with its statement (no crossing where it was searched): the summary puts the
    statement in the number's place, the arm's table says 'none' and the statement under it."""
    from urtune.app.arm_summary import together_margin_lines

    d = json.loads(sim_default_tune.to_json())
    said = "no phase crossover in 12.6–119 rad/s"
    d["pid"]["predicted"].update(gm=None, w_gm=None, no_crossing={"gm": said})
    text = format_tune(TuneResult.model_validate(d))
    assert f"gain margin ({said}), phase margin" in text and "inf" not in text and "gain margin -" not in text
    m = {"gm": None, "pm_deg": 46.0, "ms": 1.4, "no_crossing": {"gm": said}}
    lines = together_margin_lines({"band": [12.6, 119.0], "joints": [{"joint": 2, "alone": m, "together": m}],
                                   "stability": {"stable": True, "reason": "r"}})
    assert "GM none" in lines[2] and "∞" not in "\n".join(lines)
    assert f"  GM none: {said}" in lines


def test_without_a_survey_the_margins_are_said_to_be_unknown_not_passed():
    """The paper's single test (a given ω̄, no survey): no picture, so no margin is known — the
    verdict says not_certified and the summary says so first, never a plain ACCEPTED."""
    import anyio

    import urtune
    from urtune_lti import LtiDriver

    async def go():
        async with LtiDriver() as d:
            return await urtune.tune(d, urtune.TuneSpec(omega=30.0, survey=False))

    r = anyio.run(go)
    assert r.pid is not None and r.pid.predicted is None and "predicted_gm" not in r.verdict.checks
    assert r.verdict.not_certified and "no survey" in r.verdict.not_certified
    text = format_tune(r)
    assert text.splitlines()[0].endswith(
        "ACCEPTED on the measured data, MARGINS NOT CERTIFIED — no survey measured the frequency picture, so the gain "
        "and phase margins are unknown (KC placed the loop on its circle at ω̄ only); a tune with the survey on "
        "certifies them")
    assert "predicted margins: unknown (no survey measured the frequency picture): not certified" in text


def test_the_report_gives_the_verdicts_limits_beside_the_specification(sim_default_tune, tmp_path):
    from urtune.app.report import write_report

    page = write_report(sim_default_tune, tmp_path / "rep").read_text()
    assert "accepted down to GM, PM (deg), Ms at most (the verdict's limits)</td><td>1.9, 42.75, 2.3<" in page
