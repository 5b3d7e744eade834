"""The `urtune` command line: global driver options, the core commands, and commands that
drivers and plugins contribute through the `urtune.commands` entry points.

    urtune [--driver NAME] [-o KEY=VALUE ...] [--host H] [--record PATH] COMMAND [...]

The global options may also follow the command (a command's own option of the same name
stays the command's): `urtune tune --no-record` is `urtune --no-record tune`.

Exit codes: 0 ok, 2 bad input (one line naming the field and the allowed range), 1 runtime
failure (with the reason and what was done to make the arm safe), 3 a design the tool
rejects, 130 interrupted (SIGINT, SIGTERM or SIGHUP: the arm is commanded to stop first; a
second interrupt exits at once).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Optional, Sequence

from pydantic import Field, ValidationError

from urtune.engine import registry
from urtune.app.cliio import dump_json, load_toml
from urtune.app.context import CommandContext
from urtune.errors import ConfigError, DesignError, DriverError, ExperimentAborted, IdentificationError, UrtuneError
from urtune.inputs import GLOBAL_FLAGS, ArgParser, InputModel, format_validation_error, one_line, shorten
from urtune.engine.interrupts import INTERRUPT as _INTERRUPT
from urtune.engine.interrupts import interrupted_by

__all__ = ["main", "build_parser", "dump_json", "interrupted_by"]

CORE_COMMANDS = {
    "tune": "identify a joint with the closed-loop sine test, design a PID, validate it",
    "validate": "step tests of a saved PID against the robot's own controller",
    "kc": "KC design from a known frequency point (no robot)",
    "drivers": "list installed drivers, plugins and commands",
    "status": "connect, print what the driver reports, move nothing (the default)",
    "export": "write a tuned PID as a ros2_controllers pid_controller file or JSON (no robot)",
}


#: Exit code of a run ended by SIGINT (Ctrl-C), SIGTERM or SIGHUP.
EXIT_INTERRUPTED = 130
#: After the first interrupt the arm's stop is awaited; the process exits at most this
#: long after the stop was delivered (or after the interrupt, if no driver was running).
INTERRUPT_GRACE = 1.0
INTERRUPT_MAX_WAIT = 10.0



class ConfigFile(InputModel):
    """The --config TOML file: `driver_name`, `[driver.NAME]` option tables, a `[tune]` table."""

    driver_name: Optional[str] = Field(None, min_length=1, description="the driver to use unless --driver")
    driver: dict[str, dict[str, Any]] = Field(default_factory=dict, description="options per driver name")
    tune: dict[str, Any] = Field(default_factory=dict, description="TuneSpec fields")


def _default_driver() -> str:
    return "sim" if registry.find(registry.DRIVERS, "sim") is not None else "lti"


class _MainParser(ArgParser):
    """The top-level parser: its list of commands (a plugin command's line is its docstring,
    read from source: ~0.1 s) is built only when the help is printed, not on every run."""

    def format_help(self) -> str:
        if self.epilog is None:
            extra = [r for r in registry.available(registry.COMMANDS) if r.name not in CORE_COMMANDS]
            lines = [f"  {name:<10} {text}" for name, text in CORE_COMMANDS.items()]
            lines += [f"  {r.name:<10} {r.summary}" for r in extra]
            self.epilog = ("commands:\n" + "\n".join(lines) + "\n\nRun 'urtune COMMAND --help' for a command's options,"
                           " 'urtune drivers NAME' for a driver's -o options. The options above may also follow"
                           " the command, unless it has one of the same name.")
        return super().format_help()


def build_parser() -> argparse.ArgumentParser:
    p = _MainParser(
        prog="urtune",
        description="Closed-loop single-sine identification and KC PID auto-tuning for Universal Robots arms.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("-V", "--version", action="store_true", help="print the version and exit")
    p.add_argument("--driver", default=None, help=f"driver name (default: {_default_driver()}; see 'urtune drivers')")
    p.add_argument("-o", "--option", action="append", default=[], metavar="KEY=VALUE", help="driver option (repeatable; 'urtune drivers "
                                                                                            "NAME' lists them)")
    p.add_argument("--config", type=Path, help="TOML file: [driver.NAME] options and a [tune] spec table")
    p.add_argument("--host", help="robot address (rtde driver)")
    p.add_argument("--rtde-port", help="RTDE port (default 30004)")
    p.add_argument("--secondary-port", help="secondary interface port (default 30002)")
    p.add_argument("--log", help="session log to replay (replay driver)")
    p.add_argument("--robot", help="robot id or pattern (zenoh driver)")
    p.add_argument("--connect", action="append", help="zenoh endpoint to connect to (repeatable)")
    p.add_argument("--record", metavar="PATH", help="record the session into this MCAP file")
    p.add_argument("--overwrite", action="store_true", help="let --record replace an existing file")
    p.add_argument("--no-record", action="store_true", help="do not record (real robots are recorded by default)")
    p.add_argument("--yes", action="store_true", help="do not ask for confirmation before moving a real robot")
    p.add_argument("command", nargs="?", default="status", help="command (default: status)")
    p.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return p


def _parse_options(items: Sequence[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"-o {shorten(item)}: expected KEY=VALUE (-o sets a driver option, before or after the "
                              "command; an output file is --output FILE)")
        out[key.strip().replace("-", "_")] = value.strip()
    return out


def load_config(path: Path) -> dict[str, Any]:
    """The --config file, its shape checked (ConfigFile): a wrong shape is refused, named."""
    data = load_toml(path)
    try:
        return ConfigFile.model_validate(data).model_dump(exclude_unset=True)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, prefix=f"--config {path}: ", model=ConfigFile)) from None


#: Global flags that stay before the command: they act before any command runs.
_BEFORE_ONLY = frozenset({"-h", "--help", "-V", "--version"})


def _global_options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """The global option strings that may also follow the command, with their actions."""
    return {s: a for a in parser._actions for s in a.option_strings if s not in _BEFORE_ONLY}


def _take_globals(own: dict[str, bool], args: list[str], globals_: dict[str, argparse.Action]) -> tuple[list[str], list[str]]:
    """Split a command's arguments into (the global flags given among them, the rest): a
    token is a global flag when it is one exactly (`--yes`, `--record PATH`, `--record=PATH`)
    and the command has no option of that name; the token after one of the command's own
    options that takes a value is that option's, and nothing after `--` is looked at."""
    found: list[str] = []
    rest: list[str] = []
    i = 0
    while i < len(args):
        a = args[i]
        if a == "--":
            rest += args[i:]
            break
        name, eq, _ = a.partition("=")
        if a.startswith("-") and name in globals_ and name not in own:
            takes = globals_[name].nargs != 0
            if takes and not eq:
                if i + 1 >= len(args):
                    raise ConfigError(f"{name}: expected a value")
                found += [a, args[i + 1]]
                i += 2
            else:
                found.append(a)
                i += 1
            continue
        rest.append(a)
        if own.get(name) and not eq and i + 1 < len(args):
            rest.append(args[i + 1])
            i += 2
            continue
        i += 1
    return found, rest


