"""Async RTDE client on anyio TCP: negotiation, recipes, start/pause, data packages.

`RtdeClient.receive()` returns the newest data package waiting (older ones that piled up
are counted in `skipped`, because a late command is worse than a dropped sample); control
replies are matched to requests; text messages are kept in `messages`.
"""

from __future__ import annotations

import socket
from collections import deque
from typing import Any, Sequence

import anyio
from anyio.abc import SocketAttribute, SocketStream

from . import protocol as p
from .protocol import PackageType as T, RtdeProtocolError, Recipe

__all__ = ["RtdeClient", "RtdeSetupError"]


class RtdeSetupError(RtdeProtocolError):
    """The controller refused a recipe (NOT_FOUND, IN_USE, bad frequency) or a request."""


class RtdeClient:
    """One RTDE connection (protocol version 2)."""

    def __init__(self, host: str, port: int = 30004, *, timeout: float = 2.0) -> None:
        self.host, self.port, self.timeout = host, port, timeout
        self.stream: SocketStream | None = None
        self.reader = p.PackageReader()
        self.version: tuple[int, int, int, int] | None = None
        self.output: Recipe | None = None
        self.inputs: dict[int, Recipe] = {}
        self.messages: deque[tuple[str, str, int]] = deque(maxlen=100)
        self.skipped = 0
        self.late = 0
        self.received = 0
        self._pending: deque[tuple[int, bytes]] = deque()
        self.started = False

    # -- connection ----------------------------------------------------------------
    async def connect(self) -> None:
        try:
            with anyio.fail_after(self.timeout):
                self.stream = await anyio.connect_tcp(self.host, self.port)
        except (OSError, TimeoutError) as exc:
            raise RtdeProtocolError(f"RTDE {self.host}:{self.port}: cannot connect ({exc or 'timed out'})") from None
        sock = self.stream.extra(SocketAttribute.raw_socket)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    async def aclose(self) -> None:
        if self.stream is not None:
            with anyio.CancelScope(shield=True):
                try:
                    await self.stream.aclose()
                except Exception:
                    pass
            self.stream = None
        self.started = False

    async def send(self, ptype: int, payload: bytes = b"") -> None:
        await self.send_raw(p.encode(ptype, payload))

    async def send_raw(self, data: bytes) -> None:
        if self.stream is None:
            raise RtdeProtocolError("RTDE: not connected")
        try:
            await self.stream.send(data)
        except (anyio.BrokenResourceError, anyio.ClosedResourceError, OSError) as exc:
            raise RtdeProtocolError(f"RTDE connection lost while sending ({exc or 'closed'})") from None

    async def _fill(self) -> None:
        """Receive once and parse whatever complete packages arrived."""
        if self.stream is None:
            raise RtdeProtocolError("RTDE: not connected")
        try:
            data = await self.stream.receive(65536)
        except (anyio.EndOfStream, anyio.BrokenResourceError, anyio.ClosedResourceError, OSError) as exc:
            self.reader.eof()
            raise RtdeProtocolError(f"RTDE connection closed by the controller ({type(exc).__name__})") from None
        for ptype, payload in self.reader.feed(data):
            if ptype == T.TEXT_MESSAGE:
                self.messages.append(p.decode_text_message(payload))
            else:
                self._pending.append((ptype, payload))

    async def _reply(self, ptype: int, what: str) -> bytes:
        """The next package of type `ptype` (data packages arriving meanwhile are dropped)."""
        with anyio.move_on_after(self.timeout):
            while True:
                while self._pending:
                    t, payload = self._pending.popleft()
                    if t == ptype:
                        return payload
                    if t != T.DATA_PACKAGE:
                        raise RtdeProtocolError(f"RTDE: unexpected package {chr(t)!r} while waiting for {what}")
                await self._fill()
        raise RtdeProtocolError(f"RTDE: no reply to {what} within {self.timeout:g} s")

    async def request(self, ptype: int, payload: bytes, what: str) -> bytes:
        await self.send(ptype, payload)
        return await self._reply(ptype, what)

    # -- setup ---------------------------------------------------------------------
    async def negotiate(self, protocol_version: int = p.PROTOCOL_VERSION) -> tuple[int, int, int, int]:
        """Protocol version 2, then the controller version (major, minor, bugfix, build)."""
        ok = p.decode_u8(await self.request(T.REQUEST_PROTOCOL_VERSION, p.encode_u16(protocol_version),
                                            "the protocol version request"), "protocol version reply")
        if not ok:
            raise RtdeSetupError(f"RTDE: the controller refused protocol version {protocol_version}")
        self.version = p.decode_version_reply(await self.request(T.GET_URCONTROL_VERSION, b"", "the version request"))
        return self.version

    async def setup_outputs(self, names: Sequence[str], frequency: float) -> Recipe:
        payload = await self.request(T.CONTROL_PACKAGE_SETUP_OUTPUTS, p.encode_setup_outputs(frequency, names),
                                     "the output setup")
        rid, types = p.decode_setup_reply(payload)
        self._check(names, types, rid, "output")
        self.output = Recipe(rid, tuple(names), tuple(types))
        return self.output

    async def setup_inputs(self, names: Sequence[str]) -> Recipe:
        payload = await self.request(T.CONTROL_PACKAGE_SETUP_INPUTS, p.encode_names(names), "the input setup")
        rid, types = p.decode_setup_reply(payload)
        self._check(names, types, rid, "input")
        recipe = Recipe(rid, tuple(names), tuple(types))
        self.inputs[rid] = recipe
        return recipe

    @staticmethod
    def _check(names: Sequence[str], types: list[str], rid: int, kind: str) -> None:
        bad = [f"{n} ({t})" for n, t in zip(names, types) if t in ("NOT_FOUND", "IN_USE")]
        if bad:
            why = {"NOT_FOUND": "not served by this controller version",
                   "IN_USE": "owned by another RTDE client"}
            kinds = sorted({t for t in types if t in why})
            raise RtdeSetupError(
                f"RTDE {kind} recipe refused: {', '.join(bad)} — " + "; ".join(f"{k}: {why[k]}" for k in kinds))
        if len(types) != len(names) or rid == 0:
            raise RtdeSetupError(f"RTDE {kind} recipe refused (recipe id {rid}, types {','.join(types)[:200]!r})")
        unknown = [t for t in types if t not in p.TYPE_FORMATS]
        if unknown:
            raise RtdeSetupError(f"RTDE {kind} recipe: unknown types {unknown}")

    async def start(self) -> None:
        ok = p.decode_u8(await self.request(T.CONTROL_PACKAGE_START, b"", "start"), "start reply")
        if not ok:
            raise RtdeSetupError("RTDE: the controller refused to start synchronisation")
        self.started = True

    async def pause(self) -> None:
        await self.send(T.CONTROL_PACKAGE_PAUSE)
        # data packages already under way are dropped by _reply
        ok = p.decode_u8(await self._reply(T.CONTROL_PACKAGE_PAUSE, "pause"), "pause reply")
        if not ok:
            raise RtdeSetupError("RTDE: the controller refused to pause")
        self.started = False

    async def send_text(self, message: str, source: str = "urtune", level: int = p.TextLevel.INFO) -> None:
        await self.send(T.TEXT_MESSAGE, p.encode_text_message(message, source, level))

    # -- the cycle -----------------------------------------------------------------
    async def receive(self, *, newest: bool = False) -> list[Any]:
        """Values of the next output data package, in order (blocks until one arrives).

        In order, so the samples stay equally spaced in controller time; `late` counts the
        packages that had others queued behind them (the client fell behind). With
        `newest=True` older queued packages are dropped (counted in `skipped`)."""
        assert self.output is not None, "setup_outputs first"
        pending = self._pending
        while True:
            while pending:
                t, payload = pending.popleft()
                if t != T.DATA_PACKAGE:
                    raise RtdeProtocolError(f"RTDE: unexpected package {chr(t)!r} during synchronisation")
                if newest and any(x[0] == T.DATA_PACKAGE for x in pending):
                    self.skipped += 1
                    continue
                if pending:
                    self.late += 1
                self.received += 1
                return self.output.unpack(payload)
            await self._fill()

    async def send_inputs(self, recipe: Recipe, values: Sequence[Any]) -> None:
        await self.send_raw(recipe.pack(values))
