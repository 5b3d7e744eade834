"""Late commands — a real-time robot that runs an older command because its client paused —
taken out of the identification, checked against analytic transfer functions; the sim's
client-pause model, the RTDE driver's heartbeat-echo lag against the emulator, the message
field, and the scheduling helpers. Hosts 127.0.0.90-91."""

from __future__ import annotations

import math
import os
import threading
import time

import anyio
import numpy as np
import pytest
from scipy.signal import lfilter

from urtune.method.disturbance import command_deviation, laguerre_columns
from urtune.errors import IdentificationError
from urtune.method.identify import fit_single_sine, identify_closed_loop
from urtune.messages import JointCommand, JointState, MessageError
from urtune.method.survey import fit_multisine, plan_multisine

TS = 0.002


def test_command_deviation_is_the_older_command_minus_the_recorded_one():
    u = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    lag = [0, 0, 1, 2, 0, 3]  # cycle 2 ran u[1], cycle 3 ran u[1], cycle 5 ran u[2]
    assert command_deviation(u, lag).tolist() == [0.0, 0.0, -1.0, -2.0, 0.0, -3.0]
    assert command_deviation(u, [5] * 6).tolist() == [0.0, -1.0, -2.0, -3.0, -4.0, -5.0]  # before the record: u[0]
    assert command_deviation(u, []).tolist() == [0.0] * 6


def test_laguerre_columns_are_orthonormal_filters():
    # the basis' impulse responses are orthonormal (Σ l_i l_j = δ_ij): an independent property
    imp = np.zeros(4000)
    imp[0] = 1.0
    L = laguerre_columns(imp, TS, 16.0)
    assert np.allclose(L.T @ L, np.eye(L.shape[1]), atol=1e-6)
    assert np.all(L[0] == 0.0)  # no direct term: a command shows one cycle later at the earliest


