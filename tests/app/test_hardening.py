"""Every bad input refused before anything moves, no silent data loss, no hangs.

One test (or a parametrized family) per class of the issue. "Nothing connected" is seen
by a TCP probe the rtde driver (a real robot's) is pointed at; "the arm moved" by the
recorded log and the result; "no hang" by a subprocess timeout.
"""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import time

import pytest

from hardening_support import URTUNE, Probe, run_cli, run_main

LTI = ["--driver", "lti", "-o", "num=2", "-o", "den=0.05,1", "-o", "delay=0.01"]
SHORT = ["--periods", "6", "--step", "0"]  # a short test: 1.7 s of virtual time


@pytest.fixture(scope="module")
def probe():
    p = Probe()
    yield p
    p.close()


def _refused(r, probe, *needles: str) -> None:
    assert r.code == 2, (r.code, r.err)
    assert len(r.err_lines) == 1, r.err
    for n in needles:
        assert n in r.err, (n, r.err)
    assert probe.drain() == 0, "something connected"


@pytest.fixture(scope="module")
def lti_log(tmp_path_factory):
    """A complete recorded lti session (30 periods) and its result."""
    d = tmp_path_factory.mktemp("log")
    log, res = d / "s.mcap", d / "s.json"
    r = run_main([*LTI, "--record", str(log), "tune", "--step", "0", "--json", str(res)])
    assert r.code == 0, r.err
    return log, json.loads(res.read_text())


# -- data loss ------------------------------------------------------------------------------

@pytest.mark.parametrize("path", ["/dev/full", "/proc/urtune.mcap", "/sys/urtune.mcap", "/dev/null"])
def test_record_onto_a_special_file_is_refused_before_connecting(probe, path):
    _refused(run_main(["--record", path, *probe.argv(record=True), "status"]), probe, f"--record {path}",
             "special filesystem")


def test_record_refuses_an_existing_file_unless_overwrite(probe, tmp_path):
    log = tmp_path / "old.mcap"
    log.write_bytes(b"precious")
    _refused(run_main(["--record", str(log), *probe.argv(record=True), "tune"]), probe, "exists", "--overwrite")
    assert log.read_bytes() == b"precious"
    r = run_main([*LTI, "--record", str(log), "--overwrite", "tune", *SHORT])
    assert r.code == 0, r.err
    assert log.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_record_never_onto_the_log_being_replayed(lti_log, tmp_path):
    log, _ = lti_log
    before = log.read_bytes()
    for extra in ([], ["--overwrite"]):
        r = run_main(["--driver", "replay", "--log", str(log), "--record", str(log), *extra, "tune"])
        assert r.code == 2 and "replayed" in r.err and len(r.err_lines) == 1, r.err
    assert log.read_bytes() == before


