"""Key expressions of a bridged robot: `urtune/<robot>/<leaf>`, and robot-ID checks.

A robot ID is one or more `/`-separated chunks of letters, digits, `_`, `-` and `.`
(e.g. `cell1/r2`). A *pattern* may also use zenoh's wildcards `*` (one chunk) and `**`
(any number of chunks) to name a fleet (`cell1/*`).
"""

from __future__ import annotations

import re

from urtune.errors import ConfigError

__all__ = ["PREFIX", "LEAVES", "key", "validate_robot", "is_pattern", "robot_from_key", "bridge_token", "bridge_from_token"]

PREFIX = "urtune"

#: The keys a bridge serves under `urtune/<robot>/`, and what each carries.
LEAVES: dict[str, str] = {
    "state": "JointState JSON, published every cycle (attachment {seq, epoch}, signed while leased)",
    "command": "JointCommand JSON from the lease holder (attachment: an AuthTag, MAC with the lease key)",
    "info": "queryable: the driver's DriverInfo JSON",
    "status": "queryable: bridge mode, lease holder and counters (JSON)",
    "lease": "queryable: acquire / renew / stop / release the commander lease",
    "truth": "queryable: the driver's true_response (drivers with 'truth')",
    "tune": "queryable: the edge tune service (start a tune, fetch its result and session log)",
    "progress": "experiment events of edge tunes, published to the lease holder (signed)",
    "error": "errors the bridge reports to clients (JSON)",
    "alive": "liveliness token, present while the bridge serves",
    "bridge": "liveliness token bridge/<run id> of every bridge serving the ID (two of them: a duplicate ID)",
}

_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")


def key(robot: str, leaf: str) -> str:
    """The key expression of one leaf of one robot (or robot pattern)."""
    if leaf not in LEAVES:
        raise ValueError(f"unknown leaf {leaf!r}")
    return f"{PREFIX}/{robot}/{leaf}"


def validate_robot(robot: str, *, pattern: bool = False) -> str:
    """Check a robot ID (or, with `pattern`, a wildcard pattern); ConfigError says why."""
    if not isinstance(robot, str) or not robot:
        raise ConfigError("robot: a robot ID is required (e.g. --robot cell1/r1)")
    chunks = robot.split("/")
    for c in chunks:
        if pattern and c in ("*", "**"):
            continue
        if not _CHUNK.match(c):
            allowed = "letters, digits, '_', '-', '.'" + (", or a whole chunk '*' / '**'" if pattern else "")
            raise ConfigError(f"robot: bad chunk {c!r} in {robot!r} (chunks separated by '/'; allowed: {allowed})")
    if chunks[-1] in LEAVES:
        raise ConfigError(f"robot: {robot!r} may not end in a reserved word ({', '.join(LEAVES)})")
    return robot


def is_pattern(robot: str) -> bool:
    """True when the robot ID uses a wildcard and names possibly several robots."""
    return any(c in ("*", "**") for c in robot.split("/"))


def bridge_token(robot: str, epoch: str) -> str:
    """The liveliness token a bridge run announces itself with: `urtune/<robot>/bridge/<run>`."""
    return f"{key(robot, 'bridge')}/{epoch}"


def bridge_from_token(key_expr: str) -> tuple[str, str] | None:
    """(robot, bridge run) of a `bridge_token` key, or None if the key is not one."""
    head, _, epoch = key_expr.rpartition("/")
    robot = robot_from_key(head, "bridge")
    return (robot, epoch) if robot and epoch else None


def robot_from_key(key_expr: str, leaf: str) -> str | None:
    """The robot ID in `urtune/<robot>/<leaf>`, or None if the key is not of that form."""
    head, tail = f"{PREFIX}/", f"/{leaf}"
    if key_expr.startswith(head) and key_expr.endswith(tail) and len(key_expr) > len(head) + len(tail):
        return key_expr[len(head) : -len(tail)]
    return None
