"""Offline analysis (`urtune analyze`) from urtune logs and from rosbag2 MCAP files,
checked against the exact discrete-time response of the simulated plant (scipy)."""

from __future__ import annotations

import dataclasses
import io
import json
import math
from pathlib import Path

import anyio
import numpy as np
import pytest

from conftest import DiscretePlant, sine
from mcap_support import SPEC, LoopDriver, record, write_rosbag
from urtune.app.context import CommandContext
from urtune.errors import ConfigError
from urtune_mcap.analyze import analyze_path, estimate_frequency
from urtune_mcap.commands import analyze as analyze_cmd

TS = 0.002
OMEGA = 22.0
AMP = 0.1
C = 1.5


def rel(a, b) -> float:
    return abs(complex(a) - complex(b)) / abs(complex(b))


def cx(d) -> complex:
    return complex(d["re"], d["im"])


def run(argv: list[str]) -> tuple[int, str, str]:
    ctx = CommandContext(driver_name="", command="analyze", stdout=io.StringIO(), stderr=io.StringIO())
    code = analyze_cmd(ctx, argv)
    return code, ctx.stdout.getvalue(), ctx.stderr.getvalue()  # type: ignore[attr-defined]


@pytest.fixture(scope="module")
def plant() -> DiscretePlant:
    return DiscretePlant([2.0], [0.05, 1.0], TS, delay_samples=4)


def closed_loop_bag(path: Path, plant: DiscretePlant, *, noise: float = 0.0, periods: int = 30,
                    pre: int = 250, post: int = 150, seed: int = 5) -> None:
    """A P-controlled sine test as a ROS node would run it: u = C·(w − y_measured)."""
    n = int(round(periods * 2 * math.pi / OMEGA / TS))
    w = np.concatenate([sine(n, OMEGA, TS, AMP, pre), np.zeros(post)])
    if noise == 0.0:
        e = plant.closed_loop_error(w, C)
        y = w - e
    else:  # measurement noise enters the loop through the controller: simulate step by step
        rng = np.random.default_rng(seed)
        b, a = plant.b, plant.a
        y_true = np.zeros(w.size)
        u = np.zeros(w.size)
        y = np.zeros(w.size)
        for k in range(w.size):
            acc = sum(b[i] * u[k - i] for i in range(1, b.size) if k - i >= 0)
            acc -= sum(a[i] * y_true[k - i] for i in range(1, a.size) if k - i >= 0)
            y_true[k] = acc / a[0]
            y[k] = y_true[k] + rng.normal(0.0, noise)
            u[k] = C * (w[k] - y[k])
        write_rosbag(path, y, u)
        return
    write_rosbag(path, y, C * e)


def test_rosbag_closed_loop_frequency_amplitude_start_found(tmp_path, plant):
    bag = tmp_path / "cl.mcap"
    closed_loop_bag(bag, plant)
    with pytest.raises(ConfigError, match="closed-loop test: give --test-gain"):
        analyze_path(bag, joint="shoulder_lift_joint")
    r = analyze_path(bag, joint="shoulder_lift_joint", test_gain=C)
    P, dP = plant.response(OMEGA)
    assert r["source"] == "rosbag2" and r["joint"] == "shoulder_lift_joint"
    assert r["omega"] == pytest.approx(OMEGA, rel=1e-9)
    assert r["test_gain"] == C
    assert r["amplitude"] == pytest.approx(AMP, rel=1e-9)
    assert r["start_s"] == pytest.approx(250 * TS)
    assert rel(cx(r["identification"]["P"]), P[0]) < 1e-6
    assert rel(cx(r["identification"]["dP"]), dP[0]) < 1e-6
    assert r["pid"]["kp"] > 0 and r["pid"]["ti"] > 0


def test_rosbag_closed_loop_given_parameters_is_exact(tmp_path, plant):
    bag = tmp_path / "cl.mcap"
    closed_loop_bag(bag, plant)
    r = analyze_path(bag, joint="2", omega=OMEGA, test_gain=C)  # the paper's joint 2 = shoulder lift
    P, dP = plant.response(OMEGA)
    assert r["joint"] == "shoulder_lift_joint" and r["test_gain"] == C
    assert rel(cx(r["identification"]["P"]), P[0]) < 1e-9
    assert rel(cx(r["identification"]["dP"]), dP[0]) < 1e-9
    with pytest.raises(ConfigError, match="no sine found"):
        analyze_path(bag, joint="3", omega=OMEGA, test_gain=C)  # the elbow did not move


