"""The per-cycle machinery for several joints at once: every tuned joint gets its own
command each cycle (the untuned ones are held at zero), each within its own limits; the
monitor watches every tuned joint; every phase records one trace with a column per joint.

It extends `CycleLoop` (the one-joint machinery): the driver, the events, the excursion and
position monitor of every joint, the late/missed-cycle timing and the stop are the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from urtune.engine.driver import Driver
from urtune.engine.session import Abort, EventSink, CycleLoop
from urtune.messages import JointCommand, JointState, Reference
from urtune.method.disturbance import command_deviation
from urtune.spec import TuneSpec

__all__ = ["ArmLoop", "ArmTrace"]


@dataclass
class ArmTrace:
    """One phase's record of the tuned joints: per cycle the time, and per joint the
    reference w, the measurement y (relative to the baseline and the travel velocity),
    the command u sent, the position q; and how late the robot ran each command."""

    t: list[float] = field(default_factory=list)
    w: list[tuple[float, ...]] = field(default_factory=list)
    y: list[tuple[float, ...]] = field(default_factory=list)
    u: list[tuple[float, ...]] = field(default_factory=list)
    q: list[tuple[float, ...]] = field(default_factory=list)
    lag: list[int] = field(default_factory=list)
    wall: list[float] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.t)

    def array(self, name: str) -> np.ndarray:
        """(N, n) array of w, y, u or q (N = cycles)."""
        return np.asarray(getattr(self, name), dtype=float)

    def deviation(self) -> np.ndarray:
        """(N, n): per cycle and joint, the command the robot ran minus the recorded u."""
        u = self.array("u")
        if u.size == 0:
            return u
        return np.column_stack([command_deviation(u[:, k], self.lag) for k in range(u.shape[1])])

    def column(self, k: int) -> dict[str, list[float]]:
        """Joint k's part, shaped as a one-joint trace's record (t, w, y, u, q)."""
        d: dict[str, list[float]] = {"t": list(self.t), "w": [r[k] for r in self.w], "y": [r[k] for r in self.y],
                                     "u": [r[k] for r in self.u]}
        if self.q:
            d["q"] = [r[k] for r in self.q]
        if any(self.lag):
            d["lag"] = list(self.lag)
        return d

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"t": self.t, "w": [list(r) for r in self.w], "y": [list(r) for r in self.y],
                             "u": [list(r) for r in self.u], "q": [list(r) for r in self.q]}
        if self.wall:
            d["wall"] = self.wall
        if any(self.lag):
            d["lag"] = self.lag
        return d


class ArmLoop(CycleLoop):
    """A `CycleLoop` for several tuned joints commanded together (see the module)."""

    def __init__(self, driver: Driver, specs: Sequence[TuneSpec], events: EventSink | None) -> None:
        super().__init__(driver, specs[0], events)
        self.specs = list(specs)
        self.joints = [s.joint_index for s in self.specs]
        self.arm_limits = [s.effective_limits(self.info) for s in self.specs]
        self.u_prev_all = np.zeros(len(self.joints))
        self.noises = np.zeros(len(self.joints))
        self.baselines = np.zeros(len(self.joints))
        self.arm_traces: dict[str, ArmTrace] = {}
        #: every phase run in order with its cycles (a phase entered twice is listed twice)
        self.phase_log: list[tuple[str, int]] = []

    @property
    def n_tuned(self) -> int:
        return len(self.joints)

    def enter_arm(self, phase: str, message: str = "", **data: Any) -> ArmTrace:
        """Start a phase of the arm: its event, and a fresh trace (a repeated phase keeps the
        earlier trace under a numbered name, so every cycle run stays in the records)."""
        self.phase = phase
        self.emit("phase", message, **data)
        name = phase
        k = 2
        while name in self.arm_traces:
            name = f"{phase}_{k}"
            k += 1
        trace = self.arm_traces[name] = ArmTrace()
        self.phase_log.append((name, 0))
        return trace

    def limit_all(self, u: Sequence[float]) -> np.ndarray:
        """Each tuned joint's command clamped to its velocity and acceleration limits; a
        non-finite command is never sent."""
        out = np.empty(self.n_tuned)
        for k, (uk, lim) in enumerate(zip(u, self.arm_limits)):
            if not math.isfinite(uk):
                raise Abort(f"non-finite command computed for joint {self.joints[k] + 1} ({uk!r}) in phase "
                            f"{self.phase}: nothing sent")
            vmax, du = lim["velocity"], lim["acceleration"] * self.ts
            v = min(max(uk, -vmax), vmax)
            clipped = "velocity" if v != uk else ""
            r = min(max(v, self.u_prev_all[k] - du), self.u_prev_all[k] + du)
            if r != v:
                clipped = "acceleration"
            if clipped:
                self.limited += 1
                self.last_limit = f"{clipped} (joint {self.joints[k] + 1})"
            out[k] = r
        self.u_prev_all = out
        return out

    def measured_all(self, s: JointState, offsets: Sequence[float] | np.ndarray | float = 0.0) -> np.ndarray:
        """Every tuned joint's velocity relative to its baseline and `offsets` (travel)."""
        qd = np.array([s.qd[j] for j in self.joints])
        return qd - self.baselines - np.broadcast_to(np.asarray(offsets, dtype=float), (self.n_tuned,))

    async def cycle_all(self, u: Sequence[float], w: Sequence[float], trace: ArmTrace, y: Sequence[float]) -> JointState:
        """Send every tuned joint its command (the others 0), record, read the next state."""
        s = self.state
        assert s is not None
        sent = self.limit_all(u)
        qd = list(self._zeros)
        for k, j in enumerate(self.joints):
            qd[j] = float(sent[k])
        self.cycles += 1
        trace.t.append(s.t)
        trace.w.append(tuple(float(x) for x in w))
        trace.y.append(tuple(float(x) for x in y))
        trace.u.append(tuple(float(x) for x in sent))
        trace.q.append(tuple(s.q[j] for j in self.joints))
        if self._realtime:
            trace.wall.append(self._wall)
            self._clock.append((self.phase, s.t, self._wall))
        if self.taps is not None:  # one reference per cycle (a log's phases count cycles by them): the first joint's
            self.taps.reference(Reference(s.t, self.joints[0], float(w[0]), self.phase))
        await self.driver.write(JointCommand(s.t, tuple(qd)))
        self._sent()
        prev_t = s.t
        s = await self.driver.read()
        self._received()
        self.state = s
        self._due = True
        trace.lag.append(s.command_lag)
        name, cycles = self.phase_log[-1]
        self.phase_log[-1] = (name, cycles + 1)
        if self._realtime and self.phase in ("arm_sines", "joint_survey") and s.t - prev_t > 1.5 * self.ts:
            raise Abort(
                f"the {self.phase} record has a gap: no state for {int(round((s.t - prev_t) / self.ts)) - 1} "
                f"controller cycles at t = {s.t:.3f} s; the identification needs an unbroken record: rerun on a less "
                "loaded host or link")
        self.monitor_all(s)
        return s

    def monitor_all(self, s: JointState) -> None:
        """The one-joint monitor (mode, finite values, every joint's excursion and position
        limits), then every tuned joint's velocity and effort."""
        self.monitor(s)
        for k, j in enumerate(self.joints):
            lim = self.arm_limits[k]
            vlim = lim["velocity"] + 6 * float(self.noises[k])
            v = s.qd[j]
            if v > vlim or v < -vlim:
                raise Abort(f"joint {j + 1} velocity {v:+.4f} rad/s beyond the limit {lim['velocity']:g} rad/s")
            if s.effort:
                e = s.effort[j]
                if abs(e) > lim["effort"]:
                    raise Abort(f"joint {j + 1} effort {e:+.2f} beyond the limit {lim['effort']:g}")

    def robot_time(self) -> dict[str, Any]:
        """Every cycle the driver ran, counted once, with each phase run in order (a phase
        entered twice listed twice): the arm's true motion time."""
        cycles = self.cycles
        return {"total": cycles * self.ts, "cycles": cycles,
                "phases": [{"phase": name, "seconds": c * self.ts} for name, c in self.phase_log]}
