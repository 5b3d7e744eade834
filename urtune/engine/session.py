"""The per-cycle machinery the experiment phases share: write a command, read the next
state, monitor it against the limits, record the loop signals, and emit events.

An event emitted while a state waits for its answer (a phase entered, a progress line) is
delivered right after that answer is written, never before: against a controller that does
not wait, the bookkeeping of a phase change (≈1 ms for the event, its recording and the
progress line) would otherwise make the new phase's first command late."""

from __future__ import annotations

import contextlib
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import anyio
import numpy as np

from urtune.method.disturbance import command_deviation
from urtune.engine.driver import Driver
from urtune.envelope import Envelope
from urtune.errors import SafetyError
from urtune.messages import ExperimentEvent, JointCommand, JointState, Reference
from urtune.spec import TuneSpec

__all__ = ["CycleLoop", "Trace", "Abort", "EventSink"]

EventSink = Callable[[ExperimentEvent], None]


#: A held joint (not under test) must start at least this far inside its position limits, rad.
HELD_MARGIN = 0.02
#: A measured velocity passes the announced peak only beyond 6σ of its noise and this, rad/s.
VELOCITY_RESOLUTION = 1e-3


class Abort(Exception):
    """A monitor violation: the experiment stops, the arm first."""


@dataclass
class Trace:
    """Per-phase record of the loop signals on the joint under test."""

    t: list[float] = field(default_factory=list)
    w: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    u: list[float] = field(default_factory=list)
    q: list[float] = field(default_factory=list)  # the tested joint's position (sine test only)
    #: real-time drivers only: wall-clock receive time of each cycle's state, s since the
    #: session's first state (diagnostics of late cycles; never used by the method)
    wall: list[float] = field(default_factory=list)
    #: per cycle, how many commands behind the robot ran when it applied this cycle's u (0:
    #: on time; the next state's `command_lag`): a late command leaves the previous one
    #: running, so the loop was not the one the record says (see `deviation`)
    lag: list[int] = field(default_factory=list)

    def add(self, t: float, w: float, y: float, u: float) -> None:
        self.t.append(t)
        self.w.append(w)
        self.y.append(y)
        self.u.append(u)

    def to_dict(self) -> dict[str, list[float]]:
        d = {"t": self.t, "w": self.w, "y": self.y, "u": self.u}
        if self.q:
            d["q"] = self.q
        if self.wall:
            d["wall"] = self.wall
        if any(self.lag):
            d["lag"] = self.lag
        return d

    def deviation(self) -> np.ndarray:
        """Per cycle, the command the robot ran minus the recorded u (0 on time)."""
        return command_deviation(self.u, self.lag)


