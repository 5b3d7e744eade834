"""Turn a truncated (or tail-corrupted) MCAP file into a valid, indexed one.

Everything up to the first damaged record is kept, record by record (schemas, channels,
metadata, attachments and every message of every intact chunk), and written out again
with a fresh summary and indexes. A chunk that was being written when the process died
is lost as a whole: the recorder flushes one at least every `flush_interval` seconds.

A file recovered from a damaged one carries an `urtune.recovered` metadata record (what
was wrong, how much was kept): the new file is intact, the session it holds is not, and
`log info` says so.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from urtune.errors import ConfigError

from .scan import scan

__all__ = ["RecoverReport", "recover", "default_output", "RECOVERED"]

#: The metadata record a recovery of a damaged file adds (sealed with its CRC).
RECOVERED = "urtune.recovered"


@dataclass
class RecoverReport:
    """What `recover` kept."""

    source: Path
    output: Path
    was_complete: bool
    problem: str
    messages: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    metadata: int = 0
    kept_bytes: int = 0
    source_bytes: int = 0
    t_first: float | None = None  # log_time span of the kept messages, s
    t_last: float | None = None

    def summary(self) -> str:
        span = f"{self.t_first:.3f} … {self.t_last:.3f} s" if self.t_first is not None else "no messages"
        head = "was intact; rewritten" if self.was_complete else f"recovered ({self.problem})"
        topics = ", ".join(f"{t} {n}" for t, n in sorted(self.per_topic.items()))
        return (f"{self.source}: {head}\n  wrote {self.output}: {self.messages} messages ({topics or 'none'}), "
                f"{self.metadata} metadata records, log time {span}; kept {self.kept_bytes} of {self.source_bytes} bytes")


def default_output(path: Path) -> Path:
    """`session.mcap` → `session.recovered.mcap`, next to it."""
    return path.with_name(f"{path.stem}.recovered{path.suffix or '.mcap'}")


def recover(path: str | os.PathLike[str], output: str | os.PathLike[str] | None = None) -> RecoverReport:
    """Rewrite the intact part of `path` as a complete MCAP file at `output`."""
    src = Path(path)
    out = Path(output) if output is not None else default_output(src)
    s = scan(src)
    if s.header is None:
        raise ConfigError(f"{src}: cannot recover: {s.problem or 'no MCAP header'}")
    if out.resolve() == src.resolve():
        raise ConfigError(f"{out}: the output must differ from the input")
    rep = RecoverReport(source=src, output=out, was_complete=s.ok, problem=s.problem,
                        kept_bytes=s.good_offset, source_bytes=s.size)
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    topics: dict[int, str] = {}
    pending_channels: dict[int, Channel] = {}
    tmp = out.with_name(out.name + ".part")
    try:
        with open(tmp, "wb") as fh:
            w = Writer(fh, compression=CompressionType.ZSTD, enable_data_crcs=True)
            w.start(profile=s.header.profile, library=s.header.library)
            for rec in s.records:
                if isinstance(rec, Schema):
                    if rec.id not in schema_ids:
                        schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel):
                    if rec.id not in channel_ids and rec.id not in pending_channels:
                        pending_channels[rec.id] = rec
                elif isinstance(rec, Message):
                    cid = channel_ids.get(rec.channel_id)
                    if cid is None:
                        ch = pending_channels.pop(rec.channel_id, None)
                        if ch is None:
                            continue  # a message whose channel was lost cannot be decoded
                        sid = schema_ids.get(ch.schema_id, 0) if ch.schema_id else 0
                        cid = w.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata))
                        channel_ids[rec.channel_id] = cid
                        topics[cid] = ch.topic
                    w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    rep.messages += 1
                    rep.per_topic[topics[cid]] = rep.per_topic.get(topics[cid], 0) + 1
                    t = rec.log_time * 1e-9
                    rep.t_first = t if rep.t_first is None else min(rep.t_first, t)
                    rep.t_last = t if rep.t_last is None else max(rep.t_last, t)
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, dict(rec.metadata))
                    rep.metadata += 1
                elif isinstance(rec, Attachment):
                    w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
            for ch in pending_channels.values():  # channels with no surviving message
                sid = schema_ids.get(ch.schema_id, 0) if ch.schema_id else 0
                w.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata))
            if not s.ok:  # the file is whole again, the session in it is not: say so in it
                from .recorder import _sealed

                w.add_metadata(RECOVERED, _sealed(RECOVERED, {
                    "problem": s.problem, "source": src.name, "kept_bytes": str(s.good_offset),
                    "source_bytes": str(s.size), "log_time_end_s": "" if rep.t_last is None else f"{rep.t_last:.6f}"}))
                rep.metadata += 1
            w.finish()
        os.replace(tmp, out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"{out}: cannot write ({exc.strerror or exc})") from None
    return rep
