"""Property tests: byte-wise mutations of valid logs (and bags) never give an unhandled
exception — every reader either works or raises ConfigError with one line."""

from __future__ import annotations

import io
from pathlib import Path

import anyio
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mcap_support import SPEC, LoopDriver
from urtune.app.context import CommandContext
from urtune.errors import ConfigError, DriverError
from urtune_mcap.analyze import analyze_path
from urtune_mcap.commands import log as log_cmd
from urtune_mcap.log import SessionLog
from urtune_mcap.recover import recover
from urtune_replay import ReplayDriver

SMALL = dict(SPEC, periods=4)


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    d = tmp_path_factory.mktemp("fuzz")
    out = {}
    for comp in ("zstd", "none"):
        from urtune_mcap import McapRecorder
        from urtune.engine.taps import TapSet, TappedDriver
        from mcap_support import sine_session

        p = d / f"{comp}.mcap"
        taps = TapSet([McapRecorder(p, compression=comp, flush_interval=0.1)])
        drv = TappedDriver(LoopDriver(), taps, {"command": "tune", "driver": "loop"})
        anyio.run(lambda: sine_session(drv, SMALL, events=taps, pre=10, post=20))  # noqa: B023  (called at once)
        out[comp] = p.read_bytes()
    return out


mutation = st.one_of(
    st.tuples(st.just("flip"), st.floats(0, 1, exclude_max=True), st.integers(1, 255)),
    st.tuples(st.just("cut"), st.floats(0, 1, exclude_max=True), st.just(0)),
    st.tuples(st.just("delete"), st.floats(0, 1, exclude_max=True), st.integers(1, 64)),
    st.tuples(st.just("insert"), st.floats(0, 1, exclude_max=True), st.integers(0, 255)),
)


def mutate(raw: bytes, muts: list[tuple[str, float, int]]) -> bytes:
    b = bytearray(raw)
    for kind, where, arg in muts:
        if not b:
            break
        i = int(where * len(b))
        if kind == "flip":
            b[i] ^= arg
        elif kind == "cut":
            del b[i:]
        elif kind == "delete":
            del b[i : i + arg]
        else:
            b.insert(i, arg)
    return bytes(b)


def exercise(path: Path, tmp: Path) -> None:
    """Every reader of the plugin on one file: ConfigError is fine, nothing else is."""
    try:
        log = SessionLog.load(path)
        from urtune_mcap.info import format_summary

        format_summary(log)
    except ConfigError as exc:
        assert "\n" not in str(exc)
    try:
        rep = recover(path, tmp / "out.mcap")
        SessionLog.load(rep.output)
    except ConfigError as exc:
        assert "\n" not in str(exc)
    try:
        analyze_path(path)
    except ConfigError:
        pass
    try:
        drv = ReplayDriver(log=path)
        anyio.run(drv.connect)
        drv.suggested_spec()
    except (ConfigError, DriverError):
        pass
    ctx = CommandContext(driver_name="", command="log", stdout=io.StringIO(), stderr=io.StringIO())
    try:
        log_cmd(ctx, ["info", str(path)])
    except ConfigError:
        pass


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(comp=st.sampled_from(["zstd", "none"]), muts=st.lists(mutation, min_size=1, max_size=4))
@pytest.mark.slow
def test_mutated_logs_never_crash(logs, tmp_path, comp, muts):
    p = tmp_path / "m.mcap"
    p.write_bytes(mutate(logs[comp], muts))
    exercise(p, tmp_path)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300))
def test_random_bytes_after_magic_never_crash(tmp_path, data):
    p = tmp_path / "r.mcap"
    p.write_bytes(b"\x89MCAP0\r\n" + data)
    exercise(p, tmp_path)


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    import math

    import numpy as np

    from mcap_support import write_rosbag

    n = int(round(4 * 2 * math.pi / 22.0 / 0.002))
    u = np.concatenate([np.zeros(20), 0.1 * np.sin(22.0 * 0.002 * np.arange(n)), np.zeros(20)])
    y = np.convolve(u, [0.0, 0.3, 0.2], mode="full")[: u.size]
    p = tmp_path_factory.mktemp("bag") / "bag.mcap"
    write_rosbag(p, y, u)
    return p.read_bytes()


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(muts=st.lists(mutation, min_size=1, max_size=3))
@pytest.mark.slow
def test_mutated_rosbags_never_crash(bag, tmp_path, muts):
    p = tmp_path / "b.mcap"
    p.write_bytes(mutate(bag, muts))
    try:
        analyze_path(p, joint="shoulder_lift_joint")
    except ConfigError as exc:
        assert "\n" not in str(exc)
