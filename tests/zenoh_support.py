"""Helpers for the zenoh tests: free loopback ports, bridge subprocesses, a raw session.

Everything binds and connects on HOST (127.0.0.2: the suite binds only 127.0.0.2–127.0.0.99,
never 127.0.0.1 nor the default zenoh port 7447), with explicit endpoints and scouting off.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterator

import pytest

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
#: The loopback address every zenoh test binds and connects on.
HOST = "127.0.0.2"


@pytest.fixture(autouse=True)
def station_state(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Stations of a test (in process, or started from it) keep the owner keys of their edge
    tunes under a directory of the test's own, not the user's $XDG_STATE_HOME (import it
    into a test module to use it there)."""
    state = tmp_path_factory.mktemp("station-state")
    monkeypatch.setenv("XDG_STATE_HOME", str(state))
    return state


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def endpoint(port: int) -> str:
    return f"tcp/{HOST}:{port}"


def raw_session(*, connect: tuple[str, ...] = (), listen: tuple[str, ...] = (), mode: str = "peer") -> Any:
    """A plain zenoh session (the tests' own, independent of urtune's client)."""
    from urtune_wire.session import SessionOptions, open_session

    return open_session(SessionOptions(mode=mode, connect=connect, listen=listen))  # type: ignore[arg-type]


def wait_alive(session: Any, robot: str, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.liveliness().get(f"urtune/{robot}/alive", timeout=0.5)):
            return
        time.sleep(0.05)
    raise TimeoutError(f"robot {robot} not alive after {timeout} s")


def get_json(session: Any, key: str, payload: bytes | None = None, timeout: float = 2.0) -> tuple[bool, dict[str, Any]]:
    """First reply of a query: (ok, decoded JSON)."""
    for r in session.get(key, payload=payload, timeout=timeout):
        if r.ok is not None:
            return True, json.loads(r.ok.payload.to_bytes())
        return False, json.loads(r.err.payload.to_bytes())
    raise TimeoutError(f"no reply on {key}")


def status(session: Any, robot: str) -> dict[str, Any]:
    ok, d = get_json(session, f"urtune/{robot}/status")
    assert ok
    return d


def cli(*args: str) -> list[str]:
    return [PY, "-m", "urtune", *args]


@contextlib.contextmanager
def bridge_process(driver_args: list[str], robot: str, *bridge_args: str, check: Any = None) -> Iterator[subprocess.Popen[str]]:
    """Run `urtune <driver_args> bridge --robot ROBOT <bridge_args>` until the block ends."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        cli(*driver_args, "bridge", "--robot", robot, *bridge_args),
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env,
    )
    lines: list[str] = []
    proc.lines = lines  # type: ignore[attr-defined]  # what the bridge said on stderr, as it says it

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line.rstrip("\n"))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            _wait_gone(proc, lines)
        reader.join(5)
        if proc.stderr:
            proc.stderr.close()


#: what a bridge says once SIGTERM has stopped its driver and it left the network
LEFT = "bridge: leaving the network"


def _wait_gone(proc: subprocess.Popen[str], lines: list[str], timeout: float = 10.0) -> None:
    """Wait for a SIGTERMed bridge to stop its driver and leave the network (it says so), then
    end it: what a bridge does after that line is the interpreter's finalisation (≈ 1–1.5 s
    of garbage collection of the driver's scipy on this host), which no test reads, so it is
    not waited for. (test_global_robot_and_connect_flags_serve_the_bridge waits for a whole
    SIGTERM exit and its status, 130.)"""
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        if any(line.startswith(LEFT) for line in list(lines)):
            try:
                proc.wait(0.3)  # its last words (the closing report, the session closed)
            except subprocess.TimeoutExpired:
                proc.kill()
            break
        time.sleep(0.02)
    if proc.poll() is None:
        proc.kill()
    proc.wait()


def said(proc: subprocess.Popen[str], text: str, timeout: float = 10.0) -> str:
    """The first line the bridge `proc` said that contains `text` (waiting up to `timeout`)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in list(proc.lines):  # type: ignore[attr-defined]
            if text in line:
                return line
        time.sleep(0.05)
    raise AssertionError(f"the bridge never said {text!r}; it said: {proc.lines[-20:]}")  # type: ignore[attr-defined]


#: The real-time edge bridge's lease timeout, s.
EDGE_LEASE = 0.3


def start_station(ep: str, *tune_args: str, robot: str = "e/rt") -> subprocess.Popen[str]:
    return subprocess.Popen(cli("--driver", "zenoh", "--robot", robot, "--connect", ep, "tune", *tune_args),
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
