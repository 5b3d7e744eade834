"""The declared driver contract: optional members with defaults, forwarded by wrappers, the
`RemoteTuner` protocol, and capabilities as a closed set."""

from __future__ import annotations

from typing import Any, get_args

import anyio
import pytest

from urtune.engine.driver import Driver, RemoteTuner
from urtune.engine.taps import TapSet, TappedDriver
from urtune.messages import CAPABILITIES, Capability, DriverInfo, JointCommand, JointLimits, JointState, MessageError

LIMITS = JointLimits(velocity=(1.0,), acceleration=(10.0,), effort=(), position_lower=(-1.0,), position_upper=(1.0,))


class Still(Driver):
    """One joint that never moves; counts what it was asked."""

    name = "still"

    async def connect(self) -> None:
        self._info = DriverInfo(name="still", joint_names=("j",), period=0.01, limits=LIMITS,
                                capabilities=("virtual_time",))

    async def read(self) -> JointState:
        return JointState(0.0, (0.0,), (0.0,))

    async def write(self, command: JointCommand) -> None:
        pass

    async def stop(self) -> None:
        pass


class Counting(Still):
    def stats(self) -> dict[str, Any] | None:
        return {"packages": 7}


class Edge(Still):
    async def tune_at_edge(self, spec: Any, *, events: Any = None, taps: Any = None) -> Any:
        return ("tuned at the edge", spec, taps)

    def remote_tuner(self) -> "Edge":
        return self


def test_optional_members_default_to_not_supported():
    d = Still()
    assert d.stats() is None and d.remote_tuner() is None and d.taps is None
    assert not isinstance(d, RemoteTuner)


def test_a_tapped_driver_forwards_the_optional_members():
    taps = TapSet()
    wrapped = TappedDriver(Counting(), taps)
    assert wrapped.stats() == {"packages": 7} and wrapped.taps is taps
    assert TappedDriver(Still(), taps).stats() is None
    edge = TappedDriver(Edge(), taps)
    tuner = edge.remote_tuner()
    assert isinstance(tuner, RemoteTuner)
    assert anyio.run(lambda: tuner.tune_at_edge("spec", taps=edge.taps)) == ("tuned at the edge", "spec", taps)


def test_the_zenoh_driver_is_a_remote_tuner():
    pytest.importorskip("zenoh")
    from urtune_zenoh import ZenohDriver

    assert issubclass(ZenohDriver, RemoteTuner)


def test_capabilities_are_a_closed_set():
    assert CAPABILITIES == {"virtual_time", "truth", "real_robot", "replay", "linear", "sim"}
    assert set(get_args(Capability)) == CAPABILITIES
    for name in CAPABILITIES:
        assert DriverInfo("x", ("j",), 0.01, LIMITS, (name,)).has(name)  # type: ignore[arg-type]
    with pytest.raises(MessageError, match="unknown 'virtual-time'.*allowed: linear"):
        DriverInfo("x", ("j",), 0.01, LIMITS, ("virtual-time",))  # type: ignore[arg-type]
    info = DriverInfo("x", ("j",), 0.01, LIMITS, ("truth",))
    with pytest.raises(ValueError, match="unknown capability 'thruth'"):
        info.has("thruth")  # type: ignore[arg-type]
    with pytest.raises(MessageError, match="unknown 'teleport'"):
        DriverInfo.from_json({**info.to_dict(), "capabilities": ["teleport"]})


def test_every_documented_capability_is_in_docs():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "drivers.md").read_text(encoding="utf-8")
    for name in CAPABILITIES:
        assert f"| `{name}` |" in doc, name
