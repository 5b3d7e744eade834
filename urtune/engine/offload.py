"""Computing while the arm keeps moving: the identification, the design and the survey's
fit take 0.1–0.4 s (seconds on a busy host), while a real robot keeps executing its last
command and its watchdog wants a heartbeat. `compute_while_moving` runs the computation
and a motion together: inline then the motion on virtual-time drivers (deterministic), on a
real-time driver off the control loop (`offload`: a forked child, else a thread) while the
motion runs and then continues until the answer is in.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import socket
import sys
from typing import Awaitable, Callable, Iterator, TypeVar

if sys.version_info < (3, 11):
    from exceptiongroup import BaseExceptionGroup  # anyio's dependency there

import anyio

from urtune.engine.session import CycleLoop

__all__ = ["compute_while_moving", "offload", "plain_errors"]

T = TypeVar("T")


async def compute_while_moving(sess: CycleLoop, compute: Callable[[], T], planned: Callable[[], Awaitable[None]],
                               more: Callable[[], Awaitable[None]]) -> T:
    """`compute()` while the arm runs the `planned` motion (a fixed number of cycles, so
    virtual-time runs stay deterministic), then `more` cycle by cycle until the answer is in
    (a real-time driver whose computation outlasts the plan). Virtual-time drivers compute
    inline, then run the planned motion; real-time ones compute off the loop."""
    if sess.info.has("virtual_time"):
        value = compute()
        await planned()
        return value
    box: dict[str, object] = {}

    async def work() -> None:
        try:
            box["value"] = await offload(compute)
        except Exception as exc:  # re-raised below, outside the task group
            box["error"] = exc

    switch = sys.getswitchinterval()
    sys.setswitchinterval(min(switch, 0.0005))  # let the control loop take the GIL back quickly
    try:
        with plain_errors():
            async with anyio.create_task_group() as tg:
                tg.start_soon(work)
                await planned()
                while not box:
                    await more()
    finally:
        sys.setswitchinterval(switch)
    if "error" in box:
        raise box["error"]  # type: ignore[misc]
    return box["value"]  # type: ignore[return-value]


@contextlib.contextmanager
def plain_errors() -> Iterator[None]:
    """A task group raises its one error wrapped in an ExceptionGroup; the engine's handlers
    (abort, stop, say why) expect the error itself — an Abort or DriverError in the loop
    beside a computation would otherwise end as an 'internal error'."""
    try:
        yield
    except BaseExceptionGroup as eg:
        if len(eg.exceptions) == 1:
            raise eg.exceptions[0] from eg.exceptions[0].__cause__
        raise


#: the design computation runs in a forked child on Linux (set URTUNE_DESIGN_THREAD=1 to
#: compute in a thread instead, e.g. to compare the two)
_FORK = sys.platform.startswith("linux") and hasattr(os, "fork")
#: seconds the forked child may take before it is killed and the work is done in a thread
OFFLOAD_TIMEOUT = 120.0


_wait_readable = getattr(anyio, "wait_readable", None) or anyio.wait_socket_readable  # anyio ≥ 4.7 / older


def _loop_is_realtime() -> int | None:
    """The control loop's niceness when its thread runs SCHED_FIFO (a driver raised it), else None."""
    try:
        if os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0) != os.SCHED_FIFO:
            return None
        return min(os.getpriority(os.PRIO_PROCESS, 0), 0)
    except (AttributeError, OSError):
        return None


async def offload(compute: Callable[[], T]) -> T:
    """Run `compute` off the control loop: in a forked child with one BLAS thread, which
    shares nothing the loop needs (no interpreter lock, no BLAS pool; not niced: on a busy
    host a niced child starves, and the arm keeps travelling until it answers); its result
    or design error comes back pickled over a socket pair between this process and its own
    child. Where fork is unavailable, or the child fails, in a thread."""
    if not _FORK or os.environ.get("URTUNE_DESIGN_THREAD"):
        return await anyio.to_thread.run_sync(compute)
    parent, child = socket.socketpair()
    keep_nice = _loop_is_realtime()
    try:
        pid = os.fork()
    except OSError:
        parent.close()
        child.close()
        return await anyio.to_thread.run_sync(compute)
    if pid == 0:  # the child: compute, send, leave without running any of the parent's exit code
        code = 0
        try:
            parent.close()
            try:
                if keep_nice is not None:
                    # the loop runs SCHED_FIFO, so nothing at a niceness can delay it: keep the
                    # loop's raised priority (the child was reset to niceness 0 on fork) and
                    # beat the host's CPU-bound jobs — the arm travels until this answers
                    os.setpriority(os.PRIO_PROCESS, 0, keep_nice)
                elif os.getpriority(os.PRIO_PROCESS, 0) < 0:
                    # not the real-time loop's raised priority (a driver may have lowered its niceness)
                    os.setpriority(os.PRIO_PROCESS, 0, 0)
            except OSError:
                pass
            try:
                from threadpoolctl import threadpool_limits

                threadpool_limits(limits=1, user_api="blas")
            except Exception:
                pass
            try:
                payload = pickle.dumps((True, compute()))
            except Exception as exc:
                try:
                    payload = pickle.dumps((False, exc))
                except Exception:
                    payload = pickle.dumps((False, RuntimeError(f"{type(exc).__name__}: {exc}")))
            child.sendall(payload)
        except BaseException:
            code = 1
        finally:
            os._exit(code)
    child.close()
    parent.setblocking(False)
    chunks: list[bytes] = []
    data = b"x"
    try:
        with anyio.move_on_after(OFFLOAD_TIMEOUT):  # a child that hangs is abandoned, not waited for
            while True:
                await _wait_readable(parent)
                data = parent.recv(1 << 20)
                if not data:
                    break
                chunks.append(data)
        if data:  # timed out
            os.kill(pid, 9)
            chunks = []
    except BaseException:
        os.kill(pid, 9)  # cancelled (Ctrl-C, abort): the child's work is not wanted
        raise
    finally:
        parent.close()
        with anyio.CancelScope(shield=True):  # reap the child: WNOHANG never blocks, and no event tells its exit
            while os.waitpid(pid, os.WNOHANG) == (0, 0):  # noqa: ASYNC110, ASYNC222
                await anyio.sleep(0.001)
    if not chunks:  # the child died (or hung) without an answer: compute here after all
        return await anyio.to_thread.run_sync(compute)
    ok, value = pickle.loads(b"".join(chunks))
    if not ok:
        raise value
    return value  # type: ignore[no-any-return]