def _merge_globals(ns: argparse.Namespace, after: argparse.Namespace, found: list[str]) -> None:
    """The global flags given after the command, into the namespace of those given before:
    a switch may be given in both places, a repeatable option (-o, --connect) adds to the
    list, a flag with one value given twice is refused."""
    defaults = build_parser().parse_args([])
    given = {t.partition("=")[0] for t in found if t.startswith("-")}
    for action in build_parser()._actions:
        if not set(action.option_strings) & given or action.dest in ("help", "version"):
            continue
        value, before = getattr(after, action.dest), getattr(ns, action.dest)
        if isinstance(value, list):
            setattr(ns, action.dest, [*(before or []), *value])
        elif action.nargs == 0:
            setattr(ns, action.dest, bool(before) or bool(value))
        else:
            if before != getattr(defaults, action.dest):
                raise ConfigError(f"{action.option_strings[-1]}: given twice (before and after the command); give it once")
            setattr(ns, action.dest, value)


def _after_command(ns: argparse.Namespace, toml: dict[str, Any], ctx: CommandContext) -> Any:
    """The hook (`urtune.inputs.GLOBAL_FLAGS`) a command's parser calls: takes the global
    flags given after the command out of its arguments, applies them to `ctx`, and checks
    the session flags together (as if all had been given before the command)."""
    globals_ = _global_options(build_parser())

    def hoist(parser: ArgParser, args: list[str]) -> list[str]:
        if isinstance(parser, _MainParser):  # the global flags' own parser, parsing them below
            return args
        found, rest = _take_globals(parser.own_options(), args, globals_)
        if found:
            try:
                after = build_parser().parse_args([*found, ns.command])
            except ConfigError as exc:
                raise ConfigError(str(exc).replace("urtune: ", f"urtune {ns.command}: ", 1)) from None
            _merge_globals(ns, after, found)
            if after.config is not None:
                toml.clear()
                toml.update(load_config(ns.config))
        fresh = _context(ns, toml)
        if ns.overwrite and ns.record is None:
            raise ConfigError("--overwrite applies to --record PATH, which is not given")
        for name in ("driver_name", "driver_options", "record", "no_record", "yes", "overwrite"):
            setattr(ctx, name, getattr(fresh, name))
        ctx.flags.update(fresh.flags)
        ctx.flags["tune_table"] = toml.get("tune", {})
        return rest

    return hoist


