"""Serve any driver over zenoh: a bridge on the cell computer, tuned from a station."""

from .bridge import COUNTERS, Bridge
from urtune_wire.keys import key, validate_robot
from urtune_wire.session import DEFAULT_ENDPOINT, SessionOptions

__all__ = ["Bridge", "COUNTERS", "SessionOptions", "DEFAULT_ENDPOINT", "key", "validate_robot"]
