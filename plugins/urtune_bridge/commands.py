"""CLI commands `bridge` (serve a driver over zenoh) and `robots` (list the robots alive)."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Any

import anyio

from urtune.app.context import CommandContext
from urtune.errors import ConfigError, DriverError
from urtune.inputs import ArgParser, finite_float

from urtune_wire.keys import key, robot_from_key, validate_robot
from urtune_wire.session import DEFAULT_ENDPOINT, SessionOptions, check_endpoint, resolve_mode

__all__ = ["bridge", "robots"]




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
    p.add_argument("--listen", action="append", metavar="ENDPOINT", help=f"endpoint to listen on (repeatable; default {DEFAULT_ENDPOINT} unless --connect is given)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="endpoint to connect to, e.g. a zenoh router (repeatable)")
    p.add_argument("--mode", choices=("peer", "client", "router"), default="peer", help="zenoh session mode (default peer)")
    p.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file (TLS, access control); flags override its endpoints")
    p.add_argument("--allow-commands", action="store_true", help="accept commands from the lease holder (default: read-only)")
    p.add_argument("--lease-timeout", type=finite_float(0.05, 600, name="lease_timeout"), default=1.0, metavar="S", help="stop the robot and free the lease after this long without a word from the holder (default 1 s)")
    p.add_argument("--realtime", action="store_true", help="run a virtual-time driver paced to the wall clock instead of lock-step")
    p.add_argument("--jobs-dir", type=Path, metavar="DIR",
                   help="where edge tunes keep their outcome and session log until collected "
                        "(default: the user's data dir, urtune/edge/ROBOT)")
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
    options = SessionOptions(mode=ns.mode, listen=listen, connect=connect, config_file=ns.zenoh_config)
    options.config()  # validate the config file and endpoints now (exit 2 on a bad one)
    jobs_dir = ns.jobs_dir or default_jobs_dir(robot)
    driver = ctx.make_driver(metadata={"robot": robot})

    from .bridge import Bridge

    b = Bridge(driver, robot, session=options, allow_commands=ns.allow_commands,
               lease_timeout=ns.lease_timeout, realtime=ns.realtime, jobs_dir=jobs_dir,
               recorder=_recorder_factory(ctx), log=ctx.say)

    async def main() -> None:
        async with anyio.create_task_group() as tg:
            tg.start_soon(_stop_on_signals, tg.cancel_scope, ctx)
            await b.serve()
            tg.cancel_scope.cancel()

    try:
        anyio.run(main)
    except KeyboardInterrupt:
        ctx.say("bridge: interrupted; the robot was commanded to stop")
        return 0
    except DriverError as exc:
        undelivered = "could not be delivered" in str(exc)  # the driver says who stops the arm then
        ctx.say(f"bridge: driver failed: {exc}" + ("" if undelivered else "; the robot was commanded to stop"))
        return 1
    return 0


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


async def _stop_on_signals(scope: anyio.CancelScope, ctx: CommandContext) -> None:
    """SIGTERM / SIGHUP end the bridge like Ctrl-C does: the driver is stopped first."""
    try:
        receiver = anyio.open_signal_receiver(signal.SIGTERM, signal.SIGHUP)
    except (NotImplementedError, AttributeError):  # no POSIX signals here
        return
    with receiver as signals:
        async for signum in signals:
            ctx.say(f"bridge: {signal.Signals(signum).name} received")
            scope.cancel()
            return


def robots(ctx: CommandContext, argv: list[str]) -> int:
    """`urtune robots [--connect ENDPOINT]`: the robots alive on the network and their drivers."""
    p = ArgParser(prog=ctx.prog, description="List the robots served by urtune bridges.")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help=f"endpoint to connect to (repeatable; default {DEFAULT_ENDPOINT})")
    p.add_argument("--mode", choices=("auto", "peer", "client"), default="auto", help="zenoh session mode (default auto: client with one endpoint, peer with several)")
    p.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file")
    p.add_argument("--robot", default="**", help="only robots matching this pattern (default: all)")
    p.add_argument("--timeout", type=finite_float(0.0, 600, lo_open=True, name="timeout"), default=1.0,
                   help="how long to wait for answers, s (default 1; 0 < timeout ≤ 600)")
    p.add_argument("--json", metavar="PATH", help="write the list as JSON to PATH ('-' for stdout)")
    ns = p.parse_args(argv)
    if ns.json is not None and ns.json != "-":
        from urtune.files import check_output_file

        check_output_file(ns.json, what="--json")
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
    """One line per robot: ID, driver, joints, rate, bridge mode, who commands it."""
    info, st = entry.get("info") or {}, entry.get("status") or {}
    if not info.get("period"):
        return f"{entry['robot']:<20} (alive, no driver info)"
    lease = st.get("lease")
    who = f"commanded by {lease['client']}" if lease else ("free" if st.get("allow_commands") else "read-only")
    line = (f"{entry['robot']:<20} {info.get('name', '?'):<7} {len(info.get('joint_names', []))} joints "
            f"{1 / info['period']:5.0f} Hz  {st.get('mode', '?'):<8}  {who}")
    return line + (f"  ({info['model']})" if info.get("model") else "")


async def _list_robots(options: SessionOptions, pattern: str, timeout: float) -> list[dict[str, Any]]:
    from urtune_wire.client import discover, query
    from urtune_wire.session import POOL

    session = POOL.acquire(options)
    try:
        alive = await discover(session, pattern, timeout=timeout)
        infos = {robot_from_key(k, "info"): raw for k, raw, ok in await query(session, key(pattern, "info"), timeout=timeout) if ok}
        stats = {robot_from_key(k, "status"): raw for k, raw, ok in await query(session, key(pattern, "status"), timeout=timeout) if ok}
    finally:
        POOL.release(options)
    out = []
    for robot in alive:
        entry: dict[str, Any] = {"robot": robot, "info": None, "status": None}
        for name, table in (("info", infos), ("status", stats)):
            raw = table.get(robot)
            if raw is not None:
                try:
                    entry[name] = json.loads(raw)
                except ValueError:
                    pass
        out.append(entry)
    return out

