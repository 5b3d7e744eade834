"""CLI command `jobs`: the edge tunes a bridge ran — list them, fetch an outcome or a
session log recorded on the bridge host, collect (acknowledge) an outcome."""

from __future__ import annotations

import datetime as _dt
import json
import os
import re
from pathlib import Path
from typing import Any

import anyio

from urtune.app.context import CommandContext
from urtune.errors import ConfigError
from urtune.inputs import ArgParser, shorten

__all__ = ["jobs"]


def jobs(ctx: CommandContext, argv: list[str]) -> int:
    """`urtune --driver zenoh --robot ID jobs [--result JOB --json PATH] [--log JOB --out PATH] [--collect JOB]`."""
    p = ArgParser(prog=ctx.prog, description="Edge tunes of a bridged robot started from this station: list, fetch "
                  "outcome or session log, collect.")
    p.add_argument("--result", metavar="JOB", help="write the outcome of JOB (TuneResult, or the error and partial record)")
    p.add_argument("--json", metavar="PATH", default="-", help="where --result writes ('-': stdout, the default)")
    p.add_argument("--log", metavar="JOB", help="fetch the session log of JOB (MCAP, recorded on the bridge host)")
    p.add_argument("--out", type=Path, metavar="PATH", help="where --log writes")
    p.add_argument("--collect", metavar="JOB", help="acknowledge JOB's outcome (the edge then may forget it)")
    ns = p.parse_args(argv)
    if ns.log and not ns.out:
        raise ConfigError("jobs: --log JOB needs --out PATH")
    for flag in ("result", "log", "collect"):
        job = getattr(ns, flag)
        if job is not None and not _JOB_ID.match(job):
            raise ConfigError(f"--{flag} {shorten(job)}: a job id is 16 hex digits, as `urtune jobs` lists them")
    from urtune.files import check_apart, check_output_file

    from . import ZenohConfig, ZenohDriver
    from .edge import UnknownJob

    opts: dict[str, Any] = dict(ctx.driver_options) if ctx.driver_name == "zenoh" else {}
    for flag in ("robot", "connect"):
        if ctx.flags.get(flag):
            opts[flag] = ctx.flags[flag]
    cfg = ZenohConfig.from_options(opts, driver="zenoh")
    # every output proven writable, and apart from the others and the inputs, before anything connects
    json_out = ns.json if ns.result and ns.json != "-" else None
    if json_out is not None:
        check_output_file(json_out, what="--json", stream=True)
    if ns.out is not None:
        check_output_file(ns.out, what="--out")
    check_apart({"--json": json_out, "--out": ns.out},
                {"-o zenoh_config": cfg.zenoh_config, "-o keyring": cfg.keyring, "--config": ctx.flags.get("config")})

    async def run() -> tuple[dict[str, Any] | None, int | None, list[dict[str, Any]], int]:
        outcome = size = None
        async with ZenohDriver(cfg) as drv:
            await drv._acquire(observe_if_refused=False, jobs_only=True)  # a read-only lease: moves nothing
            edge = drv.edge_client()
            try:
                if ns.result:
                    outcome = await edge.outcome(ns.result)
                if ns.log:
                    size = await _fetch_log(edge, ns.log, ns.out)
                if ns.collect:
                    await edge.collect(ns.collect)
            except UnknownJob as exc:  # a job id this bridge does not hold for us: bad input
                raise ConfigError(str(exc)) from None
            listed, others = await edge.jobs()
        return outcome, size, listed, others

    outcome, size, listed, others = anyio.run(run)  # the lease is released: writing below holds nobody up
    if outcome is not None:
        text = json.dumps(outcome.get("result", outcome), indent=1)
        if ns.json == "-":
            ctx.stdout.write(text + "\n")
        else:
            try:
                Path(ns.json).write_text(text + "\n")
            except OSError as exc:
                raise ConfigError(f"--json {ns.json}: cannot write ({exc.strerror or exc})") from None
    if size is not None:
        ctx.say(f"jobs: session log of {ns.log}: {size} bytes written to {ns.out}")
    if ns.collect:
        ctx.say(f"jobs: {ns.collect} collected")
    if not (ns.result and ns.json == "-"):
        if not listed:
            ctx.stdout.write(f"no edge tunes of this station on {cfg.robot}\n")
        for j in listed:
            when = _dt.datetime.fromtimestamp(_number(j.get("started")), _dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%SZ")
            ctx.stdout.write(f"{shorten(j.get('job'), 20)}  {shorten(j.get('state'), 8):<8} "
                             f"{'collected' if j.get('collected') else 'uncollected':<11} {when}  joint "
                             f"{shorten(j.get('joint'), 12)}  by {shorten(j.get('client'), 60)}{'  log' if j.get('log') else ''}\n")
        if others:
            ctx.stdout.write(f"({others} more started by other stations: only they may read or collect them)\n")
    return 0


_JOB_ID = re.compile(r"^[0-9a-f]{6,32}$")


def _number(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v < 1e11 else 0.0


async def _fetch_log(edge: Any, job: str, out: Path) -> int:
    """The session log into a temporary file beside `out`, renamed onto it when complete
    (a broken transfer leaves no half log at `out`)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.part")
    try:
        size = await edge.fetch_log(job, tmp)
        os.replace(tmp, out)
        return size
    finally:
        try:
            tmp.unlink()
        except OSError:
            pass