@pytest.mark.slow
def test_concurrent_runs_never_share_a_log(tmp_path):
    from short_tune import short_args

    log = tmp_path / "one.mcap"
    quick = short_args(tmp_path, omega=20.0)  # the log's lock is the subject: the shortest tune (no survey) for this plant
    procs = [subprocess.Popen(URTUNE + [*LTI, "--record", str(log), "tune", *quick], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(3)]
    outs = [(p.wait(timeout=120), p.stderr.read()) for p in procs]
    for p in procs:
        p.stdout.close()
        p.stderr.close()
    codes = sorted(c for c, _ in outs)
    assert codes == [0, 2, 2], outs
    assert all("exists" in e or "another process" in e for c, e in outs if c == 2)
    info = run_cli(["log", "info", str(log), "--json", "-"])
    assert info.code == 0, info.err
    doc = json.loads(info.out)
    assert doc["complete"] and doc["phases"].count("sine") == 1  # one session, not an interleaving


@pytest.mark.slow
def test_a_full_disk_mid_run_aborts_with_exit_1_and_says_what_was_kept(tmp_path):
    """RLIMIT_FSIZE makes every write past 120 kB fail (EFBIG), as a full disk does."""
    log = tmp_path / "full.mcap"
    limit = 120_000

    def small_disk():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    p = subprocess.run(URTUNE + [*LTI, "--record", str(log), "tune", "--step", "0"], capture_output=True,
                       text=True, timeout=120, preexec_fn=small_disk)
    assert p.returncode == 1, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert "recording failed" in last and "the arm was commanded to stop" in last, last
    assert "keeps everything up to t = " in last, last
    kept_t = float(last.split("keeps everything up to t = ")[1].split()[0])
    assert os.path.getsize(log) <= limit
    rec = run_cli(["log", "recover", str(log), "--output", str(tmp_path / "r.mcap")])
    assert rec.code == 0, rec.err
    info = json.loads(run_cli(["log", "info", str(tmp_path / "r.mcap"), "--json", "-"]).out)
    assert info["t_last"] >= kept_t - 1e-9  # the message's claim is true: the file holds that much
    assert info["t_last"] - kept_t < 1.0  # and it is not much more (about one flush interval)


@pytest.mark.parametrize("target", ["/proc/nope/x.json", "/", "/dev/full"])
def test_an_unwritable_json_is_refused_before_connecting(probe, target):
    _refused(run_main([*probe.argv(), "tune", "--json", target]), probe, "--json")


def test_a_report_onto_a_file_is_refused_before_connecting(probe):
    _refused(run_main([*probe.argv(), "tune", "--report", "/dev/null"]), probe, "--report")


def _signal_run(tmp_path, sig, json_target):
    """A paced lti tune interrupted by `sig` 1.5 s in: (exit code, seconds to exit, stdout)."""
    argv = URTUNE + [*LTI, "-o", "realtime=true", "--record", str(tmp_path / "s.mcap"), "tune", "--json", json_target]
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:  # wait for the sine phase (the first progress lines)
        time.sleep(0.1)
        if os.path.exists(tmp_path / "s.mcap") and os.path.getsize(tmp_path / "s.mcap") > 2000:
            break
    time.sleep(1.5)
    t0 = time.monotonic()
    p.send_signal(sig)
    out, err = p.communicate(timeout=30)
    return p.returncode, time.monotonic() - t0, out, err


@pytest.mark.parametrize("sig,to_stdout", [(signal.SIGINT, False), (signal.SIGTERM, True), (signal.SIGHUP, False)])
@pytest.mark.realtime
def test_an_interrupt_stops_exits_130_and_keeps_a_partial_record(tmp_path, sig, to_stdout):
    code, dt, out, err = _signal_run(tmp_path, sig, "-" if to_stdout else str(tmp_path / "p.json"))
    assert code == 130, err
    assert dt < 2.0, dt  # the stop and the exit follow at once
    part = json.loads(out if to_stdout else (tmp_path / "p.json").read_text())  # `--json -` gets it too
    assert part["aborted"].startswith(f"interrupted by {signal.Signals(sig).name}"), part["aborted"]
    assert part["stopped"] is True and "the arm was commanded to stop" in part["aborted"]
    pre = part["records"]["pre_roll"]["t"]
    assert len(pre) == 250  # the whole 0.5 s pre-roll at 500 Hz ...
    later = {k: len(v["t"]) for k, v in part["records"].items() if k != "pre_roll" and isinstance(v, dict) and "t" in v}
    assert sum(later.values()) > 100, later  # ... and the phases after it, so far
    info = json.loads(run_cli(["log", "info", str(tmp_path / "s.mcap"), "--json", "-"]).out)
    assert info["complete"] and info["aborts"], info  # the log is closed and says why it stopped
    assert info["cycles"] >= len(pre) + sum(later.values())


@pytest.mark.realtime
def test_two_interrupts_back_to_back_exit_130_at_once(tmp_path):
    """Ctrl-C twice in a run: exit 130 within a process exit's time, whichever of the two the
    process handles (back to back, the kernel may deliver them as one; the unwinding of the
    first takes ≈ 0.3 s). The second one's own path is the next test's subject."""
    argv = URTUNE + [*LTI, "-o", "realtime=true", "tune"]
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=10)
    assert p.returncode == 130, err
    # at once: within a process exit's time (≤ 1.7 s seen on a loaded host), not after an
    # unwinding the interrupt watchdog would have to cut short
    assert time.monotonic() - t0 < 3.0


