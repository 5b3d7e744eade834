"""The emulator's dashboard server (port 29999): the common text commands of UR's dashboard
server with its documented replies, acting on the emulated controller.

One command per line, one reply line each, after the greeting
"Connected: Universal Robots Dashboard Server". Power, brakes, protective-stop unlock and
stop act on the emulated arm; `load` and `play` of a .urp program are acknowledged and the
program is reported as loaded / playing, but never executed (this emulator only executes
urtune's control program). Unknown commands get "could not understand: '...'".
"""

from __future__ import annotations

from typing import Callable

from .. import script as S
from .controller import Controller, RobotMode, RuntimeState, SafetyMode
from .net import Listener, ClientConnection

__all__ = ["DashboardServer", "GREETING", "ROBOT_MODE_NAMES", "SAFETY_MODE_NAMES"]

GREETING = "Connected: Universal Robots Dashboard Server"
ROBOT_MODE_NAMES = ("DISCONNECTED", "CONFIRM_SAFETY", "BOOTING", "POWER_OFF", "POWER_ON", "IDLE", "BACKDRIVE",
                    "RUNNING", "UPDATING_FIRMWARE")
SAFETY_MODE_NAMES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
                     6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT",
                     10: "VALIDATE_JOINT_ID", 11: "UNDEFINED_SAFETY_MODE", 12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
                     13: "SYSTEM_THREE_POSITION_ENABLING_STOP"}
_STATE_NAMES = ("STOPPING", "STOPPED", "PLAYING", "PAUSING", "PAUSED", "RESUMING")
MAX_LINE = 4096


