"""The bridge's tune service on `urtune/ID/tune`: start an edge tune, follow it, fetch and
collect its outcome and session log. Every request is authenticated with the lease key.

- `start {spec}` → `{"job": id}`: the experiment runs in the bridge's task group on the
  bridge's driver (`edge.run_job`); its events go out on `progress`, signed.
- `result {job}` → `{"job", "state": "running", "events": n}`, or the outcome JSON
  `{"job", "state": "done" | "failed", "result" | "error"}`.
- `collect {job}`: the station has the outcome; the edge may forget it (kept until then).
- `cancel {job}`: stop the tune (the engine stops the arm first).
- `jobs`: every job this bridge knows (`jobs.Job.summary`).
- `log {job, offset}`: up to `LOG_CHUNK` bytes of the job's session log from `offset`
  (raw bytes; attachment `{"offset", "size", "total"}`).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Protocol

import anyio

from urtune.errors import ConfigError
from urtune.messages import ExperimentEvent

from .edge import EdgeDriver, run_job
from .jobs import Job, JobStore
from .lease import Lease
from urtune_wire.protocol import TuneRequest, dumps


__all__ = ["TuneService", "BridgeHost", "LOG_CHUNK"]

LOG_CHUNK = 1 << 20


class BridgeHost(Protocol):
    """What the tune service uses of the bridge that hosts it (the bridge satisfies it; the
    service never imports the bridge module)."""

    robot: str
    driver: Any
    driver_info: Any
    counters: Any
    keys: Any
    epoch: Any
    state: Any
    paced: bool
    task_group: Any
    stopped_since_command: bool

    @property
    def lease(self) -> Lease | None: ...
    def log(self, message: str) -> None: ...
    def wake(self) -> None: ...
    def publish_progress(self, lease: Lease | None, body: dict[str, Any]) -> None: ...
    def publish_state(self, *args: Any, **kwargs: Any) -> Any: ...
    async def stop_arm(self, reason: str) -> bool: ...


class TuneService:
    """Edge tunes of one bridge: at most one at a time; outcomes kept until collected."""

    def __init__(self, bridge: BridgeHost, jobs_dir: Path | None, recorder: Callable[[Path], Any] | None) -> None:
        self.bridge = bridge
        self.store = JobStore(jobs_dir)
        self.recorder = recorder
        self.job: Job | None = None
        self._scope: anyio.CancelScope | None = None
        self._ended: anyio.Event | None = None
        self._cancel_reason = ""

    @property
    def busy(self) -> bool:
        """An edge tune is driving the robot."""
        return self.job is not None

    def summary(self) -> dict[str, Any]:
        pending = [j.id for j in self.store.jobs.values() if j.state != "running" and not j.collected]
        return {"running": self.job.id if self.job else None, "uncollected": pending}

    # -- requests ------------------------------------------------------------------
    async def on_query(self, query: Any, req: TuneRequest, lease: Lease, now: float) -> None:
        """A tune request, parsed and authenticated on arrival (`Bridge._admit_query`)."""
        b = self.bridge
        if lease is not b.lease:  # authenticated for a lease that has ended since
            b.counters["rejected_no_lease"] += 1
            query.reply_err(dumps({"error": "no_lease", "epoch": b.epoch, "message": "the lease ended; take it again"}))
            return
        lease.deadline = max(lease.deadline, now + lease.timeout)
        reply = lambda d: query.reply(b.keys["tune"], dumps(d))  # noqa: E731
        if req.op == "start":
            await self._start(query, lease, req.spec or {}, reply)
            return
        if req.op == "jobs":
            reply({"jobs": [j.summary() for j in self.store.jobs.values()]})
            return
        job = self.store.get(req.job)
        if job is None:
            query.reply_err(dumps({"error": "unknown_job", "message": f"no job {req.job!r} on this bridge"}))
            return
        if req.op == "result":
            out = self.store.outcome(job) if job.state != "running" else None
            if out is None:
                reply({"job": job.id, "state": job.state, "events": job.events, "collected": job.collected})
            else:
                query.reply(b.keys["tune"], out)
        elif req.op == "collect":
            if job.state == "running":
                query.reply_err(dumps({"error": "running", "message": f"job {job.id} is still running"}))
                return
            self.store.collect(job)
            reply({"job": job.id, "collected": True})
        elif req.op == "cancel":
            if job is self.job:
                await self.cancel(f"cancelled by {lease.client!r}")
            reply({"job": job.id, "state": job.state})
        elif req.op == "log":
            path = job.log_path
            if path is None or not path.exists():
                query.reply_err(dumps({"error": "no_log", "message": f"job {job.id} has no session log on this bridge"}))
                return
            total = path.stat().st_size
            with open(path, "rb") as fh:
                fh.seek(min(req.offset, total))
                chunk = fh.read(LOG_CHUNK)
            query.reply(b.keys["tune"], chunk, attachment=dumps({"offset": req.offset, "size": len(chunk), "total": total,
                                                                 "running": job.state == "running"}))

    async def _start(self, query: Any, lease: Lease, spec: dict[str, Any], reply: Callable[[dict[str, Any]], None]) -> None:
        b = self.bridge
        if self.job is not None:
            b.counters["rejected_busy"] += 1
            query.reply_err(dumps({"error": "busy", "message": f"edge tune {self.job.id} is running"}))
            return
        from urtune.spec import load_spec

        try:
            load_spec(dict(spec))  # refuse a bad spec now, with the field and the allowed range
        except ConfigError as exc:
            query.reply_err(dumps({"error": "bad_spec", "message": str(exc)[:2000]}))
            return
        job = self.store.create(spec, lease.client)
        self.job = job
        self._ended = anyio.Event()
        b.counters["jobs_started"] += 1
        b.stopped_since_command = True  # the tune commands the robot now, not the holder
        b.log(f"bridge: edge tune {job.id} started for {lease.client!r} (joint {spec.get('joint', 'default')})")
        b.task_group.start_soon(self._run, job, lease)
        reply({"job": job.id, "epoch": b.epoch})

    async def cancel(self, reason: str, *, wait: bool = False) -> None:
        """Cancel the running tune (its engine stops the arm); `wait` for it to end."""
        if self.job is None:
            return
        self._cancel_reason = self._cancel_reason or reason
        if self._scope is not None:
            self._scope.cancel()
        if wait and self._ended is not None:
            with anyio.move_on_after(30):
                await self._ended.wait()

    # -- the tune ------------------------------------------------------------------
    async def _run(self, job: Job, lease: Lease) -> None:
        b = self.bridge
        assert b.driver_info is not None and b.state is not None

        def on_event(ev: ExperimentEvent) -> None:
            job.events += 1
            try:
                b.publish_progress(b.lease or lease, {"job": job.id, "event": ev.to_dict()})
            except Exception:  # a lost event is cosmetic; the outcome is kept
                pass

        driver = EdgeDriver(b.driver, b.driver_info, b.state, b.publish_state, paced=b.paced)
        taps = []
        if self.recorder is not None and job.log_path is not None:
            try:
                taps.append(self.recorder(job.log_path))
            except Exception as exc:
                b.log(f"bridge: edge tune {job.id}: not recorded ({exc})")
        meta = {"command": "edge tune", "robot": b.robot, "job": job.id, "client": job.client, "driver": b.driver_info.name}
        body: dict[str, Any] | None = None
        try:
            with anyio.CancelScope() as scope:
                self._scope = scope
                try:
                    body = await run_job(driver, job.spec, events=on_event, taps=taps, metadata=meta)
                except Exception as exc:  # a bug, not the robot: the bridge serves on
                    body = {"error": {"type": "DriverError", "stopped": await b.stop_arm("edge tune failed"),
                                      "message": f"internal error in the edge tune: {type(exc).__name__}: {exc}"}}
            if body is None:  # cancelled: the engine stopped the arm; make sure, and say so
                reason = self._cancel_reason or "cancelled"
                stopped = await b.stop_arm(f"edge tune {job.id} cancelled: {reason}")
                body = {"error": {"type": "ExperimentAborted", "stopped": stopped, "message": f"edge tune cancelled: {reason}"}}
        finally:
            if body is None:  # the bridge itself is leaving (its driver is stopped on the way out)
                body = {"error": {"type": "ExperimentAborted", "stopped": True,
                                  "message": "the bridge was shut down during the edge tune; the driver was stopped"}}
            state = "done" if "result" in body else "failed"
            self.store.finish(job, state, body)
            b.counters["jobs_done" if state == "done" else "jobs_failed"] += 1
            b.log(f"bridge: edge tune {job.id} {state}" + (f": {body['error']['message']}" if state == "failed" else ""))
            try:
                b.publish_progress(b.lease or lease, {"job": job.id, "done": state, "t": time.time()})
            except Exception:
                pass
            self.job, self._scope, self._cancel_reason = None, None, ""
            if self._ended is not None:
                self._ended.set()
            b.wake()
