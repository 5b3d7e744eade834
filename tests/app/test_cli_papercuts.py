"""The command-line papercuts — `drivers --help` and `drivers NAME`, `-V`,
values that start with '-', `--spec` keeping the pose, `status` recording nothing unless
asked, and `--records` for a slim result."""

from __future__ import annotations

import io
import json
import math
from importlib.metadata import version
from pathlib import Path

import pytest

from urtune.app.cli import main
from urtune.app.commands import cmd_status
from urtune.app.context import CommandContext

PAPER = ["--omega", "22"]


def test_version_short_and_long(capsys):
    for flag in ("-V", "--version"):
        assert main([flag]) == 0
        assert capsys.readouterr().out.strip() == f"urtune {version('urtune')}"


def test_drivers_help_is_help_not_an_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["drivers", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: urtune drivers") and "NAME" in out.upper()


def test_drivers_name_lists_the_options_with_defaults_and_ranges_without_connecting(capsys, monkeypatch):
    from urtune_lti import LtiDriver

    def refuse(self):
        raise AssertionError("urtune drivers NAME connected a driver")

    monkeypatch.setattr(LtiDriver, "connect", refuse)
    assert main(["drivers", "lti"]) == 0
    rows = {line.split()[0]: line for line in capsys.readouterr().out.splitlines() if line.startswith("  ")}
    # the lti driver's options as docs/drivers.md and the driver's source declare them
    assert rows["delay"].split()[1:3] == ["float", "0.01"] and "0 ≤ delay ≤ 1" in rows["delay"]
    assert "input delay, s" in rows["delay"]
    assert rows["rate"].split()[1:3] == ["float", "500"] and "10 ≤ rate ≤ 10000" in rows["rate"]
    assert rows["den"].split()[1:3] == ["list[float]", "0.05,1"]
    assert rows["realtime"].split()[1:3] == ["bool", "false"]
    assert set(rows) >= {"num", "den", "delay", "rate", "noise_std", "seed", "realtime", "max_velocity", "max_acceleration"}


def test_drivers_name_of_a_required_option_and_a_choice(capsys):
    assert main(["drivers", "zenoh"]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line for line in out.splitlines() if line.startswith("  ")}
    assert rows["robot"].split()[1:3] == ["str", "required"]
    assert "auto, always, never" in rows["edge"]
    assert "--robot, --connect" in out  # the global flags that set its options


def test_drivers_unknown_name_exits_2_naming_the_installed(capsys):
    assert main(["drivers", "nosuch"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nosuch" in err and "lti" in err and "sim" in err


def test_a_complex_value_after_a_space_is_a_value(capsys):
    assert main(["kc", *PAPER, "--P", "-0.024+0.0145j", "--dP", "-3.86e-4+5.4e-4j", "--json", "-"]) == 0
    spaced = json.loads(capsys.readouterr().out)
    assert main(["kc", *PAPER, "--P=-0.024+0.0145j", "--dP=-3.86e-4+5.4e-4j", "--json", "-"]) == 0
    assert spaced == json.loads(capsys.readouterr().out)
    assert spaced["P"] == {"re": -0.024, "im": 0.0145} and spaced["dP"] == {"re": -3.86e-4, "im": 5.4e-4}


@pytest.mark.parametrize("value,needle", [("-0.05", "0.001 ≤ amplitude ≤ 1"), ("-1e-3", "0.001 ≤ amplitude ≤ 1"),
                                          ("-inf", "finite")])
def test_a_negative_number_after_a_space_is_judged_by_its_range(value, needle, capsys):
    assert main(["--driver", "lti", "tune", "--amplitude", value]) == 2
    err = capsys.readouterr().err
    assert needle in err and "expected one argument" not in err


def test_a_negative_pose_after_a_space_sets_the_pose(tmp_path):
    out = tmp_path / "r.json"
    assert main(["--driver", "sim", "tune", "--pose", "-45,-90,-45,-90,90,0", "--omega", "20", "--step", "0",
                 "--records", "none", "--json", str(out)]) in (0, 3)
    r = json.loads(out.read_text())
    assert r["start_pose"] == pytest.approx([math.radians(v) for v in (-45, -90, -45, -90, 90, 0)], abs=1e-9)


def test_an_unknown_option_is_still_an_error():
    assert main(["--driver", "lti", "tune", "--amplitude", "--periods", "5"]) == 2  # no value: not swallowed


def test_spec_from_a_saved_result_keeps_its_pose(tmp_path, capsys):
    saved, again = tmp_path / "p2.json", tmp_path / "again.json"
    quick = ["--omega", "20", "--step", "0", "--periods", "8", "--records", "none"]
    assert main(["--driver", "sim", "tune", "--pose", "paper2", *quick, "--json", str(saved)]) in (0, 3)
    assert main(["--driver", "sim", "tune", "--spec", str(saved), "--json", str(again), "--records", "none"]) in (0, 3)
    a, b = json.loads(saved.read_text()), json.loads(again.read_text())
    assert b["driver"]["extra"]["pose_deg"] == [35.0, -102.0, -75.0, 90.0, -120.0, 110.0]  # paper2, docs/simulator.md
    assert b["start_pose"] == a["start_pose"] and b["spec"] == a["spec"]
    # a flag overrides the file, as every other field
    assert main(["--driver", "sim", "tune", "--spec", str(saved), "--pose", "paper1", "--json", str(again),
                 "--records", "none"]) in (0, 3)
    assert json.loads(again.read_text())["driver"]["extra"]["pose_deg"][:3] == [-80.0, -45.0, -50.0]
    capsys.readouterr()
    # a driver that cannot set a pose says where the saved result ran
    assert main(["--driver", "lti", "tune", "--spec", str(saved), "--json", str(again), "--records", "none"]) in (0, 3)
    assert "35,-102,-75,90,-120,110" in capsys.readouterr().err


def test_a_spec_file_may_name_a_pose(tmp_path):
    spec, out = tmp_path / "s.toml", tmp_path / "r.json"
    spec.write_text('[tune]\nomega = 20.0\nstep = 0.0\nperiods = 8\npose = "paper2"\n')
    assert main(["--driver", "sim", "tune", "--spec", str(spec), "--json", str(out), "--records", "none"]) in (0, 3)
    assert json.loads(out.read_text())["driver"]["extra"]["pose_deg"][0] == 35.0


def test_status_of_a_real_robot_records_nothing_unless_asked(tmp_path, monkeypatch):
    from robot_support import RealLti

    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))

    def ctx(**kw):
        c = CommandContext(driver_name="lti", command="status", stdout=io.StringIO(), stderr=io.StringIO(), **kw)
        c.driver_class = lambda: RealLti  # type: ignore[method-assign]
        return c

    assert cmd_status(ctx(), []) == 0
    assert not list(tmp_path.rglob("*.mcap"))
    log = tmp_path / "asked.mcap"
    assert cmd_status(ctx(record=str(log)), []) == 0
    assert log.stat().st_size > 0 and list(tmp_path.rglob("*.mcap")) == [log]


def _tune(tmp_path: Path, level: str | None) -> dict:
    out = tmp_path / f"{level}.json"
    args = ["--driver", "lti", "tune", "--omega", "40", "--periods", "30", "--json", str(out)]
    assert main(args + ([] if level is None else ["--records", level])) == 0
    return json.loads(out.read_text())


@pytest.mark.slow
def test_records_levels(tmp_path):
    full, summary, none, default = (_tune(tmp_path, lv) for lv in ("full", "summary", "none", None))
    assert none["records"] == {} and none["pid"] == full["pid"] and none["events"] == full["events"]
    assert "omega" not in none["truth"] and none["truth"]["gm"] == full["truth"]["gm"]  # the curve goes, the figures stay
    assert default == summary  # summary is the default
    ts = 1 / 500
    n = round(30 * 2 * math.pi / (40 * ts))  # the sine's samples: 30 periods at 40 rad/s, 500 Hz
    assert len(full["records"]["sine"]["t"]) == n > 500
    kept = summary["records"]["sine"]
    assert len(kept["t"]) == 500 and kept["t"][0] == full["records"]["sine"]["t"][0]
    assert kept["t"][-1] == full["records"]["sine"]["t"][-1]  # first and last kept
    steps = [b - a for a, b in zip(kept["t"], kept["t"][1:])]
    assert max(steps) - min(steps) <= ts + 1e-9  # evenly spread, to a sample
    by_t = dict(zip(full["records"]["sine"]["t"], zip(*(full["records"]["sine"][k] for k in ("w", "y", "u", "e")))))
    for i, t in enumerate(kept["t"]):  # every array cut alike: each kept sample is that time's
        assert tuple(kept[k][i] for k in ("w", "y", "u", "e")) == by_t[t]
    short = full["records"]["pre_roll"]
    assert summary["records"]["pre_roll"] == short and len(short["t"]) <= 500  # short traces as they are
    assert {k: v for k, v in summary.items() if k not in ("records", "truth")} == \
        {k: v for k, v in full.items() if k not in ("records", "truth")}
    assert len(json.dumps(none)) < len(json.dumps(summary)) < len(json.dumps(full))


def test_records_bad_level_exits_2(capsys):
    assert main(["--driver", "lti", "tune", "--records", "some"]) == 2
    assert "none, summary, full" in capsys.readouterr().err