class DashboardServer:
    """Serves the dashboard text protocol on (host, port) for `controller`."""

    def __init__(self, controller: Controller, host: str, port: int) -> None:
        self.c = controller
        self.commands: list[str] = []
        self.listener = Listener(host, port, self._serve, "dashboard")
        self.port = self.listener.port
        self._table: dict[str, Callable[[str], str]] = {
            "robotmode": lambda _: f"Robotmode: {self._robot_mode()}",
            "safetymode": lambda _: f"Safetymode: {self._safety_mode()}",
            "safetystatus": lambda _: f"Safetystatus: {self._safety_mode()}",
            "programstate": self._program_state,
            "running": lambda _: f"Program running: {str(self._playing()).lower()}",
            "power on": self._power_on,
            "power off": self._power_off,
            "brake release": self._brake_release,
            "play": self._play,
            "stop": self._stop,
            "pause": self._pause,
            "load": self._load,
            "get loaded program": lambda _: (f"Loaded program: {self.c.loaded_program}" if self.c.loaded_program
                                             else "No program loaded"),
            "is in remote control": lambda _: str(self.c.remote_control).lower(),
            "polyscopeversion": lambda _: f"URSoftware {'.'.join(map(str, self.c.version))} (urtune emulator)",
            "get robot model": lambda _: "UR10",
            "get serial number": lambda _: "20000000000",
            "close safety popup": self._close("closing safety popup"),
            "close popup": self._close("closing popup"),
            "popup": lambda _: "showing popup",
            "unlock protective stop": self._unlock,
            "restart safety": self._restart_safety,
            "addtolog": lambda _: "Added log message",
            "isprogramsaved": lambda _: f"true {self.c.loaded_program or ''}".strip(),
        }

    # -- protocol ------------------------------------------------------------------------
    def _serve(self, s: ClientConnection) -> None:
        s.send((GREETING + "\n").encode())
        buf = b""
        while True:
            data = s.recv(4096)
            if not data:
                return
            buf += data
            if len(buf) > MAX_LINE and b"\n" not in buf:
                return
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                text = line.decode("utf-8", "replace").strip()
                if text == "quit":
                    s.send(b"Disconnected\n")
                    return
                s.send((self.command(text) + "\n").encode())

    def command(self, line: str) -> str:
        """The reply to one command line (what UR's dashboard server answers)."""
        self.commands.append(line)
        del self.commands[:-1000]
        low = line.lower()
        for key in sorted(self._table, key=len, reverse=True):  # longest first: "power on" before "power"
            if low == key or low.startswith(key + " "):
                reply = self._table[key](line[len(key):].strip())
                self.c.log(f"dashboard: {line!r} -> {reply!r}")
                return reply
        return f"could not understand: '{line}'"

    # -- state ---------------------------------------------------------------------------
    def _robot_mode(self) -> str:
        m = self.c.robot_mode
        return ROBOT_MODE_NAMES[m] if 0 <= m < len(ROBOT_MODE_NAMES) else "NO_CONTROLLER"

    def _safety_mode(self) -> str:
        return SAFETY_MODE_NAMES.get(self.c.safety_mode, "UNDEFINED_SAFETY_MODE")

    def _playing(self) -> bool:
        return self.c.runtime_state == RuntimeState.PLAYING or self.c.urp_state == RuntimeState.PLAYING

    def _program_state(self, _: str) -> str:
        c = self.c
        if c.program is not None:
            return f"{_STATE_NAMES[c.runtime_state]} urtune_control"
        return f"{_STATE_NAMES[c.urp_state]} {c.loaded_program or '<unnamed>'}"

    def _ready(self) -> bool:
        return self.c.robot_mode == RobotMode.RUNNING and self.c.safety_mode in (SafetyMode.NORMAL, SafetyMode.REDUCED)

    # -- commands ------------------------------------------------------------------------
    def _power_on(self, _: str) -> str:
        c = self.c
        with c.lock:
            if c.robot_mode in (RobotMode.POWER_OFF, RobotMode.POWER_ON, RobotMode.BOOTING):
                c.robot_mode = RobotMode.IDLE  # powered, brakes still engaged
        return "Powering on"

    def _power_off(self, _: str) -> str:
        c = self.c
        with c.lock:
            c.robot_mode = RobotMode.POWER_OFF
            c.program = None
            c.runtime_state = RuntimeState.STOPPED
            c.urp_state = RuntimeState.STOPPED
        return "Powering off"

    def _brake_release(self, _: str) -> str:
        c = self.c
        with c.lock:
            if c.robot_mode == RobotMode.IDLE:
                c.robot_mode = RobotMode.RUNNING
        return "Brake releasing"

    def _load(self, name: str) -> str:
        if not name.endswith(".urp"):
            return f"File not found: {name}"
        self.c.loaded_program = name
        self.c.urp_state = RuntimeState.STOPPED
        return f"Loading program: {name}"

    def _play(self, _: str) -> str:
        if self.c.loaded_program is None or not self._ready():
            return "Failed to execute: play"
        self.c.urp_state = RuntimeState.PLAYING  # reported, not executed
        return "Starting program"

    def _stop(self, _: str) -> str:
        c = self.c
        with c.lock:
            if c.program is not None:  # the pendant's stop ends urtune's program too
                c._begin_stop(S.STATE_STOPPED, c.program.params.deceleration)
            c.urp_state = RuntimeState.STOPPED
        return "Stopped"

    def _pause(self, _: str) -> str:
        if self.c.urp_state != RuntimeState.PLAYING:
            return "Failed to execute: pause"
        self.c.urp_state = RuntimeState.PAUSED
        return "Pausing program"

    def _unlock(self, _: str) -> str:
        c = self.c
        if c.safety_mode != SafetyMode.PROTECTIVE_STOP:
            return "Cannot unlock protective stop: the robot is not protective stopped"
        with c.lock:
            c.safety_mode = SafetyMode.NORMAL
        return "Protective stop releasing"

    def _restart_safety(self, _: str) -> str:
        c = self.c
        with c.lock:
            c.safety_mode = SafetyMode.NORMAL
            c.robot_mode = RobotMode.POWER_OFF
        return "Restarting safety"

    def _close(self, reply: str) -> Callable[[str], str]:
        def run(_: str) -> str:
            self.c.popup = False
            return reply
        return run

    def close(self) -> None:
        self.listener.close()
