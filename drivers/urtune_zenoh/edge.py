"""The station's side of an edge tune: start it on the bridge, follow its events, bring
its outcome home, collect it.

The station does nothing per control cycle: it renews the lease (a thread, every quarter
timeout), receives a few events per second and asks for the outcome when the bridge
says the tune ended (or every `POLL` s, in case that word was lost). Ctrl-C (any
cancellation) cancels the tune at the edge — whose engine stops the arm — before it
propagates; a bridge that vanishes ends the wait with `DriverError` naming the job,
whose outcome (if any) stays at the edge until collected (`urtune jobs`).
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

if TYPE_CHECKING:
    from . import ZenohDriver

__all__ = ["EdgeRun", "POLL"]

#: seconds between outcome polls while no word comes from the edge
POLL = 2.0


class EdgeRun:
    """One edge tune (or, without a spec, requests about the bridge's jobs)."""

    def __init__(self, driver: "ZenohDriver", spec: Any, events: Callable[[ExperimentEvent], None] | None, taps: Any) -> None:
        self.driver = driver
        self.spec = spec
        self.events = events
        self.taps = taps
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
                raise (ConfigError if d.get("error") == "bad_spec" else DriverError)(msg)
            self.job = str(d.get("job", ""))
            try:
                outcome = await self._follow()
            except BaseException:  # Ctrl-C, a lost bridge, ...: stop the tune at the edge first
                with anyio.CancelScope(shield=True), anyio.move_on_after(drv.config.timeout):
                    await self._cancel()
                raise
            with anyio.move_on_after(drv.config.timeout):
                await self.collect(self.job)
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

    def _vanished(self, why: str) -> str:
        self.driver._unconfirmed_told = True  # this message says it: the stop on the way out need not again
        return (f"{why}; during edge tune {self.job}: the edge cannot be reached, so its outcome is not known here "
                f"(a bridge that comes back keeps it until collected: `urtune --robot {self.driver.robot} jobs`); "
                "the bridge's driver stops the arm when the bridge ends, its lease watchdog when only the network broke")

    async def _cancel(self) -> None:
        drv = self.driver
        if not self.job or drv._gone or drv._lease is None:
            return
        ok, _, _ = await drv.tune_request({"op": "cancel", "job": self.job})
        deadline = time.monotonic() + drv.config.timeout
        while ok and time.monotonic() < deadline:  # wait until the edge says it ended (the arm stopped)
            if (await self.outcome(self.job)).get("state") != "running":
                return
            await anyio.sleep(0.05)

    # -- requests about jobs (the `jobs` command) ------------------------------------
    async def outcome(self, job: str) -> dict[str, Any]:
        ok, d, _ = await self.driver.tune_request({"op": "result", "job": job}, limits=bounded.RESULT)
        if not ok:
            raise DriverError(f"robot {self.driver.robot!r}: job {job}: {d.get('message', d.get('error'))}")
        return d

    async def collect(self, job: str) -> None:
        ok, d, _ = await self.driver.tune_request({"op": "collect", "job": job})
        if not ok:
            raise DriverError(f"robot {self.driver.robot!r}: job {job}: {d.get('message', d.get('error'))}")

    async def jobs(self) -> list[dict[str, Any]]:
        ok, d, _ = await self.driver.tune_request({"op": "jobs"})
        if not ok or not isinstance(d.get("jobs"), list):
            raise DriverError(f"robot {self.driver.robot!r}: no job list: {d.get('message', d.get('error'))}")
        return [j for j in d["jobs"] if isinstance(j, dict)]

    async def fetch_log(self, job: str, path: Path) -> int:
        """Copy the job's session log (recorded on the bridge host) to `path`; its size."""
        offset, total = 0, None
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as fh:
            while total is None or offset < total:
                ok, data, att = await self.driver.tune_request({"op": "log", "job": job, "offset": offset}, raw=True)
                if not ok:
                    raise DriverError(f"robot {self.driver.robot!r}: job {job}: {data.get('message', data.get('error'))}")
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
