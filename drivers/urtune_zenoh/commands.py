"""CLI command `jobs`: the edge tunes a bridge ran — list them, fetch an outcome or a
session log recorded on the bridge host, collect (acknowledge) an outcome."""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path
from typing import Any

import anyio

from urtune.app.context import CommandContext
from urtune.errors import ConfigError
from urtune.inputs import ArgParser

__all__ = ["jobs"]


def jobs(ctx: CommandContext, argv: list[str]) -> int:
    """`urtune --driver zenoh --robot ID jobs [--result JOB --json PATH] [--log JOB --out PATH] [--collect JOB]`."""
    p = ArgParser(prog=ctx.prog, description="Edge tunes of a bridged robot: list, fetch outcome or session log, collect.")
    p.add_argument("--result", metavar="JOB", help="write the outcome of JOB (TuneResult, or the error and partial record)")
    p.add_argument("--json", metavar="PATH", default="-", help="where --result writes ('-': stdout, the default)")
    p.add_argument("--log", metavar="JOB", help="fetch the session log of JOB (MCAP, recorded on the bridge host)")
    p.add_argument("--out", type=Path, metavar="PATH", help="where --log writes")
    p.add_argument("--collect", metavar="JOB", help="acknowledge JOB's outcome (the edge then may forget it)")
    ns = p.parse_args(argv)
    if ns.log and not ns.out:
        raise ConfigError("jobs: --log JOB needs --out PATH")
    from . import ZenohConfig, ZenohDriver

    opts: dict[str, Any] = dict(ctx.driver_options) if ctx.driver_name == "zenoh" else {}
    for flag in ("robot", "connect"):
        if ctx.flags.get(flag):
            opts[flag] = ctx.flags[flag]
    cfg = ZenohConfig.from_options(opts, driver="zenoh")

    async def run() -> list[dict[str, Any]]:
        async with ZenohDriver(cfg) as drv:
            await drv._acquire(observe_if_refused=False)  # job requests are the commander's (moves nothing)
            edge = drv.edge_client()
            if ns.result:
                outcome = await edge.outcome(ns.result)
                text = json.dumps(outcome.get("result", outcome), indent=1)
                if ns.json == "-":
                    ctx.stdout.write(text + "\n")
                else:
                    Path(ns.json).write_text(text + "\n")
            if ns.log:
                size = await edge.fetch_log(ns.log, ns.out)
                ctx.say(f"jobs: session log of {ns.log}: {size} bytes written to {ns.out}")
            if ns.collect:
                await edge.collect(ns.collect)
                ctx.say(f"jobs: {ns.collect} collected")
            return await edge.jobs()

    listed = anyio.run(run)
    if not (ns.result and ns.json == "-"):
        if not listed:
            ctx.stdout.write(f"no edge tunes on {cfg.robot}\n")
        for j in listed:
            when = _dt.datetime.fromtimestamp(float(j.get("started") or 0), _dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%SZ")
            ctx.stdout.write(f"{j.get('job')}  {j.get('state'):<8} {'collected' if j.get('collected') else 'uncollected':<11} "
                             f"{when}  joint {j.get('joint')}  by {j.get('client')}{'  log' if j.get('log') else ''}\n")
    return 0
