"""RTDE client on one blocking TCP socket: negotiation, recipes, start/pause, data packages.

The 500 Hz cycle is what costs: a package in and the input registers out every 2 ms. The
socket is read and written directly, blocking, with the deadline in the kernel (its
receive and send timeouts), the way ur_rtde's receive thread and python-can's bus threads
do it: one system call per package each way. Going through the event loop's transports
(a stream, a cancel scope and a task switch per package) cost 2–3× the socket calls
themselves (docs/benchmarks.md). `receive()` yields to the event loop once before it blocks,
so the engine's other tasks (the design's child, cancellation, a deadline) run every cycle;
it blocks at most until the next package, or the deadline.

`receive()` returns the next data package (`newest=True`: the newest one waiting; older
ones that piled up are counted in `skipped`, because a late command is worse than a dropped
sample); control replies are matched to requests; text messages are kept in `messages`.
"""

from __future__ import annotations

import socket
import struct
import time
from collections import deque
from typing import Any, Sequence

import anyio
from anyio.lowlevel import checkpoint

from . import protocol as p
from .protocol import PackageType as T, RtdeProtocolError, Recipe

__all__ = ["RtdeClient", "RtdeSetupError"]

_TIMEVAL = struct.Struct("@ll")  # struct timeval: seconds, microseconds


class RtdeSetupError(RtdeProtocolError):
    """The controller refused a recipe (NOT_FOUND, IN_USE, bad frequency) or a request."""


class RtdeClient:
    """One RTDE connection (protocol version 2)."""

    def __init__(self, host: str, port: int = 30004, *, timeout: float = 2.0) -> None:
        self.host, self.port, self.timeout = host, port, timeout
        self.sock: socket.socket | None = None
        #: the longest `receive()` waits for a package, s (the driver sets its package timeout)
        self.deadline = timeout
        self.reader = p.PackageReader()
        self.version: tuple[int, int, int, int] | None = None
        self.output: Recipe | None = None
        self.inputs: dict[int, Recipe] = {}
        self.messages: deque[tuple[str, str, int]] = deque(maxlen=100)
        self.skipped = 0
        self.late = 0
        self.received = 0
        self._pending: deque[tuple[int, bytes]] = deque()
        self._wait: float | None = None  # the socket's receive timeout as last set
        self.started = False

    # -- connection ----------------------------------------------------------------
    async def connect(self) -> None:
        try:
            with anyio.fail_after(self.timeout + 1.0):
                self.sock = await anyio.to_thread.run_sync(self._open, abandon_on_cancel=True)
        except (OSError, TimeoutError) as exc:
            raise RtdeProtocolError(f"RTDE {self.host}:{self.port}: cannot connect ({exc or 'timed out'})") from None

    def _open(self) -> socket.socket:
        sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.settimeout(None)  # blocking; the deadlines are the kernel's (SO_RCVTIMEO, SO_SNDTIMEO)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, _timeval(self.timeout))
        except OSError:
            sock.close()
            raise
        return sock

    async def aclose(self) -> None:
        sock, self.sock = self.sock, None
        if sock is not None:
            try:
                sock.close()
            except OSError:
                pass
        self.started = False

    def _set_wait(self, seconds: float) -> None:
        """The socket's receive timeout (a system call only when it changes)."""
        if seconds != self._wait:
            assert self.sock is not None
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _timeval(seconds))
            self._wait = seconds

    async def send(self, ptype: int, payload: bytes = b"") -> None:
        await self.send_raw(p.encode(ptype, payload))

    async def send_raw(self, data: bytes) -> None:
        sock = self.sock
        if sock is None:
            raise RtdeProtocolError("RTDE: not connected")
        try:
            sock.sendall(data)
        except BlockingIOError:  # SO_SNDTIMEO: the controller stopped reading
            raise RtdeProtocolError(f"RTDE: sending blocked for {self.timeout:g} s (the controller stopped "
                                    "reading)") from None
        except OSError as exc:
            raise RtdeProtocolError(f"RTDE connection lost while sending ({exc or 'closed'})") from None

    def _fill(self, wait: float) -> None:
        """Receive once (waiting up to `wait` s; 0: only what is already there) and parse
        whatever complete packages arrived. TimeoutError when nothing came."""
        sock = self.sock
        if sock is None:
            raise RtdeProtocolError("RTDE: not connected")
        try:
            if wait > 0:
                self._set_wait(wait)
                data = sock.recv(65536)
            else:
                data = sock.recv(65536, socket.MSG_DONTWAIT)
        except BlockingIOError:  # SO_RCVTIMEO expired (or nothing waiting)
            raise TimeoutError from None
        except OSError as exc:
            self._lost(exc)
        if not data:
            self._lost(None)
        pending = self._pending
        for ptype, payload in self.reader.feed(data):
            if ptype == T.TEXT_MESSAGE:
                self.messages.append(p.decode_text_message(payload))
            else:
                pending.append((ptype, payload))

    def _lost(self, exc: OSError | None) -> None:
        self.reader.eof()
        why = type(exc).__name__ if exc is not None else "EndOfStream"
        raise RtdeProtocolError(f"RTDE connection closed by the controller ({why})")

    async def _reply(self, ptype: int, what: str) -> bytes:
        """The next package of type `ptype` (data packages arriving meanwhile are dropped)."""
        end = time.monotonic() + self.timeout
        while True:
            while self._pending:
                t, payload = self._pending.popleft()
                if t == ptype:
                    return payload
                if t != T.DATA_PACKAGE:
                    raise RtdeProtocolError(f"RTDE: unexpected package {chr(t)!r} while waiting for {what}")
            await checkpoint()
            left = end - time.monotonic()
            try:
                if left <= 0:
                    raise TimeoutError
                self._fill(max(left, 1e-3))
            except TimeoutError:
                raise RtdeProtocolError(f"RTDE: no reply to {what} within {self.timeout:g} s") from None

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
        """Values of the next output data package, in order (blocks until one arrives, at
        most `deadline` s: then TimeoutError).

        In order, so the samples stay equally spaced in controller time; `late` counts the
        packages that had others queued behind them (the client fell behind). With
        `newest=True` older queued packages are dropped (counted in `skipped`)."""
        await checkpoint()  # the event loop's turn: other tasks, cancellation, deadlines
        values = self._take(newest)
        while values is None:
            self._fill(self.deadline)
            values = self._take(newest)
        return values

    def receive_waiting(self, *, newest: bool = False, wait: float = 0.0) -> list[Any] | None:
        """A data package already received, or arriving within `wait` s (0: only one already
        waiting in the socket); None when there is none."""
        values = self._take(newest)
        end = time.monotonic() + wait
        while values is None:
            left = end - time.monotonic()
            try:
                self._fill(left if left > 0 else 0.0)
            except TimeoutError:
                return None
            values = self._take(newest)
        return values

    def _take(self, newest: bool) -> list[Any] | None:
        output = self.output
        assert output is not None, "setup_outputs first"
        pending = self._pending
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
            return output.unpack(payload)
        return None

    async def send_inputs(self, recipe: Recipe, values: Sequence[Any]) -> None:
        await self.send_raw(recipe.pack(values))


def _timeval(seconds: float) -> bytes:
    """A socket timeout as the kernel's struct timeval: whole microseconds, at least 1 (a zero
    timeval means no timeout at all), the carry taken (1.9999996 s is 2 s, never 1 s + 10⁶ µs,
    which the kernel refuses)."""
    return _TIMEVAL.pack(*divmod(max(int(round(seconds * 1e6)), 1), 1_000_000))
