"""One station's lease on a bridge: who holds it, until when, and the keys its commands are
verified with and the bridge's replies signed with."""

from __future__ import annotations

from dataclasses import dataclass

from urtune_wire.auth import Signer, Verifier

__all__ = ["Lease"]


@dataclass
class Lease:
    """A held lease: its id and key, the holder's name, the timeout and the times it runs by, and
    whether it is a read-only (`jobs`) lease."""

    id: str
    key: bytes
    client: str
    timeout: float
    deadline: float
    last_command: float
    verifier: Verifier
    signer: Signer
    #: a `jobs` lease: it reads and collects edge tunes, and commands nothing — no command,
    #: no tune started, and its end stops nothing (nothing was moved under it)
    read_only: bool = False
