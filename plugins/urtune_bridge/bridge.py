"""The bridge: serve one driver over zenoh so a remote station can tune it.

Keys under `urtune/<robot>/` (see `keys.LEAVES`): states are published on `state`,
commands arrive on `command`, `info`/`status`/`lease`/`truth`/`tune` are queryables,
`progress` carries edge-tune events and `alive` is a liveliness token.

Commands are accepted only with `allow_commands`, only from the holder of the lease —
every one authenticated with the lease key (`auth`: HMAC over sequence number and
payload; replays and out-of-order messages rejected) — and only within the driver's
velocity limits. Forged, replayed or unauthenticated messages are counted and ignored;
an authenticated one that is wrong (malformed, stale, over a limit) is counted and
reported to the holder on `error`, signed. Every payload is parsed within bounds
(`bounded`); nothing a client sends ends the bridge.

Pacing modes for remote driving:
- lock-step (drivers with the "virtual_time" capability): the bridge publishes state k,
  waits for the command answering it, writes it, reads state k+1 and publishes it. The
  remote run is then the same computation as a local one, bit for bit.
- real time (real drivers, or `realtime=True`): the bridge reads and publishes each state
  the driver produces and writes the command answering it as soon as it arrives (late
  commands still count if nothing newer was written), one driver call at a time.

Edge tunes (`service.TuneService`, on `tune`): the holder sends a TuneSpec and the
bridge runs the experiment itself against its driver — the way real-time robots are
tuned remotely; the serving loop then only answers queries and watches the lease.

Safety: a lease holder silent (no command, no renew) for the lease timeout loses the
lease and the robot is stopped (an edge tune is cancelled, which stops it); in real time
the robot is also stopped when commands stop coming for that long. Leaving the bridge
(Ctrl-C, error) stops the driver.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import secrets
import threading
import time
from pathlib import Path
from typing import Any, Callable

import anyio
import numpy as np

from urtune.engine.driver import Driver
from urtune.messages import DriverInfo, JointCommand, JointState, MessageError

from urtune_wire import bounded
from urtune_wire.auth import AuthError, AuthTag, Signer, Verifier, new_key

from .lease import Lease
from urtune_wire.keys import LEAVES, bridge_from_token, bridge_token, key, validate_robot
from urtune_wire.mailbox import Mailbox
from urtune_wire.protocol import LeaseRequest, WireProtocolError, StateTag, TuneRequest, dumps, loads_object
from urtune_wire.session import DEFAULT_ENDPOINT, SessionOptions, open_session, undeclare_all

__all__ = ["Bridge", "COUNTERS", "MIN_LEASE_TIMEOUT", "SignedQuery"]

#: The counters a bridge keeps (reported by the `status` queryable).
COUNTERS = (
    "states_published",
    "commands_accepted",
    "steps",
    "rejected_no_lease",
    "rejected_read_only",
    "rejected_auth",
    "rejected_replay",
    "rejected_stale",
    "rejected_limits",
    "rejected_busy",
    "malformed",
    "leases_granted",
    "leases_refused",
    "leases_expired",
    "stops",
    "jobs_started",
    "jobs_done",
    "jobs_failed",
    "overload",
    "rejected_duplicate",
)

MIN_LEASE_TIMEOUT = 0.05
#: most items queued for the serving loop; a flood beyond it is dropped (counted as overload)
MAILBOX_LIMIT = 4096
#: most unauthenticated requests (truth, acquire) of each kind waiting for the loop
MAX_PENDING = 8
#: most frequencies one truth query may ask for
MAX_TRUTH_POINTS = 10000


class SignedQuery:
    """A query authenticated under a lease, answered signed: every reply — an error too —
    is a reply sample whose `ReplyTag` names the request it answers (channel and counter),
    so the holder can tell the bridge's answer from anyone else's."""

    __slots__ = ("query", "key_expr", "lease", "channel", "n", "op")

    def __init__(self, query: Any, key_expr: str, lease: Lease, channel: str, n: int, op: str) -> None:
        self.query, self.key_expr, self.lease, self.channel, self.n, self.op = query, key_expr, lease, channel, n, op

    def reply(self, key_expr: str, payload: bytes, attachment: bytes | None = None) -> None:
        """A success; `attachment` (JSON text) travels as the signed tag's metadata."""
        tag = self.lease.signer.reply(self.channel, self.n, self.op, True, payload, attachment or b"")
        self.query.reply(key_expr, payload, attachment=tag)

    def reply_err(self, payload: bytes) -> None:
        """An error (`{"error", "message"}`), signed like a success, marked as an error."""
        self.query.reply(self.key_expr, payload, attachment=self.lease.signer.reply(self.channel, self.n, self.op, False, payload))

    def drop(self) -> None:
        self.query.drop()


