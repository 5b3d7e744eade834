"""The emulator's RTDE server: protocol 2 negotiation, output and input recipes (NOT_FOUND,
IN_USE across clients), start/pause, text messages, several clients at once; output data
packages are sent by the controller's ticker at each recipe's frequency. As on a real
controller, output and input recipes are numbered separately from 1, and input packages are
applied whether or not the client sent START."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any, Callable

from .. import protocol as p
from ..protocol import PackageType as T, RtdeProtocolError, Recipe, TextLevel
from .controller import Controller
from .net import Listener, ClientConnection

__all__ = ["RtdeServer", "MAX_NAMES"]

#: the RTDE guide's limit on the comma-separated list of names in one setup request
MAX_NAMES = 2048


@dataclass
class _Output:
    recipe: Recipe
    getters: list[Callable[[], Any]]
    step: float          # frequency / controller rate
    phase: float = 0.0


@dataclass
class _Client:
    session: ClientConnection
    protocol: int = 0
    started: bool = False
    outputs: list[_Output] = field(default_factory=list)
    inputs: dict[int, Recipe] = field(default_factory=dict)
    next_output_id: int = 1  # a real controller numbers output and input recipes separately
    next_input_id: int = 1
    messages: list[tuple[str, str, int]] = field(default_factory=list)


class RtdeServer:
    """Serves RTDE on (host, port) for `controller`."""

    def __init__(self, controller: Controller, host: str, port: int) -> None:
        self.c = controller
        self.clients: list[_Client] = []
        self.owners: dict[str, _Client] = {}
        self._lock = threading.Lock()
        self.stall_until = 0.0
        self.text_messages: list[tuple[str, str, int]] = []
        self.listener = Listener(host, port, self._serve, "rtde")
        self.port = self.listener.port

    # -- per client ------------------------------------------------------------------
    def _serve(self, s: ClientConnection) -> None:
        cl = _Client(s)
        with self._lock:
            self.clients.append(cl)
        reader = p.PackageReader()
        try:
            while True:
                data = s.recv()
                if not data:
                    return
                try:
                    for ptype, payload in reader.feed(data):
                        self._handle(cl, ptype, payload)
                except RtdeProtocolError as exc:
                    self.c.log(f"rtde client {s.peer}: protocol error: {exc}; disconnecting")
                    self._text(cl, f"protocol error: {exc}", TextLevel.EXCEPTION)
                    return
        finally:
            with self._lock:
                if cl in self.clients:
                    self.clients.remove(cl)
                for name in [n for n, o in self.owners.items() if o is cl]:
                    del self.owners[name]

    def _reply(self, cl: _Client, ptype: int, payload: bytes) -> None:
        cl.session.send(p.encode(ptype, payload))

    def _text(self, cl: _Client, msg: str, level: int = TextLevel.INFO) -> None:
        cl.session.send(p.encode(T.TEXT_MESSAGE, p.encode_text_message(msg, "urtune-emulator", level)))

    def _handle(self, cl: _Client, ptype: int, payload: bytes) -> None:
        if ptype == T.REQUEST_PROTOCOL_VERSION:
            v = p.decode_u16(payload, "protocol version request")
            ok = v == p.PROTOCOL_VERSION
            if ok:
                cl.protocol = v
            self._reply(cl, ptype, p.encode_u8(1 if ok else 0))
        elif ptype == T.GET_URCONTROL_VERSION:
            v = tuple(self.c.version) + (0,) * (4 - len(self.c.version))
            self._reply(cl, ptype, p.encode_version_reply(*v[:4]))
        elif cl.protocol != p.PROTOCOL_VERSION:
            raise RtdeProtocolError(f"package {chr(ptype)!r} before protocol version 2 was negotiated")
        elif ptype == T.CONTROL_PACKAGE_SETUP_OUTPUTS:
            self._setup_outputs(cl, payload)
        elif ptype == T.CONTROL_PACKAGE_SETUP_INPUTS:
            self._setup_inputs(cl, payload)
        elif ptype == T.CONTROL_PACKAGE_START:
            ok = bool(cl.outputs or cl.inputs)
            cl.started = cl.started or ok
            self._reply(cl, ptype, p.encode_u8(1 if ok else 0))
        elif ptype == T.CONTROL_PACKAGE_PAUSE:
            cl.started = False
            self._reply(cl, ptype, p.encode_u8(1))
        elif ptype == T.TEXT_MESSAGE:
            msg = p.decode_text_message(payload)
            cl.messages.append(msg)
            self.text_messages.append(msg)
            self.c.log(f"rtde text message from {msg[1]!r} (level {msg[2]}): {msg[0]}")
        elif ptype == T.DATA_PACKAGE:
            if not payload:
                raise RtdeProtocolError("empty data package")
            recipe = cl.inputs.get(payload[0])
            if recipe is None:
                raise RtdeProtocolError(f"data package for unknown input recipe {payload[0]}")
            # applied whether or not START was sent, as a real controller does (ur_rtde's
            # RTDEIOInterface never starts its input recipes)
            self.c.set_inputs(recipe.names, recipe.unpack(payload))
        else:  # PackageReader only yields known types
            raise RtdeProtocolError(f"unexpected package {chr(ptype)!r}")

    def _setup_outputs(self, cl: _Client, payload: bytes) -> None:
        freq, names = p.decode_setup_outputs(payload)
        if len(payload) - 8 > MAX_NAMES:
            self._text(cl, f"variable list of {len(payload) - 8} bytes exceeds {MAX_NAMES}", TextLevel.ERROR)
            self._reply(cl, T.CONTROL_PACKAGE_SETUP_OUTPUTS, p.encode_setup_reply(0, []))
            return
        types = [self.c.outputs.get(n, "NOT_FOUND") for n in names]
        rate = self.c.rate
        if cl.started or not (0.0 < freq <= rate) or "NOT_FOUND" in types or cl.next_output_id > 255:
            if not (0.0 < freq <= rate):
                self._text(cl, f"output frequency {freq:g} Hz outside (0, {rate:g}]", TextLevel.ERROR)
            self._reply(cl, T.CONTROL_PACKAGE_SETUP_OUTPUTS, p.encode_setup_reply(0, types))
            return
        rid, cl.next_output_id = cl.next_output_id, cl.next_output_id + 1
        recipe = Recipe(rid, tuple(names), tuple(types))
        cl.outputs.append(_Output(recipe, [self.c.getter(n) for n in names], freq / rate, 1.0 - freq / rate))
        self._reply(cl, T.CONTROL_PACKAGE_SETUP_OUTPUTS, p.encode_setup_reply(rid, types))

    def _setup_inputs(self, cl: _Client, payload: bytes) -> None:
        names = p.decode_names(payload, "setup inputs")
        if len(payload) > MAX_NAMES:
            self._text(cl, f"variable list of {len(payload)} bytes exceeds {MAX_NAMES}", TextLevel.ERROR)
            self._reply(cl, T.CONTROL_PACKAGE_SETUP_INPUTS, p.encode_setup_reply(0, []))
            return
        with self._lock:
            types = []
            for n in names:
                t = self.c.inputs.get(n)
                owner = self.owners.get(n)
                types.append("NOT_FOUND" if t is None else "IN_USE" if owner is not None and owner is not cl else t)
            ok = not cl.started and all(t not in ("NOT_FOUND", "IN_USE") for t in types) and cl.next_input_id <= 255
            if ok:
                for n in names:
                    self.owners[n] = cl
        if not ok:
            self._reply(cl, T.CONTROL_PACKAGE_SETUP_INPUTS, p.encode_setup_reply(0, types))
            return
        rid, cl.next_input_id = cl.next_input_id, cl.next_input_id + 1
        cl.inputs[rid] = Recipe(rid, tuple(names), tuple(types))
        self._reply(cl, T.CONTROL_PACKAGE_SETUP_INPUTS, p.encode_setup_reply(rid, types))

    # -- called by the ticker ----------------------------------------------------------
    def publish(self, now: float) -> None:
        """Send every started client the data packages due this cycle."""
        if now < self.stall_until:
            return
        with self._lock:
            clients = list(self.clients)
        for cl in clients:
            if not cl.started:
                continue
            for out in cl.outputs:
                out.phase += out.step
                if out.phase >= 1.0 - 1e-9:
                    out.phase -= 1.0
                    cl.session.send(out.recipe.pack([g() for g in out.getters]))

    # -- faults and messages --------------------------------------------------------------
    def broadcast_text(self, msg: str, level: int = TextLevel.INFO) -> None:
        for cl in list(self.clients):
            self._text(cl, msg, level)

    def send_raw(self, data: bytes) -> None:
        for cl in list(self.clients):
            cl.session.send(data)

    def drop(self) -> int:
        return self.listener.drop_all()

    def close(self) -> None:
        self.listener.close()
