"""What a CLI command gets: the chosen driver and its options, global flags, and helpers
to build the driver (with recording taps) and to ask for confirmation.

Commands contributed by drivers and plugins (entry-point group `urtune.commands`) are
functions `command(ctx: CommandContext, argv: list[str]) -> int` that parse their own
arguments (argparse with `prog=ctx.prog`) and return an exit code.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, TextIO

from urtune.engine import registry
from urtune.engine.driver import Driver, DriverConfig
from urtune.errors import ConfigError
from urtune.files import check_apart, check_output_dir, check_output_file
from urtune.engine.taps import Tap, TapSet, TappedDriver

__all__ = ["CommandContext", "WELL_KNOWN_FLAGS"]

#: Global flags that map onto a driver option of the same name when the driver has one.
WELL_KNOWN_FLAGS = ("host", "log", "robot", "rtde_port", "secondary_port", "connect")


@dataclass
class CommandContext:
    """Everything a command needs from the global command line."""

    driver_name: str
    driver_options: dict[str, Any] = field(default_factory=dict)
    flags: dict[str, Any] = field(default_factory=dict)
    record: str | None = None
    no_record: bool = False
    overwrite: bool = False
    yes: bool = False
    #: record a real robot's session without --record (commands that move it); `status` does not
    record_by_default: bool = True
    command: str = ""
    stdout: TextIO = field(default_factory=lambda: sys.stdout)
    stderr: TextIO = field(default_factory=lambda: sys.stderr)
    stdin: TextIO = field(default_factory=lambda: sys.stdin)
    taps: list[Tap] = field(default_factory=list)
    #: a live progress line on stderr (a terminal): ended before `say` writes a message
    live_line: Any = None
    #: the run's output and input files (flag → path) as `check_outputs` saw them
    _io: Any = None

    @property
    def prog(self) -> str:
        return f"urtune {self.command}".strip()

    def driver_class(self) -> type[Driver]:
        """The chosen driver's class (imported only now)."""
        cls = registry.load(registry.DRIVERS, self.driver_name)
        if not (isinstance(cls, type) and issubclass(cls, Driver)):
            raise ConfigError(f"driver {self.driver_name!r} does not implement urtune.Driver")
        return cls

    def options(self, cls: type[Driver] | None = None) -> dict[str, Any]:
        """`-o` options merged with the well-known flags the driver's config accepts."""
        cls = cls or self.driver_class()
        opts = dict(self.driver_options)
        for flag in WELL_KNOWN_FLAGS:
            value = self.flags.get(flag)
            if value is None:
                continue
            if flag not in cls.Config.model_fields:
                raise ConfigError(f"--{flag.replace('_', '-')}: driver {self.driver_name!r} has no such option")
            opts[flag] = value
        return opts

    def driver_config(self, **overrides: Any) -> DriverConfig:
        cls = self.driver_class()
        return cls.Config.from_options({**self.options(cls), **overrides}, driver=self.driver_name)

    def inputs(self) -> dict[str, Any]:
        """The files this run reads that the command line names globally: the replayed log,
        the config file, a zenoh config."""
        return {"--log (the log being replayed)": self.flags.get("log") or self.driver_options.get("log"),
                "--config": self.flags.get("config"),
                "-o zenoh_config": self.driver_options.get("zenoh_config")}

    def check_outputs(self, *, json: str | None = None, report: str | os.PathLike[str] | None = None,
                      inputs: dict[str, Any] | None = None, outputs: dict[str, Any] | None = None) -> None:
        """Refuse (ConfigError, exit 2) before anything connects an output that could not be
        written — `--record` (an existing file needs --overwrite), `--json` (a file, or '-'
        for stdout), `--report` (a directory), the command's other `outputs` — or that is an
        input of the run (the replayed log, `--config`, the command's `inputs`: --pid,
        --spec, ...) or another output: the same file, a hard link or a symlink to it."""
        files_out = {"--record": self.record, "--json": json, **(outputs or {})}
        files_in = {**self.inputs(), **(inputs or {})}
        check_apart(files_out, files_in, directories={"--report": report})  # first: the most telling refusal
        self._io = (files_out, files_in, {"--report": report})
        if self.record is not None:
            check_output_file(self.record, what="--record", allow_existing=self.overwrite)
        if json is not None and json != "-":
            check_output_file(json, what="--json", stream=True)
        for flag, path in (outputs or {}).items():
            if path is not None and str(path) != "-":
                check_output_file(path, what=flag)
        if report is not None:
            check_output_dir(report, what="--report")

    def make_driver(
        self, config: DriverConfig | None = None, *, metadata: dict[str, str] | None = None, record_suffix: str = ""
    ) -> Driver:
        """Build the driver (from `config`, or from the command line's options) and wrap it
        with the recording taps when recording is on. `record_suffix` keeps the logs of a
        fleet apart (`s.mcap` → `s-<suffix>.mcap`)."""
        cls = self.driver_class()
        driver = cls(config if config is not None else self.driver_config())
        taps = TapSet([*self.taps, *self._recorders(driver, record_suffix)], warn=self.say)
        if not taps:
            return driver
        meta = {"command": self.command, "driver": self.driver_name, **(metadata or {})}
        return TappedDriver(driver, taps, meta)

    def _recorders(self, driver: Driver, suffix: str = "") -> list[Tap]:
        """An MCAP recorder when `--record PATH` is given, or by default on a real robot when
        the command moves it (for a driver that only knows on connect — a bridged robot —
        decided then)."""
        if self.no_record or (self.record is None and (driver.real_robot is False or not self.record_by_default)):
            return []
        if self.record is None and driver.real_robot is None:
            return [_RecordIfReal(lambda: self._recorder(suffix))]
        return self._recorder(suffix)

    def _recorder(self, suffix: str) -> list[Tap]:
        """The recorder itself: at `--record PATH`, else the plugin's default path."""
        try:
            recorder_cls: Callable[..., Tap] = registry.load(registry.PLUGINS, "mcap")
        except ConfigError:
            if self.record is not None:
                raise
            self.say("recording plugin 'mcap' is not installed: this session is not recorded")
            return []
        default_path = getattr(recorder_cls, "default_path", None)
        if self.record is None and default_path is None:
            return []
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in suffix)

        def pick() -> Path:
            path = Path(self.record) if self.record is not None else Path(default_path(self.driver_name))
            return path.with_name(f"{path.stem}-{safe}{path.suffix}") if suffix else path

        path = pick()
        outs, ins, dirs = self._io or ({}, self.inputs(), {})
        for attempt in range(3):
            # the path decided now (a fleet's suffix, the default name): apart from everything else of the run
            check_apart({"--record": path, **{k: v for k, v in outs.items() if k != "--record"}}, ins, directories=dirs)
            try:
                recorder = recorder_cls(path, overwrite=self.overwrite)  # reserves the file now (exit 2 if taken)
                break
            except ConfigError:
                if self.record is not None or attempt == 2 or not path.exists():
                    raise
                path = pick()  # a default name taken after all (created exclusively): draw another
        self.say(f"recording to {path}")  # now, so an aborted or interrupted session's log is findable
        self.flags.setdefault("record_paths", []).append(str(path))
        return [recorder]

    def confirm(self, question: str) -> bool:
        """Ask on the terminal unless `--yes`; no terminal and no `--yes` means no."""
        if self.yes:
            return True
        if not self.stdin or not self.stdin.isatty():
            self.stderr.write(f"{question}\nrefusing: no terminal to confirm on; pass --yes to proceed\n")
            return False
        self.stderr.write(f"{question} [y/N] ")
        self.stderr.flush()
        answer = self.stdin.readline().strip().lower()
        return answer in ("y", "yes")

    def say(self, text: str) -> None:
        """A message to the user on stderr, on a line of its own."""
        if self.live_line is not None:
            self.live_line.end_line()
        self.stderr.write(text + "\n")


class _RecordIfReal(Tap):
    """Records the session only if the connected driver reports the "real_robot" capability
    (essential: a real robot never runs on unrecorded because the recorder failed)."""

    essential = True

    def __init__(self, make: Callable[[], list[Tap]]) -> None:
        self.make = make
        self.inner = TapSet()

    def open(self, info: Any, metadata: Any) -> None:
        if info.has("real_robot"):
            self.inner = TapSet(self.make())
            self.inner.open(info, metadata)

    def state(self, state: Any) -> None:
        self.inner.state(state)

    def command(self, command: Any) -> None:
        self.inner.command(command)

    def reference(self, reference: Any) -> None:
        self.inner.reference(reference)

    def event(self, event: Any) -> None:
        self.inner.event(event)

    def result(self, result: Any) -> None:
        self.inner.result(result)

    def truth(self, *args: Any) -> None:
        self.inner.truth(*args)

    def close(self) -> None:
        self.inner.close()
