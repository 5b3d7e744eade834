"""Progress — joint k/N and an ETA planned from the spec, phase lines that
name the joint, one live line on a terminal with aborts on their own line, progress of
remote (edge) and fleet tunes at the station, and one confirmation for a multi-joint run
on a real robot."""

from __future__ import annotations

import io
import re
import time
from typing import Any

import pytest

from urtune.app.commands import cmd_tune
from urtune.app.context import CommandContext
from urtune.errors import ConfigError, ExperimentAborted
from urtune.messages import ExperimentEvent
from urtune.app.progress import Progress, format_eta
from urtune.engine.plan import planned_phases
from urtune.spec import TuneSpec

LINE = re.compile(r"^\[joint (\d)/(\d) (\w+)\] · (\w+): .*?(?: \(ETA (\d+):(\d\d)\))?$")


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _ctx(driver: str = "lti", *, stderr: Any = None, **kw: Any) -> CommandContext:
    return CommandContext(driver_name=driver, command="tune", stdout=io.StringIO(),
                          stderr=stderr if stderr is not None else io.StringIO(), **kw)


def _phase_lengths(events: list[dict[str, Any]], end: float) -> list[tuple[str, float]]:
    """(phase, robot seconds) from a result's own events."""
    starts = [(e["phase"], e["t"]) for e in events if e["kind"] == "phase"]
    return [(p, (starts[i + 1][1] if i + 1 < len(starts) else end) - t) for i, (p, t) in enumerate(starts)]


@pytest.mark.parametrize("driver,args", [("lti", []), ("sim", ["-o", "rate=125"]), ("lti", ["--omega", "30", "--periods", "12"]),
                                         ("sim", ["--step", "0"]), ("sim", ["--offset", "0"])])
def test_the_plan_matches_the_phases_the_engine_runs(driver, args, tmp_path):
    """The planned phases are the recorded ones, in order, each as long as it ran (to a
    cycle), except the return moves, whose length depends on the path (estimated)."""
    import json

    from urtune.app.cli import main

    out = tmp_path / "r.json"
    opts = [a for a in args if a.startswith("rate=") or a == "-o"]
    flags = [a for a in args if a not in opts]
    assert main(["--driver", driver, *opts, "tune", *flags, "--json", str(out), "--records", "none"]) in (0, 3)
    r = json.loads(out.read_text())
    from urtune.messages import DriverInfo

    info = DriverInfo.from_json(r["driver"])
    plan = planned_phases(TuneSpec.model_validate(r["spec"]), info)
    ran = _phase_lengths(r["events"], r["events"][-1]["t"] + info.period)
    if r.get("remeasure"):  # a repeated survey is not planned (it runs only when a margin is uncertain)
        ran = _without_repeats(ran)
    assert [p for p, _ in plan] == [p for p, _ in ran]
    for (name, planned), (_, actual) in zip(plan, ran):
        if name == "return":
            assert abs(planned - actual) < 3.0, name
        elif name == "sine" and r["spec"]["omega"] == "auto":
            assert abs(planned - actual) < 2 * 3.1416 / r["omega"] + 0.01  # sine_seconds, to a period
        else:
            assert planned == pytest.approx(actual, abs=1.5 * info.period), name


def _without_repeats(ran: list[tuple[str, float]]) -> list[tuple[str, float]]:
    """The phases with a tune's repeated surveys left out: each from `resurvey_out` (and the
    return before it, when it needed one) through the design redone after its `resurvey_fit`."""
    names = [p for p, _ in ran]
    first = names.index("resurvey_out")
    if names[first - 1] == "return":
        first -= 1
    last = len(names) - 1 - names[::-1].index("resurvey_fit") + 1  # the design redone after it
    assert names[last] == "design"
    return ran[:first] + ran[last + 1:]


def _replay(events: list[ExperimentEvent], progress: Progress) -> None:
    for ev in events:
        progress(ev)


def test_eta_is_the_planned_remainder_of_this_joint_and_the_later_ones():
    """Fed a run's events with robot time = wall time, the ETA at each phase start is the
    plan still ahead: this joint's phases after it, plus the later joints' plans."""
    import anyio
    from urtune_lti import LtiDriver

    async def connected() -> Any:
        async with LtiDriver() as d:
            return d.info

    spec = TuneSpec(omega=30, periods=12, step=0.05)
    info = anyio.run(connected)
    plan = planned_phases(spec, info)
    later = 42.0
    wall = [0.0]
    out = io.StringIO()
    p = Progress(out, clock=lambda: wall[0])
    p.start(2, 3, "shoulder", plan, later, info.period)
    t = 0.0
    for name, d in plan:
        wall[0] = t
        p(ExperimentEvent(t, "phase", name, "x", {}))
        t += d
    lines = out.getvalue().splitlines()
    assert len(lines) == len(plan)
    left = sum(d for _, d in plan) + later
    for line, (name, d) in zip(lines, plan):
        m = LINE.match(line)
        assert m and m.group(1, 2, 3, 4) == ("2", "3", "shoulder", name), line
        assert int(m[5]) * 60 + int(m[6]) == round(left), line
        left -= d