def test_a_second_interrupt_exits_at_once_without_unwinding(monkeypatch):
    """The handler itself: the first signal starts the unwinding (KeyboardInterrupt) and its
    watchdog; a second one, however long that unwinding takes, is the hard exit with its
    message — in process, the exit and the watchdog recorded instead of taken."""
    from urtune.app import cli
    from urtune.engine.interrupts import INTERRUPT

    exits: list[str] = []
    watchdogs: list[int] = []
    monkeypatch.setattr(cli, "_hard_exit", exits.append)
    monkeypatch.setattr(cli, "_watchdog", lambda: watchdogs.append(1))
    INTERRUPT.reset()
    try:
        with pytest.raises(KeyboardInterrupt):  # no event loop runs here: raised at once
            cli._on_interrupt(signal.SIGINT, None)
        assert exits == [] and watchdogs == [1]  # the first: unwinding, bounded by its watchdog
        with pytest.raises(KeyboardInterrupt):  # (the patched exit returns; the real one never does)
            cli._on_interrupt(signal.SIGTERM, None)
        assert exits == ["urtune: interrupted again (SIGTERM): exiting now"]
    finally:
        INTERRUPT.reset()


# -- accepted until after motion ------------------------------------------------------------

@pytest.mark.parametrize("args,needle", [
    (["--third-condition", "fixed_td", "--td", "inf"], "--td"),
    (["--third-condition", "fixed_td", "--td", "0"], "--td"),
    (["--third-condition", "fixed_td", "--td", "1e-300"], "--td"),
    (["--third-condition", "fixed_ti", "--ti", "inf"], "--ti"),
    (["--third-condition", "fixed_ti", "--ti", "0"], "--ti"),
    (["--third-condition", "fixed_ti", "--ti", "1e-300"], "--ti"),
    (["--test-gain", "1e-300"], "--test-gain"),
    (["--amplitude", "1e-300"], "--amplitude"),
])
def test_degenerate_design_options_are_refused_before_connecting(probe, args, needle):
    _refused(run_main([*probe.argv(), "tune", *args]), probe, needle)


@pytest.mark.parametrize("driver,option,needle", [
    ("sim", "gear_ratio=0,101,101,101,101,101", "gear_ratio"),
    ("sim", "motor_inertia=0,0,0,0,0,0", "motor_inertia"),
    ("sim", "viscous=1e308,12,6,2,2,2", "viscous"),
    ("sim", "viscous=nan,12,6,2,2,2", "viscous"),
    ("lti", "num=nan", "num"),
    ("lti", "num=inf", "num"),
    ("lti", "den=1e-308,1", "den"),
])
def test_physically_meaningless_driver_options_are_refused(driver, option, needle):
    r = run_main(["--driver", driver, "-o", option, "tune"])
    assert r.code == 2 and len(r.err_lines) == 1 and needle in r.err, r.err
    assert "sine" not in r.err  # no phase began


@pytest.mark.parametrize("doc,needle", [
    ([1, 2, 3], "object"), (5, "object"), ([], "object"),
    ({"joint": True}, "joint"), ({"limits": 5}, "limits"),
])
def test_wrong_schema_spec_files_are_refused(probe, tmp_path, doc, needle):
    f = tmp_path / "spec.json"
    f.write_text(json.dumps(doc))
    _refused(run_main([*probe.argv(), "tune", "--spec", str(f)]), probe, needle)


@pytest.mark.parametrize("text,needle", [
    ("driver = 5\n", "driver"), ("tune = 5\n", "tune"), ("[tune]\nlimits = 5\n", "limits"),
])
def test_wrong_schema_config_files_are_refused(probe, tmp_path, text, needle):
    f = tmp_path / "c.toml"
    f.write_text(text)
    _refused(run_main(["--config", str(f), *probe.argv(), "tune"]), probe, needle)


@pytest.mark.parametrize("pid,needle", [
    ({"kp": True, "ti": 1.0, "td": 0.0}, "kp"),
    ({"kp": 1e300, "ti": 1e-300, "td": 0.0}, "kp"),
    ({"kp": 1.0, "ti": 0.5, "td": 0.1, "limits": 5}, None),
    ({"pid": {"kp": 1.0, "ti": 0.5}, "spec": {"limits": 5}}, "td"),
])
def test_bad_pid_files_are_refused(probe, tmp_path, pid, needle):
    f = tmp_path / "pid.json"
    f.write_text(json.dumps(pid))
    r = run_main([*probe.argv(), "validate", "--pid", str(f)])
    if needle is None:  # extra keys of a saved result's pid are ignored: this one is valid
        assert r.code != 2 or "pid" not in r.err
        probe.drain()
        return
    _refused(r, probe, needle)


