"""A robot behind a zenoh bridge, as a driver: tune across the network, or a whole fleet.

`ZenohDriver` talks to a bridge (`urtune --driver NAME bridge --robot ID`) on
`urtune/<robot>/...`. How a tune runs depends on the robot:

- **real-time robots** (a real arm, or a driver served `--realtime`): the experiment runs
  *next to the robot*, on the bridge (`tune_at_edge`, used by `urtune tune` through
  `remote_tuner()`: the driver is a `urtune.engine.driver.RemoteTuner`); the station sends the TuneSpec, watches the events and receives the
  TuneResult. A 500 Hz loop never crosses the network.
- **virtual-time robots** (sim, lti, replay; a lock-step bridge): the station drives the
  robot cycle by cycle; a `write()` is held until the next `read()`, which sends it tagged
  with the state it answers and waits for the next state — the same computation as
  running the driver locally, so results are identical.

On the first `read()` (or an edge tune) the driver takes the commander lease; the grant,
a query reply only this client receives, carries the bridge's current state and the
lease key. Every command, renewal and request is signed with it (`urtune_wire.auth`);
states and errors meant for the holder are signed by the bridge and anything unsigned
is ignored. If the lease is refused (a read-only bridge, another commander) the driver
only observes: `read()` works, the first `write()` raises `DriverError`.

Every reply that carries something to act on — a job's outcome, the job list, a log, a
stop's confirmation, a renewal — must be signed by the bridge for the very request it
answers (`urtune_wire.client.signed_request`); anything else is rejected, counted in
`rejected_replies` and reported on stderr. A robot ID announced by more than one bridge,
or a lease request answered by more than one, is refused before anything moves.

The driver reports the remote `DriverInfo` unchanged. A lost bridge (liveliness token
gone, a restarted bridge, a revoked lease) makes the next call raise `DriverError`,
which aborts an experiment cleanly. A wildcard robot (`cell1/*`) is expanded by
`expand()` to every matching robot alive.
"""

from __future__ import annotations

import os
import socket
import threading
from pathlib import Path
from typing import Any, Callable, Literal

import anyio
import anyio.to_thread
import numpy as np
from pydantic import Field, field_validator

from urtune.engine.driver import Driver, DriverConfig
from urtune.errors import ConfigError, DriverError
from urtune.messages import DriverInfo, JointCommand, JointState, MessageError
from urtune_wire import bounded
from urtune_wire.auth import AuthError, AuthTag, Signer, Verifier
from urtune_wire.client import SignedReplies, bridges_of, discover, query, signed_request
from urtune_wire.keys import LEAVES, is_pattern, key, validate_robot
from urtune_wire.mailbox import Mailbox
from urtune_wire.protocol import LeaseRequest, WireProtocolError, StateTag, TuneRequest, dumps, loads_object
from urtune_wire.session import DEFAULT_ENDPOINT, POOL, SessionOptions, check_endpoint, resolve_mode, undeclare_all

from .edge import EdgeRun
from .notice import warn as _warn
from .keyring import Keyring
from .keyring import default_path as default_keyring

__all__ = ["ZenohDriver", "ZenohConfig"]


def _refusal(replies: SignedReplies) -> dict[str, Any] | None:
    """The first unauthenticated refusal a bridge sent (`{"error": ...}`); zenoh's own error
    replies (a query's "Timeout") and anything unreadable are none."""
    for raw in replies.unsigned_errors:
        try:
            d = loads_object(raw, "refusal", bounded.REPLY)
        except WireProtocolError:
            continue
        if isinstance(d.get("error"), str):
            return d
    return None


