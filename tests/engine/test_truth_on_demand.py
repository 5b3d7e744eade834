"""The driver's truth is computed only when the caller will read it: `tune(..., truth=False)`
asks the driver nothing (its true_response is never called) and gives the very result of
`truth=True` but for a null `truth`; the CLI, which always reports the truth, keeps it."""

from __future__ import annotations

import json

import anyio

import urtune
from urtune.app.cli import main
from urtune_sim import SimDriver

#: a short sim tune at a fixed ω̄ (no survey, no validation): the truth is the subject, not the test
SPEC = urtune.TuneSpec(omega=20.0, survey=False, periods=6, step=0.0)


class CountingSim(SimDriver):
    """The simulator, counting the questions asked of its exact model."""

    asked = 0

    async def true_response(self, joint, omega):  # type: ignore[no-untyped-def]
        CountingSim.asked += 1
        return await super().true_response(joint, omega)


def _tune(truth: bool) -> tuple[dict, int]:
    async def go() -> dict:
        async with CountingSim() as d:
            return (await urtune.tune(d, SPEC, truth=truth)).model_dump(mode="json")

    CountingSim.asked = 0
    return anyio.run(go), CountingSim.asked


def test_without_truth_the_driver_is_not_asked_and_the_rest_is_identical():
    with_truth, asked = _tune(True)
    without, asked_not = _tune(False)
    assert asked == 1 and asked_not == 0
    assert with_truth["truth"]["gm"] > 1 and without["truth"] is None
    assert "truth" in with_truth["driver"]["capabilities"]  # the driver still has one: it was not asked
    with_truth.pop("truth"), without.pop("truth")
    assert without == with_truth  # every other field, to the last bit


def test_the_cli_reports_the_truth(tmp_path, capsys):
    out = tmp_path / "r.json"
    spec = tmp_path / "spec.json"
    spec.write_text(SPEC.model_dump_json())
    assert main(["--driver", "sim", "--no-record", "tune", "--spec", str(spec), "--json", str(out)]) in (0, 3)
    printed = capsys.readouterr().out
    saved = json.loads(out.read_text())["truth"]
    assert saved["gm"] > 1 and "true identification error" in printed and "true loop" in printed
