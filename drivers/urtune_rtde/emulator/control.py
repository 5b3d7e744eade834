"""A line-based control socket for fault injection into a running `urtune emulate`.

One command per line, one reply line each:
`drop [rtde|secondary|all]`, `stall MS`, `garbage N [rtde|secondary]`, `protective_stop`,
`clear`, `modes ROBOT_MODE SAFETY_MODE`, `slow_start MS`, `status`.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

from .net import Listener, ClientConnection

if TYPE_CHECKING:
    from . import Emulator

__all__ = ["ControlServer"]


class ControlServer:
    def __init__(self, emu: "Emulator", host: str, port: int) -> None:
        self.emu = emu
        self.listener = Listener(host, port, self._serve, "control")
        self.port = self.listener.port

    def _serve(self, s: ClientConnection) -> None:
        buf = b""
        while True:
            data = s.recv(4096)
            if not data:
                return
            buf += data
            if len(buf) > 65536:
                return
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                s.send((self.command(line.decode("ascii", "replace")) + "\n").encode())

    def command(self, line: str) -> str:
        """Run one control command; the reply says what was done or what is wrong."""
        e = self.emu
        parts = line.split()
        if not parts:
            return "error: empty command"
        cmd, args = parts[0], parts[1:]
        try:
            if cmd == "drop":
                return f"ok: dropped {e.drop(args[0] if args else 'all')} connections"
            if cmd == "stall":
                e.stall(float(args[0]))
                return f"ok: stalling RTDE output for {float(args[0]):g} ms"
            if cmd == "garbage":
                n = int(args[0]) if args else 64
                if not 0 < n <= 65536:
                    return "error: garbage N: N must be in 1..65536"
                e.garbage(n, args[1] if len(args) > 1 else "rtde")
                return f"ok: sent {n} random bytes"
            if cmd == "protective_stop":
                e.protective_stop()
                return "ok: protective stop"
            if cmd == "slow_start":
                ms = float(args[0])
                if not 0 <= ms <= 600_000:
                    return "error: slow_start MS: MS must be in 0..600000"
                e.slow_start(ms)
                return f"ok: the next control program reports active after {ms:g} ms"
            if cmd == "clear":
                e.controller.clear_faults()
                return "ok: safety mode normal, robot mode running"
            if cmd == "modes":
                e.set_modes(int(args[0]), int(args[1]))
                return "ok"
            if cmd == "status":
                c = e.controller
                return json.dumps({"timestamp": c.timestamp, "robot_mode": c.robot_mode, "safety_mode": c.safety_mode,
                                   "program": c.program is not None, "programs_received": len(c.programs_received),
                                   "runtime_state": c.reported_runtime_state, "speed_slider": c.speed_slider,
                                   "q": list(c.snap.q) if c.snap else None, "qd": list(c.snap.qd) if c.snap else None})
        except (IndexError, ValueError) as exc:
            return f"error: {cmd}: bad arguments ({exc})"
        return f"error: unknown command {cmd!r} (drop, stall, garbage, protective_stop, clear, modes, slow_start, status)"

    def close(self) -> None:
        self.listener.close()
