"""Live progress of a run on the terminal: which joint of how many, which phase, and an ETA.

The ETA is planned, not guessed: each phase's length follows from the TuneSpec (the same
constants the engine runs on, `planned_phases`), the sine's and the survey's exactly once
their phase starts (their events carry the sample count). ETA = what is left of this
joint's plan + the plans of the joints after it, in robot time, scaled to the wall clock by
how fast robot time has run so far (a simulation runs faster than real time; a robot, a
replay paced to the wall clock or an edge tune does not).

On a terminal one line is rewritten in place for every phase (with a bar during the sine);
anything else — an abort, a warning, the summary — starts on a line of its own. Elsewhere
(a log, a pipe, a fleet of robots writing together) every phase is one line:

    [joint 3/6 elbow] · sine: closed-loop sine: A=0.1 rad/s at 22 rad/s, C=0.5 (ETA 0:42)
"""

from __future__ import annotations

import math
import shutil
import time
from typing import Callable, Sequence, TextIO

from urtune.messages import DriverInfo, ExperimentEvent
from urtune.spec import STEP_REST, STEP_SETTLE, SURVEY_SECONDS, TRAVEL_RAMP, TRAVEL_SETTLE, TuneSpec

__all__ = ["Progress", "planned_phases", "planned_seconds", "format_eta"]

#: The return to the start pose: a P move (gain 1/s) to within TOL rad (as the engine's).
RETURN_GAIN = 2.0
RETURN_TOL = 2e-4
#: Planned length of the last return (the validation steps end near the start pose), s.
FINAL_RETURN = 0.7


def _return_seconds(offset_rad: float) -> float:
    """How long the return from `offset_rad` away takes: an exponential approach."""
    return math.log(max(abs(offset_rad), RETURN_TOL) / RETURN_TOL) / RETURN_GAIN


def planned_phases(spec: TuneSpec, info: DriverInfo, *, validate_only: bool = False) -> list[tuple[str, float]]:
    """The phases `urtune.tune` (or `urtune.validate`) runs for `spec` on this driver, in
    order, with their planned robot-time lengths in seconds (the sine's at ω̄ = 'auto' is
    `sine_seconds` until the sine starts)."""
    v0 = spec.travel_velocity(info)
    ramp = TRAVEL_RAMP
    phases: list[tuple[str, float]] = [("pre_roll", spec.pre_roll)]
    if not validate_only:
        sine = spec.sine_duration(float(spec.omega)) if not spec.auto_omega else (
            spec.sine_duration(spec.auto_omega_min()) if spec.periods is not None else spec.sine_seconds)
        if spec.survey or spec.auto_omega:
            phases += [("travel_out", ramp + TRAVEL_SETTLE), ("survey", SURVEY_SECONDS),
                       ("travel_back", 2 * ramp + spec.reverse_settle)]
        elif v0:
            phases.append(("travel_back", 2 * ramp + spec.reverse_settle))
        phases.append(("sine", sine))
        if v0:
            phases.append(("travel_end", ramp))
        phases += [("post_roll", spec.post_roll), ("design", spec.design_hold)]
    if spec.step > 0:
        if spec.return_to_start and not validate_only:
            phases.append(("return", _return_seconds(spec.travel_plan(info.period, v0)["end"]) if v0 else 0.1))
        T = spec.step_duration
        if v0:
            phases += [("validate_travel", ramp + STEP_SETTLE), ("validate_default", T + STEP_REST),
                       ("validate_reverse", 2 * ramp + STEP_SETTLE), ("validate_pid", T + STEP_REST),
                       ("validate_stop", ramp)]
        else:
            phases += [("validate_default", 3 * T + 0.3), ("validate_pid", 3 * T + 0.3)]
    if spec.return_to_start:
        phases.append(("return", FINAL_RETURN if v0 else 0.1))
    return phases


def planned_seconds(spec: TuneSpec, info: DriverInfo, *, validate_only: bool = False) -> float:
    """The planned robot time of one joint's run, s."""
    return sum(d for _, d in planned_phases(spec, info, validate_only=validate_only))