def _stale(u_cmd: np.ndarray, spans: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """What the robot ran when commands in each [a, b) came late: the command before a; the lag."""
    ran = u_cmd.copy()
    lag = np.zeros(u_cmd.size, dtype=int)
    for a, b in spans:
        ran[a:b] = u_cmd[a - 1]
        lag[a:b] = np.arange(1, b - a + 1)
    return ran, lag


def _G(b, a, omega):
    z = np.exp(1j * omega * TS)
    return np.polyval(b[::-1], 1 / z) / np.polyval(a[::-1], 1 / z)


@pytest.mark.parametrize("pole", [16.0, 25.0])
def test_open_loop_fit_takes_a_late_span_out(pole):
    # y = G·(what ran); G second-order (an exact basis pole at 16 rad/s, none at 25)
    omega, N, A = 30.0, 2000, 0.1
    p = math.exp(-pole * TS)
    b, a = [0.0, (1 - p) ** 2], [1.0, -2 * p, p * p]
    n = np.arange(N + 200)
    x = np.where(n >= 200, A * np.sin(omega * TS * (n - 200)), 0.0)
    ran, lag = _stale(x, [(1300, 1350), (1800, 1850)])  # two 100 ms pauses in the steady state
    # measurement noise as on a robot (the fit's quiet-block test judges the model's residual against it)
    y = lfilter(b, a, ran) + 1e-4 * np.random.default_rng(1).standard_normal(n.size)
    t = n * TS
    truth = _G(b, a, omega)
    plain = fit_single_sine(t, x, y, omega)
    fixed = fit_single_sine(t, x, y, omega, disturbance=command_deviation(x, lag))
    err_plain = abs(plain.G - truth) / abs(truth)
    err_fixed = abs(fixed.G - truth) / abs(truth)
    assert fixed.disturbed == 100 and not fixed.slope_disturbed and fixed.disturbance_pole is not None
    assert err_fixed < 3 * fixed.se_G / abs(truth) + (0 if pole == 16.0 else 1e-3)
    assert err_plain > 20 * err_fixed
    dtruth = (_G(b, a, omega + 1e-4) - _G(b, a, omega - 1e-4)) / 2e-4
    assert abs(fixed.dG - dtruth) < 3 * fixed.se_dG + (0 if pole == 16.0 else 0.01 * abs(dtruth))


def _closed_loop(P_b, P_a, C, w, ran_of, noise=1e-4):
    """Simulate the test loop u = C·(w − y) sample by sample, y measured with white noise;
    `ran_of(n, u_hist)` is what the robot ran after cycle n (the recorded u or an older one)."""
    N = w.size
    v = noise * np.random.default_rng(2).standard_normal(N)
    x = np.zeros(N)  # the plant's true output
    y = np.zeros(N)
    u = np.zeros(N)
    ran = np.zeros(N)
    nb, na = len(P_b), len(P_a)
    for n in range(N):
        acc = sum(P_b[k] * ran[n - k] for k in range(1, nb) if n - k >= 0)
        acc -= sum(P_a[k] * x[n - k] for k in range(1, na) if n - k >= 0)
        x[n] = acc / P_a[0]
        y[n] = x[n] + v[n]
        u[n] = C * (w[n] - y[n])
        ran[n] = ran_of(n, u)
    return y, u


def test_closed_loop_identification_with_a_late_span_matches_the_analytic_plant():
    # a velocity servo: P(z) = z⁻² · (1 − p)²/(1 − p z⁻¹)² at 20 rad/s, test gain 0.5
    p = math.exp(-20.0 * TS)
    P_b, P_a = [0.0, 0.0, (1 - p) ** 2], [1.0, -2 * p, p * p]
    C, omega, A = 0.5, 25.0, 0.1
    n = np.arange(2200)
    w = np.where(n >= 100, A * np.sin(omega * TS * (n - 100)), 0.0)
    spans = [(1200, 1250), (1700, 1750)]
    late = np.zeros(n.size, dtype=int)
    for a, b in spans:
        late[a:b] = np.arange(1, b - a + 1)
    y, u = _closed_loop(P_b, P_a, C, w, lambda k, uh: uh[k - late[k]])
    t = n * TS
    truth = _G(P_b, P_a, omega)
    try:  # without the late commands the record is refused, or wrong
        plain = identify_closed_loop(t, w, w - y, omega, C)
        e_plain = abs(plain.P - truth) / abs(truth)
    except IdentificationError as exc:
        assert "transient has not died out" in str(exc)
        e_plain = math.inf
    fixed = identify_closed_loop(t, w, w - y, omega, C, disturbance=command_deviation(u, late))
    e_fixed = abs(fixed.P - truth) / abs(truth)
    assert fixed.disturbed == 100 and not fixed.slope_disturbed
    assert e_fixed < 5e-3, e_fixed
    assert e_plain > 5 * e_fixed
    # a pause inside the transient sum: P still good, the slope declared unusable
    late2 = np.zeros(n.size, dtype=int)
    late2[150:200] = np.arange(1, 51)
    y2, u2 = _closed_loop(P_b, P_a, C, w, lambda k, uh: uh[k - late2[k]])
    early = identify_closed_loop(t, w, w - y2, omega, C, disturbance=command_deviation(u2, late2))
    assert early.slope_disturbed
    assert abs(early.P - truth) / abs(truth) < 5e-3


def test_survey_fit_with_late_spans_matches_the_analytic_plant():
    p = math.exp(-20.0 * TS)
    P_b, P_a = [0.0, 0.0, (1 - p) ** 2], [1.0, -2 * p, p * p]
    C = 0.5
    ms = plan_multisine(TS, 0.1)
    n = np.arange(int(round(ms.duration / TS)))
    tt = n * TS
    fade = np.where(tt < ms.base_period, 0.5 * (1 - np.cos(np.pi * tt / ms.base_period)), 1.0)
    w = fade * np.array([ms.value(x) for x in tt])
    late = np.zeros(n.size, dtype=int)
    for a in (400, 650, 850):  # three 100 ms pauses in 2 s
        late[a:a + 50] = np.arange(1, 51)
    y, u = _closed_loop(P_b, P_a, C, w, lambda k, uh: uh[k - late[k]])
    truth = _G(P_b, P_a, ms.omega)
    pic = fit_multisine(tt, w, w - y, 0.0, 0.0, ms, C, disturbance=command_deviation(u, late))
    sel = np.isin(ms.omega, pic.omega)
    err = np.abs(pic.P - truth[sel]) / np.abs(truth[sel])
    # as good as the noise allows: within 3 standard errors at every tone (as without pauses)
    assert pic.omega.size >= 10 and np.all(err <= 3 * pic.se_P / np.abs(truth[sel]) + 0.002), err
    try:  # without them the survey is refused (its tones drown), or wrong
        plain = fit_multisine(tt, w, w - y, 0.0, 0.0, ms, C)
        common = np.isin(ms.omega, plain.omega)
        err_plain = np.abs(plain.P - truth[common]) / np.abs(truth[common])
        assert float(np.median(err_plain)) > 5 * float(np.median(err))
    except IdentificationError as exc:
        assert "tones above the noise" in str(exc)


def test_joint_state_command_lag_is_left_out_when_zero_and_checked():
    s = JointState(0.1, (0.0,) * 6, (0.0,) * 6)
    assert "command_lag" not in s.to_dict()
    s3 = JointState(0.1, (0.0,) * 6, (0.0,) * 6, command_lag=3)
    assert s3.to_dict()["command_lag"] == 3
    assert JointState.from_json(s3.to_json()).command_lag == 3
    for bad in (-1, 1.5, True, "2", 10**7):
        with pytest.raises(MessageError, match="command_lag"):
            JointState.from_json({**s.to_dict(), "command_lag": bad})


def test_sim_client_pauses_keep_the_older_command_and_say_so():
    from urtune_sim import SimDriver

    async def go():
        async with SimDriver(stall_rate=2.0, stall_ms=40.0, noise_std=0.0, seed=3) as d:
            s = await d.read()
            lags, ran_old = [], 0
            for k in range(1500):
                await d.write(JointCommand(s.t, (0.0, 0.01 * (k % 7), 0.0, 0.0, 0.0, 0.0)))
                s = await d.read()
                lags.append(s.command_lag)
                if s.command_lag:
                    ran_old += tuple(d.core.cmd)[1] != 0.01 * (k % 7)
            return lags, ran_old

    lags, ran_old = anyio.run(go)
    runs = [len(r) for r in "".join("x" if x else "." for x in lags).split(".") if r]
    assert 2 <= len(runs) <= 15  # ≈ 2 per second over 3 s
    assert all(r == 20 for r in runs[:-1])  # 40 ms at 500 Hz
    assert max(lags) == 20 and ran_old > 0


def test_sim_tune_with_client_pauses_stays_within_its_bounds():
    """The sim's truth judges a tune whose survey and sine ran late commands."""
    import urtune
    from urtune_sim import SimDriver

    async def go():
        async with SimDriver(stall_rate=0.7, seed=5) as d:
            return await urtune.tune(d, urtune.TuneSpec(joint=3))

    r = anyio.run(go).model_dump(mode="json")
    diag = r["identification"]["diagnostics"]
    assert diag["disturbed_samples"] > 0 or r["records"]["survey"].get("lag")
    assert r["truth"]["P_rel_error"] <= r["identification"]["error_bound"]["P_rel"]
    assert r["truth"]["dP_rel_error"] <= r["identification"]["error_bound"]["dP_rel"]
    for mode in ("default", "pid"):
        v = r["validation"][mode]
        assert "late_cycles" in v and v["round"] >= 1


def test_rtde_driver_reports_the_commands_the_controller_ran_behind():
    from urtune_rtde import RtdeDriver
    from urtune_rtde.emulator import Emulator

    e = Emulator("127.0.0.90", 0, 0, backend="kinematic")
    with e:
        async def go():
            async with RtdeDriver(host=e.host, rtde_port=e.rtde_port, secondary_port=e.secondary_port,
                                  package_timeout=0.5) as d:
                s = await d.read()
                lags = []
                for k in range(400):
                    await d.write(JointCommand(s.t, (0.0,) * 6))
                    if k == 200:
                        time.sleep(0.06)  # noqa: ASYNC251  the client pauses 60 ms: 30 of the controller's cycles
                    s = await d.read()
                    lags.append(s.command_lag)
                await d.stop()
                return lags

        lags = anyio.run(go)
    assert max(lags) >= 20  # the backlog: states produced while our commands were not coming
    assert sum(lags[:150]) <= 10  # on time otherwise (a loaded host may be late once or twice)


def test_realtime_thread_resets_on_fork_and_says_what_it_got():
    from urtune_rtde.priority import normal_thread, realtime_thread, scheduling

    assert realtime_thread(0, inherit=False) is False
    got = {}

    def worker():
        ok = realtime_thread(5, inherit=False)
        got["ok"], got["here"] = ok, scheduling()
        if ok:
            child = threading.Thread(target=lambda: got.__setitem__("child", os.sched_getscheduler(0)))
            child.start()
            child.join()
            normal_thread()
            got["after"] = scheduling()

    th = threading.Thread(target=worker)
    th.start()
    th.join()
    if not got["ok"]:
        pytest.skip("SCHED_FIFO not permitted here (no CAP_SYS_NICE)")
    assert got["here"] == "fifo 5"
    assert got["child"] == os.SCHED_OTHER  # threads it starts run at normal priority
    assert got["after"].startswith("niceness")


def test_a_sine_whose_transient_ran_late_commands_is_started_again_in_place():
    import urtune
    from urtune_sim import SimDriver

    async def go():
        async with SimDriver(stall_rate=0.5, seed=1) as d:
            return (await urtune.tune(d, urtune.TuneSpec(omega=22.0, limits={"max_excursion": 0.3}))).model_dump(mode="json")

    r = anyio.run(go)
    restarts = [e for e in r["events"] if "starting it again" in e["message"]]
    assert restarts and "sine_late1" in r["records"]
    late1 = r["records"]["sine_late1"]
    assert any(late1["lag"][:500])  # what was given up: a late command in its first second
    final = r["events"][[i for i, e in enumerate(r["events"]) if e["kind"] == "phase"
                         and e["phase"] == "sine"][-1]]
    assert final["data"]["samples"] > len(late1["t"])  # the kept sine is a whole one
    diag = r["identification"]["diagnostics"]
    if len(restarts) < 2:  # the last attempt runs unguarded; before it, a late transient means a restart
        assert not diag["slope_disturbed"]
    q0 = r["start_pose"][r["joint"] - 1]  # rad: the restarts kept to the excursion limit
    for name in ("sine_late1", "sine"):
        q = r["records"][name].get("q") or []
        assert q and max(abs(x - q0) for x in q) <= 0.3
    assert r["truth"]["P_rel_error"] <= r["identification"]["error_bound"]["P_rel"]
    assert r["truth"]["dP_rel_error"] <= r["identification"]["error_bound"]["dP_rel"]


@pytest.mark.parametrize("argv, field", [(["--catch-up", "-3"], "--catch-up"),
                                         (["--realtime-priority", "100"], "--realtime-priority"),
                                         (["--realtime-priority", "x"], "--realtime-priority")])
def test_emulator_timing_options_are_checked_before_anything_binds(argv, field, capsys):
    from urtune.app.cli import main

    assert main(["emulate", "--bind", "127.0.0.91", *argv]) == 2
    err = capsys.readouterr().err
    assert field in err and "must be an integer in" in err
