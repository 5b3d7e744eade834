"""The MCAP session recorder: a Tap that writes every state, command, reference, event
and result of a session into one chunked, compressed, incrementally flushed MCAP file.

Messages are JSON with a JSON Schema per channel (urtune.messages), so Foxglove opens a
log with no plug-in. `log_time` is the *driver* time in ns (virtual time in sim/lti, the
controller clock on a robot), so the timeline is the experiment's; the wall-clock start
is in the "urtune.session" metadata. A chunk is closed and flushed to the OS at least
every `flush_interval` seconds of driver time *or* wall time, so a SIGKILL loses at most
that much; `urtune log recover` re-indexes what was kept.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import time
from pathlib import Path
from typing import IO, Any, Mapping


from urtune.errors import ConfigError
from urtune.messages import (
    CHANNELS,
    DriverInfo,
    ExperimentEvent,
    JointCommand,
    JointState,
    Reference,
    json_schema,
    result_json_schema,
)
from urtune.engine.taps import Tap

from .writer import LeanWriter

__all__ = ["McapRecorder", "LOG_PROFILE", "LOG_FORMAT", "TRUTH_TOPIC", "channel_schemas", "metadata_crc", "CRC_KEY"]

#: MCAP header profile of an urtune log (the `log` tools check it).
LOG_PROFILE = "urtune"
#: Format version written in the "urtune.session" metadata.
LOG_FORMAT = "urtune-log/1"
#: Extra channel: the driver's `true_response` answers (sim/lti), so a replay reproduces them.
TRUTH_TOPIC = "/urtune/true_response"
TRUTH_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "type": "object",
    "title": "urtune.TrueResponse",
    "required": ["joint", "omega", "P_re", "P_im", "dP_re", "dP_im"],
    "properties": {
        "joint": {"type": "integer", "description": "0-based joint index"},
        "omega": {"type": "array", "items": {"type": "number"}, "description": "rad/s"},
        **{k: {"type": "array", "items": {"type": "number"}} for k in ("P_re", "P_im", "dP_re", "dP_im")},
    },
}
_dumps = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode

#: Key of the CRC-32 an urtune metadata record carries over its own name and entries: it
#: travels with the record through `log recover`, where the data-section CRC cannot.
CRC_KEY = "crc32"


def metadata_crc(name: str, data: Mapping[str, str]) -> str:
    """The CRC-32 (8 hex digits) of a metadata record's name and entries, `CRC_KEY` aside."""
    import zlib

    body = json.dumps([name, sorted((k, v) for k, v in data.items() if k != CRC_KEY)], separators=(",", ":"))
    return f"{zlib.crc32(body.encode()):08x}"


def _sealed(name: str, data: Mapping[str, str]) -> dict[str, str]:
    return {**data, CRC_KEY: metadata_crc(name, data)}


def channel_schemas() -> dict[str, dict[str, Any]]:
    """The JSON Schema of each standard channel (key as in urtune.messages.CHANNELS)."""
    return {
        "state": json_schema(JointState),
        "command": json_schema(JointCommand),
        "reference": json_schema(Reference),
        "event": json_schema(ExperimentEvent),
        "result": result_json_schema(),
        "truth": TRUTH_SCHEMA,
    }


def _urtune_version() -> str:
    try:
        from importlib.metadata import version

        return version("urtune")
    except Exception:  # not installed as a distribution (source checkout)
        return "unknown"


def _data_home() -> Path:
    xdg = os.environ.get("XDG_DATA_HOME")
    if xdg:
        return Path(xdg)
    if os.name == "nt":  # pragma: no cover - not exercised on CI
        return Path(os.environ.get("LOCALAPPDATA", Path.home() / "AppData" / "Local"))
    return Path.home() / ".local" / "share"


