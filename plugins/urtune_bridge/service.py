"""The bridge's tune service on `urtune/ID/tune`: start an edge tune, follow it, fetch and
collect its outcome and session log. Every request is authenticated with the lease key.

- `start {spec}` → `{"job": id, "owner_key": hex}`: the experiment runs in the bridge's
  task group on the bridge's driver (`edge.run_job`); its events go out on `progress`,
  signed. The owner key goes to the starting station only (a signed query reply).
- `result {job}` → `{"job", "state": "running", "events": n}`, or the outcome JSON
  `{"job", "state": "done" | "failed", "result" | "error"}`.
- `collect {job}`: the station has the outcome; the edge may forget it (kept until then).
- `cancel {job}`: stop the tune (the engine stops the arm first).
- `jobs`: the jobs the asker owns (`jobs.Job.summary`), and how many others there are.
- `log {job, offset}`: up to `LOG_CHUNK` bytes of the job's session log from `offset`
  (raw bytes; signed metadata `{"offset", "size", "total"}`).

A read-only (`jobs`) lease — which a bridge without `--allow-commands` grants too — may
list, read, fetch the log of and collect jobs, not start or cancel one.

A job belongs to the station that started it: `result`, `collect`, `cancel` and `log`
need the owner's proof (`auth.owner_proof`, bound to the current lease), `jobs` lists
only what the asker proves it owns — unless the bridge runs with `share_jobs`. Every
reply is signed (`bridge.SignedQuery`); a disk that fails becomes an error reply, never a
crash, and a finished outcome the disk refused stays in memory until collected.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any, Awaitable, Callable, Protocol

import anyio
import anyio.to_thread

from urtune.errors import ConfigError
from urtune.messages import ExperimentEvent

from .edge import EdgeDriver, run_job
from .jobs import Job, JobStore, StorageError
from .lease import Lease
from urtune_wire.auth import check_owner_proof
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
    lockstep: bool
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

    def __init__(self, bridge: BridgeHost, jobs_dir: Path | None, recorder: Callable[[Path], Any] | None, *,
                 share_jobs: bool = False, max_jobs: int | None = None, max_bytes: int | None = None) -> None:
        self.bridge = bridge
        bounds = {k: v for k, v in (("max_jobs", max_jobs), ("max_bytes", max_bytes)) if v is not None}
        self.store = JobStore(jobs_dir, log=bridge.log, **bounds)
        self.share_jobs = share_jobs
        self.recorder = recorder
        self.job: Job | None = None
        self._scope: anyio.CancelScope | None = None
        self._ended: anyio.Event | None = None
        self._cancel_reason = ""
        self._thread_cancel: threading.Event | None = None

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
        if lease.read_only and req.op in ("start", "cancel"):  # a jobs lease reads and collects, moves nothing
            query.reply_err(dumps({"error": "read_only", "epoch": b.epoch, "message": f"a jobs lease cannot {req.op} "
                                   "an edge tune: take the commander lease (the bridge needs --allow-commands)"}))
            return
        if req.op == "start":
            await self._start(query, lease, req.spec or {}, reply)
            return
        if req.op == "jobs":
            mine = [j for j in self.store.jobs.values()
                    if self.share_jobs or self._owns(j, lease, "jobs", (req.proofs or {}).get(j.id))]
            reply({"jobs": [j.summary() for j in mine], "others": len(self.store.jobs) - len(mine),
                   "shared": self.share_jobs})
            return
        job = self.store.get(req.job)
        if job is None or not (self.share_jobs or self._owns(job, lease, req.op, req.proof)):
            query.reply_err(dumps({"error": "unknown_job", "message": f"no job {req.job!r} of yours on this bridge "
                                   "(unknown, or started by another station: only it may read or collect it)"}))
            return
        try:
            await self._on_job(query, req, job, lease, reply)
        except OSError as exc:  # the disk: an error reply, the outcome (if in memory) still kept
            b.log(f"bridge: job {job.id}: {req.op} failed on the jobs directory ({exc})")
            query.reply_err(dumps({"error": "storage", "message": f"job {job.id}: the bridge cannot read its jobs "
                                   f"directory ({exc.strerror or exc}); the outcome stays there until it can"}))

    def _owns(self, job: Job, lease: Lease, op: str, proof: Any) -> bool:
        """Whether the asker proved it holds `job`'s owner key (under this lease)."""
        if not job.owner_key:
            return False  # a job stored by a bridge without owner keys: only with share_jobs
        try:
            key = bytes.fromhex(job.owner_key)
        except ValueError:
            return False
        return check_owner_proof(key, self.bridge.robot, lease.id, op, job.id, proof)

    async def _on_job(self, query: Any, req: TuneRequest, job: Job, lease: Lease, reply: Callable[[dict[str, Any]], None]) -> None:
        b = self.bridge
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
            with open(path, "rb") as fh:  # noqa: ASYNC230  (one chunk of a local log; the page cache answers)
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
        import secrets

        owner_key = secrets.token_hex(32)
        try:
            job = self.store.create(spec, lease.client, owner_key)
        except StorageError as exc:  # nothing started, nothing moved
            b.log(f"bridge: edge tune refused: {exc}")
            query.reply_err(dumps({"error": "storage", "message": str(exc)[:2000]}))
            return
        self.job = job
        self._ended = anyio.Event()
        b.counters["jobs_started"] += 1
        b.stopped_since_command = True  # the tune commands the robot now, not the holder
        b.log(f"bridge: edge tune {job.id} started for {lease.client!r} (joint {spec.get('joint', 'default')})")
        b.task_group.start_soon(self._run, job, lease)
        reply({"job": job.id, "epoch": b.epoch, "owner_key": owner_key})

    async def cancel(self, reason: str, *, wait: bool = False) -> None:
        """Cancel the running tune (its engine stops the arm); `wait` for it to end."""
        if self.job is None:
            return
        self._cancel_reason = self._cancel_reason or reason
        if self._thread_cancel is not None:
            self._thread_cancel.set()
        if self._scope is not None:
            self._scope.cancel()
        if wait and self._ended is not None:
            with anyio.move_on_after(30):
                await self._ended.wait()

    # -- the tune ------------------------------------------------------------------
    async def _off_loop(self, run: Callable[[], Awaitable[dict[str, Any]]]) -> dict[str, Any] | None:
        """Run a virtual-time tune in a worker thread with its own event loop, so the serving
        loop keeps answering while it computes. Cancelling (the station's cancel, a lapsed
        lease, the bridge leaving) cancels it there — its engine stops the arm — and waits for
        it to end before going on; None when it was cancelled."""
        cancel, finished = threading.Event(), threading.Event()
        box: dict[str, Any] = {}

        async def inner() -> None:
            async with anyio.create_task_group() as tg:
                async def watch() -> None:
                    while not cancel.is_set():
                        await anyio.sleep(0.01)
                    tg.cancel_scope.cancel()

                tg.start_soon(watch)
                box["body"] = await run()
                tg.cancel_scope.cancel()

        def work() -> None:
            try:
                anyio.run(inner)
            except BaseException as exc:  # handed to the serving loop, raised there
                box["exc"] = exc
            finally:
                finished.set()

        self._thread_cancel = cancel
        try:
            await anyio.to_thread.run_sync(work, abandon_on_cancel=True)
        except BaseException:
            cancel.set()
            with anyio.CancelScope(shield=True):  # the tune stops the arm in its thread: wait for that
                while not finished.is_set():
                    await anyio.sleep(0.005)
            raise
        finally:
            self._thread_cancel = None
        if "exc" in box:
            raise box["exc"]
        return box.get("body")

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
        aborted: dict[str, Any] = {}  # the engine's partial record when the tune is cancelled
        try:
            with anyio.CancelScope() as scope:
                self._scope = scope
                try:
                    run = lambda: run_job(driver, job.spec, events=on_event, taps=taps, metadata=meta,  # noqa: E731
                                          on_abort=aborted.update)
                    # virtual time never waits: in the serving loop it would hold every request
                    # (results, renewals behind it, the lease watchdog) until it ended
                    body = await (self._off_loop(run) if b.lockstep else run())
                except Exception as exc:  # a bug, not the robot: the bridge serves on
                    body = {"error": {"type": "DriverError", "stopped": await b.stop_arm("edge tune failed"),
                                      "message": f"internal error in the edge tune: {type(exc).__name__}: {exc}"}}
            if body is None:  # cancelled: the engine stopped the arm; make sure, and say so
                reason = self._cancel_reason or "cancelled"
                stopped = await b.stop_arm(f"edge tune {job.id} cancelled: {reason}")
                body = {"error": {"type": "ExperimentAborted", "stopped": stopped,
                                  "message": f"edge tune cancelled: {reason}"}}
                partial = {k: v for k, v in aborted.items() if k not in ("aborted", "stopped")}
                if partial:
                    body["error"]["partial"] = partial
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
