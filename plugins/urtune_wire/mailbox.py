"""Hand items from zenoh's callback threads to an anyio task, without blocking zenoh."""

from __future__ import annotations

import collections
import threading
from typing import Any, Callable

import anyio
import anyio.from_thread
import anyio.lowlevel

__all__ = ["Mailbox"]


def _notifier() -> Callable[[Callable[[], None]], None]:
    """A function that runs `fn` on the current event loop, callable from any thread."""
    import asyncio

    loop_thread = threading.get_ident()
    try:
        loop = asyncio.get_running_loop()
    except RuntimeError:  # not asyncio (trio): go through anyio's thread portal
        loop = None
    if loop is not None:

        def notify(fn: Callable[[], None]) -> None:
            if threading.get_ident() == loop_thread:
                fn()
            else:
                try:
                    loop.call_soon_threadsafe(fn)
                except RuntimeError:  # loop closed: nobody is waiting any more
                    pass

        return notify
    token = anyio.lowlevel.current_token()

    def notify_any(fn: Callable[[], None]) -> None:
        if threading.get_ident() == loop_thread:
            fn()
        else:
            try:
                anyio.from_thread.run_sync(fn, token=token)
            except Exception:
                pass

    return notify_any


class Mailbox:
    """A FIFO that any thread may `put` into and one anyio task `get`s from.

    Must be created inside the event loop that will `get`. With `maxlen`, items beyond it
    are dropped (and counted in `dropped`): a flood cannot exhaust memory.
    """

    def __init__(self, maxlen: int | None = None) -> None:
        self._items: collections.deque[Any] = collections.deque()
        self.maxlen = maxlen
        self.dropped = 0
        self._lock = threading.Lock()
        self._waiter: anyio.Event | None = None
        self._notify = _notifier()

    def put(self, item: Any) -> bool:
        """Queue `item`; False (and dropped) when the mailbox is full."""
        with self._lock:
            if self.maxlen is not None and len(self._items) >= self.maxlen:
                self.dropped += 1
                return False
            self._items.append(item)
            waiter, self._waiter = self._waiter, None
        if waiter is not None:
            self._notify(waiter.set)
        return True

    def get_nowait(self) -> Any | None:
        with self._lock:
            return self._items.popleft() if self._items else None

    def find(self, predicate: Callable[[Any], bool]) -> Any | None:
        """The first queued item matching `predicate` (left in the queue), or None."""
        with self._lock:
            return next((item for item in self._items if predicate(item)), None)

    async def get(self, timeout: float | None = None) -> Any | None:
        """The next item, or None when `timeout` (s) passes first."""
        with self._lock:
            if self._items:
                return self._items.popleft()
            waiter = self._waiter = anyio.Event()
        with anyio.move_on_after(timeout):
            await waiter.wait()
        with self._lock:
            if self._waiter is waiter:
                self._waiter = None
            return self._items.popleft() if self._items else None

    def __len__(self) -> int:
        return len(self._items)