class ZenohConfig(DriverConfig):
    """Options of the remote driver (`-o KEY=VALUE`; `--robot`, `--connect` map here)."""

    robot: str = Field(description="robot ID served by a bridge, or a pattern such as cell1/* for a fleet")
    connect: list[str] = Field(default_factory=lambda: [DEFAULT_ENDPOINT], description="zenoh endpoints to connect to")
    mode: Literal["auto", "peer", "client"] = Field(
        "auto", description="zenoh session mode; auto: client with one endpoint (a bridge or a router), peer with several bridges")
    lease_timeout: float | None = Field(None, ge=0.05, le=600, description="lease timeout to ask for, s (default: the bridge's)")
    zenoh_config: str | None = Field(None, description="a zenoh JSON5 config file (TLS, access control)")
    timeout: float = Field(5.0, gt=0, le=600, description="how long to wait for a state or a reply, s")
    client: str = Field("", description="name announced to the bridge (default host:pid)")
    edge: Literal["auto", "always", "never"] = Field(
        "auto", description="run tunes on the bridge: auto (real-time robots), always, or never (drive cycle by cycle)")
    keyring: str | None = Field(None, description="file where this station keeps the owner keys of the edge tunes it "
                                "started (default $XDG_STATE_HOME/urtune/edge-jobs/ROBOT.json)")

    @field_validator("robot")
    @classmethod
    def _robot(cls, v: str) -> str:
        try:
            return validate_robot(v, pattern=True)
        except ConfigError as exc:
            raise ValueError(str(exc).removeprefix("robot: ")) from None

    @field_validator("connect")
    @classmethod
    def _connect(cls, v: list[str]) -> list[str]:
        try:
            return [check_endpoint(e) for e in v]
        except ConfigError as exc:
            raise ValueError(str(exc)) from None

    def session_options(self) -> SessionOptions:
        return SessionOptions(mode=resolve_mode(self.mode, self.connect), connect=tuple(self.connect), config_file=self.zenoh_config)