# -- usage errors, not internal errors ------------------------------------------------------

@pytest.mark.parametrize("argv,needle", [
    (["tune", "--joint", "٣"], "joint"),
    (["tune", "--joint", "²"], "joint"),
    (["kc", "--omega", "1e308", "--P=-0.024+0.0145j", "--dP=-3.86e-4+5.4e-4j"], "--omega"),
    (["kc", "--omega", "22", "--gm", "1e308", "--P=-0.024+0.0145j", "--dP=-3.86e-4+5.4e-4j"], "--gm"),
    (["kc", "--omega", "22", "--ti-ratio", "inf", "--P=-0.024+0.0145j", "--dP=-3.86e-4+5.4e-4j"], "--ti-ratio"),
    (["kc", "--omega", "22", "--P=nan", "--dP=0"], "--P"),
    (["robots", "--timeout", "nan"], "--timeout"),
    (["robots", "--timeout", "inf"], "--timeout"),
    (["robots", "--timeout", "-1"], "--timeout"),
    (["--driver", "lti", "bridge", "--robot", "c/r", "--listen", "tcp/127.0.0.60:99999"], "65535"),
    (["--driver", "lti", "bridge", "--robot", "c/r", "--listen", "tcp/not..valid:7447"], "host"),
    (["emulate", "--control-port", "99999"], "--control-port"),
    (["emulate", "--duration", "nan"], "--duration"),
    (["emulate", "--no-such-flag"], "unrecognized"),
    (["--driver", "rtde", "--host", "xn--a", "status"], "host"),
    (["--driver", "rtde", "--host", "a..b", "status"], "host"),
])
def test_bad_input_is_exit_2_never_an_internal_error(argv, needle):
    r = run_main(argv)
    assert r.code == 2 and len(r.err_lines) == 1 and needle in r.err, r.err
    assert "internal error" not in r.err and "usage:" not in r.err


@pytest.mark.parametrize("analyze_args,needle", [
    (["--gm", "1e308"], "--gm"), (["--omega", "1e308"], "--omega"), (["--pm", "95"], "--pm"),
    (["--test-gain", "1e308"], "--test-gain"),
])
def test_analyze_options_are_ranged(lti_log, analyze_args, needle):
    log, _ = lti_log
    r = run_main(["analyze", str(log), *analyze_args])
    assert r.code == 2 and len(r.err_lines) == 1 and needle in r.err, r.err


# -- hangs and unbounded reads --------------------------------------------------------------

@pytest.mark.parametrize("argv", [
    ["--driver", "replay", "--log", "{fifo}", "tune"],
    ["log", "info", "{fifo}"],
    ["log", "recover", "{fifo}", "--output", "{out}"],
    ["analyze", "{fifo}"],
    ["analyze", "/dev/zero"],
    ["--driver", "lti", "tune", "--spec", "{fifo}"],
    ["--driver", "lti", "validate", "--pid", "{fifo}"],
    ["--config", "{fifo}", "--driver", "lti", "tune"],
])
def test_special_files_are_refused_without_blocking(tmp_path, argv):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    argv = [a.format(fifo=fifo, out=tmp_path / "o.mcap") for a in argv]
    t0 = time.monotonic()
    r = run_cli(argv, timeout=30)
    assert r.code == 2 and len(r.err_lines) == 1, r.err
    assert "named pipe" in r.err or "character device" in r.err, r.err
    assert time.monotonic() - t0 < 20


# -- silent acceptance ----------------------------------------------------------------------

@pytest.mark.parametrize("args,needle", [
    (["tune", "--joint", ","], "--joint"),
    (["tune", "--joint", "2,2"], "twice"),
    (["tune", "--joint", "2,shoulder"], "twice"),
    (["tune", "--pose", ""], "--pose"),
    (["tune", "--json", ""], "--json"),
])
def test_empty_or_repeated_values_are_refused(probe, args, needle):
    _refused(run_main([*probe.argv(), *args]), probe, needle)


