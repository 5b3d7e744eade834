"""An attacker on the network during a lock-step remote tune (no access control, so it
can see and send everything a client can).

A third client sniffs everything under `urtune/**` — every publication, and every query
through a queryable of its own — and replays what it sees: the very messages, their
attachments with the sequence numbers plus 1000 (and plus 1), the public lease id with
its own velocity commands, old states as new ones; it also sends 100 000-level nested
payloads and 400-digit numbers on every key. The tune must still equal the local run
byte for byte, the bridge must have rejected (and counted) the forgeries, and it must
still be listed by `urtune robots` afterwards.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from zenoh_support import bridge_process, endpoint, free_port, raw_session, status, wait_alive
from short_tune import short_args
from zenoh_support import station_state  # noqa: F401  (autouse: the stations' keys stay in the test's dir)
from urtune.app.cli import main
from urtune.messages import JointCommand

pytestmark = pytest.mark.network

LTI = ["--driver", "lti"]
ROBOT = "lab/victim"
NESTED = b"[" * 100_000 + b"]" * 100_000
BIG_INT = b'{"t": 0.0, "qd": [' + b"9" * 400 + b', 0, 0, 0, 0, 0]}'


class Attacker:
    """Sniffs `urtune/**` and replays, forges and floods from its own session."""

    def __init__(self, ep: str) -> None:
        self.s = raw_session(connect=(ep,))
        self.seen: queue.Queue[tuple[str, bytes, bytes | None]] = queue.Queue()
        self.queries: queue.Queue[tuple[str, bytes, bytes | None]] = queue.Queue()
        self.counts = {"commands_seen": 0, "states_seen": 0, "queries_seen": 0, "sent": 0, "queries_sent": 0}
        self.stop = threading.Event()
        self.subs = [self.s.declare_subscriber("urtune/**", self._sample),
                     self.s.declare_queryable("urtune/**", self._query)]
        self.threads = [threading.Thread(target=self._replay_samples, daemon=True),
                        threading.Thread(target=self._replay_queries, daemon=True)]
        for t in self.threads:
            t.start()

    def _sample(self, smp: Any) -> None:
        att = smp.attachment
        self.seen.put((str(smp.key_expr), smp.payload.to_bytes(), att.to_bytes() if att is not None else None))

    def _query(self, q: Any) -> None:  # a passive queryable: sees the query, never answers
        att = q.attachment
        self.queries.put((str(q.key_expr), q.payload.to_bytes() if q.payload is not None else b"", att.to_bytes() if att is not None else None))

    def put(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        import zenoh

        # to the others only: its own subscriber must not see (and forge again) what it sends
        self.s.put(key, payload, attachment=attachment, allowed_destination=zenoh.Locality.REMOTE)
        self.counts["sent"] += 1

    def _replay_samples(self) -> None:
        while not self.stop.is_set():
            try:
                key, payload, att = self.seen.get(timeout=0.05)
            except queue.Empty:
                continue
            if att is None:
                continue
            try:
                tag = json.loads(att)
            except ValueError:
                continue
            if key.endswith("/command"):
                self.counts["commands_seen"] += 1
                self.put(key, payload, att)  # the very message again
                for dn in (1, 1000):
                    bumped = {**tag, "n": tag.get("n", 0) + dn, "seq": tag.get("seq", 0) + dn}
                    self.put(key, payload, json.dumps(bumped).encode())
                own = JointCommand(0.0, (0.0, 0.4, 0.0, 0.0, 0.0, 0.0)).to_json()  # its own command, the lease id copied
                self.put(key, own, att)
                self.put(key, own, json.dumps({**tag, "n": tag.get("n", 0) + 1000}).encode())
                if self.counts["commands_seen"] % 200 == 1:  # and now and then the poison
                    self.put(key, NESTED, att)
                    self.put(key, BIG_INT, att)
                    self.put(key, own, NESTED)
            elif key.endswith("/state"):
                self.counts["states_seen"] += 1
                if self.counts["states_seen"] % 3 == 0:
                    self.put(key, payload, att)  # an old state as a new one
                    self.put(key, payload, json.dumps({**tag, "seq": tag["seq"] + 1}).encode())
                    self.put(key, payload, json.dumps({**tag, "seq": tag["seq"] + 1000, "n": tag.get("n", 0) + 1000}).encode())
            elif key.endswith("/error") or key.endswith("/progress"):
                self.put(key, payload, att)

    def _replay_queries(self) -> None:
        pending: list[tuple[float, str, bytes, bytes | None]] = []
        base = f"urtune/{ROBOT}"
        poison = [(f"{base}/{leaf}", NESTED, None) for leaf in ("lease", "truth", "tune", "status", "info")]
        poison += [(f"{base}/lease", b'{"op": "acquire", "timeout": ' + b"9" * 400 + b"}", None),
                   (f"{base}/lease", b'{"op": "renew"}', NESTED)]
        last_poison = 0.0
        while not self.stop.is_set():
            try:
                key, payload, att = self.queries.get(timeout=0.02)
                self.counts["queries_seen"] += 1
                pending.append((time.monotonic() + 0.05, key, payload, att))  # replayed a little later
                if att is not None:
                    try:
                        tag = json.loads(att)
                        bumped = json.dumps({**tag, "n": tag["n"] + 1000}).encode()
                        pending.append((time.monotonic() + 0.05, key, payload, bumped))
                    except (ValueError, KeyError, TypeError):
                        pass
            except queue.Empty:
                pass
            now = time.monotonic()
            if now - last_poison > 0.5:
                last_poison = now
                pending += [(now, k, p, a) for k, p, a in poison]
            due = [p for p in pending if p[0] <= now]
            pending = [p for p in pending if p[0] > now]
            for _, key, payload, att in due:
                try:
                    import zenoh

                    list(self.s.get(key, payload=payload, attachment=att, timeout=1.0, allowed_destination=zenoh.Locality.REMOTE))
                    self.counts["queries_sent"] += 1
                except Exception:
                    pass

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(5)
        for e in self.subs:
            e.undeclare()
        self.s.close()


def test_sniffing_replaying_and_poisoning_attacker_changes_nothing(tmp_path: Path) -> None:
    port = free_port()
    ep = endpoint(port)
    with bridge_process(LTI, ROBOT, "--listen", ep, "--allow-commands", "--jobs-dir", str(tmp_path / "jobs")):
        s = raw_session(connect=(ep,))
        try:
            wait_alive(s, ROBOT)
            attacker = Attacker(ep)
            # the tune is the attacker's traffic: the shortest (no survey, no validation), with
            # 20 sine periods for the > 1000 commands and states the attacker must see
            tune_args = short_args(tmp_path, periods=20)
            try:
                time.sleep(0.3)
                rc = main(["--driver", "zenoh", "--robot", ROBOT, "--connect", ep, "tune", *tune_args, "--json", str(tmp_path / "remote.json")])
                time.sleep(0.5)  # the last replays arrive
            finally:
                attacker.close()
            counts = attacker.counts
            c = status(s, ROBOT)["counters"]
            assert main(["robots", "--connect", ep, "--json", str(tmp_path / "robots.json")]) == 0
        finally:
            s.close()
    print("attacker:", counts, "bridge counters:", c)
    assert rc in (0, 3) and rc == main([*LTI, "tune", *tune_args, "--json", str(tmp_path / "local.json")])
    assert (tmp_path / "remote.json").read_bytes() == (tmp_path / "local.json").read_bytes()
    listed = json.loads((tmp_path / "robots.json").read_text())
    assert [r["robot"] for r in listed] == [ROBOT] and listed[0]["info"]["name"] == "lti"
    # the attacker did see the traffic and did act on it ...
    assert counts["commands_seen"] > 1000 and counts["states_seen"] > 1000 and counts["queries_seen"] >= 4, counts
    # ... and the bridge refused every forgery, counted
    assert c["rejected_replay"] >= counts["commands_seen"] * 0.9, c  # exact copies: n already used
    assert c["rejected_auth"] >= counts["commands_seen"] * 3, c  # bumped numbers, own payloads
    assert c["malformed"] >= 5, c
    assert c["leases_granted"] == 1 and c["leases_refused"] >= 1  # the replayed acquire found the lease held
