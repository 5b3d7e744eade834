"""N default RTDE tunes (`urtune --driver rtde tune --yes`, every default: survey, automatic
ω̄, travelling sine, validation) against one `urtune emulate` at grace 0 (a controller that
never waits for a late command), one after the other, counting what issue 22 targets: sine
restarts and repeated validation rounds, read from each result's events (the engine says
"late commands in the sine's transient … starting it again" and "validation round N") and
cross-checked with its records (`sine_late*`) and its validation (`round`). The host's load
average is taken before and after every tune.

    python benchmarks/bench_rtde_tunes.py [--tunes 20] [--host 127.0.0.42] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from emulator_process import start_emulator  # benchmarks/, the script's own directory

RESTART = "late commands in the sine's transient"
ROUND = "validation round "


def count(result: dict[str, Any]) -> dict[str, int]:
    """Sine restarts and repeated validation rounds of one TuneResult, by its events and,
    independently, by its records and validation."""
    messages = [str(e.get("message", "")) for e in result.get("events", [])]
    validation = result.get("validation") or {}
    rounds = [int((validation.get(m) or {}).get("round", 1)) for m in ("default", "pid")]
    return {"sine_restarts": sum(RESTART in m for m in messages),
            "repeated_rounds": sum(m.startswith(ROUND) for m in messages),
            "sine_late_records": sum(k.startswith("sine_late") for k in result.get("records", {})),
            "last_round": max(rounds)}


def run(n: int, host: str) -> dict[str, Any]:
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        proc, ports = start_emulator(tmp, host, "--rtde-port", "0", "--dashboard-port", "0")
        try:
            for i in range(n):
                out = Path(tmp) / f"r{i}.json"
                load0, t0 = os.getloadavg()[0], time.perf_counter()
                r = subprocess.run([sys.executable, "-m", "urtune", "--driver", "rtde", "--host", host,
                                    "--rtde-port", str(ports["rtde_port"]), "--secondary-port", str(ports["secondary_port"]),
                                    "--no-record", "tune", "--yes", "--json", str(out)], capture_output=True, text=True)
                res = json.loads(out.read_text()) if out.exists() else {}
                one = {"rc": r.returncode, "wall_s": round(time.perf_counter() - t0, 2), "load_before": load0,
                       "load_after": os.getloadavg()[0], **count(res),
                       "late_cycles": (res.get("timing") or {}).get("late"),
                       "late_per_phase": {k: v["late"] for k, v in ((res.get("timing") or {}).get("phases") or {}).items()
                                          if v.get("late")},
                       "why": r.stderr.strip().splitlines()[-1][:160] if r.returncode not in (0, 3) and r.stderr.strip() else ""}
                runs.append(one)
                print(f"  tune {i + 1}: exit {one['rc']}, sine restarts {one['sine_restarts']}, repeated validation "
                      f"rounds {one['repeated_rounds']}, late cycles {one['late_cycles']}, {one['wall_s']} s, "
                      f"load {one['load_before']:.1f}→{one['load_after']:.1f}" + (f"  ({one['why']})" if one["why"] else ""),
                      flush=True)
        finally:
            proc.send_signal(2)
            proc.communicate(timeout=30)
    loads = [r["load_before"] for r in runs] + [r["load_after"] for r in runs]
    return {"tunes": n, "finished": sum(r["rc"] in (0, 3) for r in runs),
            "sine_restarts": sum(r["sine_restarts"] for r in runs),
            "tunes_with_restart": sum(r["sine_restarts"] > 0 for r in runs),
            "repeated_rounds": sum(r["repeated_rounds"] for r in runs),
            "tunes_with_repeat": sum(r["repeated_rounds"] > 0 for r in runs),
            "records_agree": all(r["sine_restarts"] == r["sine_late_records"] and r["last_round"] - 1 <= r["repeated_rounds"]
                                 for r in runs),
            "load_min": min(loads), "load_median": statistics.median(loads), "load_max": max(loads),
            "wall_median_s": statistics.median(r["wall_s"] for r in runs), "detail": runs}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tunes", type=int, default=20)
    ap.add_argument("--host", default="127.0.0.42", help="loopback address for the emulator (127.0.0.2–99)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    res = run(a.tunes, a.host)
    print(f"{res['finished']}/{res['tunes']} default RTDE tunes finished; {res['tunes_with_restart']} restarted the sine "
          f"({res['sine_restarts']} restarts), {res['tunes_with_repeat']} repeated a validation round "
          f"({res['repeated_rounds']} rounds); events and records agree: {res['records_agree']}; load average "
          f"{res['load_min']:.1f}–{res['load_max']:.1f} (median {res['load_median']:.1f}); median wall per tune "
          f"{res['wall_median_s']:.1f} s")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
