"""End to end through the CLI: a tune recorded with `--record`, replayed with
`--driver replay --log`, gives the byte-identical TuneResult JSON (truth included)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from urtune.app.cli import main
from urtune_mcap.log import SessionLog


@pytest.fixture(scope="module", params=["lti", "sim"])
def recorded(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path, Path]:
    d = tmp_path_factory.mktemp(f"e2e-{request.param}")
    log, r1 = d / "session.mcap", d / "recorded.json"
    opts = ["-o", "noise_std=0.001", "-o", "seed=3"] if request.param == "lti" else []
    assert main(["--driver", request.param, *opts, "--record", str(log), "tune", "--json", str(r1), "--records", "full"]) == 0
    return request.param, log, r1


def test_replay_is_bit_identical(recorded, tmp_path):
    driver, log, r1 = recorded
    r2 = tmp_path / "replayed.json"
    assert main(["--driver", "replay", "--log", str(log), "tune", "--json", str(r2), "--records", "full"]) == 0
    assert r2.read_bytes() == r1.read_bytes()
    doc = json.loads(r1.read_text())
    assert doc["truth"] is not None and doc["driver"]["name"] == driver  # nothing left out
    # and the result the recorder wrote into the log is that same document
    assert SessionLog.load(log).results == [doc]


def test_other_spec_stops_at_first_diverging_cycle(recorded, capsys):
    _, log, _ = recorded
    code = main(["--driver", "replay", "--log", str(log), "tune", "--test-gain", "0.37"])
    err = capsys.readouterr().err
    assert code == 1
    assert "replay diverged at cycle" in err and "recorded" in err and "computed" in err
    assert "(t = 1.5" in err  # the first survey sample after the 0.5 s pre-roll and 1 s travel out


def test_log_info_and_analyze_through_the_cli(recorded, capsys):
    _, log, r1 = recorded
    assert main(["log", "info", str(log)]) == 0
    out = capsys.readouterr().out
    assert "pre_roll → travel_out → survey → travel_back → sine" in out and "/urtune/true_response" in out
    assert main(["analyze", str(log), "--json", "-"]) == 0
    ana = json.loads(capsys.readouterr().out)
    rec = json.loads(r1.read_text())
    # analyze rebuilds the engine's inputs from the log and runs the same pipeline (the
    # survey refitted, the slopes combined): the recorded identification and design exactly
    assert ana["identification"] == rec["identification"] and ana["pid"] == rec["pid"]


def test_replay_driver_bad_log_is_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_text("not a log")
    assert main(["--driver", "replay", "--log", str(bad), "tune"]) == 2
    assert "not an MCAP file" in capsys.readouterr().err


@pytest.mark.slow
def test_arm_session_replays_identically(tmp_path):
    """Several joints tuned together (the arm path): the replay reproduces every byte,
    the simulator's true matrix included (recorded with the session)."""
    log, r1, r2 = tmp_path / "a.mcap", tmp_path / "a1.json", tmp_path / "a2.json"
    assert main(["--driver", "sim", "--record", str(log), "tune", "--joint", "2,3", "--step", "0",
                 "--json", str(r1)]) in (0, 3)
    assert main(["--driver", "replay", "--log", str(log), "tune", "--joint", "2,3", "--json", str(r2)]) in (0, 3)
    assert r1.read_bytes() == r2.read_bytes()
    assert json.loads(r1.read_text())[0]["arm"]["truth"]["P_re"]
    assert len(SessionLog.load(log).specs) == 2


