"""The record of a run that produced no TuneResult: a fleet robot that failed, or a joint
aborted part way, kept as the engine left it so nothing recorded so far is lost."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["FailedRun"]


@dataclass(frozen=True)
class FailedRun:
    """A failed or aborted run: why, and the partial record (spec, driver, records and
    events so far; open-ended, as `ExperimentAborted.partial` carries it)."""

    record: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def of_robot(cls, robot: str, error: str, partial: dict[str, Any]) -> FailedRun:
        """A fleet robot's failure: its name, the error, then its partial record."""
        return cls({"robot": robot, "error": error, **partial})

    @property
    def robot(self) -> str | None:
        return self.record.get("robot")

    @property
    def error(self) -> str | None:
        return self.record.get("error")

    @property
    def aborted(self) -> str | None:
        """Why the experiment stopped part way (None: it failed before or outside it)."""
        return self.record.get("aborted")

    @property
    def joint(self) -> Any:
        return self.record.get("joint")

    @property
    def joint_name(self) -> Any:
        return self.record.get("joint_name")

    def to_json(self) -> dict[str, Any]:
        """The record as the --json output writes it."""
        return dict(self.record)
