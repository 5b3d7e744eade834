"""Issue 18's smaller findings, each with the command as the issue wrote it: robot time
counted in full (item 5), limits that cannot admit instability (item 6), and the papercuts
(item 7). Motion is read from the recorded joint states, not from the summaries."""

import json
import subprocess
import sys

import anyio
import pytest

from urtune import TuneSpec, tune
from urtune.app.cli import main
from urtune.method.verdict import judge, margin_limits
from urtune_sim import SimDriver


class Counted(SimDriver):
    """The sim, counting the commands it ran and the states it gave."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.commands = 0
        self.states = 0

    async def read(self):
        self.states += 1
        return await super().read()

    async def write(self, command):
        self.commands += 1
        await super().write(command)


@pytest.mark.parametrize("options", [{}, {"stall_rate": 1.0}], ids=["default", "stall_rate=1"])
def test_motion_time_counts_every_cycle_the_driver_ran(options):
    """The default sim tune reported 14.3 s of 16.6 s driven (15.0 of 25.6 with stall_rate=1):
    `return` entered twice lost its first trace. Now every repeated phase keeps its own
    (`return`, `return2`) and motion_time is every command the driver ran."""
    async def main_():
        async with Counted(**options) as d:
            return await tune(d, TuneSpec()), d

    r, d = anyio.run(main_)
    ts = d.info.period
    assert r.motion_time == pytest.approx(d.commands * ts)
    assert d.states == d.commands + 1  # the first state, then one per command
    rec = r.model_dump(mode="json", by_alias=True)["records"]
    samples = sum(len(v["t"]) for k, v in rec.items() if k != "steps" and v) + sum(
        len(v["t"]) for v in rec["steps"].values())
    assert samples == d.commands
    assert "return" in rec and "return2" in rec


def test_full_records_keep_every_validation_round():
    """Rounds of the validation repeat its phases: each round's trace is kept (default2…),
    the plain name holds the step the metrics are from."""
    from urtune.engine.motion import measure_baseline
    from urtune.engine.session import CycleLoop
    from urtune.engine.validation import validation_steps

    class Late(Counted):
        n = 0

        async def read(self):
            s = await super().read()
            Late.n += 1
            if 700 < Late.n < 710:  # the first default step ran a late command
                from dataclasses import replace
                return replace(s, command_lag=1)
            return s

    async def main_():
        async with Late() as d:
            sess = CycleLoop(d, TuneSpec(), None)
            await sess.first()
            base = (await measure_baseline(sess)).velocity
            default, _ = await validation_steps(sess, base, None, 0.0)  # at rest: rounds repeat
            return sess, default, d

    sess, default, d = anyio.run(main_)
    assert default["round"] == 2 and "validate_default2" in sess.traces
    assert sum(len(t.t) for t in sess.traces.values()) == d.commands == sess.cycles


def test_the_gm_limit_never_admits_an_unstable_prediction():
    """`tune --gm 1.01` printed "predicted_gm 0.787 (limit 0.959)": the limit was 0.95·gm."""
    gm_lim, pm_lim = margin_limits(1.01, 1.0)
    assert gm_lim >= 1.05 and pm_lim > 2.8
    v = judge(spec=TuneSpec(gm=1.01, pm=1.0), design={"slope_mismatch_deg": 0.0},
              predicted={"gm": 0.787, "pm_deg": -2.6, "ms": 22.0}, bound={"P_rel": 0.03, "dP_rel": 0.1},
              survey_disagreement=0.01, validation=None)
    assert not v["checks"]["predicted_gm"]["passed"] and not v["checks"]["predicted_pm"]["passed"]
    assert v["checks"]["predicted_gm"]["limit"] >= 1.05
    # the error bound on P widens the clearance: a 12 % bound, a GM of 1.1 is within it of 1
    assert margin_limits(1.01, 1.0, 0.12)[0] == pytest.approx(1.12)


def test_step_0_is_not_validated_on_the_arm(capsys):
    assert main(["--driver", "lti", "tune", "--omega", "22", "--periods", "6", "--step", "0", "--json", "-"]) == 0
    cap = capsys.readouterr()
    r = json.loads(cap.out)
    assert "not validated on the arm" in r["verdict"]["not_validated"]
    assert "NOT VALIDATED ON THE ARM" in cap.err and "every check on the measured data passed" not in cap.err


def test_step_0_2_with_max_excursion_0_3_is_not_refused_for_a_rounding(capsys):
    """"excursion 0.3 rad > limit 0.3 rad" (0.30000000000000004): refused before; runs now."""
    code = main(["--driver", "sim", "tune", "--step", "0.2", "--max-excursion", "0.3", "--records", "none",
                 "--json", "-"])
    err = capsys.readouterr().err
    assert code in (0, 3) and "refused" not in err


def test_a_pose_with_a_held_joint_near_its_limit_is_not_refused(tmp_path, capsys):
    pose = "-80,-45,-50,358,260,-90"  # wrist 1 at 358°: 0.035 rad inside its limit, and it never moves
    quick = ["--omega", "20", "--step", "0", "--periods", "8", "--records", "none"]
    assert main(["--driver", "sim", "tune", "--pose", pose, *quick, "--json", str(tmp_path / "ok.json")]) == 0
    capsys.readouterr()
    out = tmp_path / "refused.json"
    assert main(["--driver", "sim", "tune", "--joint", "4", "--pose", pose, *quick, "--json", str(out)]) == 2
    err = capsys.readouterr().err
    assert "move it away from the limit first" in err and "partial record written" not in err
    assert not out.exists()


def test_a_unicode_host_is_a_one_line_refusal():
    p = subprocess.run([sys.executable, "-m", "urtune", "--driver", "rtde", "--host", "ünïcødé✓", "status"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "host" in p.stderr and "internal error" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_tune_help_names_no_missing_flag(capsys):
    with pytest.raises(SystemExit):
        main(["tune", "--help"])
    text = capsys.readouterr().out
    assert "--sine-seconds" not in text and "3.5 s" in text

