"""An impossible margin specification (no forbidden circle: cos PM ≤ 1/GM) is refused with
exit 2 before any driver is made, both by `tune` and by `kc`."""

from __future__ import annotations

import math

import pytest

from urtune.app.cli import main
from urtune.app.context import CommandContext


@pytest.mark.parametrize("gm,pm", [("2", "60"), ("1.2", "60"), ("1.5", "80")])
def test_tune_refuses_impossible_margins_before_connecting(gm, pm, capsys, monkeypatch):
    assert math.cos(math.radians(float(pm))) <= 1 / float(gm) + 1e-12  # the circle does not exist

    def no_driver(self, *a, **k):
        raise AssertionError("a driver was made for an impossible specification")

    monkeypatch.setattr(CommandContext, "make_driver", no_driver)
    assert main(["--driver", "sim", "tune", "--gm", gm, "--pm", pm]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cos(pm) > 1/gm" in err


def test_kc_refuses_impossible_margins(capsys):
    assert main(["kc", "--omega", "22", "--P=-0.024+0.0145j", "--dP=-3.86e-4+5.4e-4j", "--gm", "2", "--pm", "60"]) == 2
    assert "cos(PM) must exceed 1/GM" in capsys.readouterr().err


def test_kc_without_tangency_exits_2_and_says_where_to_go(capsys):
    """The paper's point with the discrete PID as it runs (N = 10) has no tangency."""
    rc = main(["kc", "--omega", "22", "--P=-0.024+0.0145j", "--dP=-3.86e-4+5.4e-4j", "--period", "0.002"])
    assert rc == 2
    assert "lower test frequency" in capsys.readouterr().err
