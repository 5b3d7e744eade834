"""The emulator's secondary interface: sends the version message on connect, robot-state
messages at 10 Hz with every sub-package at its real size, and the controller's key, text
and runtime-exception messages; receives scripts and hands each complete program to the
controller."""

from __future__ import annotations

import re

from .. import secondary as sec
from .controller import JOINT_RUNNING, Controller, RuntimeState, SafetyMode
from .net import Listener, ClientConnection

__all__ = ["SecondaryServer", "split_programs"]

_END = re.compile(r"^end\s*$", re.M)


def split_programs(buf: str) -> tuple[list[str], str]:
    """Complete programs in `buf` (a `def ...:` block up to its unindented `end`, or a single
    line statement) and the incomplete rest."""
    out: list[str] = []
    while True:
        stripped = buf.lstrip()
        if not stripped:
            return out, ""
        if stripped.startswith("def ") or stripped.startswith("sec "):
            m = _END.search(stripped)
            if m is None:
                return out, buf
            out.append(stripped[: m.end()] + "\n")
            buf = stripped[m.end():]
        else:
            nl = stripped.find("\n")
            if nl < 0:
                return out, buf
            out.append(stripped[: nl + 1])
            buf = stripped[nl + 1:]


class SecondaryServer:
    def __init__(self, controller: Controller, host: str, port: int, *, max_script: int = 1 << 20) -> None:
        self.c = controller
        self.max_script = max_script
        self.listener = Listener(host, port, self._serve, "secondary")
        self.port = self.listener.port
        v = tuple(controller.version) + (0,) * 4
        self._version = sec.encode_version_message("URControl", v[0], v[1], v[2], v[3])

    def _serve(self, s: ClientConnection) -> None:
        s.send(self._version)
        buf = ""
        while True:
            data = s.recv()
            if not data:
                return
            buf += data.decode("latin-1")
            if len(buf) > self.max_script:
                self.c.log("secondary: script larger than 1 MiB, disconnecting")
                return
            programs, buf = split_programs(buf)
            for prog in programs:
                msg = self.c.load_program(prog)
                s.send(sec.encode_text_message(f"urtune emulator: {msg}"))

    def publish(self) -> None:
        """Send every client one robot-state message (the ticker calls this at 10 Hz)."""
        c = self.c
        snap = c.snap
        if snap is None:
            return
        msg = sec.encode_robot_state(
            timestamp_us=int(round(c.timestamp * 1e6)), robot_mode=c.robot_mode, safety_mode=c.safety_mode,
            q=snap.q, q_target=snap.q, qd=snap.qd, current=tuple(e / 10.0 for e in snap.effort),
            joint_mode=(JOINT_RUNNING,) * 6, protective_stopped=c.safety_mode == SafetyMode.PROTECTIVE_STOP,
            program_running=c.reported_runtime_state == RuntimeState.PLAYING,
            program_paused=c.reported_runtime_state == RuntimeState.PAUSED, speed_scaling=c.speed_scaling,
            target_speed_fraction=c.speed_slider, eseries=c.eseries, full=True,
            tcp_pose=c.cartesian()["pose"], digital_outputs=c.digital_output_bits(),
            analog_outputs=(c.analog_out[0], c.analog_out[1]))
        for s in self.listener.live():
            s.send(msg)

    def flush(self) -> None:
        """Send the robot messages the controller queued (key, text, runtime exceptions)."""
        msgs = self.c.take_outbox()
        if msgs:
            data = b"".join(msgs)
            for s in self.listener.live():
                s.send(data)

    def send_raw(self, data: bytes) -> None:
        for s in self.listener.live():
            s.send(data)

    def drop(self) -> int:
        return self.listener.drop_all()

    def close(self) -> None:
        self.listener.close()
