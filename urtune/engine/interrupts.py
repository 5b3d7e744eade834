"""Which signal interrupted this run: set by the CLI's handler, read by the commands (for
the partial record's reason) and the engine, without either importing the CLI."""

from __future__ import annotations

import threading

__all__ = ["Interrupt", "INTERRUPT", "interrupted_by"]


class Interrupt:
    """What the interrupt handler knows: which signal came, how often, and when the arm's
    stop was delivered (drivers report it through `urtune.engine.driver.STOP_HOOKS`)."""

    def __init__(self) -> None:
        self.name = ""
        self.count = 0
        self.stopped = threading.Event()
        self.done = threading.Event()

    def reset(self) -> None:
        self.name, self.count = "", 0
        self.stopped = threading.Event()
        self.done = threading.Event()


#: The one interrupt state of this process.
INTERRUPT = Interrupt()


def interrupted_by() -> str:
    """The name of the signal that interrupted this run ('' when none did)."""
    return INTERRUPT.name
