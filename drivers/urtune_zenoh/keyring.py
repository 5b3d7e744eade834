"""The station's keys to the edge tunes it started: a job's owner key, issued by the bridge
in the (signed, querier-only) start reply, proves later that this station may read,
fetch the log of or collect that job (`urtune_wire.auth.owner_proof`).

Kept in a small JSON file per robot (`$XDG_STATE_HOME/urtune/edge-jobs/<robot>.json`,
mode 0600, written atomically), so a station that crashed mid-tune can still collect its
outcome with `urtune jobs`. A file that cannot be written leaves the keys in memory for
the run, with a warning; the newest `MAX_KEYS` jobs are kept.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Callable

from urtune_wire.auth import owner_proof

__all__ = ["Keyring", "default_path", "MAX_KEYS"]

#: jobs remembered per robot (the oldest are forgotten first)
MAX_KEYS = 256
_HEX = re.compile(r"^[0-9a-f]{64}$")


def default_path(robot: str) -> Path:
    """Where a station keeps the owner keys of its edge tunes of `robot`."""
    base = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
    return base / "urtune" / "edge-jobs" / (robot.replace("/", "_") + ".json")


class Keyring:
    """Owner keys (job id → hex key) of one robot's edge tunes started from this station."""

    def __init__(self, path: Path, robot: str, warn: Callable[[str], None]) -> None:
        self.path, self.robot, self.warn = path, robot, warn
        self.keys: dict[str, str] = {}
        try:
            raw = path.read_bytes()
            if len(raw) < (1 << 20):
                d = json.loads(raw)
                if isinstance(d, dict):
                    self.keys = {k: v for k, v in d.items() if isinstance(k, str) and isinstance(v, str) and _HEX.match(v)}
        except FileNotFoundError:
            pass
        except (OSError, ValueError, RecursionError) as exc:
            warn(f"edge job keys {path}: unreadable ({exc}); jobs started earlier cannot be read from here")

    def add(self, job: str, key: str) -> None:
        """Remember `job`'s owner key (on disk when possible)."""
        self.keys[job] = key
        while len(self.keys) > MAX_KEYS:
            self.keys.pop(next(iter(self.keys)))
        tmp = self.path.with_suffix(".tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as fh:
                json.dump(self.keys, fh)
            os.replace(tmp, self.path)
        except OSError as exc:
            self.warn(f"edge job keys {self.path}: cannot be written ({exc.strerror or exc}); the key of job {job} is "
                      "kept for this run only: collect its outcome from this process")

    def proof(self, lease: str, op: str, job: str) -> str:
        """This station's proof that it owns `job` (empty when it holds no key for it)."""
        key = self.keys.get(job)
        return owner_proof(bytes.fromhex(key), self.robot, lease, op, job) if key else ""

    def proofs(self, lease: str) -> dict[str, str]:
        """Proofs of every job held, for the `jobs` listing."""
        return {job: owner_proof(bytes.fromhex(k), self.robot, lease, "jobs", job) for job, k in self.keys.items()}