class ZenohDriver(Driver):
    """A remote robot served by an urtune bridge."""

    name = "zenoh"
    Config = ZenohConfig
    #: known on connect: the bridged robot's DriverInfo says whether it is real
    real_robot = None

    def __init__(self, config: Any = None, **options: Any) -> None:
        super().__init__(config, **options)
        self.config: ZenohConfig
        self.bridge_status: dict[str, Any] = {}
        self._keyring: Keyring | None = None
        self.lockstep = False
        self._session: Any = None
        self._options: SessionOptions | None = None
        self._entities: list[Any] = []
        self._reset()

    def _reset(self) -> None:
        self.dropped_states = 0
        self.forged = 0  # unsigned or badly signed states/errors ignored while holding the lease
        self.rejected_replies = 0  # replies to our signed requests that the bridge did not sign for them
        self._told_rejected: set[str] = set()
        self._box: Mailbox | None = None
        self._pub: Any = None
        self._streaming = False
        self._keys: dict[str, str] = {}
        self._lease: str | None = None
        self._signer: Signer | None = None
        self._verifier: Verifier | None = None
        self._epoch = ""
        self._seq = -1
        self._refusal: str | None = None  # why we only observe (lease refused), if we do
        self._pending: JointCommand | None = None
        self._failure: str | None = None
        self._gone = False  # the bridge left (or restarted): nothing more to tell it
        self._farewell: str | None = None  # the bridge's last word when it left in good order
        self._revoked: str | None = None  # the bridge's signed word that it ended our lease and stopped the robot
        self._unconfirmed_told = False  # stop() already raised "not confirmed" once
        self._stop_explained = False  # an error raised already says who stops the arm if this stop is not confirmed
        self._keepalive: threading.Thread | None = None
        self._quit = threading.Event()

    @property
    def robot(self) -> str:
        return self.config.robot

    # -- fleet ---------------------------------------------------------------------
    @classmethod
    async def expand(cls, config: DriverConfig) -> list[DriverConfig]:
        """One config per alive robot matching a wildcard `robot`; a plain ID is returned as is."""
        assert isinstance(config, ZenohConfig)
        if not is_pattern(config.robot):
            return [config]
        opts = config.session_options()
        session = POOL.acquire(opts)
        try:
            robots = await discover(session, config.robot, timeout=min(config.timeout, 2.0))
        finally:
            POOL.release(opts)
        if not robots:
            raise DriverError(f"no robot alive matches {config.robot!r} (connected to {', '.join(config.connect)})")
        return [config.model_copy(update={"robot": r}) for r in robots]

    # -- contract ------------------------------------------------------------------
    async def connect(self) -> None:
        import zenoh

        if is_pattern(self.config.robot):  # a pattern is fine when it names exactly one robot
            matches = await type(self).expand(self.config)
            if len(matches) > 1:
                names = ", ".join(c.robot for c in matches)  # type: ignore[attr-defined]
                raise ConfigError(f"robot: {self.config.robot!r} matches {len(matches)} robots ({names}); "
                                  "tune them from the CLI (one run each) or expand() the config first")
            self.config = matches[0]  # type: ignore[assignment]
        cfg = self.config
        self._reset()  # a driver may be entered again after it was closed
        self._keys = {leaf: key(cfg.robot, leaf) for leaf in LEAVES}
        self._options = cfg.session_options()
        self._session = POOL.acquire(self._options)
        self._box = box = Mailbox(65536)
        try:
            def on_alive(sample: Any) -> None:
                if sample.kind == zenoh.SampleKind.DELETE:
                    box.put(("lost", f"the bridge of robot {cfg.robot!r} left the network (liveliness token gone)"))

            # history=True: in client mode zenoh reports a token's loss only to subscribers
            # that asked for the tokens already present
            self._entities.append(self._session.liveliness().declare_subscriber(self._keys["alive"], on_alive, history=True))
            info_replies = await query(self._session, self._keys["info"], timeout=cfg.timeout)
            ok = [r for r in info_replies if r[2]]
            runs = (await bridges_of(self._session, cfg.robot, timeout=min(cfg.timeout, 2.0))).get(cfg.robot, [])
            if len(runs) > 1:
                raise DriverError(self._duplicate_message(runs))
            if not ok:
                raise DriverError(
                    f"no robot {cfg.robot!r} answers (connected to {', '.join(cfg.connect)}): is its bridge running, "
                    "and does its access control admit this client? `urtune robots --connect ...` lists the robots alive"
                )
            try:
                info = DriverInfo.from_json(loads_object(ok[0][1], "info", bounded.REPLY))
                status_replies = [r for r in await query(self._session, self._keys["status"], timeout=cfg.timeout) if r[2]]
                self.bridge_status = loads_object(status_replies[0][1], "status", bounded.REPLY) if status_replies else {}
            except (MessageError, WireProtocolError) as exc:
                raise DriverError(f"robot {cfg.robot!r}: the bridge sent a bad reply: {exc}") from None
            self.lockstep = self.bridge_status.get("mode") == "lockstep"
            self._entities.append(self._session.declare_subscriber(self._keys["error"], self._on_error))
            self._info = info
            self.real_robot = info.has("real_robot")  # type: ignore[misc]
        except BaseException:
            self._teardown()
            raise

    def _stream(self) -> None:
        """Subscribe to the states and declare the command publisher (cycle-by-cycle driving
        only: an edge tune needs neither, and a station must not pay 500 Hz per robot)."""
        if self._streaming:
            return
        import zenoh

        self._entities.append(self._session.declare_subscriber(self._keys["state"], self._on_state))
        self._pub = self._session.declare_publisher(
            self._keys["command"], express=True, congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME, encoding=zenoh.Encoding.APPLICATION_JSON,
        )
        self._entities.append(self._pub)
        self._streaming = True

    def _on_state(self, sample: Any) -> None:
        try:
            att = sample.attachment
            tag = StateTag.decode(att.to_bytes() if att is not None else None)
            payload = sample.payload.to_bytes()
            verifier = self._verifier
            if verifier is not None and tag.seq > self._seq:  # holding the lease: only the bridge's signed states count
                if tag.auth is None:
                    self.forged += 1
                    return
                verifier.check("state", tag.auth, payload)
            state = JointState.from_json(bounded.loads_object(payload, "state", bounded.REPLY, MessageError))
        except (WireProtocolError, MessageError, AuthError, ValueError):
            if self._verifier is not None:
                self.forged += 1
            return  # not a state of ours: ignored (the read timeout catches silence)
        assert self._box is not None
        self._box.put(("state", tag, state))

    def _on_error(self, sample: Any) -> None:
        try:
            payload = sample.payload.to_bytes()
            d = loads_object(payload, "error", bounded.REPLY)
            lease = d.get("lease")
            # about a lease (or, while we hold one, the bridge's farewell): believed only
            # when the bridge signed it for ours
            if lease is not None or (self._verifier is not None and d.get("kind") == "closing"):
                verifier = self._verifier
                if verifier is None or lease != self._lease:
                    return
                att = sample.attachment
                verifier.check("error", AuthTag.decode(att.to_bytes() if att is not None else None), payload)
        except (WireProtocolError, AuthError, ValueError):
            self.forged += 1
            return
        if d.get("kind") == "closing":
            if d.get("epoch", self._epoch) == self._epoch:  # another bridge run's farewell says nothing of ours
                self._farewell = str(d.get("message", ""))
            return
        if lease is not None and d.get("kind") in ("expired", "duplicate"):
            # signed for our lease: the bridge ended it and stopped the robot itself (it says so)
            self._revoked = str(d.get("message", d.get("kind")))
        if self._box is not None:
            self._box.put(("error", d))

    async def read(self) -> JointState:
        self._check()
        self._stream()
        if self._lease is None and self._refusal is None:
            first = await self._acquire(observe_if_refused=True)
            if self.lockstep or self._refusal is not None:
                return first
        if self._lease is None:  # observing: states come only as the bridge publishes them
            return await self._wait_state(lambda seq: seq > self._seq)
        assert self._signer is not None
        if self.lockstep:
            cmd, self._pending = self._pending, None
            payload = cmd.to_json() if cmd is not None else b""
            self._pub.put(payload, attachment=self._signer.attachment("command", payload, self._seq))
            return await self._wait_state(lambda seq: seq == self._seq + 1)
        return await self._wait_state(lambda seq: seq > self._seq)

    async def write(self, command: JointCommand) -> None:
        self._check()
        self._stream()
        if self._lease is None:
            await self._acquire(observe_if_refused=False)  # raises with the bridge's reason
        if self.lockstep:
            self._pending = command  # sent with the next read(), tagged with the state it answers
        else:
            assert self._signer is not None
            payload = command.to_json()
            self._pub.put(payload, attachment=self._signer.attachment("command", payload, max(self._seq, 0)))

    async def stop(self) -> None:
        """Ask the bridge to stop the robot and wait for its confirmation."""
        self._pending = None
        if self._lease is None or self._session is None:
            return
        if self._gone:
            for _ in range(20):  # its farewell comes before its liveliness token goes; allow for thread order
                if self._farewell is not None:
                    break
                await anyio.sleep(0.005)
            if (self._farewell is not None and "FAILED" not in self._farewell) or self._unconfirmed_told:
                return  # the bridge stopped the driver on its way out (or we already said it did not)
            self._unconfirmed_told = True
            raise DriverError(f"robot {self.robot!r}: the bridge vanished without confirming that it stopped the robot "
                              "(a crash or a cut network: a real robot's own watchdog must stop it)")
        if self._revoked is not None:
            return  # the bridge revoked our lease and stopped the robot as it did (signed): nothing left to stop
        replies = await self._lease_op("stop")
        if not replies.ok and self._stop_explained:
            return  # the error on its way out already says the stop is the bridge's lease watchdog's now
        if not replies.ok:
            why = ("the bridge refused it" if replies.authentic else
                   f"no confirmation signed by the bridge within {self.config.timeout:g} s"
                   + (f" ({replies.rejected} unsigned replies rejected)" if replies.rejected else ""))
            raise DriverError(f"robot {self.robot!r}: the stop was not confirmed: {why} "
                              "(the bridge stops the robot itself when the lease lapses)")

    async def close(self) -> None:
        self._quit.set()
        try:
            if self._lease is not None and not self._gone and self._session is not None:
                with anyio.move_on_after(self.config.timeout):
                    await self._lease_op("release")
        finally:
            self._lease = None
            self._teardown()

    async def true_response(self, joint: int, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._check()
        if not self.info.has("truth"):
            raise NotImplementedError(f"robot {self.robot!r} ({self.info.name}) does not know its true response")
        replies = await query(self._session, self._keys["truth"],
                              dumps({"joint": int(joint), "omega": [float(w) for w in np.atleast_1d(omega)]}),
                              timeout=self.config.timeout)
        if not replies:
            raise DriverError(f"robot {self.robot!r}: no answer to the true-response query")
        k, raw, ok = replies[0]
        try:
            d = loads_object(raw, "truth reply", bounded.REPLY)
            if not ok:
                if d.get("error") == "unsupported":
                    raise NotImplementedError(d.get("message", ""))
                raise DriverError(f"robot {self.robot!r}: true response failed: {d.get('message')}")
            P = np.array([complex(float(re), float(im)) for re, im in d["P"]])
            dP = np.array([complex(float(re), float(im)) for re, im in d["dP"]])
        except (WireProtocolError, KeyError, TypeError, ValueError) as exc:
            raise DriverError(f"robot {self.robot!r}: bad true-response reply: {exc}") from None
        return P, dP

    def suggested_spec(self) -> dict[str, Any] | None:
        spec = self.bridge_status.get("suggested_spec")
        return dict(spec) if isinstance(spec, dict) else None

    # -- edge tunes ----------------------------------------------------------------
    @property
    def uses_edge(self) -> bool:
        """Tunes run on the bridge: a real-time robot (option `edge`: auto), or always."""
        mode = self.config.edge
        return mode == "always" or (mode == "auto" and not self.lockstep)

    def remote_tuner(self) -> "ZenohDriver | None":
        """How `urtune tune` runs a tune of this robot: on the bridge (this driver's
        `tune_at_edge`), or None to drive it cycle by cycle from here (virtual-time robots,
        exactly)."""
        return self if self.uses_edge else None

    async def tune_at_edge(self, spec: Any, *, events: Callable[[Any], None] | None = None, taps: Any = None,
                           on_abort: Callable[[dict[str, Any]], None] | None = None) -> Any:
        """Run `urtune.tune(spec)` on the bridge, next to the robot; the TuneResult, or the
        engine's exception as at home (ExperimentAborted with the partial record, ...);
        `on_abort` receives the partial record the edge kept when the run is interrupted."""
        self._check()
        if self._lease is None:
            await self._acquire(observe_if_refused=False)
        return await EdgeRun(self, spec, events, taps, on_abort).run()

    def edge_client(self) -> EdgeRun:
        """Requests about the bridge's jobs (list, outcome, collect, log); needs the lease."""
        return EdgeRun(self, None, None, None)

    def keyring(self) -> Keyring:
        """This station's owner keys of the robot's edge tunes (`-o keyring=FILE`, or the default)."""
        if self._keyring is None or self._keyring.robot != self.robot:
            path = Path(self.config.keyring) if self.config.keyring else default_keyring(self.robot)
            self._keyring = Keyring(path, self.robot, _warn)
        return self._keyring

    async def tune_request(self, body: dict[str, Any], *, limits: bounded.Limits = bounded.REPLY,
                           raw: bool = False) -> tuple[bool, Any, bytes | None]:
        """One signed request on `tune`: (ok, decoded reply or raw bytes, reply attachment)."""
        self._check()
        assert self._signer is not None and self._verifier is not None
        op = str(body.get("op", ""))
        payload = TuneRequest(**body).encode()
        signer, verifier = self._signer, self._verifier
        replies = await anyio.to_thread.run_sync(
            lambda: signed_request(self._session, self._keys["tune"], "tune", op, payload, signer, verifier,
                                   timeout=self.config.timeout))
        self._tell_rejected(op, replies)
        if not replies.authentic:
            d = _refusal(replies)
            if d is not None:  # a refusal the bridge could not sign (our lease is unknown to it)
                return False, {**d, "unauthenticated": True}, None
            raise DriverError(f"robot {self.robot!r}: no answer signed by the bridge to the tune request {op!r} within "
                              f"{self.config.timeout:g} s" + (f" ({replies.rejected} unsigned ones rejected)" if replies.rejected else ""))
        ok = bool(replies.ok)
        if raw and ok:
            return ok, replies.payload, replies.meta
        try:
            d = loads_object(replies.payload, "tune reply", limits)
        except WireProtocolError as exc:
            raise DriverError(f"robot {self.robot!r}: bad tune reply: {exc}") from None
        if op == "start" and ok and isinstance(d.get("job"), str) and isinstance(d.get("owner_key"), str):
            self.keyring().add(d["job"], d["owner_key"])  # this station owns the job: its later requests prove it
        return ok, d, replies.meta

    def next_item(self) -> Mailbox:
        assert self._box is not None
        return self._box

    # -- internals -----------------------------------------------------------------
    def _check(self) -> None:
        if self._session is None:
            raise DriverError("zenoh driver: not connected")
        if self._failure is None and self._box is not None:
            lost = self._box.find(lambda item: item[0] == "lost")  # a loss reported since the last call
            if lost is not None:
                self._failure, self._gone = lost[1], True
        if self._failure is not None:
            raise DriverError(self._failure)

    async def _lease_op(self, op: str) -> SignedReplies:
        """stop / release, signed; the reply counts only when the bridge signed it for this request."""
        assert self._signer is not None and self._verifier is not None
        payload = LeaseRequest(op).encode()
        signer, verifier = self._signer, self._verifier
        replies = await anyio.to_thread.run_sync(
            lambda: signed_request(self._session, self._keys["lease"], "lease", op, payload, signer, verifier,
                                   timeout=self.config.timeout))
        self._tell_rejected(op, replies)
        return replies

    async def _acquire(self, *, observe_if_refused: bool, jobs_only: bool = False) -> JointState:
        """Take the commander lease; its grant carries the current state (the first read).
        `jobs_only`: a read-only lease, to list, read and collect edge tunes (`urtune jobs`),
        which a bridge without --allow-commands grants too; it commands nothing.

        A refusal (read-only bridge, lease held by another client) either raises, or, for
        a first `read()`, leaves the driver observing: reads work, the first write raises."""
        cfg = self.config
        client = cfg.client or f"{socket.gethostname()}:{os.getpid()}"
        request = LeaseRequest("acquire", client=client, timeout=cfg.lease_timeout, purpose="jobs" if jobs_only else "")
        replies = await query(self._session, self._keys["lease"], request.encode(), timeout=cfg.timeout)
        if not replies:
            raise DriverError(f"robot {self.robot!r}: no answer to the lease request within {cfg.timeout:g} s "
                              "(bridge gone, or its access control does not let this client command)")
        if len(replies) > 1:  # more than one bridge (or an impersonator) serves this ID: command none
            raise DriverError(await self._refuse_many(replies))
        _, raw, ok = replies[0]
        try:
            d = loads_object(raw, "lease reply", bounded.REPLY)
            if not ok:
                self._refusal = f"robot {self.robot!r}: lease refused: {d.get('message', d.get('error'))}"
                if not observe_if_refused or d.get("error") not in ("read_only", "held"):
                    raise DriverError(self._refusal)
                st = self.bridge_status = await self._status()
                self._seq, self._epoch = int(st["seq"]), str(st["epoch"])
                return JointState.from_json(st["state"])
            first = JointState.from_json(d["state"])
            seq, epoch = int(d["seq"]), str(d["epoch"])
            self.lockstep = d.get("mode") == "lockstep"
            timeout = float(d["timeout"])
            lease, secret = str(d["lease"]), bytes.fromhex(str(d["key"]))
        except (WireProtocolError, MessageError, KeyError, TypeError, ValueError) as exc:
            raise DriverError(f"robot {self.robot!r}: bad lease reply: {exc}") from None
        self._seq, self._epoch = seq, epoch
        self._refusal = None
        self._signer = Signer(secret, self.robot, lease)
        self._verifier = Verifier(secret, self.robot, lease)
        self._lease = lease
        self._keepalive = threading.Thread(target=self._renew_loop, args=(timeout, self._quit), daemon=True,
                                           name=f"urtune-lease-{self.robot}")
        self._keepalive.start()
        return first

    async def _refuse_many(self, replies: list[tuple[str, bytes, bool]]) -> str:
        """Release every lease granted among several answers (nothing was commanded under
        any), and say why nothing will be."""
        runs = []
        for _, raw, ok in replies:
            try:
                d = loads_object(raw, "lease reply", bounded.REPLY)
            except WireProtocolError:
                runs.append("?")
                continue
            runs.append(str(d.get("epoch", "?"))[:16])
            if ok and isinstance(d.get("lease"), str) and isinstance(d.get("key"), str):
                try:
                    signer = Signer(bytes.fromhex(d["key"]), self.robot, d["lease"])
                except ValueError:
                    continue
                payload = LeaseRequest("release").encode()
                with anyio.move_on_after(self.config.timeout):
                    await query(self._session, self._keys["lease"], payload, timeout=min(self.config.timeout, 1.0),
                                attachment=signer.attachment("lease", payload))
        return (f"robot {self.robot!r}: {len(replies)} bridges answered the lease request (runs {', '.join(runs)}): "
                "one robot per identity — refusing to command any of them, nothing moved; give each robot its own "
                "--robot ID (`urtune robots` lists them)")

    async def _status(self) -> dict[str, Any]:
        replies = [r for r in await query(self._session, self._keys["status"], timeout=self.config.timeout) if r[2]]
        if not replies:
            raise DriverError(f"robot {self.robot!r}: no answer to the status query")
        return loads_object(replies[0][1], "status", bounded.REPLY)

    def _renew_loop(self, timeout: float, quit: threading.Event) -> None:
        """Renew the lease every quarter timeout (a thread, so a busy event loop cannot lose it)."""
        session, box, k, signer, verifier = self._session, self._box, self._keys["lease"], self._signer, self._verifier
        assert box is not None and signer is not None and verifier is not None
        payload = LeaseRequest("renew").encode()
        while not quit.wait(timeout / 4):
            try:
                replies = signed_request(session, k, "renew", "renew", payload, signer, verifier, timeout=timeout)
            except Exception:
                return
            if quit.is_set():
                return
            self._tell_rejected("renew", replies)
            if replies.ok:
                continue
            if replies.authentic:  # the bridge itself says no (signed): our lease is over
                box.put(("lost", f"robot {self.robot!r}: the bridge revoked our lease "
                                 f"({replies.payload[:300].decode(errors='replace')})"))
                return
            refusal = _refusal(replies)  # zenoh's own "Timeout" is no refusal: a silent bridge is the watchdog's
            if refusal is not None:  # a bridge that does not know our lease (restarted: it cannot sign)
                other = refusal.get("epoch")
                if isinstance(other, str) and other != self._epoch:  # another bridge run answers
                    box.put(("lost", self._void_message(other)))
                else:
                    box.put(("lost", f"robot {self.robot!r}: the bridge revoked our lease (unauthenticated reply: "
                                     f"{str(refusal.get('message', refusal.get('error')))[:300]})"))
                return

    async def _wait_state(self, wanted: Any) -> JointState:
        assert self._box is not None
        deadline = anyio.current_time() + self.config.timeout
        found: tuple[int, JointState] | None = None
        while True:
            item = self._box.get_nowait()
            if item is None:
                if found is not None:
                    self._seq = found[0]
                    return found[1]
                remaining = deadline - anyio.current_time()
                item = await self._box.get(remaining) if remaining > 0 else None
                if item is None:
                    self._gone = True
                    self._failure = f"robot {self.robot!r}: no state for {self.config.timeout:g} s (bridge stalled or unreachable)"
                    raise DriverError(self._failure)
            kind = item[0]
            if kind == "state":
                tag, state = item[1], item[2]
                if tag.epoch != self._epoch:
                    self._gone = True
                    self._failure = self._void_message(tag.epoch)
                    raise DriverError(self._failure)
                if wanted(tag.seq):
                    if found is not None:
                        self.dropped_states += 1
                    found = (tag.seq, state)
                    if self.lockstep:
                        self._seq = tag.seq
                        return state
            elif kind == "error":
                d = item[1]
                if self._lease is not None and d.get("lease") == self._lease:
                    self._failure = f"robot {self.robot!r}: the bridge rejected our command ({d.get('kind')}): {d.get('message')}"
                    raise DriverError(self._failure)
            elif kind == "lost":
                self._failure, self._gone = item[1], True
                raise DriverError(self._failure)

    def _duplicate_message(self, runs: list[str]) -> str:
        return (f"robot {self.robot!r} is announced by {len(runs)} bridges (runs {', '.join(runs)}): one robot per "
                "identity — refusing to command any of them, nothing moved; give each robot its own --robot ID "
                "(`urtune robots` lists them)")

    def _tell_rejected(self, op: str, replies: SignedReplies) -> None:
        """Count replies the bridge did not sign for our request, and say so once per op."""
        if not replies.rejected:
            return
        self.rejected_replies += replies.rejected
        if op not in self._told_rejected:
            self._told_rejected.add(op)
            _warn(f"robot {self.robot!r}: rejected {replies.rejected} repl{'y' if replies.rejected == 1 else 'ies'} to "
                  f"{op!r} not signed by the bridge for this request (another participant answers on "
                  f"urtune/{self.robot}/: an impersonator?); the bridge's own answer was {'taken' if replies.authentic else 'not received'}")

    def _void_message(self, other_epoch: str) -> str:
        """Why a state or reply from another bridge run ends the experiment."""
        return (f"robot {self.robot!r}: the bridge restarted (our lease is void): bridge run {other_epoch} "
                f"is serving it, our lease was granted by run {self._epoch} (a restarted bridge, or a second "
                "bridge with the same robot ID)")

    def _teardown(self) -> None:
        self._quit.set()
        undeclare_all(self._entities)
        self._pub = None
        self._streaming = False
        if self._session is not None and self._options is not None:
            POOL.release(self._options)
        self._session = None
