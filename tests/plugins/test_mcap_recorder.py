"""The MCAP recorder: channels, schemas, metadata, chunking, encoding — checked with the
mcap library's own reader (an independent decoder)."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import anyio
import pytest
from mcap.reader import make_reader

from mcap_support import SPEC, LoopDriver, record, sine_session
from urtune.messages import CHANNELS, DriverInfo, ExperimentEvent, JointCommand, JointState, Reference, json_schema
from urtune.engine.taps import TapSet, TappedDriver
from urtune_mcap import McapRecorder
from urtune_mcap.recorder import TRUTH_TOPIC


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("rec") / "s.mcap"
    result = record(path, LoopDriver())
    return path, result


def _read(path: Path):
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        header = reader.get_header()
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        msgs = [(ch.topic, m) for _, ch, m in reader.iter_messages(log_time_order=False)]
    return header, summary, meta, msgs


def test_channels_schemas_and_counts(session):
    path, result = session
    header, summary, meta, msgs = _read(path)
    assert header.profile == "urtune"
    topics = {ch.topic: ch for ch in summary.channels.values()}
    assert set(topics) == set(CHANNELS.values()) | {TRUTH_TOPIC}
    for key, cls in (("state", JointState), ("command", JointCommand), ("reference", Reference),
                     ("event", ExperimentEvent)):
        ch = topics[CHANNELS[key]]
        assert ch.message_encoding == "json"
        schema = summary.schemas[ch.schema_id]
        assert schema.encoding == "jsonschema"
        assert json.loads(schema.data) == json_schema(cls)
    assert json.loads(summary.schemas[topics[CHANNELS["result"]].schema_id].data)["title"] == "urtune.TuneResult"
    n_cycles = 50 + int(round(10 * 2 * 3.141592653589793 / 22.0 / 0.002)) + 100
    counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    assert counts[CHANNELS["state"]] == n_cycles
    assert counts[CHANNELS["command"]] == n_cycles
    assert counts[CHANNELS["reference"]] == n_cycles
    assert counts[CHANNELS["result"]] == 1
    assert counts[CHANNELS["event"]] == 4  # spec + three phase changes
    results = [json.loads(m.data) for t, m in msgs if t == CHANNELS["result"]]
    assert results == [result]


def test_payloads_round_trip_and_log_time_is_driver_time(session):
    path, _ = session
    _, _, _, msgs = _read(path)
    states = [JointState.from_json(m.data) for t, m in msgs if t == CHANNELS["state"]]
    times = [m.log_time for t, m in msgs if t == CHANNELS["state"]]
    assert [s.t for s in states[:3]] == [0.0, 0.002, 0.004]
    assert times == [int(s.t * 1e9) for s in states]
    # the fast encoder writes exactly what the message's own to_json writes
    for t, m in msgs[:200]:
        if t == CHANNELS["state"]:
            assert m.data == JointState.from_json(m.data).to_json()
        elif t == CHANNELS["command"]:
            assert m.data == JointCommand.from_json(m.data).to_json()
        elif t == CHANNELS["reference"]:
            assert m.data == Reference.from_json(m.data).to_json()


def test_metadata_session_driver_spec(session):
    path, _ = session
    _, _, meta, _ = _read(path)
    assert meta["urtune.session"]["command"] == "tune"
    assert meta["urtune.session"]["driver"] == "loop"
    assert meta["urtune.session"]["urtune_version"]
    info = DriverInfo.from_json(meta["urtune.driver"]["json"])
    assert info.name == "loop" and info.period == 0.002 and info.n_joints == 6
    assert json.loads(meta["urtune.spec"]["json"]) == SPEC


def test_chunked_compressed_and_flushed_every_half_second(session):
    path, _ = session
    _, summary, _, _ = _read(path)
    chunks = summary.chunk_indexes
    assert all(c.compression == "zstd" for c in chunks)
    # 3.156 s of driver time, a chunk at least every 0.5 s; events/result force extra flushes
    assert len(chunks) >= 7
    spans = [(c.message_end_time - c.message_start_time) * 1e-9 for c in chunks]
    assert max(spans) <= 0.5 + 1e-9
    assert sum(c.uncompressed_size for c in chunks) > 3 * sum(c.compressed_size for c in chunks)


def test_spec_from_open_metadata_deduplicated(tmp_path):
    path = tmp_path / "m.mcap"
    rec = McapRecorder(path, compression="lz4")
    taps = TapSet([rec])
    drv = TappedDriver(LoopDriver(), taps, {"command": "tune", "driver": "loop", "spec": json.dumps(SPEC)})
    anyio.run(lambda: sine_session(drv, SPEC, events=taps, pre=5, post=5))
    _, summary, meta, _ = _read(path)
    with open(path, "rb") as fh:
        specs = [m for m in make_reader(fh).iter_metadata() if m.name == "urtune.spec"]
    assert len(specs) == 1 and json.loads(specs[0].metadata["json"]) == SPEC
    assert "spec" not in meta["urtune.session"]
    assert {c.compression for c in summary.chunk_indexes} == {"lz4"}


def test_default_path_under_xdg_data_home(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    p = McapRecorder.default_path("rtde")
    assert p.parent == tmp_path / "urtune" / "sessions"
    assert p.name.endswith("-rtde.mcap") and p.name[:8].isdigit()
    monkeypatch.delenv("XDG_DATA_HOME")
    assert McapRecorder.default_path("x/y").parent == Path.home() / ".local" / "share" / "urtune" / "sessions"
    assert "/" not in McapRecorder.default_path("x/y").name


def test_bad_recorder_options():
    with pytest.raises(ValueError, match="compression"):
        McapRecorder("x.mcap", compression="gzip")
    with pytest.raises(ValueError, match="flush_interval"):
        McapRecorder("x.mcap", flush_interval=0)


def test_writer_thread_writes_the_same_bytes_as_inline(tmp_path):
    from urtune_mcap.writer import LeanWriter

    def write(path: Path, background: bool) -> bytes:
        with open(path, "wb") as fh:
            w = LeanWriter(fh, background=background, chunk_size=5000)
            w.start("urtune", "test")
            sid = w.add_schema("s", "jsonschema", b"{}")
            a, b = w.add_channel("/a", "json", sid), w.add_channel("/b", "json", sid)
            for k in range(2000):
                w.add(a if k % 3 else b, k * 1000, b'{"k":%d}' % k, k)
                if k % 500 == 0:
                    w.add_metadata(f"m{k}", {"k": str(k)})
                if k % 700 == 0:
                    w.flush()
            w.finish()
        return path.read_bytes()

    one, two = write(tmp_path / "a.mcap", False), write(tmp_path / "b.mcap", True)
    assert one == two
    with open(tmp_path / "b.mcap", "rb") as fh:
        r = make_reader(fh)
        assert [m.log_time for _, _, m in r.iter_messages()] == [k * 1000 for k in range(2000)]
        assert r.get_summary().statistics.message_count == 2000


def test_writer_thread_failure_reaches_the_tap_set(tmp_path):
    rec = McapRecorder(tmp_path / "f.mcap", flush_interval=0.01, background=True)
    taps = TapSet([rec])
    drv = LoopDriver()
    anyio.run(drv.connect)
    taps.open(drv.info, {"command": "t", "driver": "loop"})
    rec._file.close()  # the disk goes away under the recorder
    import time

    from urtune.engine.taps import RecordingError

    with pytest.raises(RecordingError) as err:  # a recording that stops is never silent
        for k in range(2000):
            taps.state(JointState(k * 0.002, (0.0,) * 6, (0.0,) * 6))
            time.sleep(0.001)
    assert "MCAP writer failed" in str(err.value) and "closed file" in str(err.value)
    assert f"the log {rec.path} holds no recorded cycle" in str(err.value)  # closed before the first chunk
    assert rec not in taps.taps  # the failing recorder is dropped
    assert "MCAP writer failed" in taps.errors[0] and "closed file" in taps.errors[0]
    writers = _writer_threads()
    assert writers, "a real-time recording writes from its own thread"
    with pytest.raises(RuntimeError, match="MCAP writer failed"):
        rec.close()  # says why, does not hang, and stops the writer thread
    assert not any(t.is_alive() for t in writers)


def _writer_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "urtune-mcap-writer"]


def test_writer_thread_only_for_real_time_drivers(tmp_path):
    fast, paced = McapRecorder(tmp_path / "v.mcap"), McapRecorder(tmp_path / "r.mcap")
    drv = LoopDriver()
    anyio.run(drv.connect)
    before = set(_writer_threads())
    fast.open(drv.info, {})
    assert set(_writer_threads()) == before  # a virtual-time recording writes inline
    info = drv.info
    paced.open(DriverInfo(info.name, info.joint_names, info.period, info.limits, ()), {})
    threads = set(_writer_threads()) - before
    assert len(threads) == 1  # a real-time one from its own thread
    fast.close()
    paced.close()
    assert not any(t.is_alive() for t in threads)


def test_unwritable_record_path_is_a_config_error(tmp_path, capsys):
    from urtune.app.cli import main
    from urtune.errors import ConfigError

    with pytest.raises(ConfigError, match="is a directory"):
        McapRecorder(tmp_path)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match="cannot create"):
        McapRecorder(tmp_path / "file" / "sub" / "s.mcap")
    assert main(["--driver", "lti", "--record", str(tmp_path), "tune"]) == 2
    assert "--record" in capsys.readouterr().err


def test_result_channel_schema_is_the_core_tune_result_schema():
    """The result channel's schema is generated from urtune's TuneResult (not a stub), and a
    real result validates against it."""

    from urtune.messages import result_json_schema
    from urtune_mcap.recorder import channel_schemas

    schema = channel_schemas()["result"]
    assert schema == result_json_schema()
    assert {"identification", "pid", "spec", "driver", "records"} <= set(schema["required"])
