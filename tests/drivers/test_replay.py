"""The replay driver: recorded states in the recorded time base, commands compared, the
result reproduced bit for bit; a different experiment stops at the first divergence."""

from __future__ import annotations

from pathlib import Path

import anyio
import pytest

from mcap_support import SPEC, LoopDriver, canonical, record, sine_session
from urtune.errors import ConfigError, DriverError
from urtune.messages import JointCommand
from urtune_replay import ReplayDivergence, ReplayDriver


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("replay") / "s.mcap"
    return path, record(path, LoopDriver(noise_std=0.002, seed=7))


def test_replay_reproduces_the_result_bit_identically(recorded):
    path, result = recorded
    drv = ReplayDriver(log=path)
    spec = drv.suggested_spec()
    assert spec == SPEC
    replayed = anyio.run(sine_session, drv, spec)
    assert canonical(replayed) == canonical(result)
    assert drv.cycles == len(drv.log.states)


def test_replay_info_and_time_base(recorded):
    path, _ = recorded
    drv = ReplayDriver({"log": str(path)})

    async def go():
        async with drv:
            s0 = await drv.read()
            await drv.write(JointCommand(s0.t, drv.log.commands[0].qd))
            s1 = await drv.read()
            return s0, s1

    s0, s1 = anyio.run(go)
    assert drv.info == drv.log.driver_info  # default: the recorded info, verbatim
    assert (s0.t, s1.t) == (0.0, 0.002)
    assert s1 == drv.log.states[1]
    other = ReplayDriver(log=path, info="replay")
    anyio.run(other.connect)
    info = other.info
    assert info.name == "replay" and info.period == 0.002 and info.n_joints == 6
    assert info.has("virtual_time") and info.has("replay")
    assert info.extra["recorded_driver"] == "loop" and info.extra["gain"] == 2.0


def test_different_spec_stops_at_first_diverging_cycle(recorded):
    path, _ = recorded
    drv = ReplayDriver(log=path)
    with pytest.raises(ReplayDivergence) as exc:
        anyio.run(sine_session, drv, dict(SPEC, amplitude=0.12))
    e = exc.value
    assert isinstance(e, DriverError)
    assert e.cycle == 51  # pre-roll of 50 identical cycles, sine sample 0 is sin(0) = 0
    assert e.t == pytest.approx(0.102)
    assert e.recorded[1] != e.computed[1]
    assert "cycle 51" in str(e) and "recorded" in str(e) and "computed" in str(e)


def test_longer_experiment_than_recorded(recorded):
    path, _ = recorded
    drv = ReplayDriver(log=path)
    with pytest.raises(DriverError, match="log ends after cycle"):
        anyio.run(lambda: sine_session(drv, SPEC, post=500))


def test_unchecked_replay_feeds_states_only(recorded):
    path, _ = recorded
    drv = ReplayDriver(log=path, check=False)
    out = anyio.run(sine_session, drv, dict(SPEC, test_gain=2.5))
    assert out["n"] > 0  # no comparison: ran to the end


def test_bad_log_paths(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        anyio.run(ReplayDriver(log=tmp_path / "none.mcap").connect)
    with pytest.raises(ConfigError, match="log"):
        ReplayDriver()  # the log option is required
    with pytest.raises(ConfigError, match="unknown option"):
        ReplayDriver(log="x.mcap", speed=2)


@pytest.mark.realtime
def test_replay_holds_as_long_as_the_real_time_session_did(tmp_path):
    """A paced session whose identification + design outlasted `design_hold` (0 here) held
    the arm for more cycles than the spec says; the replay holds for the recorded count."""
    from urtune.app.cli import main

    log, out = tmp_path / "rt.mcap", tmp_path / "rt.json"
    args = ["tune", "--omega", "22", "--periods", "5", "--step", "0", "--json"]
    assert main(["--driver", "lti", "-o", "realtime=true", "--record", str(log), *args, str(out),
                 "--spec", str(_spec_file(tmp_path))]) == 0
    import json

    live = json.loads(out.read_text())
    held = len(live["records"]["design"]["u"])
    assert held >= 1  # design_hold = 0: the hold lasted exactly as long as the computation
    again = tmp_path / "again.json"
    assert main(["--driver", "replay", "--log", str(log), "tune", "--json", str(again)]) == 0
    rep = json.loads(again.read_text())
    assert len(rep["records"]["design"]["u"]) == held
    assert rep["pid"] == live["pid"] and rep["identification"] == live["identification"]
    assert rep["validation"] == live["validation"]


def _spec_file(tmp_path: Path) -> Path:
    p = tmp_path / "spec.json"
    # no survey (ω̄ is given): the hold of the sine's identification and design is the subject
    p.write_text('{"design_hold": 0.0, "pre_roll": 0.1, "post_roll": 0.1, "return_to_start": false, "survey": false}')
    return p
