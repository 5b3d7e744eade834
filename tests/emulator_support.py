"""`urtune emulate` (the UR controller emulator, the Pinocchio simulator behind it) as a
subprocess on a loopback address, for the tests that drive it as a real robot."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

URTUNE = [sys.executable, "-m", "urtune"]
PAPER1 = [math.radians(d) for d in (-80, -45, -50, -80, 260, -90)]


def rtde_driver(emulator, **kw):
    """An RtdeDriver for an in-process `Emulator` (its host and both ports), extra options as given."""
    from urtune_rtde import RtdeDriver

    return RtdeDriver(host=emulator.host, rtde_port=emulator.rtde_port, secondary_port=emulator.secondary_port, **kw)


class Emulate:
    """`urtune [-o ...] emulate --bind HOST` as a subprocess, ready when its ports are written."""

    def __init__(self, tmp: Path, host: str, *opts: str, rtde_port: int = 30004, args: tuple[str, ...] = (),
                 tag: str = "") -> None:
        ready = tmp / f"ready-{tag}{host}.json"
        self.proc = subprocess.Popen(
            URTUNE + list(opts) + ["emulate", "--bind", host, "--rtde-port", str(rtde_port),
                                   "--secondary-port", "0", "--ready-file", str(ready), "--quiet", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        while not ready.exists() or not ready.read_text():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.proc.kill()
                raise RuntimeError(f"emulator did not start: {self.proc.communicate()[1][-2000:]}")
            time.sleep(0.05)
        time.sleep(0.05)
        self.ports = json.loads(ready.read_text())
        self.host = host

    def close(self) -> str:
        self.proc.send_signal(2)
        try:
            _, err = self.proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        return err
