"""Warnings the remote driver gives the user: on stderr, one line each (a driver has no
other channel to the terminal)."""

from __future__ import annotations

import sys

__all__ = ["warn"]


def warn(message: str) -> None:
    """`urtune: warning: <message>` on stderr; nothing if stderr is gone."""
    try:
        sys.stderr.write(f"urtune: warning: {message}\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
