"""The calibrated coefficients live in one module, each documented, and the values other
modules derive from them agree with what those modules do."""

from __future__ import annotations

import inspect

import pytest

import urtune.calibration as cal
from urtune.method.survey import plan_multisine
from urtune.spec import TuneSpec


def test_every_coefficient_says_what_it_was_calibrated_on_and_what_depends_on_it():
    source = inspect.getsource(cal)
    for name in cal.__all__:
        head = source.split(f"\n{name} = ")[0]
        comment = head[head.rstrip().rfind("\n\n"):]  # the comment block just above the name
        assert "#:" in comment, name
    assert source.count("Figures") >= 10


def test_the_survey_timing_and_the_lowest_automatic_frequency_come_from_the_survey_itself():
    ms = plan_multisine(0.002, 0.1)
    assert ms.duration == pytest.approx(cal.SURVEY_SECONDS, abs=0)
    assert float(ms.omega[0]) == pytest.approx(cal.AUTO_OMEGA_MIN, rel=1e-15)
    assert TuneSpec(joint=2).auto_omega_min() == cal.AUTO_OMEGA_MIN
