"""Opening zenoh sessions the urtune way: explicit endpoints, no multicast scouting.

Every session urtune opens has multicast scouting and gossip disabled and listens only
where told (a peer would otherwise listen on every interface). A user's zenoh config
file (`--zenoh-config`, JSON5: TLS, access control, ...) is loaded first; explicit flags
then override the mode and the endpoints they give; endpoints only the file gives are
kept. Client-side sessions are shared per process (`SessionPool`), so a fleet of drivers
uses one set of connections.
"""

from __future__ import annotations

import json
import re
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from urtune.errors import ConfigError, DriverError

__all__ = ["resolve_mode", "SessionOptions", "open_session", "SessionPool", "POOL", "DEFAULT_ENDPOINT", "check_endpoint"]

#: Where a bridge listens and a client connects when nothing is given (this machine only).
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream|unixpipe)/\S+$")


def check_endpoint(endpoint: str) -> str:
    """A zenoh locator such as tcp/127.0.0.1:7447 or tls/cell1.plant:7447: for the network
    protocols a valid host (IP literal or IDNA name) and a port 0..65535."""
    from urtune.inputs import check_host, check_port, shorten

    endpoint = endpoint.strip()
    if not _ENDPOINT.match(endpoint):
        raise ConfigError(
            f"endpoint {shorten(endpoint)}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447 "
            "(protocols: tcp, udp, tls, quic, ws, unixsock-stream)"
        )
    proto, _, address = endpoint.partition("/")
    if proto in ("tcp", "udp", "tls", "quic", "ws"):
        address = re.split(r"[?#]", address, maxsplit=1)[0]  # zenoh's ?metadata / #config suffixes
        host, sep, port = address.rpartition(":")
        try:
            if not sep or not host:
                raise ValueError("expected HOST:PORT")
            check_host(host)
            check_port(port, allow_zero=True)
        except ValueError as exc:
            raise ConfigError(f"endpoint {shorten(endpoint)}: {exc}") from None
    return endpoint


def resolve_mode(mode: str, connect: "list[str] | tuple[str, ...]") -> Literal["peer", "client"]:
    """`auto` is client mode with one endpoint (a bridge or a router relays everything) and
    peer mode with several (direct connections to each bridge; peers do not relay)."""
    if mode == "auto":
        return "client" if len(connect) <= 1 else "peer"
    return mode  # type: ignore[return-value]


@dataclass(frozen=True)
class SessionOptions:
    """How to open a session: mode, endpoints to listen on and connect to, a config file."""

    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: str | None = None
    extra: tuple[tuple[str, str], ...] = field(default=())  # (json5 key, json5 value)

    def config(self) -> Any:
        """The zenoh.Config these options describe."""
        import zenoh

        if self.config_file:
            path = Path(self.config_file)
            if not path.is_file():
                raise ConfigError(f"--zenoh-config: no such file {self.config_file!r}")
            try:
                conf = zenoh.Config.from_file(str(path))
            except Exception as exc:  # zenoh.ZError: parse or validation problem
                raise ConfigError(f"--zenoh-config {self.config_file}: {exc}") from None
        else:
            conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        # flags win; else the file's endpoints; never zenoh's default of every interface
        file_listen = json.loads(conf.get_json("listen/endpoints"))
        if self.listen or not self.config_file or isinstance(file_listen, dict):
            conf.insert_json5("listen/endpoints", json.dumps([check_endpoint(e) for e in self.listen]))
        if self.connect or not self.config_file:
            conf.insert_json5("connect/endpoints", json.dumps([check_endpoint(e) for e in self.connect]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
        for k, v in self.extra:
            conf.insert_json5(k, v)
        return conf


def open_session(options: SessionOptions) -> Any:
    """Open a zenoh session: an unreachable endpoint raises DriverError, a bad config or a
    port in use ConfigError."""
    import zenoh

    conf = options.config()
    try:
        return zenoh.open(conf)
    except Exception as exc:  # zenoh.ZError
        if "connect" in str(exc).lower() and options.connect:  # nobody there: a runtime failure
            raise DriverError(f"zenoh: cannot reach {', '.join(options.connect)}: is the bridge (or router) running?") from None
        raise ConfigError(f"zenoh: cannot open a {options.mode} session (listen {list(options.listen)}, "
                          f"connect {list(options.connect)}): {exc}") from None


class SessionPool:
    """Reference-counted sessions shared by the drivers of one process, keyed by options."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._sessions: dict[SessionOptions, list[Any]] = {}  # options -> [session, refcount]

    def acquire(self, options: SessionOptions) -> Any:
        with self._lock:
            entry = self._sessions.get(options)
            if entry is None or entry[0].is_closed():
                entry = self._sessions[options] = [open_session(options), 0]
            entry[1] += 1
            return entry[0]

    def release(self, options: SessionOptions) -> None:
        with self._lock:
            entry = self._sessions.get(options)
            if entry is None:
                return
            entry[1] -= 1
            if entry[1] <= 0:
                del self._sessions[options]
                entry[0].close()


POOL = SessionPool()


def undeclare_all(entities: list[Any]) -> None:
    """Undeclare zenoh publishers/subscribers/queryables/tokens, newest first, ignoring
    ones the session already dropped; empties the list."""
    for ent in reversed(entities):
        try:
            ent.undeclare()
        except Exception:
            pass
    entities.clear()
