"""Against `urtune emulate` in a subprocess (the Pinocchio simulator behind it): ur_rtde's
RTDEReceiveInterface reads the same state as urtune's driver, and `urtune --driver rtde
tune` gives the PID `urtune --driver sim tune` gives with the same sim options."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import anyio
import pytest

from urtune.messages import JointCommand

from emulator_support import PAPER1, URTUNE, Emulate

pytestmark = pytest.mark.realtime


@pytest.mark.parametrize("version,host", [("5.11", "127.0.0.5"), ("3.15", "127.0.0.8")])
def test_ur_rtde_receive_interface_reads_the_simulator(tmp_path, version, host):
    rtde_receive = pytest.importorskip("rtde_receive")
    from urtune_rtde import RtdeDriver

    emu = Emulate(tmp_path, host, args=("--controller-version", version))
    try:
        r = rtde_receive.RTDEReceiveInterface(host)  # port 30004, ~58 variables at the controller rate
        time.sleep(0.2)
        q, qd = r.getActualQ(), r.getActualQd()
        assert r.getRobotMode() == 7 and r.getSafetyMode() == 1
        assert q == pytest.approx(PAPER1, abs=2e-3)  # the simulator's start pose (paper's pose 1)
        assert max(map(abs, qd)) < 0.02              # at rest, measurement noise only

        async def move():
            d = RtdeDriver(host=host, secondary_port=emu.ports["secondary_port"])
            pairs = []
            async with d:
                s = await d.read()
                for k in range(400):
                    await d.write(JointCommand(s.t, (0.0, 0.0, 0.2, 0.0, 0.0, 0.0)))
                    s = await d.read()
                    if k % 40 == 39:  # both clients at once: ur_rtde's newest sample vs ours
                        pairs.append((s.t, s.q[2], s.qd[2], r.getTimestamp(), r.getActualQ()[2], r.getActualQd()[2]))
            return pairs

        pairs = anyio.run(move)
        period = 0.002 if version.startswith("5") else 0.008
        t0 = None
        for t, q2, qd2, rt, rq2, _rqd2 in pairs:
            # same controller clock; ur_rtde's reading is at most a few cycles newer than ours
            t0 = rt - t if t0 is None else t0
            lag = rt - t - t0
            assert -period - 1e-4 <= lag <= 0.05
            assert rq2 == pytest.approx(q2 + qd2 * lag, abs=0.2 * period + 2e-3)
        assert pairs[-1][5] == pytest.approx(0.2, abs=0.03)  # ur_rtde sees the joint move at 0.2 rad/s
        r.disconnect()
    finally:
        emu.close()


def _tune(args: list[str]) -> dict:
    out = subprocess.run(URTUNE + args, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout)


@pytest.mark.slow
def test_rtde_tune_against_the_emulator_equals_sim_tune(tmp_path):
    """Noise and Coulomb friction off: what remains is the real-time path (TCP, pacing, the
    control program's semantics); a late command shifts one sample by one cycle."""
    opts = ["-o", "noise_std=0", "-o", "coulomb=0"]
    # --step 0: the PID compared is designed before any validation step runs, so the steps
    # (5 s of robot time) add nothing to what is asserted; the emulator's validation over
    # RTDE is test_validate_gate's subject (and benchmarks/bench_rtde_tunes.py's, in full)
    sim = _tune(["--driver", "sim", *opts, "--no-record", "tune", "--step", "0", "--json", "-"])
    # --grace 5: the emulator waits up to 5 cycles for a late command, so a loaded CI host's
    # scheduling jitter (not the robot's) does not shift samples; an idle host never needs it
    emu = Emulate(tmp_path, "127.0.0.6", *opts, args=("--grace", "5"))
    try:
        rtde = _tune(["--driver", "rtde", "--host", "127.0.0.6", "--secondary-port", str(emu.ports["secondary_port"]),
                      "--no-record", "tune", "--yes", "--step", "0", "--json", "-"])
    finally:
        log = emu.close()
    for k in ("kp", "ti", "td"):
        assert rtde["pid"][k] == pytest.approx(sim["pid"][k], rel=0.05), (k, log)
    assert rtde["driver"]["name"] == "rtde" and rtde["driver"]["extra"]["controller_version"].startswith("5.23")  # the current e-Series default


def test_control_socket_injects_a_protective_stop_into_a_running_emulate(tmp_path):
    import socket

    from urtune_rtde import RtdeDriver

    emu = EmulateKinematic(tmp_path, "127.0.0.7")
    try:
        ctl = socket.create_connection(("127.0.0.7", emu.ports["control_port"]), timeout=5)
        f = ctl.makefile("rw")

        def cmd(line: str) -> str:
            f.write(line + "\n")
            f.flush()
            return f.readline().strip()

        assert cmd("bogus").startswith("error: unknown command")
        assert cmd("garbage 0").startswith("error")

        async def main():
            d = RtdeDriver(host="127.0.0.7", rtde_port=emu.ports["rtde_port"], secondary_port=emu.ports["secondary_port"])
            async with d:
                s = await d.read()
                for k in range(1000):
                    await d.write(JointCommand(s.t, (0.1,) + (0.0,) * 5))
                    s = await d.read()
                    if k == 50:
                        assert cmd("protective_stop") == "ok: protective stop"
                    if s.fault:
                        return k, s.fault
            return None, None

        k, fault = anyio.run(main)
        assert k is not None and "protective_stop" in fault
        st = json.loads(cmd("status"))
        assert st["safety_mode"] == 3 and st["program"] is False
        assert cmd("clear").startswith("ok") and json.loads(cmd("status"))["safety_mode"] == 1
        ctl.close()
    finally:
        emu.close()


class EmulateKinematic(Emulate):
    """The emulator with the cheap kinematic arm and a control socket."""

    def __init__(self, tmp: Path, host: str) -> None:
        super().__init__(tmp, host, rtde_port=0, args=("--backend", "kinematic", "--control-port", "0"), tag="k-")
