"""An urtune session log, decoded: metadata, the recorded messages per channel, and the
exact state/command sequence the replay driver walks.

`SessionLog.load(path)` accepts only intact urtune logs and says in one line what is
wrong otherwise (truncated → `urtune log recover`; another kind of MCAP → which one).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Metadata, Schema

from urtune.errors import ConfigError
from urtune.messages import (
    CHANNELS,
    DriverInfo,
    ExperimentEvent,
    JointCommand,
    JointState,
    MessageError,
    Reference,
)

from .recorder import CRC_KEY, LOG_PROFILE, TRUTH_TOPIC, metadata_crc
from .scan import Scan, open_scan

__all__ = ["SessionLog", "RecordedItem"]

_TOPIC_KEY = {topic: key for key, topic in CHANNELS.items()}
_TOPIC_KEY[TRUTH_TOPIC] = "truth"


@dataclass(frozen=True, slots=True)
class RecordedItem:
    """One state or command in recorded order (`kind` "state" | "command")."""

    kind: str
    index: int  # position within its channel
    message: JointState | JointCommand


@dataclass
class SessionLog:
    """Everything an urtune log holds, decoded and checked."""

    path: Path
    complete: bool
    problem: str
    session: dict[str, str] = field(default_factory=dict)
    driver_info: DriverInfo | None = None
    specs: list[dict[str, Any]] = field(default_factory=list)
    states: list[JointState] = field(default_factory=list)
    commands: list[JointCommand] = field(default_factory=list)
    references: list[Reference] = field(default_factory=list)
    events: list[ExperimentEvent] = field(default_factory=list)
    results: list[dict[str, Any]] = field(default_factory=list)
    results_json: list[str] = field(default_factory=list)  # exactly as recorded
    truths: list[dict[str, Any]] = field(default_factory=list)  # true_response answers
    truth_matrices: list[dict[str, Any]] = field(default_factory=list)  # true_response_matrix answers
    sequence: list[RecordedItem] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)  # per topic, all channels
    other_topics: dict[str, str] = field(default_factory=dict)  # topic -> schema name
    t_first: float | None = None
    t_last: float | None = None
    #: the `urtune.recovered` record of a file `log recover` rebuilt from a damaged one (what
    #: was wrong, what was kept): the file is intact, the session it holds was cut short
    recovered: dict[str, str] | None = None

    @property
    def session_complete(self) -> bool:
        """The file is intact and the session in it was not cut short (a recovered log is not)."""
        return self.complete and self.recovered is None

    @property
    def duration(self) -> float:
        """Driver-time span of the recorded states (s)."""
        if self.t_first is None or self.t_last is None:
            return 0.0
        return self.t_last - self.t_first

    @property
    def result(self) -> dict[str, Any] | None:
        return self.results[-1] if self.results else None

    @property
    def spec(self) -> dict[str, Any] | None:
        return self.specs[0] if self.specs else None

    @classmethod
    def load(cls, path: str | os.PathLike[str], *, allow_incomplete: bool = False) -> "SessionLog":
        """Read and decode an urtune log; ConfigError (one line) when it is not usable."""
        s = open_scan(path, allow_incomplete=allow_incomplete)
        return cls.from_scan(s)

    @classmethod
    def from_scan(cls, s: Scan) -> "SessionLog":
        assert s.header is not None
        if s.header.profile != LOG_PROFILE:
            kind = f"profile {s.header.profile!r}" if s.header.profile else "no profile"
            hint = " (a ROS 2 bag: use `urtune analyze` with --state-topic/--command-topic)" if s.header.profile == "ros2" else ""
            raise ConfigError(f"{s.path}: an MCAP file but not an urtune session log ({kind}){hint}")
        log = cls(path=s.path, complete=s.ok, problem=s.problem)
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for rec in s.records:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Metadata):
                log._metadata(rec)
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    raise ConfigError(f"{s.path}: corrupt log: message on unknown channel {rec.channel_id}")
                log.counts[ch.topic] = log.counts.get(ch.topic, 0) + 1
                key = _TOPIC_KEY.get(ch.topic)
                if key is None:
                    sch = schemas.get(ch.schema_id)
                    log.other_topics[ch.topic] = sch.name if sch else ""
                    continue
                log._message(key, rec.data)
        if log.driver_info is None:
            raise ConfigError(f"{s.path}: corrupt log: no valid urtune.driver metadata record")
        for topic in CHANNELS.values():
            log.counts.setdefault(topic, 0)
        return log

    def _metadata(self, rec: Metadata) -> None:
        if rec.name.startswith("urtune.") and CRC_KEY in rec.metadata:
            if rec.metadata[CRC_KEY] != metadata_crc(rec.name, rec.metadata):
                raise ConfigError(f"{self.path}: corrupt log: the {rec.name} metadata record fails its CRC "
                                  "(altered after it was written)")
        try:
            if rec.name == "urtune.session":
                self.session = {k: v for k, v in rec.metadata.items() if k != CRC_KEY}
            elif rec.name == "urtune.driver":
                self.driver_info = DriverInfo.from_json(rec.metadata["json"])
            elif rec.name == "urtune.recovered":
                self.recovered = {k: v for k, v in rec.metadata.items() if k != CRC_KEY}
            elif rec.name == "urtune.spec":
                spec = json.loads(rec.metadata["json"])
                if not isinstance(spec, dict):
                    raise MessageError("spec: expected a JSON object")
                self.specs.append(spec)
        except (KeyError, ValueError) as exc:
            raise ConfigError(f"{self.path}: corrupt log: bad {rec.name} metadata ({exc})") from None

    def _message(self, key: str, data: bytes) -> None:
        try:
            if key == "state":
                st = JointState.from_json(data)
                self.sequence.append(RecordedItem("state", len(self.states), st))
                self.states.append(st)
                if self.t_first is None:
                    self.t_first = st.t
                self.t_last = st.t
            elif key == "command":
                cmd = JointCommand.from_json(data)
                self.sequence.append(RecordedItem("command", len(self.commands), cmd))
                self.commands.append(cmd)
            elif key == "reference":
                self.references.append(Reference.from_json(data))
            elif key == "event":
                ev = ExperimentEvent.from_json(data)
                self.events.append(ev)
                if ev.kind == "info" and "spec" in (ev.phase, ev.message) and isinstance(ev.data.get("spec"), dict):
                    if not self.specs:  # metadata is authoritative; the event is the fallback
                        self.specs.append(ev.data["spec"])
            elif key == "truth" and isinstance(doc := json.loads(data), dict) and "joints" in doc:
                joints, n = doc["joints"], len(doc["omega"])
                if not (isinstance(joints, list) and 0 < len(joints) <= 64 and all(isinstance(j, int) for j in joints)
                        and isinstance(doc.get("frictionless"), bool)) or any(
                    not isinstance(doc[k], list) or len(doc[k]) != (n * len(joints) ** 2 if k != "omega" else n)
                    or not all(isinstance(v, (int, float)) for v in doc[k]) for k in ("omega", "P_re", "P_im")
                ):
                    raise MessageError("true_response_matrix: malformed arrays")
                self.truth_matrices.append(doc)
            elif key == "truth":
                doc = json.loads(data)
                n = len(doc["omega"])
                if not isinstance(doc.get("joint"), int) or any(
                    not isinstance(doc[k], list) or len(doc[k]) != n or not all(isinstance(v, (int, float)) for v in doc[k])
                    for k in ("omega", "P_re", "P_im", "dP_re", "dP_im")
                ):
                    raise MessageError("true_response: malformed arrays")
                self.truths.append(doc)
            elif key == "result":
                text = data.decode()
                value = json.loads(text)
                if not isinstance(value, dict):
                    raise MessageError("result: expected a JSON object")
                self.results.append(value)
                self.results_json.append(text)
        except (ValueError, TypeError, KeyError, RecursionError) as exc:
            topic = CHANNELS.get(key, TRUTH_TOPIC)
            raise ConfigError(f"{self.path}: corrupt log: bad message on {topic} ({exc})") from None