def test_format_eta():
    assert [format_eta(s) for s in (0.2, 42, 61, 3725)] == ["0:00", "0:42", "1:01", "1:02:05"]


def test_several_joints_name_each_phase_line_with_k_of_n(tmp_path):
    ctx = _ctx()
    assert cmd_tune(ctx, ["--joint", "2,elbow", "--omega", "30", "--periods", "8", "--step", "0"]) == 0
    lines = [ln for ln in ctx.stderr.getvalue().splitlines() if ln.strip()]
    parsed = [LINE.match(ln) for ln in lines]
    assert all(parsed), lines
    assert {(m[1], m[2], m[3]) for m in parsed} == {("1", "2", "shoulder"), ("2", "2", "elbow")}
    assert [m[4] for m in parsed if m[1] == "1"][0] == "pre_roll"
    # a virtual-time driver: the ETA appears once the pace of its robot time is measured
    assert any(m[5] is not None for m in parsed)


def test_a_terminal_gets_one_live_line_and_the_abort_on_its_own():
    term = Terminal()
    ctx = _ctx(stderr=term, driver_options={"delay": "0.02"})
    with pytest.raises(ExperimentAborted):
        cmd_tune(ctx, ["--test-gain", "2.3", "--amplitude", "0.05"])
    text = term.getvalue()
    before, _, after = text.partition("\n")
    # every phase, one line (the nearly unstable test loop is caught in the survey: its command would pass the envelope)
    assert before.count("\r\x1b[K") >= 3 and "· survey:" in before
    assert after.startswith("[joint 1/1 shoulder] ! abort: the survey's command") and after.endswith("\n")


def test_a_terminal_line_is_cleared_before_the_summary():
    term = Terminal()
    ctx = _ctx(stderr=term)
    assert cmd_tune(ctx, ["--omega", "30", "--periods", "8", "--step", "0"]) == 0
    assert term.getvalue().endswith("\r\x1b[K") and "\n" not in term.getvalue()
    ctx.say("a message")  # after the run: on its own line
    assert term.getvalue().endswith("\r\x1b[Ka message\n")


class _Prompted(io.StringIO):
    """A terminal's stdin that answers `answer` and counts the prompts read."""

    def __init__(self, answer: str) -> None:
        super().__init__(answer * 10)
        self.reads = 0

    def isatty(self) -> bool:
        return True

    def readline(self, *a: Any) -> str:
        self.reads += 1
        return super().readline(*a)


def test_a_multi_joint_run_on_a_real_robot_asks_once(tmp_path, monkeypatch):
    from robot_support import MOVED, RealLti

    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    quick = ["--omega", "30", "--periods", "6", "--step", "0"]

    def ctx(answer: str, **kw: Any) -> CommandContext:
        c = _ctx(stdin=_Prompted(answer), no_record=True, **kw)
        c.driver_class = lambda: RealLti  # type: ignore[method-assign]
        return c

    c = ctx("y\n")
    out = tmp_path / "r.json"
    assert cmd_tune(c, ["--joint", "1,2,3", *quick, "--json", str(out), "--records", "none"]) == 0
    assert c.stdin.reads == 1
    asked = c.stderr.getvalue().split("[y/N]")[0]
    assert asked.count("About to move a REAL robot") == 1 and "on 3 joints" in asked
    for j, name in ((1, "base"), (2, "shoulder"), (3, "elbow")):
        assert re.search(rf"joint {j} \({name}\): .*peak velocity ≤ [\d.]+ rad/s, excursion ≤ [\d.]+ rad", asked), asked
    import json

    assert [r["joint"] for r in json.loads(out.read_text())] == [1, 2, 3]  # all three tuned
    MOVED.clear()
    c = ctx("n\n")
    with pytest.raises(ConfigError, match="not confirmed"):
        cmd_tune(c, ["--joint", "1,2,3", *quick])
    assert c.stdin.reads == 1 and MOVED == []
    c = ctx("", yes=True)
    assert cmd_tune(c, ["--joint", "2,3", *quick]) == 0
    assert c.stdin.reads == 0 and "REAL robot" not in c.stderr.getvalue()