@pytest.mark.slow
def test_multi_joint_session_replays_and_analyses_per_joint(tmp_path, capsys):
    log, r1, r2 = tmp_path / "m.mcap", tmp_path / "m1.json", tmp_path / "m2.json"
    assert main(["--driver", "lti", "-o", "noise_std=0.001", "--record", str(log), "tune", "--joint", "2,3",
                 "--periods", "10", "--one-at-a-time", "--json", str(r1)]) == 0
    assert main(["--driver", "replay", "--log", str(log), "tune", "--joint", "2,3", "--one-at-a-time",
                 "--json", str(r2)]) == 0
    assert r1.read_bytes() == r2.read_bytes()
    recorded = json.loads(r1.read_text())
    assert [r["joint"] for r in recorded] == [2, 3]
    assert len(SessionLog.load(log).specs) == 2
    capsys.readouterr()
    assert main(["analyze", str(log), "--joint", "3", "--json", "-"]) == 0
    ana = json.loads(capsys.readouterr().out)
    assert ana["joint"] == "elbow"
    assert ana["identification"] == recorded[1]["identification"] and ana["pid"] == recorded[1]["pid"]


@pytest.mark.realtime
def test_real_time_recording_replays_identically_but_for_virtual_time(tmp_path):
    """A wall-clock-paced session (like a robot's) replays in virtual time: the engine is
    told so (capability added) and reproduces everything else byte for byte."""
    log, r1, r2 = tmp_path / "rt.mcap", tmp_path / "rt1.json", tmp_path / "rt2.json"
    assert main(["--driver", "lti", "-o", "realtime=true", "-o", "noise_std=0.001", "--record", str(log),
                 "tune", "--periods", "4", "--step", "0", "--json", str(r1)]) == 0
    assert main(["--driver", "replay", "--log", str(log), "tune", "--json", str(r2)]) == 0
    a, b = json.loads(r1.read_text()), json.loads(r2.read_text())
    assert "virtual_time" not in a["driver"]["capabilities"]
    assert b["driver"]["capabilities"] == [*a["driver"]["capabilities"], "virtual_time"]
    a["driver"]["capabilities"] = b["driver"]["capabilities"]
    # in real time the engine holds until identification (or the ω̄ choice) is done, which
    # can outlast the spec's hold; the replay's spec says how long it held (and so held too)
    for k in ("design_hold", "reverse_settle"):
        assert b["spec"][k] >= a["spec"][k]
        a["spec"][k] = b["spec"][k]
        for ev in a["events"]:
            if ev["message"] == "spec":
                ev["data"]["spec"][k] = b["spec"][k]
    # the wall-clock timing diagnostics of a real-time run cannot be replayed: drop them
    assert "timing" in a and "timing" not in b
    a.pop("timing")
    a["notes"] = [n for n in a["notes"] if not n.startswith("real-time loop:")]
    for rec in [*a["records"].values(), *a["records"].get("steps", {}).values()]:
        rec.pop("wall", None)
    assert json.dumps(a) == json.dumps(b)


def test_a_replay_holds_each_design_hold_as_long_as_recorded(tmp_path):
    """On a real robot a hold lasts until its computation is done, so one session's holds can
    differ (a tune that measured again holds three times): the replay asks the log how long
    each of them was (`recorded_cycles`), whatever the spec says — here a spec whose
    design_hold differs from the recording's replays the session to the same result."""
    import anyio

    import urtune
    from urtune_replay import ReplayDriver

    log, r1 = tmp_path / "re.mcap", tmp_path / "re.json"
    assert main(["--driver", "sim", "-o", "payload=5", "-o", "rate=125", "-o", "seed=553", "--record", str(log),
                 "tune", "--pose", "paper1", "--joint", "2", "--json", str(r1), "--records", "full"]) == 0
    recorded = json.loads(r1.read_text())
    assert recorded["remeasure"]["attempts"]  # holds: design, resurvey_fit, design again

    drv = ReplayDriver(log=log)

    async def go():
        async with drv:
            spec = urtune.TuneSpec.model_validate({**drv.suggested_spec(), "design_hold": 0.3})
            return (await urtune.tune(drv, spec)).model_dump(mode="json")

    replayed = anyio.run(go)
    assert drv.recorded_cycles("design", 1, 1) == len(recorded["records"]["design2"]["t"])
    assert drv.recorded_cycles("design", 2, 1) is None
    for key in ("identification", "pid", "remeasure", "records"):
        assert replayed[key] == recorded[key], key
