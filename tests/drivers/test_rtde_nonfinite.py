"""Non-finite values from the robot are faults (issue 19, finding 6).

An RTDE client (any program on the robot's network) that sets the speed slider to NaN,
or a controller that reports NaN for a speed, a position or the slider: the emulator
clamps a NaN input like any out-of-range one; the driver checks every value it uses
(timestamp, positions, velocities, scaling, slider) before using it, refuses to move on a
non-finite one and turns one in motion into a fault; `stop()` reaches the stop (and the
`stopj` fallback when RTDE is gone) whatever the last package held.
"""

from __future__ import annotations

import json
import re
import math
import time

import anyio
import pytest

from urtune.errors import DriverError
from urtune.messages import JointCommand
from urtune_rtde.client import RtdeClient
from emulator_support import rtde_driver as driver
from urtune_rtde.emulator import Emulator, KinematicBackend

NAN = float("nan")


@pytest.fixture
def emu():
    e = Emulator("127.0.0.80", 0, 0, backend=KinematicBackend(500.0))
    with e:
        yield e




async def _rogue_inputs(e: Emulator, names: list[str], values: list[object]) -> None:
    """A second RTDE client on the robot's network writes `values` into the inputs `names`."""
    c = RtdeClient(e.host, e.rtde_port)
    await c.connect()
    try:
        await c.negotiate()
        recipe = await c.setup_inputs(names)
        await c.start()
        await c.send_inputs(recipe, values)
        await anyio.sleep(0.05)  # a few controller cycles: the package is applied
    finally:
        await c.aclose()


def _finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


def test_a_nan_speed_slider_from_an_rtde_client_is_clamped_by_the_emulator_and_refuses_motion(emu):
    for out_of_range, clamped in ((2.0, 1.0), (-1.0, 0.0), (NAN, 0.0)):
        anyio.run(_rogue_inputs, emu, ["speed_slider_mask", "speed_slider_fraction"], [1, out_of_range])
        assert emu.controller.speed_slider == clamped, out_of_range
    assert _finite(emu.snapshot.q)  # no NaN reached the simulated arm

    async def main():
        async with driver(emu) as d:
            s = await d.read()
            assert _finite(s.q) and _finite(s.qd)
            await d.write(JointCommand(s.t, (0.1,) + (0.0,) * 5))

    with pytest.raises(DriverError, match="speed slider is at 0 %"):
        anyio.run(main)
    assert emu.controller.programs_received == []  # nothing was sent, nothing moved


def test_a_nan_velocity_register_never_reaches_the_emulated_arm(emu):
    """Another client cannot take the driver's registers (IN_USE, as on a real controller);
    a package with NaN velocities applied to them anyway (as the RTDE server applies one)
    is clamped by the emulated speedj like any out-of-range velocity."""
    regs = [f"input_double_register_{24 + i}" for i in range(6)]

    async def main():
        async with driver(emu) as d:
            s = await d.read()
            for _ in range(60):
                await d.write(JointCommand(s.t, (0.0, 0.1, 0.0, 0.0, 0.0, 0.0)))
                s = await d.read()
            with pytest.raises(Exception, match="IN_USE"):
                await _rogue_inputs(emu, regs, [NAN] * 6)
            emu.controller.set_inputs(tuple(regs), [NAN] * 6)
            await anyio.sleep(0.05)
            assert _finite(emu.snapshot.q) and _finite(emu.snapshot.qd)
            assert emu.controller.cmd == (0.0,) * 6  # NaN is out of range: clamped to 0
            return s

    anyio.run(main)
    assert _finite(emu.snapshot.q) and _finite(emu.snapshot.qd)


@pytest.mark.parametrize("output,index,named", [
    ("target_speed_fraction", None, "target_speed_fraction = nan"),
    ("speed_scaling", None, "speed_scaling = nan"),
    ("actual_qd", 2, "actual_qd[2] = nan"),
    ("actual_q", 1, "actual_q[1] = nan"),
])
def test_a_controller_reporting_nan_refuses_motion_and_status_still_works(emu, output, index, named):
    emu.corrupt(output, NAN, index)

    async def main():
        async with driver(emu) as d:
            s = await d.read()
            info = d.info
            with pytest.raises(DriverError, match="refusing to move: the controller reports a non-finite value \\(" + re.escape(named)):
                await d.write(JointCommand(s.t, (0.1,) + (0.0,) * 5))
            return info, s

    info, s = anyio.run(main)
    assert s.fault is not None and named in s.fault and not s.ok  # the engine refuses to start on it
    assert _finite(s.q) and _finite(s.qd)
    json.loads(s.to_json())  # the state is still JSON: the log and the bridge can carry it
    json.loads(info.to_json())  # the info too (its slider/scaling read None, not NaN)
    assert emu.controller.programs_received == []


def test_nan_in_motion_is_a_fault_and_stop_still_stops_the_program(emu):
    async def main():
        async with driver(emu) as d:
            s = await d.read()
            for k in range(400):
                if k == 50:
                    emu.corrupt("actual_qd", NAN, 1)  # a speed the encoder cannot have
                await d.write(JointCommand(s.t, (0.0, 0.1, 0.0, 0.0, 0.0, 0.0)))
                s = await d.read()
                if s.fault:
                    break
            assert s.fault and "actual_qd[1] = nan" in s.fault and _finite(s.qd)
            assert math.isnan(d._last[2][1])  # what stop() is handed: the last package, NaN in it
            await d.stop()  # no fail_after(NaN): the stop is sent and its end awaited
            return k

    k = anyio.run(main)
    assert 50 <= k < 150
    c = emu.controller
    assert c.program is None and "program_ended" in dict(c.events) and "watchdog" not in dict(c.events)
    assert any("stop requested through the mode register" in line for line in emu.log)


def test_stop_reaches_the_stopj_fallback_when_rtde_is_gone_and_the_last_package_was_nan(emu):
    async def main():
        async with driver(emu) as d:
            s = await d.read()
            for _ in range(50):
                await d.write(JointCommand(s.t, (0.1,) + (0.0,) * 5))
                s = await d.read()
            d._last = [*d._last]
            d._last[2] = (NAN,) * 6  # whatever the driver was handed last
            emu.drop("rtde")
            await anyio.sleep(0.01)
            await d.stop()

    anyio.run(main)
    deadline = time.monotonic() + 2
    while not any("urtune stop program" in line for line in emu.log) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert any("urtune stop program" in line for line in emu.log)


def test_cli_tune_on_a_nan_slider_is_refused_before_motion_with_one_line(emu, tmp_path, capsys):
    from urtune.app.cli import main

    emu.corrupt("target_speed_fraction", NAN)
    out = tmp_path / "r.json"
    code = main(["--driver", "rtde", "--host", emu.host, "--rtde-port", str(emu.rtde_port),
                 "--secondary-port", str(emu.secondary_port), "--record", str(tmp_path / "s.mcap"),
                 "tune", "--yes", "--json", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "internal error" not in err, err  # refused before anything moved (SafetyError)
    assert "non-finite value" in err and "target_speed_fraction = nan" in err
    assert emu.controller.programs_received == []
    from mcap.reader import make_reader

    with open(tmp_path / "s.mcap", "rb") as fh:  # a complete log, with its footer
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics.message_count > 0
    with open(tmp_path / "s.mcap", "rb") as fh:  # and it says why nothing moved
        said = [m.data.decode() for _, _, m in make_reader(fh).iter_messages()]
    assert any("refused before motion" in d and "target_speed_fraction" in d for d in said), said
