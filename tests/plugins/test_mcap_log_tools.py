"""`urtune log info` and `urtune log recover`, and one-line errors for bad files."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from mcap_support import SPEC, LoopDriver, record
from urtune.app.context import CommandContext
from urtune.errors import ConfigError
from urtune.messages import CHANNELS
from urtune_mcap.commands import log as log_cmd
from urtune_mcap.log import SessionLog
from urtune_mcap.recover import recover
from urtune_mcap.scan import scan


def run(argv: list[str]) -> tuple[int, str]:
    ctx = CommandContext(driver_name="", command="log", stdout=io.StringIO(), stderr=io.StringIO())
    code = log_cmd(ctx, argv)
    return code, ctx.stdout.getvalue()  # type: ignore[attr-defined]


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("tools") / "s.mcap"
    return path, record(path, LoopDriver())


def _counts(path: Path) -> dict[str, int]:
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None  # indexed
    return {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}


def test_info_text_and_json(session):
    path, result = session
    code, out = run(["info", str(path)])
    assert code == 0
    assert "duration: 3.154 s of driver time" in out
    assert "1578 cycles" in out
    assert "/urtune/joint_state" in out and "1578" in out
    assert "phases: pre → sine → post" in out
    assert '"omega": 22.0' in out  # the spec
    code, out = run(["info", str(path), "--json", "-"])
    doc = json.loads(out)
    assert doc["cycles"] == 1578 and doc["duration"] == pytest.approx(3.154)
    assert doc["channels"][CHANNELS["command"]] == 1578
    assert doc["specs"] == [SPEC] and doc["results"] == [result]
    assert doc["driver"]["name"] == "loop"


def test_recover_truncated_keeps_every_complete_chunk(session, tmp_path):
    path, _ = session
    raw = path.read_bytes()
    full = SessionLog.load(path)
    for frac in (0.3, 0.6, 0.97):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(raw[: int(len(raw) * frac)])
        with pytest.raises(ConfigError, match=r"ends early.*urtune log recover"):
            SessionLog.load(cut)
        code, out = run(["recover", str(cut), "--output", str(tmp_path / f"rec{frac}.mcap")])
        assert code == 0 and "recovered" in out
        rec = SessionLog.load(tmp_path / f"rec{frac}.mcap")
        assert rec.complete
        n = len(rec.states)
        assert 0 < n <= len(full.states)
        if frac < 0.9:
            assert n < len(full.states)
        assert rec.states == full.states[:n]  # a prefix, exactly
        assert rec.commands == full.commands[: len(rec.commands)]
        assert abs(len(rec.commands) - n) <= 1
        assert rec.driver_info == full.driver_info and rec.spec == SPEC
        counts = _counts(tmp_path / f"rec{frac}.mcap")
        assert counts[CHANNELS["state"]] == n


def test_recover_default_output_and_intact_file(session, tmp_path):
    path, _ = session
    cut = tmp_path / "a.mcap"
    cut.write_bytes(path.read_bytes()[:-5])  # only the closing magic damaged
    report = recover(cut)
    assert report.output == tmp_path / "a.recovered.mcap"
    assert report.messages == sum(SessionLog.load(path).counts.values())
    again = recover(path, tmp_path / "b.mcap")
    assert again.was_complete and _counts(tmp_path / "b.mcap") == _counts(path)
    with pytest.raises(ConfigError, match="must differ"):
        recover(path, path)


def test_bad_files_give_one_clear_line(session, tmp_path):
    path, _ = session
    cases = {
        "missing": (tmp_path / "nope.mcap", "no such file"),
        "dir": (tmp_path, "is a directory"),
        "text": (tmp_path / "t.mcap", "not an MCAP file"),
        "empty": (tmp_path / "e.mcap", "ends inside the MCAP magic"),
        "header-only": (tmp_path / "h.mcap", "ends early"),
    }
    (tmp_path / "t.mcap").write_text("hello, I am a CSV\n1,2,3\n")
    (tmp_path / "e.mcap").write_bytes(b"")
    (tmp_path / "h.mcap").write_bytes(path.read_bytes()[:40])
    for name, (p, msg) in cases.items():
        with pytest.raises(ConfigError) as exc:
            run(["info", str(p)])
        text = str(exc.value)
        assert msg in text, name
        assert "\n" not in text, name
    with pytest.raises(ConfigError, match="cannot recover"):
        recover(tmp_path / "t.mcap")


def test_wrong_kind_of_mcap(tmp_path):
    from mcap_ros2.writer import Writer

    p = tmp_path / "bag.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        schema = w.register_msgdef("std_msgs/msg/String", "string data")
        w.write_message("/chatter", schema, {"data": "hi"}, log_time=1, publish_time=1)
        w.finish()
    with pytest.raises(ConfigError, match=r"not an urtune session log.*ROS 2 bag"):
        run(["info", str(p)])


def test_corrupt_chunk_is_reported_as_corrupt(session, tmp_path):
    path, _ = session
    raw = bytearray(path.read_bytes())
    s = scan(path)
    assert s.ok
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    c = chunks[len(chunks) // 2]
    raw[c.chunk_start_offset + c.chunk_length // 2] ^= 0xFF  # inside a compressed chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(raw))
    with pytest.raises(ConfigError, match="corrupt|ends early"):
        SessionLog.load(bad)
    recover(bad, tmp_path / "fixed.mcap")
    assert 0 < len(SessionLog.load(tmp_path / "fixed.mcap").states) < 1578


def test_usage_errors():
    with pytest.raises(ConfigError, match="invalid choice"):
        run(["frobnicate"])
    with pytest.raises(ConfigError, match="info PATH or recover PATH"):  # exit 2, one line
        run([])
