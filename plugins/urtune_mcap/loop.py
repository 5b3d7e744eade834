"""The engine's loop signals read back from a session log: for one joint, each contiguous
run of a phase with, per cycle, what the engine's trace held — driver time, reference,
measured velocity and position, the command it sent, and how late the robot ran it (the
next state's `command_lag`). `analyze` rebuilds the engine's inputs from these, so it runs
the pipeline on exactly the numbers `tune` did."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

__all__ = ["PhaseRun", "phase_runs"]


@dataclass
class PhaseRun:
    """One contiguous run of a phase on the joint: its cycles, in order."""

    phase: str
    t: list[float] = field(default_factory=list)
    w: list[float] = field(default_factory=list)
    qd: list[float] = field(default_factory=list)  # the joint's measured velocity (not baseline-relative)
    q: list[float] = field(default_factory=list)
    u: list[float] = field(default_factory=list)  # the command sent to the joint (after the engine's limits)
    lag: list[int] = field(default_factory=list)
    q0: tuple[float, ...] = ()  # every joint's position at the run's first cycle
    next_qd: float | None = None  # the joint's velocity in the state read after the run's last cycle
    unmatched: int = 0  # references with no recorded state (a truncated or damaged log)

    def relative(self, offsets: float | Sequence[float]) -> list[float]:
        """The measurement as the engine recorded it: qd − offset (baseline + travel velocity),
        one offset for the run or one per cycle."""
        if isinstance(offsets, (int, float)):
            return [v - offsets for v in self.qd]
        return [v - o for v, o in zip(self.qd, offsets, strict=True)]


def phase_runs(log: Any, j: int) -> list[PhaseRun]:
    """The runs of phases on joint `j` of a `SessionLog`, in order (a phase entered twice
    is two runs)."""
    index = {s.t: i for i, s in enumerate(log.states)}
    commands = {c.t: c for c in log.commands}
    runs: list[PhaseRun] = []
    for r in log.references:
        if r.joint != j:
            continue
        if not runs or runs[-1].phase != r.phase:
            runs.append(PhaseRun(r.phase))
        run = runs[-1]
        i = index.get(r.t)
        if i is None:
            run.unmatched += 1
            continue
        st = log.states[i]
        cmd = commands.get(r.t)
        nxt = log.states[i + 1] if i + 1 < len(log.states) else None
        if not run.t:
            run.q0 = tuple(st.q)
        run.t.append(r.t)
        run.w.append(r.value)
        run.qd.append(st.qd[j])
        run.q.append(st.q[j])
        run.u.append(cmd.qd[j] if cmd is not None else 0.0)
        run.lag.append(nxt.command_lag if nxt is not None else 0)
        run.next_qd = nxt.qd[j] if nxt is not None else None
    return runs
