"""Remote tuning over loopback zenoh: a lock-step bridge gives the very same TuneResult as
the local driver (byte for byte), `robots` lists the fleet, and `--robot 'cell1/*'` tunes
four sim bridges concurrently with one result each (a fifth, failing robot does not stop them)."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Any

import pytest

from zenoh_support import bridge_process, endpoint, free_port, raw_session, wait_alive
from zenoh_support import station_state  # noqa: F401  (autouse: the stations' keys stay in the test's dir)
from urtune.app.cli import main

pytestmark = pytest.mark.network


def _tune(tmp: Path, name: str, *args: str, tune_args: tuple[str, ...] = ("--periods", "6")) -> tuple[int, Any, bytes]:
    out = tmp / f"{name}.json"
    rc = main([*args, "tune", *tune_args, "--json", str(out)])
    raw = out.read_bytes() if out.exists() else b""
    return rc, json.loads(raw) if raw else None, raw


@pytest.mark.parametrize("driver_args", [["--driver", "lti"], ["--driver", "sim"]], ids=["lti", "sim"])
def test_remote_result_is_identical_to_the_local_one(tmp_path: Path, driver_args: list[str]) -> None:
    port = free_port()
    with bridge_process(driver_args, "lab/arm", "--listen", endpoint(port), "--allow-commands"):
        s = raw_session(connect=(endpoint(port),))
        try:
            wait_alive(s, "lab/arm")
        finally:
            s.close()
        rc_r, remote, raw_remote = _tune(tmp_path, "remote", "--driver", "zenoh", "--robot", "lab/arm", "--connect", endpoint(port))
    rc_l, local, raw_local = _tune(tmp_path, "local", *driver_args)
    assert rc_l in (0, 3) and rc_r == rc_l  # 3: the verdict rejects a short test's design; the station says so too
    assert remote["driver"] == local["driver"]  # the remote DriverInfo is reported unchanged
    assert remote["pid"] == local["pid"] and remote["records"] == local["records"]
    assert raw_remote == raw_local  # the whole TuneResult, byte for byte


#: The fleet's sim robots: one arm, four payloads (kg), so each robot has its own plant.
#: rate=125 (a CB3 controller), 6 sine periods and no validation step (--step 0) keep the
#: four lock-step runs, one zenoh round trip per cycle on 2 shared cores, to a few seconds;
#: identification and design still run in full, and the validation step over a bridge is
#: covered by the single-robot identity test above.
FLEET_SIM = ["--driver", "sim", "-o", "rate=125"]
FLEET_TUNE = ("--omega", "22", "--periods", "6", "--step", "0")
PAYLOADS = {"cell1/r1": "0", "cell1/r2": "2", "cell1/r3": "4", "cell1/r4": "6"}


def test_fleet_of_four_sim_bridges_tuned_concurrently_one_failure_isolated(tmp_path: Path) -> None:
    router_port = free_port()
    router = raw_session(mode="router", listen=(endpoint(router_port),))
    ep = endpoint(router_port)
    try:
        with contextlib.ExitStack() as stack:
            for robot, kg in PAYLOADS.items():
                stack.enter_context(bridge_process([*FLEET_SIM, "-o", f"payload={kg}"], robot, "--connect", ep, "--allow-commands"))
            # a fifth robot of the cell is served read-only: its tune must fail alone. It and
            # the robot of another cell (not matched by the pattern) are never tuned, so the
            # cheap lti plant serves them (no Pinocchio start-up on the shared cores)
            stack.enter_context(bridge_process(["--driver", "lti", "-o", "rate=125"], "cell1/r5", "--connect", ep))
            stack.enter_context(bridge_process(["--driver", "lti", "-o", "rate=125"], "cell2/r1", "--connect", ep, "--allow-commands"))
            for robot in [*PAYLOADS, "cell1/r5", "cell2/r1"]:
                wait_alive(router, robot)

            assert main(["robots", "--connect", ep, "--json", str(tmp_path / "robots.json")]) == 0
            listed = json.loads((tmp_path / "robots.json").read_text())
            assert [r["robot"] for r in listed] == ["cell1/r1", "cell1/r2", "cell1/r3", "cell1/r4", "cell1/r5", "cell2/r1"]
            assert [r["info"]["name"] for r in listed] == ["sim"] * 4 + ["lti"] * 2
            assert [r["status"]["allow_commands"] for r in listed] == [True, True, True, True, False, True]

            rc, results, _ = _tune(tmp_path, "fleet", "--driver", "zenoh", "--robot", "cell1/*", "--connect", ep, tune_args=FLEET_TUNE)
        assert rc == 1  # one robot failed
        assert [r["robot"] for r in results] == ["cell1/r1", "cell1/r2", "cell1/r3", "cell1/r4", "cell1/r5"]
        assert "read-only" in results[4]["error"]
        for r, (robot, kg) in zip(results[:4], PAYLOADS.items()):
            assert r["driver"]["name"] == "sim", robot
            # each robot's result is exactly the local sim's with the same options
            rc_l, local, _ = _tune(tmp_path, f"local{kg}", *FLEET_SIM, "-o", f"payload={kg}", tune_args=FLEET_TUNE)
            assert rc_l == (0 if local["verdict"]["accepted"] else 3)
            assert {key: v for key, v in r.items() if key != "robot"} == local, robot
        kps = [r["pid"]["kp"] for r in results[:4]]
        # four payloads, four plants, four designs (each equal to its own local run above); with
        # the travelling test at 6 periods Kp is no longer monotonic in the payload, so only
        # distinctness is the transport's business
        assert len(set(kps)) == 4
    finally:
        router.close()