def test_an_empty_driver_name_is_refused():
    r = run_main(["--driver", "", "tune"])
    assert r.code == 2 and "--driver" in r.err and len(r.err_lines) == 1


@pytest.mark.slow
def test_analyze_refuses_a_cut_short_sine_and_flags_it_when_allowed(lti_log, tmp_path):
    from urtune_mcap.log import SessionLog
    from urtune_mcap.recover import recover

    log, result = lti_log
    sine = [ref.t for ref in SessionLog.load(log).references if ref.phase == "sine"]
    raw = log.read_bytes()
    cut, rec = tmp_path / "cut.mcap", tmp_path / "rec.mcap"
    for frac in (x / 40 for x in range(4, 40)):  # killed at a growing point, until 60–90 % of the sine is kept
        cut.write_bytes(raw[: int(len(raw) * frac)])
        recover(cut, rec)
        kept = sum(1 for ref in SessionLog.load(rec).references if ref.phase == "sine")
        if kept > 0.6 * len(sine):
            break
    assert 0.6 * len(sine) < kept < 0.9 * len(sine), (kept, len(sine))
    r = run_main(["analyze", str(rec)])
    assert r.code == 2 and "--allow-incomplete" in r.err and "cut short" in r.err, r.err
    planned = len(sine)  # the whole test, as recorded
    have = int(r.err.split("holds ")[1].split()[0])
    named = int(r.err.split(" of the ")[1].split()[0])
    assert named == planned and 0.5 * planned < have <= kept  # the counts it names are the real ones
    r = run_main(["analyze", str(rec), "--allow-incomplete", "--json", "-"])
    assert r.code == 0, r.err
    doc = json.loads(r.out)
    assert doc["complete"] is False and any("INCOMPLETE" in n for n in doc["notes"])
    full = json.loads(run_main(["analyze", str(log), "--json", "-"]).out)
    assert full["complete"] is True


@pytest.mark.parametrize("record", ["urtune.spec", "urtune.driver"])
def test_a_flipped_byte_in_the_recorded_spec_or_driver_info_is_named_as_corruption(lti_log, tmp_path, record):
    log, _ = lti_log
    raw = bytearray(log.read_bytes())
    name = record.encode()
    at = raw.index(name)  # the metadata record (uncompressed, in the data section)
    key = b'"omega":' if record == "urtune.spec" else b'"period":'
    k = raw.index(key, at) + len(key)
    raw[k] = ord("7") if raw[k] != ord("7") else ord("8")  # one digit changed: still valid JSON
    bad = tmp_path / "flip.mcap"
    bad.write_bytes(bytes(raw))
    for argv in (["log", "info", str(bad)], ["--driver", "replay", "--log", str(bad), "tune"]):
        r = run_main(argv)
        assert r.code == 2 and "CRC" in r.err and len(r.err_lines) == 1, r.err
    rec = tmp_path / "rec.mcap"  # recovery cannot launder it: the record's own CRC travels with it
    assert run_cli(["log", "recover", str(bad), "--output", str(rec)]).code == 0
    r = run_main(["log", "info", str(rec)])
    assert r.code == 2 and "CRC" in r.err and record in r.err, r.err


def test_long_inputs_are_echoed_shortened_on_one_line(probe):
    r = run_main([*probe.argv(), "tune", "--joint", "x" * 20000])
    _refused(r, probe, "--joint")
    assert len(r.err) < 400
    r = run_main(["--driver", "sim", "-o", "gear_ratio=a,b,c,d,e,f", "status"])
    assert r.code == 2 and len(r.err_lines) == 1 and "gear_ratio" in r.err, r.err


# -- issue 19: outputs never destroy inputs; bounded inputs sized to what the tool writes ---------

def _result(tmp_path, name="r.json", *extra):
    path = tmp_path / name
    r = run_main([*LTI, "tune", *SHORT, "--json", str(path), *extra])
    assert r.code in (0, 3), r.err
    return path