class Bridge:
    """Serve `driver` as robot `robot` on a zenoh session until cancelled."""

    def __init__(
        self,
        driver: Driver,
        robot: str,
        *,
        session: SessionOptions | None = None,
        allow_commands: bool = False,
        lease_timeout: float = 1.0,
        realtime: bool = False,
        jobs_dir: Path | None = None,
        recorder: Callable[[Path], Any] | None = None,
        log: Callable[[str], None] | None = None,
        share_jobs: bool = False,
        max_jobs: int | None = None,
        max_bytes: int | None = None,
    ) -> None:
        if not (MIN_LEASE_TIMEOUT <= lease_timeout <= 600):
            raise ValueError(f"lease_timeout: {lease_timeout} s outside [{MIN_LEASE_TIMEOUT}, 600]")
        from .service import TuneService

        self.driver = driver
        self.robot = validate_robot(robot)
        self.options = session or SessionOptions(listen=(DEFAULT_ENDPOINT,))
        self.allow_commands = allow_commands
        self.lease_timeout = float(lease_timeout)
        self.realtime_requested = realtime
        self.log = log or (lambda _msg: None)
        self.counters: dict[str, int] = {c: 0 for c in COUNTERS}  # the loop's; zenoh's threads count in _tcounts
        self._tlock = threading.Lock()
        self._tcounts: collections.Counter[str] = collections.Counter()
        self._pending = {"truth": 0, "acquire": 0}
        self.epoch = secrets.token_hex(6)
        #: runs of other bridges announcing this robot ID (one robot per identity: none commands while any does)
        self.duplicates: set[str] = set()
        self.keys = {leaf: key(robot, leaf) for leaf in LEAVES}
        self.lockstep = False
        self.paced = False  # a virtual-time driver served in real time, paced to the wall clock
        self.seq = 0
        self.state: JointState | None = None
        self.last_stop: dict[str, Any] | None = None
        self.service = TuneService(self, jobs_dir, recorder, share_jobs=share_jobs, max_jobs=max_jobs, max_bytes=max_bytes)
        self._lease: Lease | None = None
        self.driver_info: DriverInfo | None = None
        self._info_json = b""
        self._mailbox: Mailbox | None = None
        self._session: Any = None
        self._entities: list[Any] = []
        self._state_pub: Any = None
        self._error_pub: Any = None
        self._progress_pub: Any = None
        self.task_group: Any = None
        self.stopped_since_command = True
        self._answered = False  # real time: the command answering the current state was written
        self._last_written = -1  # real time: seq answered by the last command written
        self._published_at: collections.deque[tuple[int, float]] = collections.deque(maxlen=256)
        #: state→command round trips (s): publication of state k to arrival of the command answering it
        self.round_trips: collections.deque[float] = collections.deque(maxlen=20000)

    # -- lifecycle ------------------------------------------------------------------
    async def serve(self, *, task_status: anyio.abc.TaskStatus[Any] = anyio.TASK_STATUS_IGNORED) -> None:
        """Connect the driver, declare the keys, serve until cancelled; always stops the driver."""
        import zenoh

        self._mailbox = Mailbox(MAILBOX_LIMIT)
        self._session = open_session(self.options)
        stopped = False
        try:
            await self.driver.__aenter__()  # `async with driver`, spelled out to know the stop went through
            try:
                async with anyio.create_task_group() as tg:  # the serving loop, and an edge tune when one runs
                    self.task_group = tg
                    await self._serve(zenoh, task_status)
            finally:
                await self.driver.__aexit__(None, None, None)  # stop (shielded), then close
                stopped = True
        finally:
            self.log("bridge: leaving the network" + (" (the driver was stopped)" if stopped else ""))
            if self._error_pub is not None:
                try:  # tell clients the robot was stopped before the token goes
                    self._report("closing", self._lease, None, "the bridge is leaving; the driver was stopped" if stopped
                                 else "the bridge is leaving; stopping the driver FAILED")
                except Exception:
                    pass
            undeclare_all(self._entities)
            try:
                self._session.close()
            except Exception:
                pass

    async def _serve(self, zenoh: Any, task_status: anyio.abc.TaskStatus[Any]) -> None:
        info = self.driver.info
        virtual = info.has("virtual_time")
        self.lockstep = virtual and not self.realtime_requested
        self.paced = virtual and not self.lockstep
        if self.paced:  # paced to the wall clock: no longer virtual time
            info = dataclasses.replace(info, capabilities=tuple(c for c in info.capabilities if c != "virtual_time"))
        self.driver_info = info
        self._info_json = info.to_json()
        self.state = await self.driver.read()
        self.seq = 0
        self._declare(zenoh)
        self._publish_state()
        mode = "lock-step" if self.lockstep else "real time"
        self.log(
            f"bridge: serving {info.name!r} as {self.robot!r} ({mode}, "
            f"{'commands allowed' if self.allow_commands else 'read-only'}, lease timeout {self.lease_timeout:g} s) "
            f"on {', '.join(self.options.listen + self.options.connect) or 'the configured endpoints'}"
        )
        task_status.started(self)
        if self.lockstep:
            await self._serve_loop()
        else:
            await self._realtime_loop(paced=virtual)

    def _watch_duplicates(self) -> None:
        """Announce this run under `bridge/<run>` and watch that key: another bridge serving
        the same robot ID (a misconfigured cell, a copied config) is seen at once, both
        ways, before anything answers a lease request."""
        s, box = self._session, self._mailbox
        assert box is not None
        pattern = f"{self.keys['bridge']}/*"

        def seen(key_expr: str, present: bool) -> None:
            parsed = bridge_from_token(key_expr)
            if parsed is None or parsed[0] != self.robot or parsed[1] == self.epoch:
                return
            with self._tlock:
                before = set(self.duplicates)
                (self.duplicates.add if present else self.duplicates.discard)(parsed[1])
                changed = before != self.duplicates
            if changed:
                box.put(("duplicate", parsed[1], present, time.monotonic()))

        for reply in s.liveliness().get(pattern, timeout=1.0):  # who is there already
            if reply.ok is not None:
                seen(str(reply.ok.key_expr), True)

        def on_token(sample: Any) -> None:
            try:
                import zenoh

                seen(str(sample.key_expr), sample.kind != zenoh.SampleKind.DELETE)
            except Exception:
                pass

        self._entities.append(s.liveliness().declare_token(bridge_token(self.robot, self.epoch)))
        self._entities.append(s.liveliness().declare_subscriber(pattern, on_token, history=True))

    async def _on_duplicate(self, other: str, present: bool, now: float) -> None:
        """Another bridge announcing this ID appeared (or left): say so; while any is there
        refuse every command, revoke the lease and stop the robot (a running tune is
        cancelled): nobody can tell which robot a station would move."""
        if not present:
            self.log(f"bridge: the other bridge (run {other}) announcing {self.robot!r} left"
                     + ("" if self.duplicates else "; serving commands again"))
            return
        self.log(f"bridge: ANOTHER BRIDGE (run {other}) announces robot ID {self.robot!r}: one robot per identity — "
                 "refusing commands while it does (check both cells' --robot)")
        lease, self._lease = self._lease, None
        if lease is not None:
            self._report("duplicate", lease, None, f"another bridge (run {other}) announces robot ID {self.robot!r}: "
                                                   "the lease is revoked and the robot stopped")
        if self.service.busy:
            await self.service.cancel(f"another bridge (run {other}) announces robot ID {self.robot!r}", wait=True)
        elif lease is not None and not lease.read_only:
            await self.stop_arm(f"another bridge (run {other}) announces robot ID {self.robot!r}")

    def _duplicate_message(self) -> str:
        return (f"robot {self.robot!r} is announced by {len(self.duplicates) + 1} bridges (runs {self.epoch}, "
                f"{', '.join(sorted(self.duplicates))}): one robot per identity, none serves commands until one leaves")

    def _declare(self, zenoh: Any) -> None:
        s, k, box = self._session, self.keys, self._mailbox
        assert box is not None
        self._watch_duplicates()
        # lock-step must never lose a state (the client waits for it); in real time a slow
        # watcher must never hold the control loop up, and a newer state supersedes a lost one
        congestion = zenoh.CongestionControl.BLOCK if self.lockstep else zenoh.CongestionControl.DROP
        self._state_pub = s.declare_publisher(
            k["state"], express=True, congestion_control=congestion,
            priority=zenoh.Priority.REAL_TIME, encoding=zenoh.Encoding.APPLICATION_JSON,
        )
        self._error_pub = s.declare_publisher(k["error"], encoding=zenoh.Encoding.APPLICATION_JSON)
        # progress is rare (a few events per second) and must not be lost
        self._progress_pub = s.declare_publisher(k["progress"], congestion_control=zenoh.CongestionControl.BLOCK,
                                                 encoding=zenoh.Encoding.APPLICATION_JSON)

        def on_command(sample: Any) -> None:
            try:
                att = sample.attachment
                self._admit_command(sample.payload.to_bytes(), att.to_bytes() if att is not None else None, time.monotonic())
            except Exception:  # never raise into zenoh's thread
                pass

        def on_query(kind: str) -> Callable[[Any], None]:
            def handler(query: Any) -> None:
                try:
                    self._admit_query(kind, query, time.monotonic())
                except Exception:
                    pass
            return handler

        self._entities += [
            self._state_pub,
            self._error_pub,
            self._progress_pub,
            s.declare_subscriber(k["command"], on_command),
            s.declare_queryable(k["info"], self._on_info),
            s.declare_queryable(k["status"], self._on_status),
            s.declare_queryable(k["lease"], on_query("lease")),
            s.declare_queryable(k["truth"], on_query("truth")),
            s.declare_queryable(k["tune"], on_query("tune")),
        ]
        # last: the robot is announced only once everything answers
        self._entities.append(s.liveliness().declare_token(k["alive"]))

    # -- admission, in zenoh's thread: only authenticated work reaches the loop ----------
    def _count(self, counter: str) -> None:
        with self._tlock:
            self._tcounts[counter] += 1

    def _admit_command(self, payload: bytes, attachment: bytes | None, now: float) -> None:
        """Authenticate a command on arrival: a forged, replayed or unleased one is counted
        and dropped here, so a flood of them never delays the holder's commands."""
        if not self.allow_commands:
            self._count("rejected_read_only")
            return
        if self.duplicates:
            self._count("rejected_duplicate")
            return
        lease, tag, why = self.authenticate("command", payload, attachment)
        if lease is None or tag is None:
            self._count(why)
            return
        if lease.read_only:  # a jobs lease commands nothing
            self._count("rejected_read_only")
            return
        assert self._mailbox is not None
        self._mailbox.put(("command", payload, tag, lease, now))

    def _admit_query(self, kind: str, query: Any, now: float) -> None:
        """Parse (bounded) and authenticate a query on arrival; answer the bad ones here. Of
        the unauthenticated kinds (truth, acquire) at most `MAX_PENDING` each wait at a time."""
        assert self._mailbox is not None
        payload = query.payload.to_bytes() if query.payload is not None else b""
        att = query.attachment
        attachment = att.to_bytes() if att is not None else None
        req: Any = None
        if kind != "truth":
            try:
                req = LeaseRequest.decode(payload) if kind == "lease" else TuneRequest.decode(payload)
            except WireProtocolError as exc:
                self._count("malformed")
                query.reply_err(dumps({"error": "malformed", "message": str(exc)[:200]}))
                return
        if kind == "truth" or req.op == "acquire":
            slot = "truth" if kind == "truth" else "acquire"
            with self._tlock:
                full = self._pending[slot] >= MAX_PENDING
                if not full:
                    self._pending[slot] += 1
            if full or not self._mailbox.put((kind, query, req, None, now)):
                if not full:
                    with self._tlock:
                        self._pending[slot] -= 1
                self._count("overload")
                query.reply_err(dumps({"error": "overload", "message": "too many requests waiting; try again"}))
            return
        if kind == "lease" and req.op == "renew" and self._renew_now(query, payload, attachment, now):
            return
        channel = "tune" if kind == "tune" else ("renew" if req.op == "renew" else "lease")
        lease, tag, why = self.authenticate(channel, payload, attachment)
        if lease is None or tag is None:
            self._count(why)
            error = "no_lease" if kind == "tune" else "invalid_lease"
            query.reply_err(dumps({"error": error, "epoch": self.epoch,  # a client can tell another bridge run
                                   "message": "no such lease, or the request is not authenticated (expired, released, "
                                              "replayed, or the bridge restarted)"}))
            return
        query = SignedQuery(query, self.keys[kind], lease, channel, tag.n, req.op)  # answered signed from here on
        if not self._mailbox.put((kind, query, req, lease, now)):
            query.reply_err(dumps({"error": "overload", "message": "the bridge is overloaded; try again"}))

    # -- answered directly in zenoh's thread (read-only snapshots) ----------------------
    def _on_info(self, query: Any) -> None:
        try:
            query.reply(self.keys["info"], self._info_json)
        except Exception:
            pass

    def status(self) -> dict[str, Any]:
        """Mode, lease holder and counters, as served on `urtune/ID/status`."""
        lease = self._lease
        now = time.monotonic()
        counters = dict(self.counters)
        with self._tlock:
            for k, v in self._tcounts.items():
                counters[k] += v
        counters["overload"] += self._mailbox.dropped if self._mailbox is not None else 0
        return {
            "robot": self.robot,
            "driver": self.driver_info.name if self.driver_info else None,
            "mode": "lockstep" if self.lockstep else "realtime",
            "allow_commands": self.allow_commands,
            "lease_timeout": self.lease_timeout,
            "lease": None if lease is None else {"client": lease.client, "expires_in": max(0.0, lease.deadline - now)},
            "seq": self.seq,
            "t": self.state.t if self.state else None,
            "state": self.state.to_dict() if self.state else None,
            "epoch": self.epoch,
            "counters": counters,
            "last_stop": self.last_stop,
            "round_trip": self.latency(),
            "suggested_spec": self.driver.suggested_spec(),
            "edge": self.service.summary(),
            "duplicates": sorted(self.duplicates),
        }

    def _on_status(self, query: Any) -> None:
        try:
            payload = dumps(self.status())
        except Exception as exc:  # e.g. a non-JSON suggested_spec
            try:
                query.reply_err(dumps({"error": "internal", "message": f"status: {type(exc).__name__}"}))
            except Exception:
                pass
            return
        try:
            query.reply(self.keys["status"], payload)
        except Exception:
            pass

    # -- the serving loop (one task: all state changes happen here) ----------------------
    async def _serve_loop(self) -> None:
        """Lock-step: everything happens on arrival (a command advances the driver)."""
        assert self._mailbox is not None
        while True:
            await self._next_item(self._wait_time())

    async def _next_item(self, timeout: float | None) -> None:
        """Handle the next mailbox item (or a watchdog tick when `timeout` passes first)."""
        assert self._mailbox is not None
        item = await self._mailbox.get(timeout)
        # silence is judged at the arrival time of what comes next, so a busy loop
        # never expires a lease whose renewal is already waiting in the mailbox
        await self._watchdogs(item[-1] if item is not None else time.monotonic())
        if item is None:
            return
        kind = item[0]
        if kind == "command":
            await self._on_command(item[1], item[2], item[3], item[4])
            return
        if kind == "wake":
            return
        if kind == "duplicate":
            await self._on_duplicate(item[1], item[2], item[3])
            return
        query, req, lease, now = item[1], item[2], item[3], item[4]
        slot = "truth" if kind == "truth" else ("acquire" if kind == "lease" and req.op == "acquire" else None)
        if slot is not None:
            with self._tlock:
                self._pending[slot] -= 1
        try:
            if kind == "lease":
                await self._on_lease(query, req, lease, now)
            elif kind == "truth":
                await self._on_truth(query)
            else:
                await self.service.on_query(query, req, lease, now)
        except (WireProtocolError, AuthError, MessageError, ValueError, TypeError, KeyError, RecursionError, OverflowError) as exc:
            # a request the handlers did not foresee: counted and answered, never fatal
            self.counters["malformed"] += 1
            self._answer_failure(query, "malformed", str(exc)[:200])
        except OSError as exc:  # the disk (the jobs directory) or a file: an error reply, never a crash
            self.log(f"bridge: {kind} request failed: {type(exc).__name__}: {exc}")
            self._answer_failure(query, "storage", f"the bridge could not use a file: {exc.strerror or exc}")
        except Exception as exc:  # a bug: answered and logged; the bridge serves on (the driver was not the cause)
            self.log(f"bridge: internal error answering a {kind} request: {type(exc).__name__}: {exc}")
            self._answer_failure(query, "internal", f"internal error in the bridge: {type(exc).__name__}")
        finally:
            query.drop()  # finalise the query now: the asker waits for it

    @staticmethod
    def _answer_failure(query: Any, error: str, message: str) -> None:
        try:
            query.reply_err(dumps({"error": error, "message": message}))
        except Exception:
            pass

    def wake(self) -> None:
        """Wake the serving loop (an edge tune ended)."""
        if self._mailbox is not None:
            self._mailbox.put(("wake", time.monotonic()))

    async def _realtime_loop(self, paced: bool) -> None:
        """Real time, one task, the engine's own call pattern: read state k and publish it,
        then handle what arrives (commands, lease, truth, tune) until the command answering
        k is written or the cycle is nearly over, then read k+1. The driver never sees two
        calls at once (a real driver's stop() or arming reads the robot itself). While an
        edge tune runs, the tune drives the robot and this loop only answers queries."""
        period = self.driver.info.period
        next_tick = time.monotonic() + period
        while True:
            close = next_tick if paced else time.monotonic() + 0.9 * period
            self._answered = False
            while not self._answered and not self.service.busy:
                remaining = close - time.monotonic()
                if remaining <= 0:
                    break
                wait = self._wait_time()
                await self._next_item(remaining if wait is None else min(remaining, wait))
            if self.service.busy:
                while self.service.busy:
                    await self._next_item(self._wait_time())
                next_tick = time.monotonic() + period
                continue  # the tune's last state is the current one: serve it
            if paced:
                now = time.monotonic()
                if next_tick > now:
                    await anyio.sleep(next_tick - now)
                elif now - next_tick > 10 * period:  # fell far behind: resynchronise
                    next_tick = now
                next_tick += period
            self.state = await self.driver.read()
            self.seq += 1
            self._publish_state()

    def _wait_time(self) -> float | None:
        lease = self._lease
        if lease is None:
            return None
        deadline = lease.deadline
        if not self.lockstep and not self.stopped_since_command:
            deadline = min(deadline, lease.last_command + lease.timeout)
        return max(0.0, deadline - time.monotonic()) + 1e-3

    async def _watchdogs(self, now: float) -> None:
        lease = self._lease
        if lease is None:
            return
        if now >= lease.deadline:
            self._lease = None
            self.counters["leases_expired"] += 1
            self._report("expired", lease, None, f"lease of {lease.client!r} expired: silent for {lease.timeout:g} s")
            reason = f"lease of {lease.client!r} expired (silent for {lease.timeout:g} s)"
            if lease.read_only:  # a jobs lease moved nothing: nothing to stop
                self.log(f"bridge: {reason}")
            elif self.service.busy:  # the tune stops the robot as it ends
                await self.service.cancel(f"the station went silent: {reason}")
            else:
                await self.stop_arm(reason)
        elif not self.lockstep and not self.stopped_since_command and now >= lease.last_command + lease.timeout:
            await self.stop_arm(f"no command from {lease.client!r} for {lease.timeout:g} s")

    async def stop_arm(self, reason: str) -> bool:
        """Command the robot to stop (shielded); False if the driver failed to."""
        self.counters["stops"] += 1
        self.stopped_since_command = True
        self.last_stop = {"reason": reason, "t": self.state.t if self.state else None, "seq": self.seq, "at": time.time()}
        self.log(f"bridge: stopping the robot: {reason}")
        with anyio.CancelScope(shield=True):
            try:
                await self.driver.stop()
                return True
            except Exception as exc:
                self.log(f"bridge: the stop FAILED: {type(exc).__name__}: {exc}")
                return False

    def _report(self, kind: str, lease: Lease | None, seq: int | None, message: str) -> None:
        """Publish an error; one naming a lease is signed with its key (the holder checks)."""
        payload = dumps({"kind": kind, "lease": lease.id if lease else None, "seq": seq, "message": message, "epoch": self.epoch})
        att = lease.signer.attachment("error", payload) if lease is not None else None
        self._error_pub.put(payload, attachment=att)

    def _reject(self, counter: str, kind: str | None, lease: Lease | None, seq: int | None, message: str) -> None:
        """Count a rejection; report it on `error` when `kind` (authenticated messages only)."""
        self.counters[counter] += 1
        n = self.counters[counter]
        if n <= 3 or n % 1000 == 0:
            self.log(f"bridge: rejected ({counter} #{n}): {message}")
        if kind is not None:
            self._report(kind, lease, seq, message)

    def authenticate(self, channel: str, payload: bytes, attachment: bytes | None) -> tuple[Lease | None, AuthTag | None, str]:
        """The lease an authenticated message belongs to, or (None, tag, counter) saying why not."""
        try:
            tag = AuthTag.decode(attachment, f"{channel} attachment")
        except AuthError:
            return None, None, "malformed"
        lease = self._lease
        if lease is None or not secrets.compare_digest(lease.id, tag.lease):
            return None, tag, "rejected_no_lease"
        try:
            lease.verifier.check(channel, tag, payload)
        except AuthError as exc:
            return None, tag, "rejected_replay" if exc.kind == "replay" else "rejected_auth"
        return lease, tag, ""

    # -- commands ------------------------------------------------------------------
    async def _on_command(self, payload: bytes, tag: AuthTag, lease: Lease, now: float) -> None:
        if lease is not self._lease:  # authenticated on arrival, for a lease that has ended since
            self.counters["rejected_no_lease"] += 1
            return
        # authenticated from here: what is wrong with it is reported to the holder
        lease.deadline = max(lease.deadline, now + lease.timeout)
        if self.service.busy:
            self._reject("rejected_busy", "busy", lease, tag.seq, "an edge tune is running: commands are refused until it ends")
            return
        command: JointCommand | None = None
        if payload:
            try:
                data = bounded.loads_object(payload, "command", bounded.COMMAND, MessageError)
                command = JointCommand.from_json(data)
                if len(command.qd) != self.driver.info.n_joints:
                    raise MessageError(f"qd: expected {self.driver.info.n_joints} values, got {len(command.qd)}")
            except (MessageError, ValueError, TypeError, OverflowError) as exc:
                self._reject("malformed", "malformed", lease, tag.seq, f"command: {str(exc)[:200]}")
                return
            vmax = self.driver.info.limits.velocity
            if len(vmax) == len(command.qd):
                over = [i for i, (v, m) in enumerate(zip(command.qd, vmax)) if abs(v) > m]
                if over:
                    i = over[0]
                    self._reject("rejected_limits", "limits", lease, tag.seq,
                                 f"joint {i} velocity {command.qd[i]:g} rad/s beyond the limit {vmax[i]:g} rad/s")
                    await self.stop_arm(f"command beyond the velocity limit of joint {i}")
                    return
        if self.lockstep:
            if tag.seq != self.seq:
                self._reject("rejected_stale", "stale", lease, tag.seq, f"command answers state {tag.seq}, the bridge is at {self.seq}")
                return
            if command is not None:
                self._note_round_trip(tag.seq, now)
                await self.driver.write(command)
                self.counters["commands_accepted"] += 1
            else:
                self.counters["steps"] += 1
            self.state = await self.driver.read()
            self.seq += 1
            self._publish_state()
        else:
            if command is None:
                self.counters["steps"] += 1  # a keep-alive in real time
                return
            if not (self._last_written < tag.seq <= self.seq):  # older than one already written
                self.counters["rejected_stale"] += 1
                return
            lease.last_command = now
            self.stopped_since_command = False
            self._note_round_trip(tag.seq, now)
            await self.driver.write(command)
            self._last_written = tag.seq
            self._answered = tag.seq == self.seq
            self.counters["commands_accepted"] += 1

    def publish_state(self, state: JointState) -> None:
        """A state the driver produced outside the serving loop (an edge tune): the next one."""
        self.state = state
        self.seq += 1
        self._publish_state()

    def _publish_state(self) -> None:
        assert self.state is not None
        if not self.lockstep and not self._state_pub.matching_status.matching:
            return  # nobody listens (an edge tune, an idle robot): no encoding, no signing, no put
        payload = self.state.to_json()
        lease = self._lease
        auth = lease.signer.tag("state", payload, self.seq) if lease is not None else None
        self._published_at.append((self.seq, time.monotonic()))
        self._state_pub.put(payload, attachment=StateTag(self.seq, self.epoch, auth).encode())
        self.counters["states_published"] += 1

    def publish_progress(self, lease: Lease | None, body: dict[str, Any]) -> None:
        """An edge-tune event (or its end) for the holder, signed with its lease key."""
        payload = dumps(body)
        att = lease.signer.attachment("progress", payload) if lease is not None else None
        self._progress_pub.put(payload, attachment=att)

    def _note_round_trip(self, seq: int, arrived: float) -> None:
        for k, t in reversed(self._published_at):
            if k == seq:
                self.round_trips.append(arrived - t)
                return
            if k < seq:
                return

    def latency(self) -> dict[str, float | int]:
        """Median and 99th percentile of the recent state→command round trips, in ms."""
        rt = sorted(self.round_trips)
        if not rt:
            return {"n": 0}
        pick = lambda q: rt[min(len(rt) - 1, int(q * len(rt)))] * 1e3  # noqa: E731
        return {"n": len(rt), "p50_ms": pick(0.5), "p99_ms": pick(0.99), "max_ms": rt[-1] * 1e3}

    # -- lease ---------------------------------------------------------------------
    @property
    def lease(self) -> Lease | None:
        """The current lease (its holder commands the robot), if any."""
        return self._lease

    def _renew_now(self, query: Any, payload: bytes, attachment: bytes | None, now: float) -> bool:
        """Answer a valid renew at once, in zenoh's thread: a heartbeat must not wait for a
        busy loop. Anything else (or a lease already past its deadline) goes on to the loop."""
        lease = self._lease
        if lease is None or now >= lease.deadline:
            return False
        try:
            tag = AuthTag.decode(attachment, "renew attachment")
            if not secrets.compare_digest(lease.id, tag.lease):
                return False
            lease.verifier.check("renew", tag, payload)
        except AuthError:
            return False  # authenticated (and counted) again on the way to the loop
        lease.deadline = max(lease.deadline, now + lease.timeout)
        SignedQuery(query, self.keys["lease"], lease, "renew", tag.n, "renew").reply(
            self.keys["lease"], dumps({"lease": lease.id, "timeout": lease.timeout}))
        return True

    async def _on_lease(self, query: Any, req: LeaseRequest, held: Lease | None, now: float) -> None:
        lease = self._lease
        if req.op == "acquire":
            jobs_only = req.purpose == "jobs"  # reads and collects edge tunes: a read-only bridge grants it too
            if not self.allow_commands and not jobs_only:
                self.counters["leases_refused"] += 1
                query.reply_err(dumps({"error": "read_only", "epoch": self.epoch, "message": f"robot {self.robot!r} is served read-only "
                                                                                             "(bridge started without --allow-commands)"}))
                return
            if self.duplicates:
                self.counters["leases_refused"] += 1
                self.counters["rejected_duplicate"] += 1
                query.reply_err(dumps({"error": "duplicate", "epoch": self.epoch, "message": self._duplicate_message()}))
                return
            if lease is not None:
                self.counters["leases_refused"] += 1
                expires = max(0.0, lease.deadline - now)
                message = f"robot {self.robot!r} is commanded by {lease.client!r} (lease expires in {expires:.2f} s unless renewed)"
                query.reply_err(dumps({"error": "held", "epoch": self.epoch, "message": message}))
                return
            timeout = min(self.lease_timeout, max(MIN_LEASE_TIMEOUT, req.timeout or self.lease_timeout))
            lease_id, secret = secrets.token_hex(8), new_key()
            self._lease = Lease(lease_id, secret, req.client or "?", timeout, now + timeout, now,
                                Verifier(secret, self.robot, lease_id), Signer(secret, self.robot, lease_id),
                                read_only=jobs_only)
            self.stopped_since_command = True
            self.counters["leases_granted"] += 1
            self.log(f"bridge: {'jobs (read-only) ' if jobs_only else ''}lease granted to {req.client or '?'!r} "
                     f"(timeout {timeout:g} s)")
            assert self.state is not None
            # a query reply reaches only its querier: the one place the key may travel
            query.reply(self.keys["lease"], dumps({
                "lease": lease_id, "key": secret.hex(), "timeout": timeout, "seq": self.seq, "state": self.state.to_dict(),
                "mode": "lockstep" if self.lockstep else "realtime", "epoch": self.epoch,
            }))
            return
        if held is None or held is not lease:  # authenticated for a lease that has ended since
            self.counters["rejected_no_lease"] += 1
            query.reply_err(dumps({"error": "invalid_lease", "epoch": self.epoch,
                                   "message": "no such lease (expired, released, or the bridge restarted)"}))
            return
        held.deadline = max(held.deadline, now + held.timeout)
        if req.op == "renew":
            query.reply(self.keys["lease"], dumps({"lease": held.id, "timeout": held.timeout}))
        elif req.op == "stop":
            if held.read_only:  # nothing was moved under it; a read-only bridge sends the robot nothing
                query.reply(self.keys["lease"], dumps({"stopped": False, "read_only": True, "seq": self.seq}))
                return
            if self.service.busy:
                await self.service.cancel(f"stop requested by {held.client!r}", wait=True)
            else:
                await self.stop_arm(f"stop requested by {held.client!r}")
            query.reply(self.keys["lease"], dumps({"stopped": True, "seq": self.seq}))
        elif req.op == "release":
            if self.service.busy and not held.read_only:
                await self.service.cancel(f"{held.client!r} released the lease", wait=True)
            self._lease = None
            if not held.read_only:
                await self.stop_arm(f"{held.client!r} released the lease")
            self.log(f"bridge: lease released by {held.client!r}")
            query.reply(self.keys["lease"], dumps({"released": True, "seq": self.seq}))

    # -- truth ---------------------------------------------------------------------
    async def _on_truth(self, query: Any) -> None:
        try:
            req = loads_object(query.payload.to_bytes() if query.payload is not None else None, "truth request")
            joint, omega = req.get("joint"), req.get("omega")
            if isinstance(joint, bool) or not isinstance(joint, int) or not 0 <= joint < 64:
                raise WireProtocolError("truth request.joint: expected a joint index")
            if not isinstance(omega, list) or not all(isinstance(w, (int, float)) and not isinstance(w, bool) for w in omega):
                raise WireProtocolError("truth request.omega: expected a list of numbers")
            if len(omega) > MAX_TRUTH_POINTS:
                raise WireProtocolError(f"truth request.omega: at most {MAX_TRUTH_POINTS} frequencies")
        except WireProtocolError as exc:
            self.counters["malformed"] += 1
            query.reply_err(dumps({"error": "malformed", "message": str(exc)[:200]}))
            return
        if self.service.busy:  # the driver sees one call at a time; the tune has it
            query.reply_err(dumps({"error": "busy", "message": "an edge tune is running; ask again when it ends"}))
            return
        try:
            P, dP = await self.driver.true_response(joint, np.asarray(omega, dtype=float))
        except NotImplementedError as exc:
            query.reply_err(dumps({"error": "unsupported", "message": str(exc)}))
            return
        except Exception as exc:
            query.reply_err(dumps({"error": "failed", "message": f"{type(exc).__name__}: {str(exc)[:200]}"}))
            return

        def pairs(z: Any) -> list[list[float]]:
            z = np.atleast_1d(np.asarray(z, dtype=complex))
            return [[float(v.real), float(v.imag)] for v in z]

        query.reply(self.keys["truth"], json.dumps({"P": pairs(P), "dP": pairs(dP)}).encode())