def test_rosbag_noisy_within_predicted_error(tmp_path, plant):
    bag = tmp_path / "noisy.mcap"
    closed_loop_bag(bag, plant, noise=0.01 * AMP)
    r = analyze_path(bag, joint="2", omega=OMEGA, test_gain=C, amplitude=AMP)
    P, dP = plant.response(OMEGA)
    ident = r["identification"]
    d = ident["diagnostics"]
    assert abs(cx(ident["P"]) - P[0]) < 4 * d["se_P"]
    assert abs(cx(ident["dP"]) - dP[0]) < 4 * d["se_dP"]
    assert rel(cx(ident["P"]), P[0]) < 0.01
    assert rel(cx(ident["dP"]), dP[0]) < 0.10
    assert d["noise_std"] == pytest.approx(0.01 * AMP, rel=0.3)


def test_rosbag_open_loop(tmp_path, plant):
    n = int(round(20 * 2 * math.pi / OMEGA / TS))
    u = np.concatenate([sine(n, OMEGA, TS, AMP, 100), np.zeros(100)])
    y = plant.open_loop(u)
    bag = tmp_path / "ol.mcap"
    write_rosbag(bag, y, u)
    r = analyze_path(bag, joint="shoulder_lift_joint")
    P, dP = plant.response(OMEGA)
    assert r["test_gain"] is None and any("open-loop" in n for n in r["notes"])
    assert rel(cx(r["identification"]["P"]), P[0]) < 1e-6
    assert rel(cx(r["identification"]["dP"]), dP[0]) < 1e-6


def test_urtune_log_everything_from_the_log(tmp_path):
    path = tmp_path / "s.mcap"
    drv = LoopDriver()
    record(path, drv, dict(SPEC, periods=20))
    truth = LoopDriver()
    anyio.run(truth.connect)
    P = truth.frequency_response(OMEGA)
    h = 1e-5
    dP = (truth.frequency_response(OMEGA + h) - truth.frequency_response(OMEGA - h)) / (2 * h)
    code, out, _ = run([str(path), "--json", "-"])
    r = json.loads(out)
    assert code == 0 and r["source"] == "urtune log" and r["joint"] == "shoulder"
    assert r["test_gain"] == SPEC["test_gain"] and r["omega"] == SPEC["omega"]
    assert rel(cx(r["identification"]["P"]), P) < 1e-9
    assert rel(cx(r["identification"]["dP"]), dP) < 1e-6  # limited by the central difference
    # overriding the test gain changes P as (1 − S)/(C·S) says
    r2 = analyze_path(path, test_gain=2 * SPEC["test_gain"])
    assert cx(r2["identification"]["P"]) == pytest.approx(cx(r["identification"]["P"]) / 2)


def test_cli_text_and_report(tmp_path, plant):
    bag = tmp_path / "cl.mcap"
    closed_loop_bag(bag, plant, periods=12)
    code, out, err = run([str(bag), "--joint", "shoulder_lift_joint", "--test-gain", "1.5",
                          "--report", str(tmp_path / "rep")])
    assert code == 0
    assert "test gain C = 1.5" in out and "PID: Kp =" in out
    for name in ("report.json", "report.md", "signals.png"):
        assert (tmp_path / "rep" / name).stat().st_size > 100
    doc = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert doc["identification"]["P"]["re"] == pytest.approx(plant.response(OMEGA)[0][0].real, rel=1e-6)


def test_bad_analysis_input(tmp_path, plant):
    bag = tmp_path / "cl.mcap"
    closed_loop_bag(bag, plant, periods=6)
    with pytest.raises(ConfigError, match=r"no topic '/cmd'.*/forward_velocity_controller/commands"):
        analyze_path(bag, joint="shoulder_lift_joint", command_topic="/cmd")
    with pytest.raises(ConfigError, match="is std_msgs/msg/String, expected"):
        analyze_path(bag, joint="shoulder_lift_joint", command_topic="/rosout_text")
    with pytest.raises(ConfigError, match="give --joint"):
        analyze_path(bag)
    with pytest.raises(ConfigError, match="not a joint"):
        analyze_path(bag, joint="knee")
    with pytest.raises(ConfigError, match=r"--omega: must be finite, 0 < omega ≤ 200; got -3"):
        run([str(bag), "--omega", "-3"])
    log = tmp_path / "s.mcap"
    record(log, LoopDriver(), dict(SPEC, periods=5))
    with pytest.raises(ConfigError, match="applies to ROS 2 bags"):
        analyze_path(log, state_topic="/joint_states")


def test_frequency_estimate_off_grid():
    n = np.arange(3000)
    for w in (7.3, 22.0, 61.123):
        x = 0.3 * np.sin(w * TS * n + 0.4) + 0.01
        assert estimate_frequency(x, TS) == pytest.approx(w, rel=1e-9)


