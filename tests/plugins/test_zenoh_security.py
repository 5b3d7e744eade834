"""Access control as documented in docs/network.md (the very config from the doc): only
the station may command; a viewer may observe but not publish states or errors (which
would let it inject states or abort messages); a client without credentials cannot
connect. Loopback only, user/password authentication, zenoh's ACL on the bridge."""

from __future__ import annotations

import re
import threading
import time
from pathlib import Path
from typing import Any

import anyio
import pytest

from zenoh_support import ROOT, bridge_process, endpoint, free_port, get_json
from zenoh_support import station_state  # noqa: F401  (autouse: the stations' keys stay in the test's dir)
from urtune.errors import DriverError
from urtune.messages import JointCommand, JointState
from urtune_wire.session import SessionOptions, open_session
from urtune_zenoh import ZenohDriver

pytestmark = pytest.mark.network


def _doc_block(marker: str) -> str:
    text = (ROOT / "docs" / "network.md").read_text(encoding="utf-8")
    m = re.search(rf"<!-- {marker} -->\s*```json5\n(.*?)```", text, re.S)
    assert m, f"docs/network.md has no block {marker}"
    return m.group(1)


def test_only_the_station_may_command(tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    users.write_text("station:station-secret\nviewer:viewer-secret\n")
    bridge_conf = tmp_path / "bridge.json5"
    bridge_conf.write_text(_doc_block("acl-bridge").replace("USERS_FILE", str(users)))
    station = tmp_path / "station.json5"
    station.write_text(_doc_block("acl-station"))
    viewer = tmp_path / "viewer.json5"
    viewer.write_text(_doc_block("acl-station").replace("station", "viewer"))
    port = free_port()
    ep = endpoint(port)

    with bridge_process(["--driver", "lti"], "sec/r1", "--listen", ep, "--allow-commands", "--zenoh-config", str(bridge_conf)):
        station_session = None
        for _ in range(100):  # wait for the bridge (as the station)
            try:
                station_session = open_session(SessionOptions(mode="client", connect=(ep,), config_file=str(station)))
                ok, _ = get_json(station_session, "urtune/sec/r1/status", timeout=0.5)
                break
            except Exception:
                if station_session is not None:
                    station_session.close()
                    station_session = None
                anyio.run(anyio.sleep, 0.1)
        assert station_session is not None
        # the station listens on state and error; anything forged a viewer publishes there
        # would reach it through the bridge (which routes for its clients)
        heard: dict[str, list[bytes]] = {"state": [], "error": []}
        lock = threading.Lock()

        def listener(leaf: str) -> Any:
            def on_sample(smp: Any) -> None:
                with lock:
                    heard[leaf].append(smp.payload.to_bytes())
            return on_sample

        subs = [station_session.declare_subscriber(f"urtune/sec/r1/{leaf}", listener(leaf)) for leaf in ("state", "error")]
        heard["watched"] = []  # what a viewer watching the states sees
        watcher = open_session(SessionOptions(mode="client", connect=(ep,), config_file=str(viewer)))
        subs.append(watcher.declare_subscriber("urtune/sec/r1/state", listener("watched")))
        assert any(r.ok is not None for r in watcher.liveliness().get("urtune/sec/r1/alive", timeout=1.0))  # it sees the robot

        async def run() -> None:
            async with ZenohDriver(robot="sec/r1", connect=ep, zenoh_config=str(viewer), timeout=1.0) as v:
                assert v.info.name == "lti"  # a viewer observes
                with pytest.raises(DriverError, match="lease"):
                    await v.read()  # ... but may not take the lease
                # ... nor pose as the bridge: a state tagged with the (public) epoch, and an
                # abort message, published by the viewer never reach the station
                epoch = v.bridge_status["epoch"]
                forged = JointState(999.0, (9.0,) * 6, (9.0,) * 6)
                for seq in range(1, 6):
                    v._session.put("urtune/sec/r1/state", forged.to_json(), attachment=f'{{"seq": {seq}, "epoch": "{epoch}"}}'.encode())
                    v._session.put("urtune/sec/r1/error", b'{"kind": "expired", "lease": null, "seq": 0, "message": "forged"}')
                await anyio.sleep(0.5)
            async with ZenohDriver(robot="sec/r1", connect=ep, zenoh_config=str(station), timeout=2.0) as s:
                st = await s.read()
                for _ in range(20):
                    await s.write(JointCommand(st.t, (0.1,) * 6))
                    st = await s.read()
                assert st.t == pytest.approx(20 * s.info.period)
            with pytest.raises(DriverError):  # no credentials: no connection
                async with ZenohDriver(robot="sec/r1", connect=ep, mode="client", timeout=1.0):
                    pass

        anyio.run(run)
        time.sleep(0.2)
        for sub in subs:
            sub.undeclare()
        watcher.close()
        ok, status = get_json(station_session, "urtune/sec/r1/status")
        station_session.close()
    assert ok
    with lock:
        states = [JointState.from_json(raw) for raw in heard["state"]]
        errors = list(heard["error"])
        watched = [JointState.from_json(raw) for raw in heard["watched"]]
    assert len([st for st in states if st.t < 1.0]) >= 20  # the bridge's own states do reach the station
    assert all(st.t < 1.0 for st in states), "a viewer's forged state reached the station"
    assert not any(b"forged" in e for e in errors), "a viewer's forged error reached the station"
    assert len([st for st in watched if st.t < 1.0]) >= 20  # a viewer watches the robot move
    c = status["counters"]
    assert c["leases_granted"] == 1 and c["leases_refused"] == 0  # the viewer's request never reached the bridge
    assert c["commands_accepted"] == 20
