"""A protocol-faithful UR controller emulator: RTDE and secondary servers around a
simulated arm, paced in real time at the controller rate.

    with Emulator(host="127.0.0.5", rtde_port=0, secondary_port=0, backend="kinematic") as emu:
        ...  # connect clients to emu.host, emu.rtde_port / emu.secondary_port
        emu.protective_stop()

The ticker runs in its own thread with its own event loop (the simulator's coroutines run
there), so an in-process test client is not in its way. Fault injection: `drop()`,
`stall(ms)`, `garbage(n)`, `protective_stop()`, `set_modes(...)`, `slow_start(ms)`,
`set_speed_slider(f)`, `runtime_exception(line, column, text)`, `corrupt(output, value)`
(the controller reports a bad value, e.g. a NaN speed).
"""

from __future__ import annotations

import os
import threading
import time
from typing import Any, Mapping

import anyio

from ..variables import DEFAULT_VERSION, Version, controller_rate, parse_version
from .backend import Backend, KinematicBackend, Snapshot, make_backend
from .controller import Controller, RobotMode, RuntimeState, SafetyMode
from .rtde_server import RtdeServer
from .secondary_server import SecondaryServer

__all__ = ["Emulator", "Controller", "RobotMode", "SafetyMode", "RuntimeState", "Backend",
           "KinematicBackend", "Snapshot", "LOOPBACK"]

LOOPBACK = ("127.", "::1", "localhost")
#: cycles the ticker may fall behind and still catch up, ticking back to back (controller
#: time stays wall time). Further behind, the emulator itself did not run — a real controller
#: always does — so its host froze or was too busy (a VM's CPU quota freezes every thread of
#: the machine, the client's too, for up to 100 ms): it resynchronises, and controller time
#: and the arm pause for that gap instead of running on with stale commands no real client
#: would have left there. A client that is late while the emulator runs on time still loses
#: its cycles (grace 0), as on a real controller.
CATCH_UP = 2


def check_loopback(host: str) -> None:
    """The emulator only ever binds loopback addresses."""
    if not host.startswith(LOOPBACK):
        raise ValueError(f"the emulator binds loopback addresses only (127.x.x.x, ::1), got {host!r}")