class GapDriver(LoopDriver):
    """The loop plant whose clock skips one cycle at read `gap_at` (a missed package)."""

    gap_at = 300

    async def read(self):
        s = await super().read()
        if self.k > self.gap_at:
            return dataclasses.replace(s, t=s.t + self.info.period)
        return s


def test_a_gap_inside_the_sine_window_is_named_with_what_to_do(tmp_path):
    path = tmp_path / "gap.mcap"
    record(path, GapDriver(), dict(SPEC, periods=10))
    with pytest.raises(ConfigError) as err:
        analyze_path(path)
    msg = str(err.value)
    # pre = 50 cycles: read 301 (index 300) is sine sample 250, the jump lies between samples 249 and 250
    assert "'sine' window is not equally spaced" in msg and "samples 249→250" in msg and "2 periods" in msg
    assert "re-run the test" in msg


@pytest.mark.realtime
def test_analyze_an_rtde_session_recorded_against_the_emulator(tmp_path):
    """`urtune --driver rtde --record` against `urtune emulate`: arming in the first write
    drops packages inside the pre-roll; analyze reads the sine window (and the survey) and
    reproduces the identification and design the engine made on the robot, bit for bit."""
    import subprocess

    from emulator_support import URTUNE, Emulate
    from urtune_mcap.log import SessionLog

    host = "127.0.0.9"
    emu = Emulate(tmp_path, host, args=("--grace", "5"))
    log = tmp_path / "rtde.mcap"
    try:
        out = subprocess.run(URTUNE + ["--driver", "rtde", "--host", host, "--secondary-port",
                                       str(emu.ports["secondary_port"]), "--record", str(log), "tune", "--yes",
                                       "--periods", "12", "--step", "0", "--json", "-"],
                             capture_output=True, text=True, timeout=240)
    finally:
        emu.close()
    assert out.returncode in (0, 3), out.stderr[-3000:]
    recorded = json.loads(out.stdout)
    assert out.returncode == (0 if recorded["verdict"]["accepted"] else 3)
    rlog = SessionLog.load(log)
    ts = rlog.driver_info.period
    pre = np.diff([r.t for r in rlog.references if r.phase == "pre_roll"])
    sine_t = np.diff([r.t for r in rlog.references if r.phase == "sine"])
    assert pre.max() > 1.5 * ts  # the arming gap (≥ 2 cycles by construction): what broke analyze
    assert np.allclose(sine_t, ts, rtol=1e-6)
    code, text, err = run([str(log), "--json", "-"])
    assert code == 0, err
    r = json.loads(text)
    assert r["source"] == "urtune log" and r["omega"] == pytest.approx(recorded["omega"], rel=1e-9)
    assert r["start_s"] == pytest.approx(rlog.references[[x.phase for x in rlog.references].index("sine")].t)
    # analyze rebuilds the engine's inputs from the log (baseline, travel, late commands, the
    # survey) and runs the same pipeline: the same identification and design, to the last bit
    assert r["identification"] == recorded["identification"]
    assert r["pid"] == recorded["pid"]


@pytest.mark.parametrize("margins", [{}, {"gm": 2.5, "pm": 50.0}])
def test_rosbag_designs_with_tunes_defaults_and_the_given_margins(tmp_path, plant, margins):
    """A ROS 2 bag carries no spec: the design is tune's (TuneSpec's defaults: Ti = 8·Td,
    N = 10, the discrete PID at the bag's period), GM/PM as given — the KC design of the
    plant's exact P and dP/dω (scipy-built), to the identification's accuracy."""
    from urtune.method.kc import kc_design
    from urtune.spec import TuneSpec

    bag = tmp_path / "cl.mcap"
    closed_loop_bag(bag, plant)
    r = analyze_path(bag, joint="2", omega=OMEGA, test_gain=C, **margins)
    want = TuneSpec(**margins)
    assert r["design"] == {"gm": want.gm, "pm": want.pm, "third_condition": "ti_ratio", "ti_ratio": want.ti_ratio,
                           "discrete_design": True, "n_filter": want.n_filter}
    P, dP = plant.response(OMEGA)
    exact = kc_design(P[0], dP[0], OMEGA, gm=want.gm, pm_deg=want.pm, ti_ratio=want.ti_ratio, period=TS,
                      n_filter=want.n_filter)
    pid = r["pid"]
    assert pid["ti"] / pid["td"] == pytest.approx(want.ti_ratio, rel=1e-9)
    for key in ("kp", "ti", "td"):
        assert pid[key] == pytest.approx(getattr(exact, key), rel=1e-6), key
    assert pid["period"] == pytest.approx(TS) and pid["b"] == 1.0  # no survey: nothing to choose b from
    assert not any("ideal" in n for n in r["notes"])  # no fallback to the ideal PID
