"""Threaded TCP plumbing shared by the emulator's servers: a listener and client sessions
whose sends never block the controller's tick (a backlog per client, bounded)."""

from __future__ import annotations

import errno
import socket
import threading
from typing import Callable

__all__ = ["Listener", "ClientConnection"]

MAX_BACKLOG = 1 << 20


class ClientConnection:
    """One connected client: thread-safe, non-blocking sends with a bounded backlog."""

    def __init__(self, sock: socket.socket, peer: tuple) -> None:
        self.sock = sock
        self.peer = peer
        self.closed = False
        self._lock = threading.Lock()
        self._backlog = bytearray()
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def send(self, data: bytes) -> bool:
        """Queue and send what the socket takes now; False (and close) if the client is gone
        or more than 1 MiB behind."""
        if self.closed:
            return False
        with self._lock:
            try:
                if self._backlog:
                    self._backlog += data
                    data = bytes(self._backlog)
                    self._backlog.clear()
                n = self.sock.send(data, socket.MSG_DONTWAIT | socket.MSG_NOSIGNAL)
                if n < len(data):
                    self._backlog += data[n:]
            except BlockingIOError:
                self._backlog += data
            except OSError:
                self._close_locked()
                return False
            if len(self._backlog) > MAX_BACKLOG:
                self._close_locked()
                return False
        return True

    def _close_locked(self) -> None:
        if not self.closed:
            self.closed = True
            try:
                self.sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self.sock.close()

    def close(self) -> None:
        with self._lock:
            self._close_locked()

    def recv(self, n: int = 65536) -> bytes:
        """Blocking receive; b'' when the connection ended (or was closed here)."""
        try:
            return self.sock.recv(n)
        except OSError:
            return b""


class Listener:
    """Accepts connections on (host, port) and runs `handler(session)` in a thread each."""

    def __init__(self, host: str, port: int, handler: Callable[[ClientConnection], None], name: str) -> None:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.create_server((host, port), family=family)  # SO_REUSEADDR set on POSIX
        self.port = self.sock.getsockname()[1]
        self.handler = handler
        self.name = name
        self.sessions: list[ClientConnection] = []
        self._lock = threading.Lock()
        self._stopped = False
        self.thread = threading.Thread(target=self._run, name=f"{name}-accept", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stopped:
            try:
                sock, peer = self.sock.accept()
            except OSError as exc:
                if self._stopped or exc.errno in (errno.EBADF, errno.EINVAL):
                    return
                continue
            s = ClientConnection(sock, peer)
            with self._lock:
                self.sessions = [x for x in self.sessions if not x.closed] + [s]
            threading.Thread(target=self._serve, args=(s,), name=f"{self.name}-client", daemon=True).start()

    def _serve(self, s: ClientConnection) -> None:
        try:
            self.handler(s)
        finally:
            s.close()

    def live(self) -> list[ClientConnection]:
        with self._lock:
            return [s for s in self.sessions if not s.closed]

    def drop_all(self) -> int:
        """Close every live connection (fault injection); returns how many."""
        live = self.live()
        for s in live:
            s.close()
        return len(live)

    def close(self) -> None:
        self._stopped = True
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()
        for s in self.live():
            s.close()
        self.thread.join(timeout=2)
