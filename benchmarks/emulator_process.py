"""`urtune emulate` as a subprocess for the RTDE benchmarks: bound to a loopback address given
by the caller (127.0.0.2–99), ports chosen by the kernel, ready once its ready file is written."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


def start_emulator(tmp: str | Path, host: str, *args: str) -> tuple[subprocess.Popen[str], dict[str, Any]]:
    """The emulator on `host` (its secondary port 0: any free one; `args` more of its options,
    e.g. "--backend", "kinematic"), and the ports it bound; raises with its stderr if it ends first."""
    ready = Path(tmp) / "ready.json"
    proc = subprocess.Popen([sys.executable, "-m", "urtune", "emulate", "--bind", host, "--secondary-port", "0",
                             *args, "--ready-file", str(ready), "--quiet"], stderr=subprocess.PIPE, text=True)
    while not ready.exists() or not ready.read_text():
        if proc.poll() is not None:
            raise RuntimeError(proc.stderr.read() if proc.stderr else "emulator ended")
        time.sleep(0.05)
    return proc, json.loads(ready.read_text())
