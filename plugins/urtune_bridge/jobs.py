"""The edge's job store: every tune the bridge ran, its outcome kept until collected.

With a directory, each job lives in `<dir>/<job>/`: `job.json` (spec, client, owner key,
state, times), `outcome.json` (the TuneResult, or the error with its partial record) and
`session.mcap` (the session log, when the recorder plugin is installed). A restarted
bridge finds uncollected outcomes there again, so a result is never lost: it stays until
the station collects it. Without a directory outcomes live in memory only, for the
bridge's lifetime.

The disk may fail at any time (full, read-only, gone): creating a job then fails with
`StorageError` (the start is refused, nothing moves); anything after that never raises —
a finished outcome the disk would not take stays in memory until it is collected.

Bounded: at most `max_jobs` jobs and `max_bytes` on disk. Room is made by dropping the
oldest *collected* jobs first (their files go); uncollected outcomes are never dropped,
so when only they are left a new start is refused (`StoreFull`) until some are collected.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from urtune.errors import ConfigError
from urtune_wire.protocol import dumps

__all__ = ["Job", "JobStore", "JOB_STATES", "StorageError", "StoreFull", "MAX_JOBS", "MAX_BYTES"]

JOB_STATES = ("running", "done", "failed")
#: default bounds of a bridge's stored jobs
MAX_JOBS = 200
MAX_BYTES = 2 << 30


class StorageError(RuntimeError):
    """The jobs directory refused a write needed to start a job."""


class StoreFull(StorageError):
    """The store is at its bounds with uncollected outcomes only."""


@dataclass
class Job:
    """One edge tune."""

    id: str
    spec: dict[str, Any]
    client: str
    started: float = field(default_factory=time.time)
    state: str = "running"
    finished: float | None = None
    collected: bool = False
    dir: Path | None = None
    outcome: bytes | None = None  # JSON {"job", "state", "result" | "error"} once finished
    events: int = 0
    owner_key: str = ""  # hex; proves ownership (issued to the starting station only)
    on_disk: bool = False  # the outcome is safely in outcome.json
    size: int = 0  # bytes on disk (outcome and log), known once finished
    disk_error: str = ""  # the last write that failed, if any

    def summary(self) -> dict[str, Any]:
        d = {"job": self.id, "state": self.state, "client": self.client, "started": self.started,
             "finished": self.finished, "collected": self.collected, "events": self.events,
             "joint": self.spec.get("joint"), "log": self.has_log()}
        if self.disk_error:
            d["disk_error"] = self.disk_error
        return d

    def has_log(self) -> bool:
        try:
            return bool(self.log_path and self.log_path.exists())
        except OSError:
            return False

    @property
    def log_path(self) -> Path | None:
        return None if self.dir is None else self.dir / "session.mcap"


class JobStore:
    """The jobs of one bridge, on disk when given a directory."""

    def __init__(self, root: Path | None = None, *, max_jobs: int = MAX_JOBS, max_bytes: int = MAX_BYTES,
                 log: Callable[[str], None] | None = None) -> None:
        self.root = root
        self.max_jobs, self.max_bytes = max_jobs, max_bytes
        self.log = log or (lambda _msg: None)
        self.jobs: dict[str, Job] = {}
        if root is not None:
            try:
                root.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise ConfigError(f"--jobs-dir {root}: cannot create it ({exc.strerror or exc})") from None
            if not root.is_dir():
                raise ConfigError(f"--jobs-dir {root}: not a directory")
            self._load()

    def _load(self) -> None:
        assert self.root is not None
        try:
            metas = sorted(self.root.glob("*/job.json"))
        except OSError as exc:
            self.log(f"bridge: jobs directory unreadable ({exc}); starting with no stored jobs")
            return
        for meta in metas:
            try:
                d = json.loads(meta.read_text())
                job = Job(str(d["job"]), dict(d.get("spec") or {}), str(d.get("client", "")), float(d["started"]),
                          str(d["state"]), d.get("finished"), bool(d.get("collected")), meta.parent,
                          owner_key=str(d.get("owner_key", "")))
                job.on_disk = (meta.parent / "outcome.json").exists()
                job.size = _du(meta.parent)
            except (OSError, ValueError, KeyError, TypeError, RecursionError):
                continue
            if job.state == "running":  # the bridge died during it: the arm was stopped by its watchdog
                job.state, job.finished = "failed", job.finished or _mtime(meta)
                job.outcome = dumps({"job": job.id, "state": "failed", "error": {
                    "type": "ExperimentAborted", "stopped": False,
                    "message": "the bridge ended during this tune (crash or kill); its log is kept"}})
                self._save(job)
            self.jobs[job.id] = job

    # -- bounds ----------------------------------------------------------------------
    def used_bytes(self) -> int:
        return sum(j.size for j in self.jobs.values())

    def _make_room(self) -> None:
        """Drop the oldest collected jobs until one more fits; StoreFull if only uncollected
        ones (or a running one) are left and the store is still at a bound."""
        def full() -> bool:
            return len(self.jobs) >= self.max_jobs or self.used_bytes() >= self.max_bytes

        for job in sorted((j for j in self.jobs.values() if j.collected), key=lambda j: j.finished or j.started):
            if not full():
                return
            self.drop(job)
        if full():
            n = sum(1 for j in self.jobs.values() if not j.collected)
            raise StoreFull(f"the bridge's job store is full ({len(self.jobs)} jobs, {self.used_bytes() / 1e6:.1f} MB; "
                            f"bounds {self.max_jobs} jobs, {self.max_bytes / 1e6:.0f} MB) with {n} uncollected outcomes: "
                            "collect them (`urtune --driver zenoh --robot ID jobs --collect JOB`) to make room")

    def drop(self, job: Job) -> None:
        """Forget a job and remove its files (a collected one: room for new jobs)."""
        self.jobs.pop(job.id, None)
        if job.dir is not None:
            shutil.rmtree(job.dir, ignore_errors=True)
        self.log(f"bridge: dropped collected job {job.id} to make room")

    # -- life of a job ---------------------------------------------------------------
    def create(self, spec: dict[str, Any], client: str, owner_key: str = "") -> Job:
        """A new running job; StorageError (nothing started) if its directory cannot be made."""
        self._make_room()
        job = Job(secrets.token_hex(8), spec, client, owner_key=owner_key)
        if self.root is not None:
            job.dir = self.root / job.id
            try:
                job.dir.mkdir(parents=True)
                _write(job.dir / "job.json", self._meta(job))
            except OSError as exc:
                shutil.rmtree(job.dir, ignore_errors=True)
                raise StorageError(f"the bridge cannot store a job in {self.root} ({exc.strerror or exc}); "
                                   "nothing was started") from None
        self.jobs[job.id] = job
        return job

    def finish(self, job: Job, state: str, body: dict[str, Any]) -> None:
        """Keep the outcome (`body` is {"result": ...} or {"error": ...}): in memory at once,
        then on disk; a disk that refuses leaves it in memory (never raises)."""
        job.state, job.finished = state, time.time()
        try:
            job.outcome = dumps({"job": job.id, "state": state, **body})
        except (TypeError, ValueError) as exc:  # a partial record JSON cannot carry (a NaN): the outcome without it
            err = dict(body.get("error") or {"type": "DriverError", "message": "edge tune failed"})
            err.pop("partial", None)
            err["message"] = f"{err.get('message', '')} (its partial record could not be kept: {exc})"
            job.state = state = "failed"
            job.outcome = dumps({"job": job.id, "state": state, "error": err})
        self._save(job)
        if job.dir is not None:
            job.size = _du(job.dir)

    def outcome(self, job: Job) -> bytes | None:
        """The finished outcome (memory first, else outcome.json); None while running.
        OSError if it is only on a disk that cannot be read now."""
        if job.outcome is None and job.dir is not None and job.on_disk:
            job.outcome = (job.dir / "outcome.json").read_bytes()
        return job.outcome

    def collect(self, job: Job) -> None:
        """The station has the outcome: mark it (it may be dropped later to make room); the
        memory copy is freed only when the outcome is safely on disk."""
        job.collected = True
        self._save(job)
        if job.dir is not None and job.on_disk:
            job.outcome = None

    def get(self, job_id: str) -> Job | None:
        return self.jobs.get(job_id)

    def running(self) -> Job | None:
        return next((j for j in self.jobs.values() if j.state == "running"), None)

    # -- disk ------------------------------------------------------------------------
    @staticmethod
    def _meta(job: Job) -> bytes:
        return dumps({"job": job.id, "spec": job.spec, "client": job.client, "started": job.started, "state": job.state,
                      "finished": job.finished, "collected": job.collected, "owner_key": job.owner_key})

    def _save(self, job: Job) -> None:
        """Write what changed; a failure is remembered on the job and logged, never raised."""
        if job.dir is None:
            return
        try:
            if job.outcome is not None and not job.on_disk:
                _write(job.dir / "outcome.json", job.outcome)
                job.on_disk = True
            _write(job.dir / "job.json", self._meta(job))
            job.disk_error = ""
        except OSError as exc:
            job.disk_error = f"{type(exc).__name__}: {exc.strerror or exc}"
            self.log(f"bridge: job {job.id}: the jobs directory refused a write ({job.disk_error}); "
                     + ("its outcome is kept in memory until collected" if job.outcome is not None and not job.on_disk
                        else "its record on disk is stale"))


def _write(path: Path, data: bytes) -> None:
    """Write atomically (a crash leaves the old file or the new one, never half of one); on
    failure the temporary file is removed and the error raised."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise


def _du(directory: Path) -> int:
    """Bytes of the files in a job directory (0 when it cannot be read)."""
    total = 0
    try:
        for p in directory.iterdir():
            try:
                total += p.stat().st_size
            except OSError:
                pass
    except OSError:
        return 0
    return total


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:
        return time.time()
