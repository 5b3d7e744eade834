"""The station's side of an edge tune: start it on the bridge, follow its events, bring
its outcome home, collect it.

The station does nothing per control cycle: it renews the lease (a thread, every quarter
timeout), receives a few events per second and asks for the outcome when the bridge
says the tune ended (or every `POLL` s, in case that word was lost). Ctrl-C (any
cancellation) cancels the tune at the edge — whose engine stops the arm — before it
propagates, and carries the partial record the edge kept; a bridge that vanishes, or
stops answering, ends the wait with `DriverError` naming the job, what is known of the
arm and how to collect the outcome, which stays at the edge until collected (`urtune
jobs`). Every reply is taken only when the bridge signed it for its request, and the
job's owner key (issued in the start reply) proves this station's later requests.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import anyio

from urtune.errors import ConfigError, DriverError
from urtune.messages import ExperimentEvent, MessageError
from urtune_wire import bounded
from urtune_wire.auth import AuthError, AuthTag
from urtune_wire.errors import raise_error
from urtune_wire.protocol import WireProtocolError, loads_object

from .notice import warn

if TYPE_CHECKING:
    from . import ZenohDriver

__all__ = ["EdgeRun", "POLL", "UnknownJob"]

#: seconds between outcome polls while no word comes from the edge
POLL = 2.0


class UnknownJob(DriverError):
    """The bridge has no job of that id that this station may see (a mistyped id is bad input)."""


class EdgeRun:
    """One edge tune (or, without a spec, requests about the bridge's jobs)."""

    def __init__(self, driver: "ZenohDriver", spec: Any, events: Callable[[ExperimentEvent], None] | None, taps: Any,
                 on_abort: Callable[[dict[str, Any]], None] | None = None) -> None:
        self.driver = driver
        self.spec = spec
        self.events = events
        self.taps = taps
        self.on_abort = on_abort
        self.job = ""

    async def run(self) -> Any:
        """Start the tune, follow it to its end, collect it; the TuneResult (or the engine's error)."""
        from urtune.results import TuneResult

        drv = self.driver
        sub = drv._session.declare_subscriber(drv._keys["progress"], self._on_progress)
        try:
            ok, d, _ = await drv.tune_request({"op": "start", "spec": self.spec.model_dump(mode="json")})
            if not ok:
                msg = f"robot {drv.robot!r}: the edge refused the tune ({d.get('error')}): {d.get('message')}"
                raise (ConfigError if d.get("error") == "bad_spec" and not d.get("unauthenticated") else DriverError)(msg)
            self.job = str(d.get("job", ""))
            try:
                outcome = await self._follow()
            except BaseException as exc:  # Ctrl-C, a lost or silent bridge, ...: stop the tune at the edge first
                ended: dict[str, Any] | None = None
                with anyio.CancelScope(shield=True), anyio.move_on_after(drv.config.timeout):
                    ended = await self._cancel()
                if isinstance(exc, DriverError) and not drv._gone:
                    lost = DriverError(self._lost_track(str(exc), ended))
                    self._keep_partial(lost, ended)
                    raise lost from None
                self._keep_partial(exc, ended)
                raise
            try:
                with anyio.move_on_after(drv.config.timeout):
                    await self.collect(self.job)
            except DriverError as exc:  # the outcome is here: not collecting only leaves it at the edge
                warn(f"edge tune {self.job}: not collected ({exc}); it stays at the edge until "
                      f"`urtune --driver zenoh --robot {drv.robot} jobs --collect {self.job}`")
        finally:
            try:
                sub.undeclare()
            except Exception:
                pass
        if outcome.get("state") == "done":
            result = outcome.get("result")
            if not isinstance(result, dict):
                raise DriverError(f"robot {drv.robot!r}: edge tune {self.job} sent no result")
            if self.taps is not None:
                self.taps.result(result)
            return TuneResult.model_validate(result)
        error = outcome.get("error")
        raise_error(error if isinstance(error, dict) else {"type": "DriverError", "message": "edge tune failed"})

    def _on_progress(self, sample: Any) -> None:
        drv = self.driver
        try:
            payload = sample.payload.to_bytes()
            att = sample.attachment
            if drv._verifier is None:
                return
            drv._verifier.check("progress", AuthTag.decode(att.to_bytes() if att is not None else None), payload)
            d = loads_object(payload, "progress", bounded.REPLY)
        except (AuthError, WireProtocolError, ValueError):
            drv.forged += 1
            return
        drv.next_item().put(("progress", d))

    async def _follow(self) -> dict[str, Any]:
        drv, box = self.driver, self.driver.next_item()
        last_poll = time.monotonic()
        while True:
            try:
                drv._check()
            except DriverError as exc:
                raise DriverError(self._vanished(str(exc))) from None
            item = await box.get(POLL)
            if item is None or time.monotonic() - last_poll > POLL:
                last_poll = time.monotonic()
                outcome = await self.outcome(self.job)
                if outcome.get("state") != "running":
                    return outcome
                if item is None:
                    continue
            kind = item[0]
            if kind == "progress":
                d = item[1]
                if d.get("job") != self.job:
                    continue
                if "event" in d:
                    try:
                        ev = ExperimentEvent.from_json(d["event"])
                    except MessageError:
                        continue
                    if self.events is not None:
                        self.events(ev)
                    if self.taps is not None:
                        self.taps.event(ev)
                elif "done" in d:
                    return await self.outcome(self.job)
            elif kind == "lost":
                drv._failure, drv._gone = item[1], True
                raise DriverError(self._vanished(item[1]))
            elif kind == "error" and item[1].get("lease") == drv._lease:
                d = item[1]
                drv._failure = f"robot {drv.robot!r}: the bridge ended the edge tune's lease ({d.get('kind')}): {d.get('message')}"
                raise DriverError(drv._failure)

    def _keep_partial(self, exc: BaseException, ended: dict[str, Any] | None) -> None:
        """Hand the partial record the edge kept for an interrupted run to `on_abort` (and to
        a DriverError), so the station's `--json` holds the data so far, as a local run's does."""
        err = ended.get("error") if isinstance(ended, dict) else None
        if not (isinstance(err, dict) and isinstance(err.get("partial"), dict)):
            return
        stopped = bool(err.get("stopped", True))
        reason = str(err.get("message") or "edge tune interrupted")
        if not isinstance(exc, Exception):  # Ctrl-C, SIGTERM, a cancelled task: say it as a local run does
            from urtune.engine.interrupts import interrupted_by

            reason = f"interrupted by {interrupted_by() or 'cancellation'} ({reason})"
        if self.on_abort is not None:
            self.on_abort({"aborted": reason, "stopped": stopped, **err["partial"]})
        if isinstance(exc, DriverError) and getattr(exc, "partial", None) is None:
            exc.partial = err["partial"]  # type: ignore[attr-defined]
            exc.stopped = stopped  # type: ignore[attr-defined]

    def _lost_track(self, why: str, ended: dict[str, Any] | None) -> str:
        """Why the station stopped following a tune whose edge is still there, where the tune
        is, what became of the arm and how to collect the outcome."""
        drv = self.driver
        drv._stop_explained = True  # this message says what becomes of the arm: an unconfirmed stop need not again
        if ended is not None:
            err = ended.get("error") if isinstance(ended.get("error"), dict) else {}
            where = (f"the edge ended it ({ended.get('state')}): "
                     + ("the arm was commanded to stop" if err.get("stopped", True) else "its stop was NOT confirmed"))
        else:
            where = ("the edge did not confirm the cancel: it stops the arm itself when this station's lease lapses "
                     f"({drv.bridge_status.get('lease_timeout', '?')} s after its last renewal)")
        return (f"{why}; edge tune {self.job} on robot {drv.robot!r}: {where}; its outcome stays at the edge until "
                f"collected: `urtune --driver zenoh --robot {drv.robot} --connect {','.join(drv.config.connect)} "
                f"jobs --result {self.job}`")

    def _vanished(self, why: str) -> str:
        drv = self.driver
        drv._unconfirmed_told = True  # this message says it: the stop on the way out need not again
        return (f"{why}; during edge tune {self.job}: the edge cannot be reached, so its outcome is not known here "
                f"(a bridge that comes back keeps it until collected: `urtune --driver zenoh --robot {drv.robot} "
                f"--connect {','.join(drv.config.connect)} jobs --result {self.job}`); the bridge's driver stops the arm "
                "when the bridge ends, its lease watchdog when only the network broke")

    async def _cancel(self) -> dict[str, Any] | None:
        """Cancel the tune at the edge and wait until it says it ended: its outcome (with the
        partial record), or None when that could not be had."""
        drv = self.driver
        if not self.job or drv._gone or drv._lease is None:
            return None
        try:
            ok, _, _ = await drv.tune_request(self._about("cancel", self.job))
            deadline = time.monotonic() + drv.config.timeout
            while ok and time.monotonic() < deadline:  # wait until the edge says it ended (the arm stopped)
                out = await self.outcome(self.job)
                if out.get("state") != "running":
                    return out
                await anyio.sleep(0.05)
        except DriverError:
            return None
        return None

    # -- requests about jobs (the `jobs` command) ------------------------------------
    def _about(self, op: str, job: str, **extra: Any) -> dict[str, Any]:
        """A request about `job`, with this station's proof that it owns the job."""
        drv = self.driver
        assert drv._lease is not None
        return {"op": op, "job": job, "proof": drv.keyring().proof(drv._lease, op, job), **extra}

    def _failed(self, job: str, d: dict[str, Any]) -> DriverError:
        what = UnknownJob if d.get("error") == "unknown_job" and not d.get("unauthenticated") else DriverError
        return what(f"robot {self.driver.robot!r}: job {job}: {d.get('message', d.get('error'))}")

    async def outcome(self, job: str) -> dict[str, Any]:
        ok, d, _ = await self.driver.tune_request(self._about("result", job), limits=bounded.RESULT)
        if not ok:
            raise self._failed(job, d)
        return d

    async def collect(self, job: str) -> None:
        ok, d, _ = await self.driver.tune_request(self._about("collect", job))
        if not ok:
            raise self._failed(job, d)

    async def jobs(self) -> tuple[list[dict[str, Any]], int]:
        """The jobs of this station on the bridge, and how many others (another station's) it holds."""
        drv = self.driver
        assert drv._lease is not None
        ok, d, _ = await drv.tune_request({"op": "jobs", "proofs": drv.keyring().proofs(drv._lease)})
        if not ok or not isinstance(d.get("jobs"), list):
            raise DriverError(f"robot {drv.robot!r}: no job list: {d.get('message', d.get('error'))}")
        others = d.get("others")
        return [j for j in d["jobs"] if isinstance(j, dict)], (others if isinstance(others, int) else 0)

    async def fetch_log(self, job: str, path: Path) -> int:
        """Copy the job's session log (recorded on the bridge host) to `path`; its size."""
        offset, total = 0, None
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as fh:  # noqa: ASYNC230  (the station's own file: no control loop waits on it)
            while total is None or offset < total:
                ok, data, att = await self.driver.tune_request(self._about("log", job, offset=offset), raw=True)
                if not ok:
                    raise self._failed(job, data)
                try:
                    meta = loads_object(att, "log attachment", bounded.COMMAND)
                    total = int(meta["total"])
                except (WireProtocolError, KeyError, TypeError, ValueError) as exc:
                    raise DriverError(f"robot {self.driver.robot!r}: bad log reply: {exc}") from None
                if not data and offset < total:
                    raise DriverError(f"robot {self.driver.robot!r}: job {job}: the log ended early at {offset} of {total} bytes")
                fh.write(data)
                offset += len(data)
        return offset
