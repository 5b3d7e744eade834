"""CLI commands `bridge` (serve a driver over zenoh) and `robots` (list the robots alive)."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from pathlib import Path
from typing import Any

import anyio

from urtune.app.context import CommandContext
from urtune.errors import ConfigError, DriverError
from urtune.inputs import ArgParser, finite_float

from .jobs import MAX_BYTES, MAX_JOBS

if sys.version_info < (3, 11):  # anyio's dependency there
    from exceptiongroup import BaseExceptionGroup

from urtune_wire.keys import key, robot_from_key, validate_robot
from urtune_wire.session import DEFAULT_ENDPOINT, SessionOptions, check_endpoint, resolve_mode

__all__ = ["bridge", "robots"]


#: exit status of a bridge ended by SIGINT, SIGTERM or SIGHUP (the robot was stopped first)
EXIT_INTERRUPTED = 130


def int_range(lo: int, hi: int, name: str) -> Any:
    """An argparse type: an integer lo..hi (bad input names the flag and the range)."""
    def parse(text: str) -> int:
        try:
            v = int(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected an integer {lo}..{hi}, got {text[:40]!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{name}: {v} outside the allowed range {lo}..{hi}")
        return v
    return parse


def _endpoints(values: list[str] | None) -> tuple[str, ...]:
    out: list[str] = []
    for v in values or []:
        out += [check_endpoint(e) for e in str(v).split(",") if e.strip()]
    return tuple(out)


def _take_flag(ctx: CommandContext, name: str) -> Any:
    """A global flag meant for this command (not for the bridged driver), removed from ctx."""
    return ctx.flags.pop(name, None)


def bridge(ctx: CommandContext, argv: list[str]) -> int:
    """`urtune --driver NAME bridge --robot ID [...]`: serve the driver until Ctrl-C."""
    p = ArgParser(prog=ctx.prog, description="Serve a driver over zenoh as urtune/ROBOT/... (read-only unless --allow-commands).")
    p.add_argument("--robot", help="robot ID to serve as, e.g. cell1/r1")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", help=f"endpoint to listen on (repeatable; default {DEFAULT_ENDPOINT} "
                                                                         "unless --connect is given)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="endpoint to connect to, e.g. a zenoh router (repeatable)")
    p.add_argument("--mode", choices=("auto", "peer", "client", "router"), default="auto",
                   help="zenoh session mode (default auto: client when it only connects out, e.g. to a router — a leaf "
                        "the router routes for, so two bridges announcing one ID see each other — else peer)")
    p.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file (TLS, access control); flags override its endpoints")
    p.add_argument("--allow-commands", action="store_true", help="accept commands from the lease holder (default: read-only)")
    p.add_argument("--lease-timeout", type=finite_float(0.05, 600, name="lease_timeout"), default=1.0, metavar="S",
                   help="stop the robot and free the lease after this long without a word from the holder (default 1 s)")
    p.add_argument("--realtime", action="store_true", help="run a virtual-time driver paced to the wall clock instead of lock-step")
    p.add_argument("--jobs-dir", type=Path, metavar="DIR",
                   help="where edge tunes keep their outcome and session log until collected "
                        "(default: the user's data dir, urtune/edge/ROBOT)")
    p.add_argument("--share-jobs", action="store_true",
                   help="let any lease holder read and collect every job (default: only the station that started it)")
    p.add_argument("--max-jobs", type=int_range(1, 100000, "max_jobs"), default=MAX_JOBS, metavar="N",
                   help=f"most jobs kept (default {MAX_JOBS}); the oldest collected go first, uncollected never")
    p.add_argument("--max-jobs-mb", type=finite_float(1.0, 1e7, name="max_jobs_mb"), default=MAX_BYTES / 1e6, metavar="MB",
                   help=f"most megabytes of outcomes and logs kept (default {MAX_BYTES / 1e6:.0f})")
    ns = p.parse_args(argv)
    robot = ns.robot or _take_flag(ctx, "robot")
    ctx.flags.pop("robot", None)
    if not robot:
        raise ConfigError("bridge: --robot ID is required (the name the robot is served as)")
    validate_robot(robot)
    global_connect = _take_flag(ctx, "connect")
    connect = _endpoints((ns.connect or []) + list(global_connect or []))
    listen = _endpoints(ns.listen)
    if not listen and not connect and not ns.zenoh_config:
        listen = (DEFAULT_ENDPOINT,)
    if not (0.05 <= ns.lease_timeout <= 600):
        raise ConfigError(f"--lease-timeout: {ns.lease_timeout} s outside the allowed range 0.05 to 600 s")
    if ctx.driver_name == "zenoh":
        raise ConfigError("bridge: choose the driver to serve with --driver (bridging the zenoh driver itself makes no sense)")
    mode = ns.mode if ns.mode != "auto" else ("client" if connect and not listen and not ns.zenoh_config else "peer")
    options = SessionOptions(mode=mode, listen=listen, connect=connect, config_file=ns.zenoh_config)
    options.config()  # validate the config file and endpoints now (exit 2 on a bad one)
    jobs_dir = ns.jobs_dir or default_jobs_dir(robot)
    driver = ctx.make_driver(metadata={"robot": robot})

    from .bridge import Bridge

    b = Bridge(driver, robot, session=options, allow_commands=ns.allow_commands,
               lease_timeout=ns.lease_timeout, realtime=ns.realtime, jobs_dir=jobs_dir,
               recorder=_recorder_factory(ctx), log=ctx.say, share_jobs=ns.share_jobs,
               max_jobs=ns.max_jobs, max_bytes=int(ns.max_jobs_mb * 1e6))
    signalled: list[str] = []

    async def main() -> None:
        try:
            async with anyio.create_task_group() as tg:
                tg.start_soon(_stop_on_signals, tg.cancel_scope, ctx, signalled)
                await b.serve()
                tg.cancel_scope.cancel()
        except BaseExceptionGroup as group:  # one failure (a port in use, a driver error): itself, so its exit code holds
            leaves = _leaves(group)
            if len(leaves) == 1:
                raise leaves[0] from None
            raise

    try:
        anyio.run(main)
    except KeyboardInterrupt:
        ctx.say("bridge: interrupted; the robot was commanded to stop")
        return EXIT_INTERRUPTED
    except DriverError as exc:
        undelivered = "could not be delivered" in str(exc)  # the driver says who stops the arm then
        ctx.say(f"bridge: driver failed: {exc}" + ("" if undelivered else "; the robot was commanded to stop"))
        return 1
    if signalled:  # ended by SIGTERM / SIGHUP: an interrupted run, as docs/cli.md says (130)
        return EXIT_INTERRUPTED
    return 0


def _leaves(group: BaseExceptionGroup) -> list[BaseException]:  # type: ignore[type-arg]
    out: list[BaseException] = []
    for exc in group.exceptions:
        out += _leaves(exc) if isinstance(exc, BaseExceptionGroup) else [exc]
    return out


def default_jobs_dir(robot: str) -> Path:
    """Where a bridge keeps its edge tunes by default: $XDG_DATA_HOME/urtune/edge/<robot>."""
    base = Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share")
    return base / "urtune" / "edge" / robot.replace("/", "_")


def _recorder_factory(ctx: CommandContext) -> Any:
    """The session recorder for edge tunes (the `mcap` plugin), or None without it."""
    if ctx.no_record:
        return None
    try:
        from urtune.engine import registry

        return registry.load(registry.PLUGINS, "mcap")
    except Exception:
        ctx.say("bridge: recording plugin 'mcap' is not installed: edge tunes are not recorded")
        return None


async def _stop_on_signals(scope: anyio.CancelScope, ctx: CommandContext, signalled: list[str]) -> None:
    """SIGTERM / SIGHUP end the bridge like Ctrl-C does: the driver is stopped first."""
    try:
        receiver = anyio.open_signal_receiver(signal.SIGTERM, signal.SIGHUP)
    except (NotImplementedError, AttributeError):  # no POSIX signals here
        return
    with receiver as signals:
        async for signum in signals:
            ctx.say(f"bridge: {signal.Signals(signum).name} received")
            signalled.append(signal.Signals(signum).name)
            scope.cancel()
            return


def robots(ctx: CommandContext, argv: list[str]) -> int:
    """`urtune robots [--connect ENDPOINT]`: the robots alive on the network and their drivers."""
    p = ArgParser(prog=ctx.prog, description="List the robots served by urtune bridges.")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help=f"endpoint to connect to (repeatable; default {DEFAULT_ENDPOINT})")
    p.add_argument("--mode", choices=("auto", "peer", "client"), default="auto", help="zenoh session mode (default auto: client with one "
                                                                                      "endpoint, peer with several)")
    p.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file")
    p.add_argument("--robot", default="**", help="only robots matching this pattern (default: all)")
    p.add_argument("--timeout", type=finite_float(0.0, 600, lo_open=True, name="timeout"), default=1.0,
                   help="how long to wait for answers, s (default 1; 0 < timeout ≤ 600)")
    p.add_argument("--json", metavar="PATH", help="write the list as JSON to PATH ('-' for stdout)")
    ns = p.parse_args(argv)
    if ns.json is not None and ns.json != "-":
        from urtune.files import check_apart, check_output_file

        check_output_file(ns.json, what="--json", stream=True)
        check_apart({"--json": ns.json}, {"--zenoh-config": ns.zenoh_config, "--config": ctx.flags.get("config")})
    connect = _endpoints((ns.connect or []) + list(ctx.flags.get("connect") or [])) or (DEFAULT_ENDPOINT,)
    pattern = validate_robot(ctx.flags.get("robot") or ns.robot, pattern=True)
    options = SessionOptions(mode=resolve_mode(ns.mode, connect), connect=connect, config_file=ns.zenoh_config)
    found = anyio.run(_list_robots, options, pattern, ns.timeout)
    if ns.json:
        text = json.dumps(found, indent=2)
        if ns.json == "-":
            ctx.stdout.write(text + "\n")
        else:
            with open(ns.json, "w", encoding="utf-8") as fh:
                fh.write(text + "\n")
    if ns.json != "-":
        if not found:
            ctx.stdout.write(f"no robot alive (connected to {', '.join(connect)})\n")
        for r in found:
            ctx.stdout.write(_describe(r) + "\n")
    return 0


def _describe(entry: dict[str, Any]) -> str:
    """One line per robot: ID, driver, joints, rate, bridge mode, who commands it (every
    field read defensively: a rogue participant's reply is shown as such, never a crash)."""
    robot = str(entry.get("robot", "?"))
    bridges = entry.get("bridges") or []
    dup = (f"  WARNING: {len(bridges)} bridges announce this ID ({', '.join(map(str, bridges))}): none serves commands"
           if len(bridges) > 1 else "")
    info, st = entry.get("info"), entry.get("status")
    if not isinstance(info, dict):
        why = entry.get("problem") or "no driver info"
        return f"{robot:<20} (alive, {why}){dup}"
    st = st if isinstance(st, dict) else {}
    lease = st.get("lease")
    client = lease.get("client") if isinstance(lease, dict) else None
    who = (f"commanded by {str(client)[:60]}" if client is not None else
           ("free" if st.get("allow_commands") is True else "read-only"))
    mode = st.get("mode") if st.get("mode") in ("lockstep", "realtime") else "?"
    line = (f"{robot:<20} {info['name'][:20]:<7} {len(info['joint_names'])} joints "
            f"{1 / info['period']:5.0f} Hz  {mode:<8}  {who}")
    return line + (f"  ({info['model'][:60]})" if info.get("model") else "") + dup


def _parse_info(raw: bytes) -> dict[str, Any]:
    """A robot's `info` reply, bounded and checked as a DriverInfo (ValueError if not one)."""
    from urtune.messages import DriverInfo, MessageError
    from urtune_wire import bounded

    try:
        return DriverInfo.from_json(bounded.loads_object(raw, "info", bounded.REPLY, MessageError)).to_dict()
    except (MessageError, ValueError, TypeError, KeyError, OverflowError, ZeroDivisionError) as exc:
        raise ValueError(f"a bad info reply: {str(exc)[:120]}") from None


async def _list_robots(options: SessionOptions, pattern: str, timeout: float) -> list[dict[str, Any]]:
    from urtune_wire import bounded
    from urtune_wire.client import bridges_of, discover, query
    from urtune_wire.session import POOL

    session = POOL.acquire(options)
    try:
        alive = await discover(session, pattern, timeout=timeout)
        infos = await query(session, key(pattern, "info"), timeout=timeout)
        stats = await query(session, key(pattern, "status"), timeout=timeout)
        runs = await bridges_of(session, pattern, timeout=timeout)
    finally:
        POOL.release(options)
    out = []
    for robot in alive:
        entry: dict[str, Any] = {"robot": robot, "info": None, "status": None, "bridges": runs.get(robot, [])}
        for k, raw, ok in infos:
            if ok and robot_from_key(k, "info") == robot and entry["info"] is None:
                try:
                    entry["info"] = _parse_info(raw)
                    if entry["info"]["period"] <= 0:
                        raise ValueError("a bad info reply: period must be positive")
                except ValueError as exc:
                    entry["info"], entry["problem"] = None, str(exc)
        for k, raw, ok in stats:
            if ok and robot_from_key(k, "status") == robot and entry["status"] is None:
                try:
                    entry["status"] = bounded.loads_object(raw, "status", bounded.REPLY)
                except ValueError:
                    entry["problem"] = entry.get("problem") or "a bad status reply"
        out.append(entry)
    return out
