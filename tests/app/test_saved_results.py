"""A saved tune result read as input (`export RESULT`, `validate --pid`, `tune --spec`) is
checked whole at the edge: a broken field is refused in one line naming it, exit 2, before
anything connects or moves."""

from __future__ import annotations

import json

import pytest

from urtune.app.cli import main


@pytest.fixture(scope="module")
def saved(tmp_path_factory) -> dict[str, dict]:
    """Two real lti tunes, as `tune --json` writes them: one designed, one with no design."""
    d = tmp_path_factory.mktemp("saved")
    out = {}
    for name, extra in (("designed", []), ("no_design", ["--third-condition", "fixed_td", "--td", "5"])):
        path = d / f"{name}.json"
        main(["--no-record", "--driver", "lti", "tune", *extra, "--records", "none", "--json", str(path)])
        out[name] = json.loads(path.read_text())
    return out


def _run(capsys, tmp_path, data, argv) -> tuple[int, str]:
    path = tmp_path / "r.json"
    path.write_text(json.dumps(data))
    rc = main([a.replace("{r}", str(path)) for a in argv])
    return rc, capsys.readouterr().err


COMMANDS = [["export", "{r}", "--format", "json"],
            ["--no-record", "--driver", "lti", "validate", "--pid", "{r}"],
            ["--no-record", "--driver", "lti", "tune", "--spec", "{r}"]]


@pytest.mark.parametrize("argv", COMMANDS, ids=["export", "validate--pid", "tune--spec"])
def test_a_broken_field_is_named_in_one_line(saved, capsys, tmp_path, argv):
    r = json.loads(json.dumps(saved["designed"]))
    r["verdict"]["accepted"] = "perhaps"
    rc, err = _run(capsys, tmp_path, r, argv)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "verdict.accepted: Input should be a valid boolean" in err
    r = json.loads(json.dumps(saved["designed"]))
    del r["identification"]["P"]
    rc, err = _run(capsys, tmp_path, r, argv)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "identification.P: Field required" in err


def test_a_saved_result_without_a_design_has_no_pid_to_validate(saved, capsys, tmp_path):
    rc, err = _run(capsys, tmp_path, saved["no_design"], COMMANDS[1])
    assert rc == 2 and "has no PID to validate (no design: " in err and len(err.strip().splitlines()) == 1


def test_a_saved_result_validates_and_exports(saved, capsys, tmp_path):
    rc, _ = _run(capsys, tmp_path, saved["designed"], ["export", "{r}", "--format", "json"])
    assert rc == 0
    rc, _ = _run(capsys, tmp_path, saved["designed"], COMMANDS[1])
    assert rc == 0