class Emulator:
    """The emulated controller; start with `start()` or a `with` block."""

    def __init__(self, host: str = "127.0.0.1", rtde_port: int = 30004, secondary_port: int = 30002, *,
                 controller_version: str | Version = DEFAULT_VERSION, backend: str | Backend = "sim",
                 options: Mapping[str, Any] | None = None, state_rate: float = 10.0,
                 grace: float = 0.0, control_port: int | None = None, dashboard_port: int | None = None,
                 speed_slider: float = 1.0, realtime_priority: int = 0, catch_up: int = CATCH_UP) -> None:
        check_loopback(host)
        self.catch_up = catch_up
        self.realtime_priority = realtime_priority
        self.scheduling = "default"
        self.host = host
        self.grace = grace
        self.version: Version = (parse_version(controller_version) if isinstance(controller_version, str)
                                 else tuple(controller_version))
        self.version = tuple(self.version) + (0,) * (4 - len(self.version))
        self.rate = controller_rate(self.version)
        self.backend = backend if not isinstance(backend, str) else make_backend(backend, options or {}, self.rate)
        self.controller = Controller(self.backend, self.version, speed_slider=speed_slider)
        self._ports = (rtde_port, secondary_port)
        self._dashboard_port = dashboard_port
        self.dashboard = None
        self._control_port = control_port
        self.control = None
        self.rtde: RtdeServer | None = None
        self.secondary: SecondaryServer | None = None
        self.state_every = max(1, int(round(self.rate / state_rate)))
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self.error: BaseException | None = None
        self.overruns = 0  # times the ticker fell > CATCH_UP cycles behind and resynchronised
        self.late_max = 0.0

    # -- lifecycle ---------------------------------------------------------------------
    @property
    def rtde_port(self) -> int:
        assert self.rtde is not None
        return self.rtde.port

    @property
    def secondary_port(self) -> int:
        assert self.secondary is not None
        return self.secondary.port

    @property
    def log(self) -> list[str]:
        return self.controller.log.lines

    def start(self) -> "Emulator":
        self._thread = threading.Thread(target=self._run, name="urtune-emulator", daemon=True)
        self._thread.start()
        self._ready.wait(timeout=60)
        if self.error is not None:
            raise self.error
        if not self._ready.is_set():
            raise RuntimeError("emulator did not start within 60 s")
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        for srv in (self.rtde, self.secondary, self.control, self.dashboard):
            if srv is not None:
                srv.close()

    def __enter__(self) -> "Emulator":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def wait(self) -> None:
        """Block until the emulator stops (Ctrl-C in the CLI)."""
        assert self._thread is not None
        while self._thread.is_alive():
            self._thread.join(timeout=0.5)
        if self.error is not None:
            raise self.error

    def _run(self) -> None:
        # a real controller's loop owns its CPU: SCHED_FIFO where permitted, inherited by the
        # servers' threads started from here (a client's command is read as promptly)
        from ..priority import realtime_thread, scheduling

        realtime_thread(self.realtime_priority, inherit=True)
        self.scheduling = scheduling()
        try:
            anyio.run(self._main)
        except BaseException as exc:  # reported to the starter / wait()
            self.error = exc
            self._ready.set()

    async def _main(self) -> None:
        c = self.controller
        await c.start()
        self.rtde = RtdeServer(c, self.host, self._ports[0])
        self.secondary = SecondaryServer(c, self.host, self._ports[1])
        if self._control_port is not None:
            from .control import ControlServer

            self.control = ControlServer(self, self.host, self._control_port)
        if self._dashboard_port is not None:
            from .dashboard_server import DashboardServer

            self.dashboard = DashboardServer(c, self.host, self._dashboard_port)
        self._ready.set()
        period = c.period
        next_t = time.perf_counter()
        try:
            while not self._stop.is_set():
                next_t += period
                delay = next_t - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)  # noqa: ASYNC251  (the ticker's own thread, not the event loop)
                elif delay < -self.catch_up * period:  # the emulator did not run: resynchronise (see CATCH_UP)
                    self.overruns += 1
                    self.late_max = max(self.late_max, -delay)
                    next_t = time.perf_counter()
                if self.grace > 0 and c.program is not None and not c.inputs_arrived.is_set():
                    # give a late client up to `grace` cycles (emulator host jitter, not the robot's)
                    c.inputs_arrived.wait(self.grace * period)
                c.inputs_arrived.clear()
                await c.tick()
                now = time.monotonic()
                if c.outbox:  # robot messages of this cycle (a runtime exception) before its data
                    self.secondary.flush()
                self.rtde.publish(now)
                if c.ticks % self.state_every == 0:
                    self.secondary.publish()
        finally:
            with anyio.CancelScope(shield=True):
                await self.backend.close()

    # -- fault injection -----------------------------------------------------------------
    def drop(self, which: str = "all") -> int:
        """Close client connections ('rtde', 'secondary' or 'all'); returns how many."""
        n = 0
        if which in ("rtde", "all") and self.rtde:
            n += self.rtde.drop()
        if which in ("secondary", "all") and self.secondary:
            n += self.secondary.drop()
        return n

    def stall(self, ms: float) -> None:
        """Send no RTDE data packages for `ms` milliseconds (the arm keeps being simulated)."""
        assert self.rtde is not None
        self.rtde.stall_until = time.monotonic() + ms / 1000.0

    def garbage(self, n: int = 64, which: str = "rtde", seed: int | None = None) -> bytes:
        """Send `n` random bytes into every client stream."""
        import random

        data = bytes(random.Random(seed).getrandbits(8) for _ in range(n)) if seed is not None else os.urandom(n)
        srv = self.rtde if which == "rtde" else self.secondary
        assert srv is not None
        srv.send_raw(data)
        return data

    def corrupt(self, output: str, value: Any, index: int | None = None) -> None:
        """The controller reports `value` for RTDE output `output` (element `index` of a
        vector) from now on: a broken encoder or a faulty controller (e.g. a NaN speed)."""
        self.controller.corrupted[output] = (index, value)

    def protective_stop(self) -> None:
        self.controller.protective_stop()

    def set_speed_slider(self, fraction: float) -> None:
        """Move the teach pendant's speed slider (0..1): speedj is scaled by it."""
        self.controller.set_speed_slider(fraction)

    def runtime_exception(self, line: int, column: int, text: str) -> None:
        """The running program fails (a URScript runtime exception): the program stops and
        the secondary interface sends a runtime-exception message."""
        self.controller.runtime_exception(line, column, text)

    def slow_start(self, ms: float) -> None:
        """The next control program plays but reports ACTIVE only after `ms` milliseconds."""
        self.controller.slow_start(int(round(ms / 1000.0 * self.rate)))

    def set_modes(self, robot_mode: int | None = None, safety_mode: int | None = None) -> None:
        self.controller.set_modes(robot_mode, safety_mode)

    def text_message(self, text: str, level: int = 3) -> None:
        """Send an RTDE text message to every client."""
        assert self.rtde is not None
        self.rtde.broadcast_text(text, level)

    @property
    def snapshot(self) -> Snapshot | None:
        return self.controller.snap
