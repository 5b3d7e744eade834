"""Taps: things that watch a running session (the MCAP recorder is one).

`TappedDriver` wraps any driver and reports every state read and command written to its
taps; the engine reports references, events and the result through `emit_*`. A tap must
be cheap (it runs inside the 500 Hz loop). A failing tap is disabled, its error kept in
`errors` and reported through `warn`; but a tap marked `essential` (the session recorder:
a run whose log silently stops is data loss) raises `RecordingError`, a DriverError, so
the engine stops the arm and aborts, saying what the log kept.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Mapping, Sequence

import anyio
import numpy as np

from urtune.engine.driver import Driver, RemoteTuner
from urtune.errors import DriverError, SafetyError
from urtune.messages import DriverInfo, ExperimentEvent, JointCommand, JointState, Reference

__all__ = ["Tap", "TapSet", "TappedDriver", "RecordingError"]


class RecordingError(DriverError):
    """An essential tap (the recorder) failed: the run must not go on unrecorded."""


class Tap:
    """Base class: override what you need; every method is a no-op by default."""

    #: True: a failure aborts the run (RecordingError) instead of disabling the tap.
    essential: bool = False

    def kept(self) -> str:
        """What the tap kept when it failed (for the error message), or ''."""
        return ""

    def open(self, info: DriverInfo, metadata: Mapping[str, str]) -> None: ...
    def state(self, state: JointState) -> None: ...
    def command(self, command: JointCommand) -> None: ...
    def reference(self, reference: Reference) -> None: ...
    def event(self, event: ExperimentEvent) -> None: ...
    def result(self, result: Mapping[str, Any]) -> None: ...
    def truth(self, joint: int, omega: np.ndarray, P: np.ndarray, dP: np.ndarray) -> None:
        """A `true_response` answer (so a recording can replay it exactly)."""
    def truth_matrix(self, joints: Sequence[int], omega: np.ndarray, frictionless: bool, P: np.ndarray) -> None:
        """A `true_response_matrix` answer (so a recording can replay it exactly)."""
    def close(self) -> None: ...


class TapSet(Tap):
    """Fans calls out to several taps, isolating the loop from a tap's failure."""

    def __init__(self, taps: Iterable[Tap] = (), *, warn: Callable[[str], None] | None = None) -> None:
        self.taps: list[Tap] = list(taps)
        self.errors: list[str] = []
        self.warn = warn

    def __bool__(self) -> bool:
        return bool(self.taps)

    @property
    def essential(self) -> bool:  # type: ignore[override]
        return any(getattr(t, "essential", False) for t in self.taps)

    def _call(self, method: str, *args: Any) -> None:
        failure: RecordingError | None = None
        for tap in list(self.taps):
            call = getattr(tap, method, None)
            if call is None:  # a duck-typed tap without this (optional) method
                continue
            try:
                call(*args)
            except Exception as exc:  # a tap must never break the control loop silently
                self.taps.remove(tap)
                if isinstance(exc, RecordingError):
                    failure = failure or exc
                    continue
                text = f"{type(tap).__name__}.{method}: {exc}"
                self.errors.append(text)
                if getattr(tap, "essential", False):
                    kept = tap.kept() if hasattr(tap, "kept") else ""
                    failure = failure or RecordingError(f"recording failed ({exc})" + (f"; {kept}" if kept else ""))
                elif self.warn is not None:
                    self.warn(f"urtune: {text}; that tap is disabled, the run goes on")
        if failure is not None:
            raise failure

    def open(self, info: DriverInfo, metadata: Mapping[str, str]) -> None:
        self._call("open", info, metadata)

    def state(self, state: JointState) -> None:
        self._call("state", state)

    def command(self, command: JointCommand) -> None:
        self._call("command", command)

    def reference(self, reference: Reference) -> None:
        self._call("reference", reference)

    def event(self, event: ExperimentEvent) -> None:
        self._call("event", event)

    def result(self, result: Mapping[str, Any]) -> None:
        self._call("result", result)

    def truth(self, joint: int, omega: np.ndarray, P: np.ndarray, dP: np.ndarray) -> None:
        self._call("truth", joint, omega, P, dP)

    def truth_matrix(self, joints: Sequence[int], omega: np.ndarray, frictionless: bool, P: np.ndarray) -> None:
        self._call("truth_matrix", joints, omega, frictionless, P)

    def close(self) -> None:
        self._call("close")


class TappedDriver(Driver):
    """A driver that forwards to `inner` and tells `taps` about every state and command."""

    def __init__(self, inner: Driver, taps: TapSet, metadata: Mapping[str, str] | None = None) -> None:
        self.inner = inner
        self.taps = taps
        self.metadata = dict(metadata or {})
        self.name = inner.name  # type: ignore[misc]
        self.config = inner.config
        self._opened = False

    @property
    def info(self) -> DriverInfo:
        return self.inner.info

    @property  # type: ignore[override]
    def real_robot(self) -> bool | None:  # the wrapped driver's answer, not the base class's
        return self.inner.real_robot

    async def connect(self) -> None:
        try:
            await self.inner.connect()
        except BaseException:
            self.taps.close()  # nothing was recorded: the taps release what they reserved
            raise
        try:
            self.taps.open(self.inner.info, self.metadata)
        except BaseException:
            with anyio.CancelScope(shield=True):  # nothing moved; leave the robot as it was
                try:
                    await self.inner.stop()
                finally:
                    await self.inner.close()
            raise
        self._opened = True

    async def read(self) -> JointState:
        state = await self.inner.read()
        self.taps.state(state)
        return state

    async def write(self, command: JointCommand) -> None:
        await self.inner.write(command)
        self.taps.command(command)

    async def stop(self) -> None:
        await self.inner.stop()

    async def close(self) -> None:
        try:
            await self.inner.close()
        finally:
            self.taps.close()

    async def true_response(self, joint: int, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        P, dP = await self.inner.true_response(joint, omega)
        self.taps.truth(joint, omega, P, dP)
        return P, dP

    async def true_response_matrix(self, joints: Sequence[int], omega: np.ndarray, *,
                                   frictionless: bool = False) -> np.ndarray:
        P = await self.inner.true_response_matrix(joints, omega, frictionless=frictionless)
        self.taps.truth_matrix(joints, omega, frictionless, P)
        return P

    def suggested_spec(self) -> dict[str, Any] | None:
        return self.inner.suggested_spec()

    def check_ready(self) -> None:
        try:
            self.inner.check_ready()
        except SafetyError as exc:  # nothing moved: the log says why
            self.taps.event(ExperimentEvent(t=0.0, kind="abort", phase="check_ready",
                                            message=f"refused before motion: {exc}"))
            raise

    def recorded_cycles(self, phase: str, run: int, joint: int) -> int | None:
        return self.inner.recorded_cycles(phase, run, joint)

    def stats(self) -> dict[str, Any] | None:
        return self.inner.stats()

    def remote_tuner(self) -> RemoteTuner | None:
        return self.inner.remote_tuner()

    def __getattr__(self, item: str) -> Any:
        # driver-specific extras (e.g. the sim's model) stay reachable through the wrapper
        return getattr(self.inner, item)