def format_eta(seconds: float) -> str:
    """0:42, 12:05, 1:02:03."""
    s = max(int(round(seconds)), 0)
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """The progress display of one robot's run (its joints in turn); an event sink."""

    def __init__(self, stream: TextIO, label: str = "", *, live: bool | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.stream = stream
        self.label = label
        tty = bool(getattr(stream, "isatty", lambda: False)())
        self.live = tty if live is None else live  # one line rewritten in place
        self.clock = clock
        self.k, self.n, self.joint = 0, 0, ""
        self.plan: list[tuple[str, float]] = []
        self.later = 0.0
        self.period = 0.002
        self._i = -1  # the plan entry running now
        self._phase_t = 0.0  # robot time at its start
        self._phase = ""
        self._message = ""
        self._open = False  # a live line is on the screen, not yet ended
        self._t0: float | None = None  # robot time and wall time of the first event
        self._w0 = 0.0
        self._ratio: float | None = None  # wall seconds per robot second, once measured
        self.virtual = False

    # -- the run ------------------------------------------------------------------
    def start(self, k: int, n: int, joint: str, plan: Sequence[tuple[str, float]], later: float = 0.0,
              period: float = 0.002, *, virtual: bool = False) -> None:
        """Joint `k` of `n` (1-based) begins: its planned phases and the planned seconds
        of the joints after it. On a `virtual`-time driver no ETA is shown until the pace
        of its robot time against the wall clock has been measured."""
        self.k, self.n, self.joint = k, n, joint
        self.plan, self.later, self.period = list(plan), later, period
        self._i, self._phase, self._message = -1, "", ""
        self._t0 = None
        self.virtual = virtual

    @property
    def prefix(self) -> str:
        who = f"[joint {self.k}/{self.n} {self.joint}] " if self.n else ""
        return f"{self.label}{who}"

    def eta(self, t: float) -> float | None:
        """Wall-clock seconds left (None before anything is known)."""
        if not self.plan or (self.virtual and self._ratio is None):
            return None
        left = self.later
        if self._i >= 0:
            left += max(self.plan[self._i][1] - (t - self._phase_t), 0.0)
        left += sum(d for _, d in self.plan[self._i + 1:])
        return left * (self._ratio if self._ratio is not None else 1.0)

    def _clock(self, t: float) -> None:
        """Learn how fast robot time runs against the wall clock."""
        now = self.clock()
        if self._t0 is None:
            self._t0, self._w0 = t, now
            return
        if t - self._t0 >= 0.5:
            self._ratio = (now - self._w0) / (t - self._t0)

    def _enter(self, ev: ExperimentEvent) -> None:
        names = [p for p, _ in self.plan]
        if ev.phase in names[self._i + 1:]:
            self._i = names.index(ev.phase, self._i + 1)
            samples = ev.data.get("samples")
            if isinstance(samples, (int, float)) and samples > 0 and ev.phase in ("sine", "survey"):
                self.plan[self._i] = (ev.phase, float(samples) * self.period)
        self._phase_t = ev.t
        self._phase, self._message = ev.phase, ev.message

    def __call__(self, ev: ExperimentEvent) -> None:
        self._clock(ev.t)
        if ev.kind == "phase":
            self._enter(ev)
            self._show(f"· {ev.phase}: {ev.message}", ev.t)
        elif ev.kind == "progress" and self.live:
            done, total = ev.data.get("periods_done", 0), ev.data.get("periods", 1) or 1
            bar = "#" * int(20 * done / total)
            S = ev.data.get("running_S") or {}
            self._show(f"· sine [{bar:<20}] {done}/{total} periods  S≈{S.get('re', 0):+.3f}{S.get('im', 0):+.3f}j", ev.t,
                       line_only=True)
        elif ev.kind == "abort":
            self.say(f"{self.prefix}! abort: {ev.message}")
        elif ev.kind == "warning":  # the engine runs something a real robot would refuse, and says so
            self.say(f"{self.prefix}! warning: {ev.message}")
        elif ev.kind == "info" and ev.message == "no design":  # no PID: no validation steps will run
            ahead = self.plan[self._i + 1:]
            first_return = next((k for k, (p, _) in enumerate(ahead) if p == "return"), None)
            kept = [(p, d) for k, (p, d) in enumerate(ahead)
                    if not p.startswith("validate_") and not (k == first_return and len(ahead) > k + 1)]
            self.plan = self.plan[: self._i + 1] + kept

    def _show(self, text: str, t: float, *, line_only: bool = False) -> None:
        eta = self.eta(t)
        tail = f" (ETA {format_eta(eta)})" if eta is not None else ""
        if self.live:
            room = shutil.get_terminal_size((100, 24)).columns - 1 - len(self.prefix) - len(tail)
            if len(text) > room:  # a wrapped line could not be rewritten in place
                text = text[: max(room - 1, 10)] + "…"
            self.stream.write(f"\r\x1b[K{self.prefix}{text}{tail}")
            self._open = True
        elif not line_only:
            self.stream.write(f"{self.prefix}{text}{tail}\n")
        self.stream.flush()

    # -- other output -------------------------------------------------------------
    def end_line(self) -> None:
        """End a live line, so whatever is written next starts on a line of its own."""
        if self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False

    def say(self, text: str) -> None:
        """A message (an abort, a warning) on a line of its own."""
        self.end_line()
        self.stream.write(text + "\n")
        self.stream.flush()

    def done(self) -> None:
        """This joint's run ended: a live line is cleared (the summary follows)."""
        if self._open:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._open = False
