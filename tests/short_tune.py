"""The shortest tune a test runs where the tune is the vehicle, not the subject (an edge
tune to kill, to collect, to compare with a local one): every phase a tune always has
(rest, sine, design, return) at the least robot time the spec allows, so a test paced to
the wall clock (a real-time bridge) or to zenoh's round trips (a lock-step bridge) spends
≈ 1.5 s of robot time on it instead of the 6–7 s of `--periods 6 --step 0`.

No survey (ω̄ fixed at 45 rad/s, near the lti plant's automatic choice, 46.8), six sine
periods, no validation step, the shortest rests. Tests whose subject is the survey, the
automatic ω̄ or the validation run those as before."""

from __future__ import annotations

from pathlib import Path

from urtune.spec import TuneSpec

#: six periods at 45 rad/s, no survey, no validation, 0.2 s pre-roll, no post-roll or hold
SHORT = TuneSpec(omega=45.0, survey=False, periods=6, step=0.0, pre_roll=0.2, post_roll=0.0, design_hold=0.0)


def short_spec(**changes: object) -> dict[str, object]:
    """SHORT (with `changes`) as the JSON dict an edge tune request carries."""
    return SHORT.model_copy(update=changes).model_dump(mode="json")


def short_args(tmp: Path, **changes: object) -> tuple[str, ...]:
    """`--spec FILE` for a CLI tune: SHORT (with `changes`) written under `tmp`; flags after
    it (`--periods 40`) override it as they do any spec file."""
    path = tmp / "short-spec.json"
    path.write_text(SHORT.model_copy(update=changes).model_dump_json())
    return ("--spec", str(path))