def _context(ns: argparse.Namespace, toml: dict[str, Any]) -> CommandContext:
    driver = ns.driver or toml.get("driver_name") or _default_driver()
    opts: dict[str, Any] = {}
    opts.update(toml.get("driver", {}).get(driver, {}))
    opts.update(_parse_options(ns.option))
    flags = {
        "host": ns.host, "log": ns.log, "robot": ns.robot, "rtde_port": ns.rtde_port,
        "secondary_port": ns.secondary_port, "connect": ns.connect, "config": ns.config,
    }
    if ns.record is not None and ns.no_record:
        raise ConfigError("--record and --no-record: give one or the other")
    return CommandContext(driver_name=driver, driver_options=opts, flags=flags, record=ns.record,
                          no_record=ns.no_record, yes=ns.yes, command=ns.command, overwrite=ns.overwrite)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    previous = _install_interrupt_handlers()
    try:
        ns = build_parser().parse_args(argv)
        if ns.version:
            from urtune import __version__

            print(f"urtune {__version__}")
            return 0
        toml = load_config(ns.config) if ns.config else {}
        ctx = _context(ns, toml)
        ctx.flags["tune_table"] = toml.get("tune", {})
        hook = GLOBAL_FLAGS.set(_after_command(ns, toml, ctx))  # global flags may follow the command
        try:
            if ns.command in CORE_COMMANDS:
                from urtune.app import commands

                return getattr(commands, f"cmd_{ns.command}")(ctx, ns.args)
            func = registry.load(registry.COMMANDS, ns.command) if registry.find(registry.COMMANDS, ns.command) else None
            if func is None:
                known = ", ".join([*CORE_COMMANDS, *(r.name for r in registry.available(registry.COMMANDS))])
                raise ConfigError(f"unknown command {ns.command!r} (commands: {known})")
            return int(func(ctx, ns.args) or 0)
        finally:
            GLOBAL_FLAGS.reset(hook)
    except ConfigError as exc:
        text = str(exc)  # a command's usage error already names it: 'urtune tune: ...'
        _say(text if text.startswith(("urtune ", "urtune:")) else f"urtune: {text}", 400)
        return 2
    except ExperimentAborted as exc:
        safe = "the arm was commanded to stop" if exc.stopped else "WARNING: the stop command could not be delivered"
        _say(f"urtune: experiment aborted: {exc.reason}; {safe}; data so far kept")
        return 1
    except (DesignError, IdentificationError) as exc:
        # raised by the experiment after it stopped the arm (it attaches the partial record),
        # or by an offline command (nothing moved)
        tail = "; the arm was commanded to stop" if getattr(exc, "partial", None) is not None else ""
        _say(f"urtune: {exc}{tail}")
        return 1
    except (DriverError, UrtuneError, OSError) as exc:
        _say(f"urtune: {exc}")
        return 1
    except KeyboardInterrupt:
        _say(f"urtune: interrupted ({_INTERRUPT.name or 'SIGINT'}); any motion was commanded to stop")
        return EXIT_INTERRUPTED
    except Exception as exc:  # a bug or an unforeseen failure: one line, no traceback (URTUNE_DEBUG=1 for it)
        if os.environ.get("URTUNE_DEBUG"):
            raise
        _say(f"urtune: internal error {type(exc).__name__}: {exc}; any motion was commanded to stop "
             "(drivers always stop on exit); run with URTUNE_DEBUG=1 for the traceback")
        return 1
    finally:
        _restore_signals(previous)