@pytest.mark.parametrize("case", ["record-json", "record-report", "spec-json", "config-json", "report-json", "pid-json"])
def test_an_output_onto_an_input_or_another_output_is_refused_before_connecting(probe, tmp_path, case):
    x = tmp_path / "x"
    x.write_text('{"periods": 6}')  # a valid spec and pid-less input where one is needed
    cfg = tmp_path / "c.toml"
    cfg.write_text("[tune]\nperiods = 6\n")
    pid = tmp_path / "pid.json"
    pid.write_text('{"kp": 0.5, "ti": 0.1, "td": 0.0}')
    argv, needles = {
        "record-json": (["--record", str(x.with_suffix(".mcap")), *probe.argv(record=True), "tune", "--yes",
                         "--json", str(x.with_suffix(".mcap"))], ("two outputs",)),
        "record-report": (["--record", str(tmp_path / "R"), *probe.argv(record=True), "tune", "--yes",
                           "--report", str(tmp_path / "R")], ("--report", "directory of its own")),
        "spec-json": ([*probe.argv(), "tune", "--yes", "--spec", str(x), "--json", str(x)], ("--spec", "an input")),
        "config-json": (["--config", str(cfg), *probe.argv(), "tune", "--yes", "--json", str(cfg)], ("--config", "an input")),
        "report-json": ([*probe.argv(), "tune", "--yes", "--report", str(tmp_path / "D"), "--json",
                         str(tmp_path / "D" / "index.html")], ("--report", "writes")),
        "pid-json": ([*probe.argv(), "validate", "--yes", "--pid", str(pid), "--json", str(pid)], ("--pid", "an input")),
    }[case]
    before = {p: p.read_bytes() for p in (x, cfg, pid)}
    _refused(run_main(argv), probe, *needles)
    assert {p: p.read_bytes() for p in before} == before
    assert not (tmp_path / "R").exists() and not x.with_suffix(".mcap").exists()


def test_a_replay_never_writes_over_the_log_it_replays(lti_log, tmp_path):
    log, _ = lti_log
    before = log.read_bytes()
    r = run_main(["--driver", "replay", "--log", str(log), "tune", "--json", str(log)])
    assert r.code == 2 and "replayed" in r.err and len(r.err_lines) == 1, r.err
    link = tmp_path / "hard.mcap"
    os.link(log, link)  # the same file under another name
    r = run_main(["--driver", "replay", "--log", str(log), "tune", "--json", str(link)])
    assert r.code == 2 and "hard link" in r.err, r.err
    assert log.read_bytes() == before


@pytest.mark.parametrize("how", ["same", "hard link", "symlink", "dangling symlink"])
def test_export_never_replaces_the_result_it_exports(tmp_path, how):
    res = _result(tmp_path)
    before = res.read_bytes()
    out = tmp_path / "out.json"
    if how == "same":
        out = res
    elif how == "hard link":
        os.link(res, out)
    elif how == "symlink":
        out.symlink_to(res)
    else:  # a link to where the result will be read from, resolved by name
        out.symlink_to(tmp_path / "r.json")
    r = run_main(["export", str(res), "--format", "json", "--output", str(out)])
    assert r.code == 2 and len(r.err_lines) == 1 and "--output" in r.err and "RESULT" in r.err, r.err
    assert ("hard link" in r.err) == (how == "hard link") and ("symlink" in r.err) == ("symlink" in how)
    assert res.read_bytes() == before


def test_log_tools_never_write_over_the_log_they_read(lti_log, tmp_path):
    log, _ = lti_log
    before = log.read_bytes()
    for argv in (["log", "recover", str(log), "--output", str(log)], ["log", "info", str(log), "--json", str(log)]):
        r = run_main(argv)
        assert r.code == 2 and "an input of this run" in r.err and len(r.err_lines) == 1, r.err
    assert log.read_bytes() == before


