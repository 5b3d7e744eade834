"""The oscillation watchdog: analytic signals (a damped ringing passes, a limit cycle or a
growing oscillation trips within a few periods, at any frequency, biased or not), and on the
sim a PID that oscillates is aborted in its step, the arm stopped, the record kept (exit 1)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from urtune.engine.watchdog import OscillationWatchdog

TS = 0.002


def _first_trip(x, floor=0.01):
    wd = OscillationWatchdog(TS, floor)
    for k, v in enumerate(x):
        why = wd.update(float(v))
        if why:
            return k * TS, why
    return None, None


@pytest.mark.parametrize("hz", [1.5, 6.0, 40.0])
def test_a_sustained_oscillation_trips_within_four_periods(hz):
    t = np.arange(0, 3.0, TS)
    at, why = _first_trip(0.03 * np.sign(np.sin(2 * math.pi * hz * t)))  # bang-bang
    assert at is not None and at <= 4.0 / hz, (at, why)
    assert "without decaying" in why
    assert abs(float(why.split("about ")[1].split()[0]) - hz) < 0.15 * hz


def test_a_biased_limit_cycle_trips_too():
    # a saturated loop oscillates round a bias: +0.02 / −0.04 about zero
    t = np.arange(0, 2.0, TS)
    x = -0.01 + 0.03 * np.sin(2 * math.pi * 7 * t)
    at, why = _first_trip(x)
    assert at is not None and at < 0.6


def test_a_growing_oscillation_trips_before_it_is_large():
    t = np.arange(0, 3.0, TS)
    x = 0.004 * np.exp(1.5 * t) * np.sin(2 * math.pi * 5 * t)
    at, why = _first_trip(x)
    assert at is not None and "growing" in why
    assert np.max(np.abs(x[: int(at / TS)])) < 0.1


@pytest.mark.parametrize("zeta", [0.05, 0.1, 0.3, 0.7])
def test_a_damped_ringing_step_transient_does_not_trip(zeta):
    # the error of a second-order loop's unit step (step 0.05), at 3 and 12 Hz
    for hz in (3.0, 12.0):
        wn = 2 * math.pi * hz / math.sqrt(1 - zeta**2)
        t = np.arange(0, 1.0, TS)
        wd = wn * math.sqrt(1 - zeta**2)
        y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
        at, why = _first_trip(0.05 * (1 - y))
        assert at is None, (zeta, hz, why)


def test_noise_below_the_floor_never_trips():
    rng = np.random.default_rng(1)
    at, _ = _first_trip(rng.normal(0, 0.0015, 5000))  # floor 0.01 ≈ 6.7σ
    assert at is None


def test_a_slow_drift_is_no_oscillation():
    t = np.arange(0, 6.0, TS)
    at, _ = _first_trip(0.05 * np.sin(2 * math.pi * 0.4 * t))  # half-waves of 1.25 s
    assert at is None


def test_reset_forgets_the_half_waves_before_a_new_step():
    wd = OscillationWatchdog(TS, 0.01)
    t = np.arange(0, 0.3, TS)
    for v in 0.03 * np.sign(np.sin(2 * math.pi * 6 * t)):  # 1.8 periods: not yet
        assert wd.update(float(v)) is None
    wd.reset()
    for v in 0.03 * np.sign(np.sin(2 * math.pi * 6 * t)):
        assert wd.update(float(v)) is None


@pytest.mark.parametrize("kp", [8.0, 1000.0])
def test_an_oscillating_pid_is_aborted_in_its_step_on_the_sim(tmp_path, kp):
    """`urtune --driver sim validate --pid bad.json`: the PID's step is aborted (exit 1), the
    arm commanded to stop, the partial record kept; the recording shows the abort came within
    a few periods of the step's start."""
    pid = tmp_path / "bad.json"
    pid.write_text(json.dumps({"kp": kp, "ti": 0.01, "td": 0}))
    out = tmp_path / "v.json"
    p = subprocess.run([sys.executable, "-m", "urtune", "--driver", "sim", "validate", "--pid", str(pid),
                        "--json", str(out)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 1, p.stderr[-2000:]
    assert "oscillates" in p.stderr and "commanded to stop" in p.stderr and "data so far kept" in p.stderr
    rec = json.loads(out.read_text())
    assert "oscillates" in rec["aborted"] and rec["stopped"] is True
    step = rec["records"]["validate_pid"]
    seconds = len(step["t"]) * rec["driver"]["period"]
    hz = float(rec["aborted"].split("about ")[1].split()[0])
    assert seconds < 0.3 + 5 / hz  # the PID phase began with a ramp of 0.3 s at most, then a few periods
