"""`urtune tune` with several joints at one pose: the arm tuned as one system
(`urtune.engine.arm.tune_arm`), its progress and per-joint summaries."""

from __future__ import annotations

from typing import Any, Sequence

from urtune.app.progress import Progress
from urtune.app.summary import format_tune
from urtune.results import TuneResult
from urtune.spec import TuneSpec

__all__ = ["tune_together", "arm_applies"]


def arm_applies(specs: Sequence[TuneSpec], one_at_a_time: bool, remote: Any) -> bool:
    """Several joints at one pose go together (the default), unless asked one at a time, the
    robot tunes at the edge (the edge runs one joint's tune at a time), or the specs ask for
    what only the single-joint test runs (a given ω̄, no survey)."""
    return (len(specs) >= 2 and not one_at_a_time and remote is None
            and all(s.auto_omega and s.survey for s in specs))


async def tune_together(driver: Any, specs: list[TuneSpec], progress: Progress, out: Any, label: str,
                        results: list[Any], aborted: dict[str, Any] | None) -> None:
    """Tune the joints together, appending each joint's result to `results` and its summary to `out`."""
    from urtune.engine.arm import planned_arm_phases, tune_arm
    from urtune.engine.together_stage import together_stage

    info = driver.info
    names = ", ".join(str(info.joint_names[s.joint_index]) for s in specs)
    progress.start(1, 1, f"{names} (together)", planned_arm_phases(specs, info), 0.0, info.period,
                   virtual=info.has("virtual_time"))
    try:
        res: list[TuneResult] = await tune_arm(driver, specs, events=progress, together=together_stage,
                                               on_abort=aborted.update if aborted is not None else None)
    except BaseException:
        progress.end_line()
        raise
    progress.done()
    for r in res:
        if label:
            r.robot = label.strip(" :[]")
        results.append(r)
        out.write(format_tune(r, label) + "\n")
    if res and res[0].arm is not None:
        from urtune.app.arm_summary import format_arm

        a = res[0].arm
        out.write(f"{label}arm: {len(res)} joints together, robot time {a.robot_time.total:.1f} s "
                  f"(matrix {len(a.matrix.joints)}×{len(a.matrix.joints)} on {len(a.matrix.omega)} frequencies)\n")
        names = {j + 1: str(n) for j, n in enumerate(info.joint_names)}
        out.write(format_arm(a.model_dump(mode="json"), names))
    out.flush()
