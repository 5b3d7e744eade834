"""The edge's job store: every tune the bridge ran, its outcome kept until collected.

With a directory, each job lives in `<dir>/<job>/`: `job.json` (spec, client, state,
times), `outcome.json` (the TuneResult, or the error with its partial record) and
`session.mcap` (the session log, when the recorder plugin is installed). A restarted
bridge finds uncollected outcomes there again, so a result is never lost: it stays until
the station collects it (collecting marks it; the files are kept). Without a directory
outcomes live in memory only, for the bridge's lifetime.
"""

from __future__ import annotations

import json
import os
import secrets
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from urtune_wire.protocol import dumps

__all__ = ["Job", "JobStore", "JOB_STATES"]

JOB_STATES = ("running", "done", "failed")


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

    def summary(self) -> dict[str, Any]:
        return {"job": self.id, "state": self.state, "client": self.client, "started": self.started,
                "finished": self.finished, "collected": self.collected, "events": self.events,
                "joint": self.spec.get("joint"), "log": bool(self.log_path and self.log_path.exists())}

    @property
    def log_path(self) -> Path | None:
        return None if self.dir is None else self.dir / "session.mcap"


class JobStore:
    """The jobs of one bridge, on disk when given a directory."""

    def __init__(self, root: Path | None = None) -> None:
        self.root = root
        self.jobs: dict[str, Job] = {}
        if root is not None:
            root.mkdir(parents=True, exist_ok=True)
            self._load()

    def _load(self) -> None:
        assert self.root is not None
        for meta in sorted(self.root.glob("*/job.json")):
            try:
                d = json.loads(meta.read_text())
                job = Job(str(d["job"]), dict(d.get("spec") or {}), str(d.get("client", "")), float(d["started"]),
                          str(d["state"]), d.get("finished"), bool(d.get("collected")), meta.parent)
            except (OSError, ValueError, KeyError, TypeError):
                continue
            if job.state == "running":  # the bridge died during it: the arm was stopped by its watchdog
                job.state, job.finished = "failed", job.finished or meta.stat().st_mtime
                job.outcome = dumps({"job": job.id, "state": "failed", "error": {
                    "type": "ExperimentAborted", "stopped": False,
                    "message": "the bridge ended during this tune (crash or kill); its log is kept"}})
                self._save(job)
            self.jobs[job.id] = job

    def create(self, spec: dict[str, Any], client: str) -> Job:
        job = Job(secrets.token_hex(8), spec, client)
        if self.root is not None:
            job.dir = self.root / job.id
            job.dir.mkdir(parents=True)
            self._save(job)
        self.jobs[job.id] = job
        return job

    def finish(self, job: Job, state: str, body: dict[str, Any]) -> None:
        """Keep the outcome: `body` is {"result": ...} or {"error": ...}."""
        job.state, job.finished = state, time.time()
        job.outcome = dumps({"job": job.id, "state": state, **body})
        self._save(job)

    def outcome(self, job: Job) -> bytes | None:
        if job.outcome is None and job.dir is not None and (job.dir / "outcome.json").exists():
            job.outcome = (job.dir / "outcome.json").read_bytes()
        return job.outcome

    def collect(self, job: Job) -> None:
        job.collected = True
        self._save(job)
        if job.dir is not None:
            job.outcome = None  # on disk still; memory freed

    def get(self, job_id: str) -> Job | None:
        return self.jobs.get(job_id)

    def running(self) -> Job | None:
        return next((j for j in self.jobs.values() if j.state == "running"), None)

    def _save(self, job: Job) -> None:
        if job.dir is None:
            return
        if job.outcome is not None and not (job.dir / "outcome.json").exists():
            _write(job.dir / "outcome.json", job.outcome)
        meta = {"job": job.id, "spec": job.spec, "client": job.client, "started": job.started, "state": job.state,
                "finished": job.finished, "collected": job.collected}
        _write(job.dir / "job.json", dumps(meta))


def _write(path: Path, data: bytes) -> None:
    """Write atomically (a crash leaves the old file or the new one, never half of one)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
