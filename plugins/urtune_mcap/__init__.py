"""MCAP session recorder, log tools (info, recover) and offline analysis of sine tests.

`SessionLog` (the reader the replay driver uses) is loaded on first use, so importing the
package for the recorder does not load the reader, and the reverse."""

from __future__ import annotations

from typing import Any

from .recorder import LOG_FORMAT, LOG_PROFILE, McapRecorder

__all__ = ["McapRecorder", "LOG_PROFILE", "LOG_FORMAT", "SessionLog"]


def __getattr__(name: str) -> Any:
    if name == "SessionLog":
        from .log import SessionLog

        return SessionLog
    raise AttributeError(f"module 'urtune_mcap' has no attribute {name!r}")
