"""`validate` gated like `tune` (issue 18, item 1): on a real robot a PID from another joint, a
rejected or aborted result is refused before motion (exit 2), a PID whose predicted margins
fail on a survey of this joint is not stepped (exit 3, record kept), --force runs it with the
risk stated; the confirmation shows the gains and their source; a simulation runs it and
says so; several joints are validated each with its own PID; tune-only flags are refused.
Real-robot doubles (RealLti) in process, and `urtune emulate` over real TCP."""

import json
import math
import subprocess
import sys

import pytest

from robot_support import MOVED, RealLti, ctx_for
from urtune.app.cli import main
from urtune.app.commands import cmd_validate
from urtune.errors import ConfigError

FAST = ["--omega", "22", "--periods", "6"]


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """Tune results on the lti driver: joint 2, joint 6, joints 2 and 3 together."""
    d = tmp_path_factory.mktemp("saved")
    for name, joints in (("j2", "2"), ("j6", "6"), ("j23", "2,3")):
        assert main(["--driver", "lti", "tune", *FAST, "--joint", joints, "--json", str(d / f"{name}.json")]) == 0
    (d / "bad.json").write_text(json.dumps({"kp": 50, "ti": 0.01, "td": 0}))
    rejected = json.loads((d / "j2.json").read_text())
    rejected["verdict"] = {**rejected["verdict"], "accepted": False, "reasons": ["predicted_gm 0.787 (limit 1.9): …"]}
    (d / "rejected.json").write_text(json.dumps(rejected))
    return d


def _validate(ctx, *args):
    MOVED.clear()
    return cmd_validate(ctx, list(args))


def test_a_pid_from_another_joint_is_refused_before_motion(saved):
    ctx = ctx_for(RealLti, yes=True, no_record=True)
    with pytest.raises(ConfigError, match="tuned for joint 6, not joint 2") as ei:
        _validate(ctx, "--pid", str(saved / "j6.json"), "--joint", "2")
    assert "nothing moved" in str(ei.value) and "--force" in str(ei.value)
    assert MOVED == []
    assert main(["--driver", "lti", "validate", "--pid", str(saved / "j6.json"), "--joint", "2", "--json", "-"]) == 0


def test_a_rejected_result_is_refused_before_motion(saved):
    ctx = ctx_for(RealLti, yes=True, no_record=True)
    with pytest.raises(ConfigError, match="REJECTED by its own verdict"):
        _validate(ctx, "--pid", str(saved / "rejected.json"))
    assert MOVED == []


def test_failing_predicted_margins_stop_before_the_pid_step_exit_3(saved, tmp_path):
    """Bare gains Kp = 50 on the lti plant 2/(0.05s + 1)·e^(−0.01s): a survey first, its
    predicted GM < 1 (true GM: 1/(Kp·|P(jω180)|) with ω180 solving the phase condition),
    so no PID step runs; the verdict says why; exit 3."""
    ctx = ctx_for(RealLti, yes=True, no_record=True)
    out = tmp_path / "v.json"
    assert _validate(ctx, "--pid", str(saved / "bad.json"), "--json", str(out), "--records", "full") == 3
    r = json.loads(out.read_text())
    assert MOVED  # the survey moved the arm
    assert "survey" in r["records"] and "validate_pid" not in r["records"]["steps"]
    assert r["validation"] is None and r["gate"]["ran"] is False
    assert r["verdict"]["accepted"] is False and "PID step not run on the real robot" in r["verdict"]["reasons"][0]
    assert "predicted unstable" in r["verdict"]["reasons"][0]
    # an independent truth: the PI loop 50·(1 + 1/(0.01 s))·2/(0.05 s + 1)·e^(−0.01 s) (continuous)
    import numpy as np
    w = np.logspace(0, 3, 20000)
    L = 50 * (1 + 1 / (0.01j * w)) * 2 / (0.05j * w + 1) * np.exp(-0.01j * w)
    k = np.flatnonzero(np.diff(np.sign(np.unwrap(np.angle(L)) + math.pi)))[0]
    assert 1 / abs(L[k]) < 1 and r["predicted"]["gm"] < 1


def test_force_runs_it_with_the_risk_stated(saved, tmp_path):
    ctx = ctx_for(RealLti, yes=True, no_record=True)
    code = _validate(ctx, "--pid", str(saved / "j6.json"), "--joint", "2", "--force", "--json", str(tmp_path / "f.json"))
    err = ctx.stderr.getvalue()
    assert "WARNING: --force on a real robot" in err and "tuned for joint 6" in err and "unstable" in err
    assert MOVED and code in (0, 3)
    r = json.loads((tmp_path / "f.json").read_text())
    assert r["gate"]["forced"] is True and any("FORCED" in n for n in r["notes"])


def test_the_confirmation_shows_the_gains_and_their_source(saved):
    ctx = ctx_for(RealLti, no_record=True)  # no --yes, no terminal: the question is printed and nothing moves
    with pytest.raises(ConfigError, match="not confirmed"):
        _validate(ctx, "--pid", str(saved / "j2.json"))
    q = ctx.stderr.getvalue()
    j2 = json.loads((saved / "j2.json").read_text())
    assert f"Kp {j2['pid']['kp']:.4g}" in q and "tuned for joint 2 (shoulder)" in q and "verdict ACCEPTED" in q
    assert "on driver lti" in q and "saved result's own picture" in q and "peak velocity ≤" in q
    assert MOVED == []


