"""Edge execution: run the experiment next to the robot, on the bridge's own driver.

The station sends a TuneSpec; the bridge runs `urtune.engine.experiment.tune` — the very
coroutine a local `urtune tune` runs — against its driver at the robot's rate, streams
the events back, records the session log on the bridge host, and keeps the outcome (the
TuneResult JSON, or the error with its partial record) until collected. `urtune_wire.errors`
carries an engine exception across the network as the same exception, so the station's exit
status follows the outcome exactly as a local run's would.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Mapping, Sequence

import anyio
import numpy as np

from urtune.engine.driver import Driver
from urtune.errors import ConfigError, DesignError, DriverError, ExperimentAborted, IdentificationError
from urtune.messages import DriverInfo, ExperimentEvent, JointCommand, JointState
from urtune.engine.taps import Tap, TapSet, TappedDriver
from urtune_wire.errors import error_body

__all__ = ["EdgeDriver", "run_job"]

class EdgeDriver(Driver):
    """The bridge's driver as an edge tune sees it: the first read is the state the bridge
    already read (so a fresh bridge gives the run a fresh driver's state 0); every state
    read is handed to `on_state` (the bridge publishes it); `paced` holds a virtual-time
    driver served in real time to the wall clock."""

    name = "edge"

    def __init__(self, inner: Driver, info: DriverInfo, first: JointState, on_state: Callable[[JointState], None],
                 *, paced: bool = False) -> None:
        self.inner = inner
        self.config = inner.config
        self._info = info
        self._first: JointState | None = first
        self._on_state = on_state
        self._paced = paced
        self._next = time.monotonic() + info.period

    @property  # type: ignore[override]
    def real_robot(self) -> bool | None:
        return self.inner.real_robot

    async def connect(self) -> None:  # the bridge connected it already
        return None

    async def read(self) -> JointState:
        if self._first is not None:
            s, self._first = self._first, None
            return s
        if self._paced:
            now = time.monotonic()
            if self._next > now:
                await anyio.sleep(self._next - now)
            elif now - self._next > 10 * self._info.period:
                self._next = now
            self._next += self._info.period
        s = await self.inner.read()
        self._on_state(s)
        return s

    async def write(self, command: JointCommand) -> None:
        await self.inner.write(command)

    async def stop(self) -> None:
        await self.inner.stop()

    def check_ready(self) -> None:
        self.inner.check_ready()

    async def true_response(self, joint: int, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return await self.inner.true_response(joint, omega)

    async def true_response_matrix(self, joints: Sequence[int], omega: np.ndarray, *,
                                   frictionless: bool = False) -> np.ndarray:
        return await self.inner.true_response_matrix(joints, omega, frictionless=frictionless)

    def stats(self) -> dict[str, Any] | None:
        return self.inner.stats()


async def run_job(driver: EdgeDriver, spec_data: Mapping[str, Any], *, events: Callable[[ExperimentEvent], None],
                  taps: list[Tap], metadata: Mapping[str, str],
                  on_abort: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run one tune; the outcome body {"result": ...} or {"error": ...}. Cancellation
    (the station's cancel, a lapsed lease, the bridge leaving) propagates after the
    engine stopped the arm; `on_abort` has the partial record then."""
    from urtune.engine.experiment import tune
    from urtune.spec import load_spec

    tapset = TapSet(taps)
    run: Driver = TappedDriver(driver, tapset, metadata) if taps else driver
    if taps:
        tapset.open(driver.info, dict(metadata))
    try:
        spec = load_spec(dict(spec_data))
        res = await tune(run, spec, events=events, on_abort=on_abort)
        return {"result": res.model_dump(mode="json")}
    except (ExperimentAborted, DesignError, IdentificationError, ConfigError, DriverError, OSError) as exc:
        return {"error": error_body(exc)}
    finally:
        if taps:
            tapset.close()
