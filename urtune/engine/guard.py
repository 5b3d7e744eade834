"""The one abort path of `tune` and `validate`: on any fault the arm is commanded to stop
first (shielded from cancellation), the abort is said, and the partial record — every trace
and every section found so far — goes to the caller's `on_abort` and into the exception."""

from __future__ import annotations

import contextlib
from typing import Any, AsyncIterator, Callable

from urtune.engine.driver import Driver
from urtune.engine.interrupts import interrupted_by
from urtune.engine.room import after_abort, start_pose_text, where_left
from urtune.engine.session import Abort, CycleLoop
from urtune.errors import DesignError, DriverError, ExperimentAborted, IdentificationError, SafetyError

__all__ = ["stop_on_abort", "timing", "AbortSink"]

AbortSink = Callable[[dict[str, Any]], None]

#: What ends an experiment as an abort (ExperimentAborted); an identification or design
#: failure keeps its own type, with the partial record attached.
ABORTS = (Abort, DriverError, IdentificationError, DesignError, OSError)


@contextlib.asynccontextmanager
async def stop_on_abort(sess: CycleLoop, on_abort: AbortSink | None,
                        sections: Callable[[], dict[str, Any]]) -> AsyncIterator[None]:
    """Run the experiment's phases inside: a fault (`ABORTS`) stops the arm, says why and
    raises ExperimentAborted with the partial record (`sections()`: what was found so far);
    a cancellation, Ctrl-C or SIGTERM stops the arm, says so and is re-raised."""
    try:
        yield
    except ABORTS as exc:
        reason = str(exc) or type(exc).__name__
        stopped = await sess.stop(quiet=True)
        if not stopped and sess.stop_error:
            reason += f"; stop: {sess.stop_error}"
        reason += await after_abort(sess, sess.baseline, exc, stopped)  # where it was left, returned when safe
        sess.phase = "aborted"
        _emit_quietly(sess, reason)
        partial = _partial(sess, sections())
        if on_abort is not None:
            on_abort({"aborted": reason, "stopped": stopped, **partial})
        if isinstance(exc, (IdentificationError, DesignError)):
            exc.partial = partial  # type: ignore[union-attr]
            raise
        raise ExperimentAborted(reason, partial=partial, stopped=stopped) from exc
    except BaseException as exc:  # cancellation, Ctrl-C, SIGTERM: stop first, say so, re-raise
        stopped = await sess.stop(quiet=True)
        sess.phase = "aborted"
        reason = _interrupt_reason(exc, stopped) + (f"; left at {left}{start_pose_text(sess)}"
                                                    if (left := where_left(sess)) else "")
        _emit_quietly(sess, reason)
        if on_abort is not None:
            on_abort({"aborted": reason, "stopped": stopped, **_partial(sess, sections())})
        raise


def timing(sess: CycleLoop, driver: Driver) -> dict[str, Any]:
    """Late and missed cycles per phase (real-time drivers), with the driver's own counts."""
    found = sess.timing()
    if not found:
        return {}
    try:
        stats = driver.stats()
    except Exception as exc:  # diagnostics only: never fail a run for them
        stats = {"error": str(exc)}
    if stats is not None:
        found["driver"] = stats
    return found


def _interrupt_reason(exc: BaseException, stopped: bool) -> str:
    """'interrupted by SIGTERM; the arm was commanded to stop' (the CLI's handler records the signal)."""
    if isinstance(exc, SafetyError):  # a refusal before motion (the start pose): nothing moved
        return f"refused before motion: {exc}"
    sig = interrupted_by()
    what = f"interrupted by {sig}" if sig else f"interrupted ({type(exc).__name__})"
    return what + ("; the arm was commanded to stop" if stopped else "; the stop command could not be delivered")


def _emit_quietly(sess: CycleLoop, reason: str) -> None:
    """The abort event on an interrupt; a recorder that fails now must not hide the interrupt."""
    try:
        sess.emit("abort", reason)
    except Exception:
        pass


def _partial(sess: CycleLoop, extra: dict[str, Any]) -> dict[str, Any]:
    found = timing(sess, sess.driver)
    return {
        "spec": sess.spec.model_dump(mode="json"),
        "driver": sess.info.to_dict(),
        "records": {name: tr.to_dict() for name, tr in sess.traces.items()},
        "events": sess.events,
        **({"timing": found} if found else {}),
        **extra,
    }