def test_a_saved_result_as_big_as_tune_writes_is_accepted_by_validate_and_spec(tmp_path):
    from urtune.files import MAX_INPUT_BYTES

    one = json.loads(_result(tmp_path, "one.json").read_text())
    six = tmp_path / "six.json"  # what `tune --joint 1,2,3,4,5,6 --json` writes: one such result per joint
    six.write_text(json.dumps([{**one, "joint": j} for j in range(1, 7)], indent=1) + "\n")
    assert six.stat().st_size > 1.4 * MAX_INPUT_BYTES
    r = run_main([*LTI, "validate", "--pid", str(six), "--joint", "2", "--step", "0.05", "--json", str(tmp_path / "v.json")])
    assert r.code == 0, r.err
    full = _result(tmp_path, "full.json", "--records", "full", "--periods", "300")
    assert full.stat().st_size > MAX_INPUT_BYTES
    r = run_main([*LTI, "tune", "--spec", str(full), "--step", "0", "--json", str(tmp_path / "again.json")])
    assert r.code in (0, 3), r.err
    assert json.loads((tmp_path / "again.json").read_text())["spec"]["periods"] == 300  # the saved spec was read


@pytest.mark.parametrize("text,flag", [
    ("a = " + "[" * 100_000 + "]" * 100_000 + "\n", "--config"),
    ("a = " + "{x = " * 5_000 + "1" + "}" * 5_000 + "\n", "--config"),
    ("# " + "[" * 1000 + "\n[driver.other]\nnote = '" + "{" * 1000 + "'\n[tune]\nperiods = 6\n", None),  # in a
    # comment or a string, brackets are no nesting
])
def test_a_deeply_nested_config_is_bad_input_on_one_line(tmp_path, text, flag):
    cfg = tmp_path / "deep.toml"
    cfg.write_text(text)
    r = run_main(["--config", str(cfg), *LTI, "tune", *SHORT])
    if flag is None:
        assert r.code in (0, 3), r.err
        return
    assert r.code == 2 and len(r.err_lines) == 1 and flag in r.err and "nested" in r.err, r.err
    assert "internal error" not in r.err


@pytest.mark.parametrize("mutate,needle", [
    (lambda t: t.replace('"kp": ', '"kp": ' + "9" * 5000 + ', "kp0": ', 1), "integer of 5000 digits"),
    (lambda t: t.replace('"kp": ', '"kp": 0.' + "1" * 5000 + ', "kp0": ', 1), "number of 5002 characters"),
    (lambda t: "[" * 100_000 + t + "]" * 100_000, "nested deeper"),
    (lambda t: t.replace('"kp": ', '"kp": 1e999, "x": ', 1), "kp"),  # parsed as infinity: refused naming the gain
])
def test_export_of_absurd_numbers_or_nesting_is_bad_input_on_one_line(tmp_path, mutate, needle):
    res = _result(tmp_path)
    bad = tmp_path / "bad.json"
    bad.write_text(mutate(res.read_text()))
    r = run_main(["export", str(bad), "--format", "json"])
    assert r.code == 2 and len(r.err_lines) == 1 and needle in r.err and "internal error" not in r.err, r.err


def test_record_after_the_command_is_the_global_flag(tmp_path):
    log = tmp_path / "after.mcap"
    r = run_main([*LTI, "tune", "--record", str(log), *SHORT])
    assert r.code in (0, 3), r.err
    assert log.read_bytes()[:8] == b"\x89MCAP0\r\n"
    r = run_main([*LTI, "tune", f"--record={tmp_path / 'eq.mcap'}", *SHORT])
    assert r.code in (0, 3) and (tmp_path / "eq.mcap").exists(), r.err
    r = run_main(["--record", str(tmp_path / "a.mcap"), *LTI, "tune", "--record", str(tmp_path / "b.mcap")])
    assert r.code == 2 and "given twice" in r.err and len(r.err_lines) == 1, r.err
    r = run_main([*LTI, "tune", "--records", "full", *SHORT, "--json", str(tmp_path / "r.json")])
    assert r.code in (0, 3), r.err  # --records itself still means --records


def test_default_recording_names_never_collide(tmp_path, monkeypatch):
    """Two stations starting in the same second (finding 10): the default names differ below
    the second and by a random suffix, and each file is created exclusively."""
    from urtune_mcap import McapRecorder

    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    paths = [McapRecorder.default_path("rtde") for _ in range(200)]  # well within one second
    assert len(set(paths)) == 200
    assert len({p.name[:15] for p in paths}) <= 2  # the same second, mostly: the rest tells them apart
    recorders = [McapRecorder(p) for p in paths[:20]]  # all reserved at once
    assert all(r.path.exists() for r in recorders)
    for r in recorders:
        r.close()
