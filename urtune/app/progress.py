"""Live progress of a run on the terminal: which joint of how many, which phase, and an ETA.

The ETA is planned, not guessed: each phase's length follows from the TuneSpec through the
engine's own phase plan (`urtune.engine.plan`), the sine's and the survey's exactly once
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

import shutil
import time
from typing import Callable, Sequence, TextIO

from urtune.messages import ExperimentEvent

__all__ = ["Progress", "format_eta"]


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
        if ev.kind == "phase" or self._t0 is not None:
            # the pace is measured from the first phase on: what comes before it (the connect
            # info) is stamped 0.0, not with the robot's clock, which at an edge has run
            # for as long as the bridge has — an ETA of 0:00 that then grew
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