def _say(text: str, limit: int = 4000) -> None:
    """An error or a verdict: always one line; bad input (limit 400) never echoes a 20 kB
    input, a runtime failure keeps its whole reason and what was done to make the arm safe."""
    try:
        print(one_line(text, limit), file=sys.stderr)
    except (OSError, ValueError):  # stderr closed: nothing left to tell
        pass


def _watchdog() -> None:
    """After the first interrupt: exit at most INTERRUPT_GRACE after the stop was delivered,
    and at most INTERRUPT_MAX_WAIT after the interrupt, whatever hangs (a thread, a peer)."""
    t0 = time.monotonic()
    stopped, done = _INTERRUPT.stopped, _INTERRUPT.done
    if stopped.wait(INTERRUPT_MAX_WAIT):
        if done.wait(INTERRUPT_GRACE):
            return
        why = f"still running {INTERRUPT_GRACE:g} s after the arm was commanded to stop"
    else:
        if done.is_set():
            return
        why = f"no stop confirmed {time.monotonic() - t0:.0f} s after the interrupt"
    _hard_exit(f"urtune: interrupted ({_INTERRUPT.name}); {why}: exiting now")


def _hard_exit(text: str) -> None:
    try:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()
    finally:
        os._exit(EXIT_INTERRUPTED)


def _raise_interrupt() -> None:
    raise KeyboardInterrupt


def _on_interrupt(signum: int, frame: Any) -> None:
    """First SIGINT/SIGTERM/SIGHUP: KeyboardInterrupt — raised from the event loop's next
    callback when a loop runs (a clean point: the loop then cancels the experiment, which
    stops the arm, keeps its record and unwinds), else right here. A watchdog bounds the
    unwinding; a second signal exits at once."""
    _INTERRUPT.count += 1
    if _INTERRUPT.count > 1:
        _hard_exit(f"urtune: interrupted again ({signal.Signals(signum).name}): exiting now")
    _INTERRUPT.name = signal.Signals(signum).name
    threading.Thread(target=_watchdog, name="urtune-interrupt-watchdog", daemon=True).start()
    try:
        import asyncio

        loop = asyncio.get_running_loop()
    except RuntimeError:
        raise KeyboardInterrupt from None
    loop.call_soon_threadsafe(_raise_interrupt)


def _install_interrupt_handlers() -> dict[int, Any]:
    """SIGINT, SIGTERM and SIGHUP (Ctrl-C, a service manager, a closed terminal) all end a
    run the same way (see `_on_interrupt`). Commands that handle signals themselves (the
    bridge, the emulator) install their own handlers over these."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    from urtune.engine.driver import STOP_HOOKS

    _INTERRUPT.reset()
    if _stop_delivered not in STOP_HOOKS:
        STOP_HOOKS.append(_stop_delivered)
    global _AT_FORK
    if not _AT_FORK and hasattr(os, "register_at_fork"):
        os.register_at_fork(after_in_child=_child_signals)
        _AT_FORK = True
    previous: dict[int, Any] = {}
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None:
            previous[sig] = signal.signal(sig, _on_interrupt)
    return previous


_AT_FORK = False


def _child_signals() -> None:
    """A forked worker (the design child) must not run this process's interrupt handling
    (its watchdog, its event loop): it gets Python's default handlers back; the parent
    kills it when interrupted."""
    if signal.getsignal(signal.SIGINT) is _on_interrupt:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for name in ("SIGTERM", "SIGHUP"):
            sig = getattr(signal, name, None)
            if sig is not None and signal.getsignal(sig) is _on_interrupt:
                signal.signal(sig, signal.SIG_DFL)


def _restore_signals(previous: dict[int, Any]) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler)
    if previous:
        _INTERRUPT.done.set()  # a watchdog still waiting must not kill a later, in-process run
        _INTERRUPT.stopped.set()


def _stop_delivered() -> None:
    _INTERRUPT.stopped.set()
