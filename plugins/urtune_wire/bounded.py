"""The zenoh wire's bounds on what a bridge or a remote driver parses, per kind of message
(parsed with the core's bounded parser, `urtune.bounded`: size, nesting depth, number
length; docs/network.md#hardened-parsing)."""

from __future__ import annotations

from urtune.bounded import Limits, depth, loads, loads_object

__all__ = ["Limits", "loads", "loads_object", "depth", "COMMAND", "QUERY", "REPLY", "RESULT"]

#: commands and attachments (a JointCommand is ~200 bytes)
COMMAND = Limits(16 * 1024, 8)
#: query payloads: lease requests, truth requests, tune requests (a TuneSpec is ~1 KB)
QUERY = Limits(256 * 1024, 16)
#: replies and publications a client receives (states, status, errors, events)
REPLY = Limits(4 * 1024 * 1024, 32)
#: a whole TuneResult (records of every phase: a few MB at 500 Hz)
RESULT = Limits(256 * 1024 * 1024, 32)
