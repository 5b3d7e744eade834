"""Client-side zenoh queries shared by the remote driver and the `robots` command."""

from __future__ import annotations

from typing import Any

import anyio
import anyio.to_thread

from .keys import key, robot_from_key

__all__ = ["query", "discover"]


async def query(session: Any, key_expr: str, payload: bytes | None = None, *, timeout: float = 2.0,
                attachment: bytes | None = None) -> list[tuple[str, bytes, bool]]:
    """Run a zenoh get in a worker thread: (key, payload, ok) for every reply."""

    def run() -> list[tuple[str, bytes, bool]]:
        out = []
        for reply in session.get(key_expr, payload=payload, attachment=attachment, timeout=timeout):
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes(), True))
            else:
                out.append(("", reply.err.payload.to_bytes(), False))
        return out

    return await anyio.to_thread.run_sync(run)


async def discover(session: Any, pattern: str, *, timeout: float = 2.0) -> list[str]:
    """Robot IDs whose liveliness token matches `pattern` (e.g. `cell1/*`, `**`), sorted."""

    def run() -> list[str]:
        found = set()
        for reply in session.liveliness().get(key(pattern, "alive"), timeout=timeout):
            if reply.ok is not None:
                robot = robot_from_key(str(reply.ok.key_expr), "alive")
                if robot:
                    found.add(robot)
        return sorted(found)

    return await anyio.to_thread.run_sync(run)