def test_a_simulation_runs_a_refused_pid_and_says_so(saved, tmp_path):
    out = tmp_path / "s.json"
    code = main(["--driver", "lti", "validate", "--pid", str(saved / "bad.json"), "--json", str(out)])
    r = json.loads(out.read_text())
    if code == 1:  # the oscillation watchdog stopped it: the partial record says where
        assert "oscillates" in r["aborted"]
        assert any(e["kind"] == "warning" and "not a real robot" in e["message"] for e in r["events"])
    else:
        assert code == 3 and any("not a real robot" in n for n in r["notes"])


def test_several_joints_are_validated_each_with_its_own_pid(saved, tmp_path):
    out = tmp_path / "two.json"
    assert main(["--driver", "lti", "validate", "--pid", str(saved / "j23.json"), "--joint", "2,3",
                 "--json", str(out)]) == 0
    rs = json.loads(out.read_text())
    both = json.loads((saved / "j23.json").read_text())
    assert [r["joint"] for r in rs] == [2, 3]
    assert [r["pid"]["kp"] for r in rs] == [b["pid"]["kp"] for b in both]
    assert all(r["verdict"]["accepted"] for r in rs)


def test_several_joints_from_a_file_with_one_pid_are_refused(saved, capsys):
    assert main(["--driver", "lti", "validate", "--pid", str(saved / "j2.json"), "--joint", "2,3"]) == 2
    assert "holds one PID (tuned for joint 2)" in capsys.readouterr().err


@pytest.mark.parametrize("flag", [["--gm", "3"], ["--omega", "20"], ["--third-condition", "fixed_td"], ["--td", "0.1"]])
def test_tune_only_flags_are_refused(saved, capsys, flag):
    assert main(["--driver", "lti", "validate", "--pid", str(saved / "j2.json"), *flag]) == 2
    assert f"validate: {flag[0]} is a tune option" in capsys.readouterr().err


def test_validate_applies_no_sine_limit(saved, capsys):
    # an amplitude·ω far beyond the acceleration limit refuses a tune, not a validation (which runs no sine)
    spec = saved / "fast.json"
    spec.write_text(json.dumps({"omega": 150.0, "amplitude": 0.2}))
    assert main(["--driver", "lti", "tune", "--spec", str(spec)]) == 2
    assert "acceleration" in capsys.readouterr().err
    assert main(["--driver", "lti", "validate", "--pid", str(saved / "j2.json"), "--spec", str(spec)]) == 0


def test_export_of_a_validate_result_carries_its_verdict(saved, tmp_path, capsys):
    out = tmp_path / "v.json"
    assert main(["--driver", "lti", "validate", "--pid", str(saved / "j2.json"), "--json", str(out)]) == 0
    capsys.readouterr()
    assert main(["export", str(out), "--format", "json", "--output", str(tmp_path / "e.json")]) == 0
    text = (tmp_path / "e.json").read_text()
    assert "ACCEPTED" in text or '"accepted": true' in text


# -- urtune emulate, over real TCP -------------------------------------------------------------

@pytest.fixture(scope="module")
def emulator(tmp_path_factory):
    from emulator_support import Emulate

    emu = Emulate(tmp_path_factory.mktemp("emu"), "127.0.0.83", args=("--grace", "5"))
    yield ["--driver", "rtde", "--host", "127.0.0.83", "--secondary-port", str(emu.ports["secondary_port"]),
           "--no-record"]
    emu.close()


def _run(args, timeout=240):
    return subprocess.run([sys.executable, "-m", "urtune", *args], capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)


@pytest.mark.realtime
def test_emulator_bad_pid_is_surveyed_and_refused_exit_3(emulator, saved, tmp_path):
    """`urtune --driver rtde --host H validate --pid bad.json --yes` ran Kp = 50 bang-bang at
    ±0.5 rad/s and exited 0; now its margins are predicted on a survey first, and it never runs."""
    out = tmp_path / "bad.json"
    p = _run([*emulator, "validate", "--pid", str(saved / "bad.json"), "--yes", "--json", str(out), "--records", "full"])
    assert p.returncode == 3, p.stderr[-3000:]
    r = json.loads(out.read_text())
    assert "validate_pid" not in r["records"]["steps"] and r["verdict"]["accepted"] is False
    assert "predicted unstable" in " ".join(r["verdict"]["reasons"])
    assert r["envelope"]["measured_velocity"] <= r["envelope"]["peak_velocity"] + 0.01


@pytest.mark.realtime
def test_emulator_asks_with_the_gains_and_refuses_another_joints_pid(emulator, saved):
    p = _run([*emulator, "validate", "--pid", str(saved / "bad.json")], timeout=60)  # no --yes, no terminal
    assert p.returncode == 2 and "Kp 50" in p.stderr and "bare gains" in p.stderr and "a survey first" in p.stderr
    p = _run([*emulator, "validate", "--pid", str(saved / "j6.json"), "--joint", "2", "--yes"], timeout=60)
    assert p.returncode == 2 and "tuned for joint 6, not joint 2" in p.stderr and "nothing moved" in p.stderr
