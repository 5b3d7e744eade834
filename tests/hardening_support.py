"""Helpers of the hardening tests: a TCP probe that tells whether anything connected, and
an in-process CLI call that captures the exit code and both streams."""

from __future__ import annotations

import contextlib
import io
import selectors
import socket
import subprocess
import sys
from dataclasses import dataclass

#: Loopback address of the probe (this suite's range is 127.0.0.60–69).
PROBE_HOST = "127.0.0.60"
URTUNE = [sys.executable, "-m", "urtune"]


class Probe:
    """Two listening TCP sockets (an 'RTDE' and a 'secondary' port) on PROBE_HOST that
    never answer: any connection attempt is seen as a pending connection on them."""

    def __init__(self, host: str = PROBE_HOST) -> None:
        self.host = host
        self.socks = []
        for _ in range(2):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, 0))
            s.listen(16)
            s.setblocking(False)
            self.socks.append(s)
        self.rtde_port, self.secondary_port = (s.getsockname()[1] for s in self.socks)
        self.connections = 0

    def argv(self, *, record: bool = False) -> list[str]:
        """Global options that point the rtde driver (a real robot's) at the probe
        (`record=True`: without --no-record, for runs that give --record)."""
        return ["--driver", "rtde", "--host", self.host, "--rtde-port", str(self.rtde_port),
                "--secondary-port", str(self.secondary_port), *([] if record else ["--no-record"]),
                "-o", "connect_timeout=0.3"]

    def drain(self) -> int:
        """Connections that arrived since the last call (accepted and closed)."""
        n = 0
        sel = selectors.DefaultSelector()
        for s in self.socks:
            sel.register(s, selectors.EVENT_READ)
        while True:
            events = sel.select(timeout=0)
            if not events:
                break
            for key, _ in events:
                try:
                    conn, _ = key.fileobj.accept()  # type: ignore[union-attr]
                except BlockingIOError:
                    continue
                conn.close()
                n += 1
        sel.close()
        self.connections += n
        return n

    def close(self) -> None:
        for s in self.socks:
            s.close()


@dataclass
class Run:
    code: int
    out: str
    err: str

    @property
    def err_lines(self) -> list[str]:
        return [line for line in self.err.splitlines() if line.strip()]


def run_main(argv: list[str]) -> Run:
    """`urtune.app.cli.main(argv)` in this process, streams captured."""
    from urtune.app.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(argv))
    return Run(code, out.getvalue(), err.getvalue())


def run_cli(argv: list[str], timeout: float = 60, **kw) -> Run:
    """urtune in a subprocess."""
    p = subprocess.run(URTUNE + list(argv), capture_output=True, text=True, timeout=timeout, **kw)
    return Run(p.returncode, p.stdout, p.stderr)