# -- remote and fleet tunes: the station shows the progress -------------------------------

from zenoh_support import start_station  # noqa: E402


@pytest.mark.network
@pytest.mark.realtime
def test_an_edge_tune_shows_its_progress_at_the_station_as_it_runs(edge, tmp_path):  # noqa: F811
    from short_tune import short_args

    # the shortest tune with a 1.7 s sine (12 periods): the lines' arrival while the edge runs is
    # the subject (the phases' order against the plan is test_the_plan_matches_the_phases_the_engine_runs')
    station = start_station(edge["ep"], *short_args(tmp_path, periods=12))
    seen: list[tuple[float, str, bool]] = []
    assert station.stderr is not None
    for line in station.stderr:
        seen.append((time.monotonic(), line.rstrip("\n"), station.poll() is None))
    station.wait(timeout=60)
    end = time.monotonic()
    assert station.returncode in (0, 3), seen
    phases = [(t, LINE.match(text), running) for t, text, running in seen if LINE.match(text)]
    names = [m[4] for _, m, _ in phases]
    assert names[:4] == ["pre_roll", "sine", "post_roll", "design"] and names[-1] == "return", seen
    assert all(m.group(1, 2, 3) == ("1", "1", "shoulder") for _, m, _ in phases)
    t_sine, m_sine, running = phases[names.index("sine")]
    assert running and end - t_sine > 1.0  # shown while the edge ran the sine, not after the fact
    assert m_sine[5] is not None  # with an ETA: a real-time robot's robot time is the wall clock's


@pytest.mark.network
def test_a_fleet_tune_labels_each_robots_lines(tmp_path, capsys):
    import contextlib

    from short_tune import short_args
    from zenoh_support import bridge_process, endpoint, free_port, raw_session, wait_alive
    from urtune.app.cli import main

    router_port = free_port()
    router = raw_session(mode="router", listen=(endpoint(router_port),))
    ep = endpoint(router_port)
    try:
        with contextlib.ExitStack() as stack:
            for robot in ("f9/a", "f9/b"):
                stack.enter_context(bridge_process(["--driver", "lti", "-o", "rate=125"], robot, "--connect", ep,
                                                   "--allow-commands"))
            for robot in ("f9/a", "f9/b"):
                wait_alive(router, robot)
            # the lines' labels are the subject: the shortest tune (no survey, no validation) makes them
            rc = main(["--driver", "zenoh", "--robot", "f9/*", "--connect", ep, "tune", *short_args(tmp_path, omega=20.0),
                       "--json", str(tmp_path / "f.json"), "--records", "none"])
    finally:
        router.close()
    assert rc in (0, 3)
    err = capsys.readouterr().err.splitlines()
    for robot in ("f9/a", "f9/b"):
        mine = [ln[len(robot) + 3:] for ln in err if ln.startswith(f"[{robot}] ")]
        got = [LINE.match(ln) for ln in mine]
        assert got and all(got), mine
        names = [m[4] for m in got]
        assert names[0] == "pre_roll" and "sine" in names and names[-1] == "return", names


def test_without_a_design_the_plan_drops_the_validation(tmp_path):
    """The lti plant of test_cli's config has no tangency at 18 rad/s: no PID, so no steps;
    the plan then holds only the phases that ran."""
    import json

    from urtune.app.cli import main
    from urtune.messages import DriverInfo

    cfg, out = tmp_path / "c.toml", tmp_path / "r.json"
    cfg.write_text('[driver.lti]\nnum = [1.0]\nden = [0.02, 1.0]\ndelay = 0.03\n[tune]\nomega = 18.0\nperiods = 12\n')
    assert main(["--driver", "lti", "--config", str(cfg), "tune", "--json", str(out), "--records", "none"]) == 3
    r = json.loads(out.read_text())
    info = DriverInfo.from_json(r["driver"])
    spec = TuneSpec.model_validate(r["spec"])
    wall = [0.0]
    p = Progress(io.StringIO(), clock=lambda: wall[0])
    p.start(1, 1, "shoulder", planned_phases(spec, info), 0.0, info.period)
    for e in r["events"]:
        wall[0] = e["t"]
        p(ExperimentEvent(e["t"], e["kind"], e["phase"], e["message"], e["data"]))
    ran = [e["phase"] for e in r["events"] if e["kind"] == "phase"]
    assert "validate_default" not in ran and [ph for ph, _ in p.plan] == ran