class CycleLoop:
    """The per-cycle machinery: write a command, read the next state, monitor, record."""

    def __init__(self, driver: Driver, spec: TuneSpec, events: EventSink | None) -> None:
        self.driver = driver
        self.spec = spec
        self.info = driver.info
        self.j = spec.joint_index
        self.ts = self.info.period
        self.n = self.info.n_joints
        self.sink = events
        self.taps = driver.taps
        self.limits = spec.effective_limits(self.info)
        #: what the run may do (announced before motion): commands are clamped to it and a
        #: measured velocity beyond it aborts (`set_envelope` for a run other than a tune)
        self.envelope: Envelope = spec.envelope(self.info)
        self.cycles = 0  # every command written (each held one period): the robot time driven
        self.peak_velocity = 0.0  # the largest |qd| of any joint measured so far
        self.peak_command_acceleration = 0.0  # the largest |du/dt| sent to the joint under test
        #: the trace last entered for each phase name (a repeated phase's earlier traces are
        #: kept under `name2`, `name3`…)
        self.latest: dict[str, Trace] = {}
        self.events: list[dict[str, Any]] = []
        self.traces: dict[str, Trace] = {}
        self.state: JointState | None = None
        self.q0: tuple[float, ...] = ()
        self.u_prev = 0.0  # the last command sent to the joint under test (after the limits)
        self.noise = 0.0
        self.baseline = 0.0  # the velocity offset at rest, measured in the pre-roll
        self.limited = 0
        self.last_limit = ""
        self.phase = "connect"
        self._zeros = (0.0,) * self.n
        # wall-clock receive time of the current state (real-time drivers): late-cycle counts
        self._realtime = not self.info.has("virtual_time")
        self._wall0: float | None = None
        self._wall = 0.0
        self._clock: list[tuple[str, float, float]] = []  # (phase, driver time, wall time) per cycle, in order
        self.stop_error = ""
        self._due = False  # a state waits for its command: events wait until it is written
        self._queued: list[ExperimentEvent | Callable[[], None]] = []
        lim = self.info.limits
        ok = len(lim.position_lower) == self.n and len(lim.position_upper) == self.n
        self._pos_lower = tuple(lim.position_lower) if ok else ()
        self._pos_upper = tuple(lim.position_upper) if ok else ()

    # -- events -----------------------------------------------------------------
    def emit(self, kind: str, message: str = "", **data: Any) -> None:
        """An event at the current state's time and phase: delivered now, or — while a state
        waits for its command — right after that command is written."""
        t = self.state.t if self.state is not None else 0.0
        self._queued.append(ExperimentEvent(t, kind, self.phase, message, data))
        if not self._due:
            self.flush()

    def defer(self, work: Callable[[], None]) -> None:
        """Bookkeeping that no command waits for (a phase's metrics): run now, or — while a
        state waits for its command — right after that command is written, in order with
        the events."""
        self._queued.append(work)
        if not self._due:
            self.flush()

    def flush(self) -> None:
        """Deliver the events held back (to the record, the taps, the sink) and run the
        deferred work, in order."""
        while self._queued:
            item = self._queued.pop(0)
            if not isinstance(item, ExperimentEvent):
                item()
                continue
            self.events.append(item.to_dict())
            if self.taps is not None:
                self.taps.event(item)
            if self.sink is not None:
                self.sink(item)

    def _sent(self) -> None:
        """A command is written: what waited for it (the events, the deferred bookkeeping of
        what came before it) goes now, while the robot runs it."""
        self._due = False
        if self._queued:
            self.flush()

    def enter(self, phase: str, message: str = "", **data: Any) -> Trace:
        """Start a phase and its trace; a phase entered again keeps the earlier traces (its
        new one is recorded as `phase2`, `phase3`…: robot time is never lost)."""
        self.phase = phase
        self.emit("phase", message, **data)
        name, k = phase, 1
        while name in self.traces:
            k += 1
            name = f"{phase}{k}"
        trace = self.traces[name] = self.latest[phase] = Trace()
        return trace

    def promote(self, phase: str, trace: Trace) -> None:
        """Record `trace` under the phase's plain name (the one its metrics are from), the
        trace that held that name under the other's: both kept."""
        key = next(k for k, v in self.traces.items() if v is trace)
        if key != phase and phase in self.traces:
            self.traces[key], self.traces[phase] = self.traces[phase], trace

    @contextlib.contextmanager
    def recovering(self) -> Iterator[None]:
        """After an abort, while the joints return: the monitor lets them be as far from the
        start pose as the abort left them (they only come back), every other check as ever."""
        saved = self.limits
        s = self.state
        worst = max((abs(q - q0) for q, q0 in zip(s.q, self.q0)), default=0.0) if s is not None else 0.0
        self.limits = {**saved, "excursion": max(saved["excursion"], worst + 0.005)}
        try:
            yield
        finally:
            self.limits = saved

    def set_envelope(self, envelope: Envelope) -> None:
        """The envelope this run announced (a validation's differs from a tune's)."""
        self.envelope = envelope

    # -- the cycle --------------------------------------------------------------
    def _received(self) -> None:
        if self._realtime:
            now = time.perf_counter()
            if self._wall0 is None:
                self._wall0 = now
            self._wall = now - self._wall0

    async def first(self) -> JointState:
        s = await self.driver.read()
        self._received()
        if not s.ok:
            raise SafetyError(
                f"robot not ready to move: mode {s.robot_mode}, safety {s.safety_mode}"
                + (f", fault: {s.fault}" if s.fault else "")
            )
        self.state = s
        self._due = True
        self.q0 = s.q
        if self._pos_lower:
            # the joint under test may move by the excursion limit; the others are held still
            # (they move only by what the arm's coupling shakes them: HELD_MARGIN)
            for i, q in enumerate(s.q):
                exc = self.limits["excursion"] if i == self.j else HELD_MARGIN
                if q - exc < self._pos_lower[i] or q + exc > self._pos_upper[i]:
                    why = (f"the excursion limit ±{exc:g} rad would leave" if i == self.j
                           else f"held still, it is within {HELD_MARGIN:g} rad of")
                    raise SafetyError(
                        f"joint {i + 1} at {q:+.4f} rad: {why} its position limits "
                        f"[{self._pos_lower[i]:g}, {self._pos_upper[i]:g}] rad; move it away from the limit first"
                    )
        return s

    def limit(self, u: float) -> float:
        """Clamp the test-joint command to the velocity and acceleration limits; a
        non-finite command (a NaN from a broken measurement) is never sent."""
        if not math.isfinite(u):
            raise Abort(f"non-finite command computed ({u!r}) in phase {self.phase}: nothing sent")
        vmax = min(self.limits["velocity"], self.envelope.command_velocity)
        du = self.limits["acceleration"] * self.ts  # the envelope's announced peak acceleration
        v = min(max(u, -vmax), vmax)
        clipped = "velocity" if v != u else ""
        r = min(max(v, self.u_prev - du), self.u_prev + du)
        if r != v:
            clipped = "acceleration"
        v = r
        if clipped:
            self.limited += 1
            self.last_limit = clipped
        rate = abs(v - self.u_prev) / self.ts
        if rate > self.peak_command_acceleration:
            self.peak_command_acceleration = rate
        self.u_prev = v
        return v

    async def cycle(self, u: float, w: float, trace: Trace, y: float, hold: tuple[float, ...] | None = None) -> JointState:
        """Send `u` to the joint under test (others get `hold` or 0), record, read the next state."""
        s = self.state
        assert s is not None
        u = self.limit(u)
        qd = list(self._zeros if hold is None else hold)
        qd[self.j] = u
        trace.add(s.t, w, y, u)
        if self._realtime:
            trace.wall.append(self._wall)
            self._clock.append((self.phase, s.t, self._wall))
        if self.taps is not None:
            self.taps.reference(Reference(s.t, self.j, w, self.phase))
        await self.driver.write(JointCommand(s.t, tuple(qd)))
        self.cycles += 1
        self._sent()
        prev_t = self.state.t
        s = await self.driver.read()
        self._received()
        self.state = s
        self._due = True
        trace.lag.append(s.command_lag)
        if self._realtime and self.phase == "sine" and s.t - prev_t > 1.5 * self.ts:
            raise Abort(
                f"the sine record has a gap: no state for {int(round((s.t - prev_t) / self.ts)) - 1} controller cycles "
                f"at t = {s.t:.3f} s ({(s.t - prev_t) * 1e3:.0f} ms: this host paused the loop, or the controller or "
                "the link dropped packages); the identification needs an unbroken record: rerun on a less loaded "
                "host or link")
        self.monitor(s)
        return s

    def monitor(self, s: JointState) -> None:
        if not s.ok:
            raise Abort(
                f"robot left normal operation: mode {s.robot_mode}, safety {s.safety_mode}"
                + (f", fault: {s.fault}" if s.fault else "")
            )
        if not math.isfinite(sum(s.q) + sum(s.qd) + sum(s.effort)):  # one check catches any NaN/inf
            raise Abort(f"non-finite measurement from the driver: q {s.q}, qd {s.qd}, effort {s.effort}")
        exc = self.limits["excursion"]
        lower, upper = self._pos_lower, self._pos_upper
        for i in range(self.n):
            q = s.q[i]
            d = q - self.q0[i]
            if d > exc or d < -exc:
                raise Abort(f"joint {i + 1} moved {d:+.4f} rad from the start pose (limit {exc:g} rad)")
            if lower and not lower[i] <= q <= upper[i]:
                raise Abort(f"joint {i + 1} at {q:+.4f} rad, outside its position limits [{lower[i]:g}, {upper[i]:g}] rad")
        announced = min(self.limits["velocity"], self.envelope.peak_velocity)
        vlim = announced + 6 * self.noise + VELOCITY_RESOLUTION
        for i, v in enumerate(s.qd):
            if v > self.peak_velocity or -v > self.peak_velocity:
                self.peak_velocity = abs(v)
            if v > vlim or v < -vlim:
                what = ("the announced peak" if announced < self.limits["velocity"] else "the limit")
                raise Abort(f"joint {i + 1} velocity {v:+.4f} rad/s beyond {what} {announced:.3g} rad/s "
                            f"(the run's motion envelope; its largest command: {self.envelope.fastest})")
        if s.effort:
            e = s.effort[self.j]
            if abs(e) > self.limits["effort"]:
                raise Abort(f"joint {self.j + 1} effort {e:+.2f} beyond the limit {self.limits['effort']:g}")

    def measured(self, s: JointState, baseline: float) -> float:
        return s.qd[self.j] - baseline

    async def rest(self, seconds: float, trace: Trace, baseline: float) -> None:
        for _ in range(max(int(round(seconds / self.ts)), 0)):
            assert self.state is not None
            await self.cycle(0.0, 0.0, trace, self.measured(self.state, baseline))

    def relabel(self, cycles: int, phase: str) -> None:
        """Name the last `cycles` cycles' phase `phase` in the timing (a sine given up and begun again)."""
        self.phase = phase
        if cycles > 0:
            self._clock[-cycles:] = [(phase, t, w) for _, t, w in self._clock[-cycles:]]

    def timing(self) -> dict[str, Any]:
        """Late and missed controller cycles per phase (real-time drivers; empty otherwise).

        Missed: cycles whose state never reached the engine (gaps in driver time). Late: the
        engine received the state more than one period after the controller produced it,
        so the command answering it missed the next cycle. When the controller produced
        cycle k is bounded by the promptest later arrival: t_k + min over the next second of
        (receive time − t_j); a backlog the engine worked through after a pause therefore
        counts as late, cycle by cycle."""
        if not self._realtime:
            return {}
        rows = self._clock  # in order: a phase entered twice (return) is counted in both places
        if not rows:
            return {}
        ts = self.ts
        window = max(int(round(1.0 / ts)), 1)
        delays = [0.0] * len(rows)
        best: deque[tuple[int, float]] = deque()  # (index, lag) of later cycles, lags increasing
        for i in range(len(rows) - 1, -1, -1):
            lag = rows[i][2] - rows[i][1]
            while best and best[-1][1] >= lag:
                best.pop()
            best.append((i, lag))
            while best[0][0] >= i + window:
                best.popleft()
            delays[i] = lag - best[0][1]
        phases: dict[str, dict[str, Any]] = {}
        prev_t: float | None = None
        for (name, t, _), delay in zip(rows, delays):
            p = phases.setdefault(name, {"cycles": 0, "late": 0, "missed": 0, "max_delay_ms": 0.0})
            p["cycles"] += 1
            p["late"] += delay > ts
            p["max_delay_ms"] = max(p["max_delay_ms"], delay * 1e3)
            if prev_t is not None:
                p["missed"] += max(int(round((t - prev_t) / ts)) - 1, 0)
            prev_t = t
        return {"phases": phases, "late": sum(p["late"] for p in phases.values()),
                "missed": sum(p["missed"] for p in phases.values()),
                "definition": "late: received more than one period after the controller produced it; "
                              "missed: controller cycles whose state never reached the engine"}

    async def stop(self, *, quiet: bool = False) -> bool:
        """Command the stop (shielded), then deliver the events held back (`quiet`, on an
        abort: a sink that fails now must not hide why it aborted); False, with the reason
        in `stop_error`, if the stop failed."""
        self._due = False
        with anyio.CancelScope(shield=True):
            try:
                await self.driver.stop()
                ok = True
            except Exception as exc:
                self.stop_error = str(exc) or type(exc).__name__
                ok = False
        try:
            self.flush()
        except Exception:
            if not quiet:
                raise
            self._queued.clear()
        return ok
