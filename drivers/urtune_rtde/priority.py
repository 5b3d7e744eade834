"""Scheduling of the real-time loops: a 500 Hz loop on a shared host must not wait behind
CPU-bound jobs. Both helpers take a higher priority only where the OS permits it, and say
what they got; nothing fails when it is refused.

- `raise_priority(nice)`: a lower niceness for the calling thread (Linux: per thread).
- `realtime_thread(priority, inherit=...)`: SCHED_FIFO for the calling thread, as ur_rtde's
  `rt_priority` does. With `inherit=False` (SCHED_RESET_ON_FORK) every thread or process
  started from it afterwards — the forked design child, recorder and worker threads — runs
  at normal priority, so only the loop itself preempts the host's other work.
"""

from __future__ import annotations

import os

__all__ = ["raise_priority", "realtime_thread", "normal_thread", "scheduling"]


def raise_priority(nice: int) -> tuple[int | None, int]:
    """Lower the niceness to `nice` if permitted. Returns (previous niceness or None, current)."""
    try:
        before = os.getpriority(os.PRIO_PROCESS, 0)
    except (AttributeError, OSError):
        return None, 0
    if nice < before:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        except OSError:
            return None, before  # not permitted: run at the niceness we have
        return before, nice
    return None, before


def realtime_thread(priority: int, *, inherit: bool) -> bool:
    """SCHED_FIFO at `priority` (1..99) for the calling thread; False where not permitted
    (no CAP_SYS_NICE, RLIMIT_RTPRIO 0, not Linux) or when `priority` is 0 (off)."""
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return False
    policy = os.SCHED_FIFO | (0 if inherit else getattr(os, "SCHED_RESET_ON_FORK", 0))
    try:
        os.sched_setscheduler(0, policy, os.sched_param(min(priority, os.sched_get_priority_max(os.SCHED_FIFO))))
    except (OSError, ValueError):
        return False
    return True


def normal_thread() -> None:
    """Back to SCHED_OTHER for the calling thread (after `realtime_thread`)."""
    if hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass


def scheduling() -> str:
    """The calling thread's scheduling, for the driver info: 'fifo 10' or 'niceness -10'."""
    if hasattr(os, "sched_getscheduler"):
        try:
            policy = os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
            if policy == os.SCHED_FIFO:
                return f"fifo {os.sched_getparam(0).sched_priority}"
        except OSError:
            pass
    try:
        return f"niceness {os.getpriority(os.PRIO_PROCESS, 0)}"
    except (AttributeError, OSError):
        return "default"
