"""`urtune emulate`: run the UR controller emulator on loopback until Ctrl-C."""

from __future__ import annotations

import argparse
import json
import signal
import threading
from typing import Any

from urtune.errors import ConfigError
from urtune.inputs import ArgParser, check_port, finite_float

from .variables import DEFAULT_VERSION

__all__ = ["emulate", "DEFAULT_BIND"]

#: Where the emulator listens unless --bind says otherwise: a loopback address of its own,
#: so its UR ports (30004, 30002, 29999) never clash with a URSim or a UR driver on 127.0.0.1.
DEFAULT_BIND = "127.0.0.5"


def _port(allow_zero: bool = True):  # type: ignore[no-untyped-def]
    """argparse converter: a port number (0 = any free port)."""

    def convert(text: str) -> int:
        try:
            return check_port(text, allow_zero=allow_zero)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return convert


def _int_in(lo: int, hi: int, what: str):  # type: ignore[no-untyped-def]
    """argparse converter: an integer in lo..hi; `what` names it in the error."""

    def convert(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = lo - 1
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer in {lo}..{hi} ({what}), got {text!r}")
        return value

    return convert


def _parser(prog: str) -> argparse.ArgumentParser:
    from .emulator import CATCH_UP

    ap = ArgParser(prog=prog, description=(
        "Run a protocol-faithful UR controller emulator (RTDE + secondary interface) backed by "
        "the simulator, paced in real time at the controller rate. Loopback addresses only."))
    ap.add_argument("--bind", default=DEFAULT_BIND, help=f"loopback address to listen on (default {DEFAULT_BIND}: not "
                    "127.0.0.1, whose UR ports a local UR driver or URSim may hold)")
    ap.add_argument("--rtde-port", type=_port(), default=30004, help="RTDE port (default 30004; 0 = any free port)")
    ap.add_argument("--secondary-port", type=_port(), default=30002, help="secondary interface port (default 30002)")
    ap.add_argument("--controller-version", default=DEFAULT_VERSION,
                    help=f"emulated controller version, 5.x (500 Hz) or 3.x (125 Hz) (default {DEFAULT_VERSION})")
    ap.add_argument("--dashboard-port", type=_port(), default=29999, help="dashboard server port (default 29999; 0 = any free port)")
    ap.add_argument("--speed-slider", type=finite_float(0.0, 1.0, name="speed_slider"), default=1.0,
                    help="the teach pendant's speed slider, 0..1 (default 1): speedj runs at this fraction of the command")
    ap.add_argument("--backend", default=None, help="driver that simulates the arm (default: the global --driver, or sim)")
    ap.add_argument("--control-port", type=_port(), default=None,
                    help="open a fault-injection control socket on this port (0 = any free port)")
    ap.add_argument("--ready-file", default=None, help="write the bound ports as JSON to this file once listening")
    ap.add_argument("--duration", type=finite_float(0.0, 1e7, lo_open=True, name="duration"), default=None,
                    help="stop after this many seconds")
    ap.add_argument("--grace", type=finite_float(0.0, 1000.0, name="grace"), default=0.0,
                    help="cycles a tick may wait for a late client's command (default 0: a real controller never waits)")
    ap.add_argument("--realtime-priority", type=_int_in(0, 99, "a SCHED_FIFO priority, 0 = off"), metavar="0..99", default=20,
                    help="SCHED_FIFO priority of the emulated controller's loop where the OS permits (default 20; "
                         "0: off): it stands in for a controller's own real-time CPU")
    ap.add_argument("--catch-up", type=_int_in(0, 100_000, "cycles"), metavar="CYCLES", default=CATCH_UP,
                    help=f"cycles the emulator may fall behind its clock and catch up (default {CATCH_UP}); further "
                         "behind (its host froze) controller time pauses for the gap: a real controller never lags")
    ap.add_argument("--quiet", action="store_true", help="do not print the emulator's log")
    return ap


def emulate(ctx: Any, argv: list[str]) -> int:
    """Run a UR controller emulator (RTDE + secondary interface) on loopback, backed by the simulator."""
    args = _parser(ctx.prog or "urtune emulate").parse_args(argv)
    from .driver import quiet_blas
    from .priority import raise_priority
    from .emulator import Emulator

    quiet_blas()  # the emulator's ticker is a real-time loop too
    _, niceness = raise_priority(-10)  # it stands in for a controller's own CPU, where permitted

    backend = args.backend or (ctx.driver_name if ctx.driver_name not in ("", "rtde", None) else "sim")
    for name, port in (("--rtde-port", args.rtde_port), ("--secondary-port", args.secondary_port),
                       ("--dashboard-port", args.dashboard_port)):
        if not 0 <= port <= 65535:
            raise ConfigError(f"{name}: must be in 0..65535, got {port}")
    if not 0.0 <= args.speed_slider <= 1.0:
        raise ConfigError(f"--speed-slider: must be in 0..1, got {args.speed_slider:g}")
    try:
        emu = Emulator(args.bind, args.rtde_port, args.secondary_port, controller_version=args.controller_version,
                       backend=backend, options=dict(ctx.driver_options), grace=args.grace,
                       control_port=args.control_port, dashboard_port=args.dashboard_port,
                       speed_slider=args.speed_slider, realtime_priority=args.realtime_priority,
                       catch_up=args.catch_up)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    emu.start()
    say = ctx.stderr.write
    say(f"urtune emulator: UR controller {'.'.join(map(str, emu.version[:2]))} at {emu.rate:g} Hz on "
        f"{args.bind} (RTDE {emu.rtde_port}, secondary {emu.secondary_port}, dashboard {emu.dashboard.port}"
        + (f", control {emu.control.port}" if emu.control else "") + f"), arm: {emu.backend.name}, niceness {niceness}, loop "
                                                                     f"{emu.scheduling}\n")
    ctx.stderr.flush()
    if args.ready_file:
        with open(args.ready_file, "w") as f:
            json.dump({"host": args.bind, "rtde_port": emu.rtde_port, "secondary_port": emu.secondary_port,
                   "dashboard_port": emu.dashboard.port,
                       "control_port": emu.control.port if emu.control else None}, f)
    done = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: done.set())
    shown = 0
    try:
        while not done.wait(0.2):
            if not args.quiet:
                lines = emu.log
                for line in lines[shown:]:
                    say(f"emulator: {line}\n")
                shown = len(lines)
                ctx.stderr.flush()
            if emu.error is not None:
                raise emu.error
            if args.duration is not None and emu.controller.timestamp >= args.duration:
                break
    finally:
        emu.close()
    say(f"urtune emulator: stopped after {emu.controller.ticks} cycles ({emu.overruns} resynchronisations, "
        f"{emu.controller.late_commands} cycles without a new command while the program ran)\n")
    return 0