class McapRecorder(Tap):
    """Records one session into `path` (an MCAP file); cheap enough for a 500 Hz loop.

    The file is reserved when the recorder is made (before anything connects): created
    exclusively, or with `overwrite=True` replaced, and held with an exclusive lock either
    way, so two runs can never write one file. A write failure mid-run (a full disk) raises
    out of the tap (it is `essential`): the engine stops the arm and says what was kept."""

    essential = True

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        compression: str = "zstd",
        flush_interval: float = 0.5,
        chunk_size: int = 4 * 1024 * 1024,
        background: bool | None = None,
        overwrite: bool = False,
    ) -> None:
        if compression not in ("zstd", "lz4", "none"):
            raise ConfigError(f"compression: expected zstd, lz4 or none, got {compression!r}")
        if not (isinstance(flush_interval, (int, float)) and math.isfinite(flush_interval) and flush_interval > 0):
            raise ConfigError(f"flush_interval: expected a finite number > 0 s, got {flush_interval!r}")
        self.path = Path(path)
        self._file: IO[bytes] | None = self._reserve(bool(overwrite))
        self._created = True
        self.compression = compression
        self.flush_interval = float(flush_interval)
        self.chunk_size = int(chunk_size)
        #: writer thread: None = auto (on for real-time drivers, where a ~1 ms compression stall
        #: would hit a cycle; off in virtual time, where throughput matters and nothing waits)
        self.background = background
        self.counts: dict[str, int] = {k: 0 for k in (*CHANNELS, "truth")}
        self._writer: LeanWriter | None = None
        self._ids: dict[str, int] = {}
        self._last_spec: str | None = None
        self._last_ns = 0
        self._flush_ns = 0
        self._flush_wall = 0.0
        self._pending = 0
        self.flushes = 0  # chunks closed so far

    def _reserve(self, overwrite: bool) -> IO[bytes]:
        """Open the output exclusively (ConfigError, exit 2, when taken or not writable)."""
        import fcntl
        import stat as _stat

        where = f"--record {self.path}"
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{where}: cannot create {self.path.parent} ({exc.strerror or exc})") from None
        try:
            flags = os.O_WRONLY | os.O_CREAT | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_NONBLOCK", 0)
            fd = os.open(self.path, flags if overwrite else flags | os.O_EXCL, 0o644)
        except IsADirectoryError:
            raise ConfigError(f"{where}: is a directory; cannot record there") from None
        except FileExistsError:
            if self.path.is_dir():
                raise ConfigError(f"{where}: is a directory; cannot record there") from None
            raise ConfigError(f"{where}: exists; pass --overwrite to replace it") from None
        except OSError as exc:
            raise ConfigError(f"{where}: cannot record there ({exc.strerror or exc})") from None
        try:
            st = os.fstat(fd)
            if not _stat.S_ISREG(st.st_mode):
                raise ConfigError(f"{where}: not a regular file; cannot record there")
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                raise ConfigError(f"{where}: another process is recording into it") from None
            os.set_blocking(fd, True)
            os.ftruncate(fd, 0)
        except BaseException:
            os.close(fd)
            raise
        return os.fdopen(fd, "wb")

    def kept(self) -> str:
        """What the file holds after a failure (for the abort message)."""
        durable = getattr(self._writer, "durable_ns", None)
        if durable is None:
            return f"the log {self.path} holds no recorded cycle"
        return (f"the log {self.path} keeps everything up to t = {durable * 1e-9:.3f} s of driver time; "
                f"`urtune log recover {self.path}` makes it readable")

    @classmethod
    def default_path(cls, driver_name: str) -> Path:
        """Where a session is recorded by default: the user's data dir, sessions folder, named
        by the UTC time to the microsecond and a random suffix (two stations starting in the
        same second never pick one name; the file is then created exclusively)."""
        import secrets

        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
        safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in driver_name) or "driver"
        return _data_home() / "urtune" / "sessions" / f"{stamp}-{secrets.token_hex(3)}-{safe}.mcap"

    # -- Tap -----------------------------------------------------------------------
    def open(self, info: DriverInfo, metadata: Mapping[str, Any]) -> None:
        """Create the file, write header, schemas, channels and the session metadata."""
        if self._file is None:
            raise ConfigError(f"--record {self.path}: the recorder was closed")
        if self.background is None:
            self.background = not info.has("virtual_time")
        w = self._make_writer(self._file)
        w.start(profile=LOG_PROFILE, library=f"urtune/{_urtune_version()}")
        for key, schema in channel_schemas().items():
            sid = w.add_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
            self._ids[key] = w.add_channel(CHANNELS.get(key, TRUTH_TOPIC), "json", sid)
        session = {
            "format": LOG_FORMAT,
            "urtune_version": _urtune_version(),
            "started_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds"),
            "flush_interval": repr(self.flush_interval),
        }
        for key, value in metadata.items():
            if key == "spec":
                continue
            session[str(key)] = value if isinstance(value, str) else _dumps(value)
        session.setdefault("command", "")
        session.setdefault("driver", info.name)
        w.add_metadata("urtune.session", _sealed("urtune.session", session))
        w.add_metadata("urtune.driver", _sealed("urtune.driver", {"json": info.to_json().decode()}))
        self._writer = w
        spec = metadata.get("spec")
        if spec is not None:
            self._write_spec(_dumps(json.loads(spec) if isinstance(spec, str) else spec))
        self._flush_wall = time.monotonic()
        w.flush()

    def state(self, state: JointState) -> None:
        self._add("state", state.t, state.to_json())

    def command(self, command: JointCommand) -> None:
        self._add("command", command.t, command.to_json())

    def reference(self, reference: Reference) -> None:
        self._add("reference", reference.t, reference.to_json())

    def event(self, event: ExperimentEvent) -> None:
        if event.kind == "info" and "spec" in (event.phase, event.message) and isinstance(event.data.get("spec"), Mapping):
            self._write_spec(_dumps(event.data["spec"]))
        self._add("event", event.t, event.to_json())
        self.flush()  # events are rare and precious: never lose one to a kill

    def result(self, result: Mapping[str, Any]) -> None:
        self._add("result", None, _dumps(dict(result)))
        self.flush()

    def truth(self, joint: int, omega: Any, P: Any, dP: Any) -> None:
        import numpy as np

        P, dP = np.asarray(P, dtype=complex), np.asarray(dP, dtype=complex)
        doc = {"joint": int(joint), "omega": np.asarray(omega, dtype=float).tolist(),
               "P_re": P.real.tolist(), "P_im": P.imag.tolist(),
               "dP_re": dP.real.tolist(), "dP_im": dP.imag.tolist()}
        self._add("truth", None, _dumps(doc))
        self.flush()

    def truth_matrix(self, joints: Any, omega: Any, frictionless: bool, P: Any) -> None:
        import numpy as np

        P = np.asarray(P, dtype=complex)
        doc = {"joints": [int(j) for j in joints], "frictionless": bool(frictionless),
               "omega": np.asarray(omega, dtype=float).tolist(),
               "P_re": P.real.ravel().tolist(), "P_im": P.imag.ravel().tolist()}
        self._add("truth", None, _dumps(doc))
        self.flush()

    def close(self) -> None:
        """Write the summary and indexes; the file is then a complete, indexed MCAP."""
        w, f = self._writer, self._file
        self._writer = None
        self._file = None
        if w is None:  # never opened (the connect failed): give the reservation back
            if f is not None:
                f.close()
                try:
                    if self._created and self.path.stat().st_size == 0:
                        self.path.unlink()
                except OSError:
                    pass
            return
        try:
            w.finish()
        finally:
            if f is not None:
                f.close()

    # -- internals -----------------------------------------------------------------
    def _make_writer(self, stream: IO[bytes]) -> Any:
        """The MCAP writer (the benchmark swaps in the `mcap` package's for comparison)."""
        return LeanWriter(stream, compression=self.compression, chunk_size=self.chunk_size,
                          background=bool(self.background))

    def _write_spec(self, spec_json: str) -> None:
        if self._writer is None or spec_json == self._last_spec:
            return
        self._writer.add_metadata("urtune.spec", _sealed("urtune.spec", {"json": spec_json}))
        self._last_spec = spec_json

    def _add(self, key: str, t: float | None, payload: bytes | str) -> None:
        w = self._writer
        if w is None:
            return
        if t is None:
            ns = self._last_ns
        else:
            ns = int(t * 1e9) if t > 0 else 0
            if ns > self._last_ns:
                self._last_ns = ns
            if not self.flushes and not self._pending:
                self._flush_ns = ns  # a robot clock starts anywhere: count from the first message
        w.add(self._ids[key], ns, payload if isinstance(payload, bytes) else payload.encode(), self.counts[key])
        self.counts[key] += 1
        self._pending += 1
        if ns - self._flush_ns >= self.flush_interval * 1e9 or (
            self._pending >= 64 and time.monotonic() - self._flush_wall >= self.flush_interval
        ):
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress and hand it to the OS (survives a SIGKILL)."""
        if self._writer is None or self._pending == 0:
            return
        self._writer.flush()
        self.flushes += 1
        self._pending = 0
        self._flush_ns = self._last_ns
        self._flush_wall = time.monotonic()
