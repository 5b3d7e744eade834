"""The oscillation watchdog of the closed-loop phases (validation steps, the post-roll, the
whole-arm steps): a loop that oscillates, growing or sustained, is aborted within a few
periods, whatever its frequency.

It follows a signal that a stable loop drives to zero (the tracking error w − y), less its
slow mean (an average over MEAN_TIME: a saturated loop oscillates round a bias), in half-
waves: a half-wave ends when the signal crosses to the other side of a dead band of ±floor/2
(noise below the floor never makes one), and its peak is kept. Tripped when the last GROWING
half-wave peaks each exceed the one before by GROWTH (growing), or when over the last
SUSTAINED half-waves (three periods) every peak-to-peak swing (two half-waves) is above the
floor and the smallest is at least SUSTAIN_RATIO of the largest (not decaying: a limit cycle,
a bang-bang command; a damped ringing loses far more than that in three periods). A half-wave
longer than MAX_HALF_WAVE seconds is a drift, not an oscillation, and starts the count
again; so does a change of the reference (`reset`): its transient is the step, not a cycle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from urtune.engine.session import CycleLoop

__all__ = ["OscillationWatchdog", "watchdog_for", "GROWTH", "GROWING", "SUSTAINED", "SUSTAIN_RATIO", "MAX_HALF_WAVE",
           "WATCHDOG_FLOOR"]

#: each of the last GROWING half-wave peaks above the one before by this factor: growing
GROWTH = 1.15
GROWING = 4
#: the last SUSTAINED half-wave peaks (three periods) within SUSTAIN_RATIO of each other: sustained
SUSTAINED = 6
SUSTAIN_RATIO = 0.8
#: a half-wave longer than this (s) is no oscillation's (the slowest a step test could show)
MAX_HALF_WAVE = 0.5
#: the slow mean taken off the signal: an exponential average over this long, s
MEAN_TIME = 0.25
#: A closed-loop phase's watchdog counts half-waves of its error above this fraction of the
#: signal's size (the step; the sine's amplitude), or 6σ of the noise when larger.
WATCHDOG_FLOOR = 0.2


@dataclass
class OscillationWatchdog:
    """Feed `update(x)` once a cycle; it returns the reason when the loop oscillates."""

    period: float  # the sample period, s
    floor: float  # half-wave peaks below this are noise, in the signal's unit
    what: str = "the loop"
    unit: str = "rad/s"
    _mean: float = 0.0
    _side: int = 0
    _peak: float = 0.0
    _length: int = 0
    _peaks: list[float] = field(default_factory=list)
    _lengths: list[int] = field(default_factory=list)

    def reset(self) -> None:
        """Start again (the reference changed: what follows is a new transient)."""
        self._side, self._peak, self._length, self._mean = 0, 0.0, 0, 0.0
        self._peaks.clear()
        self._lengths.clear()

    def update(self, x: float) -> str | None:
        """One sample of the signal; the reason, in words, once the loop oscillates."""
        self._mean += (x - self._mean) * min(self.period / MEAN_TIME, 1.0)
        x = x - self._mean
        band = 0.5 * self.floor
        side = 1 if x > band else -1 if x < -band else 0
        self._length += 1
        if side and self._side and side != self._side:  # a half-wave ended: keep its peak
            if self._length * self.period > MAX_HALF_WAVE:
                self._peaks.clear()
                self._lengths.clear()
            else:
                self._peaks.append(self._peak)
                self._lengths.append(self._length)
                del self._peaks[:-SUSTAINED], self._lengths[:-SUSTAINED]
            self._peak, self._length = 0.0, 0
        if side:
            self._side = side
        self._peak = max(self._peak, abs(x))
        return self._verdict()

    def _verdict(self) -> str | None:
        p = self._peaks
        if len(p) >= GROWING and p[-1] > self.floor and all(p[-k] > GROWTH * p[-k - 1] for k in range(1, GROWING)):
            return (f"{self.what} oscillates, growing: half-wave peaks {p[-GROWING]:.3g} → {p[-1]:.3g} {self.unit} "
                    f"at about {self._frequency():.3g} Hz")
        swings = [a + b for a, b in zip(p[-SUSTAINED:], p[-SUSTAINED + 1:])]
        if len(p) >= SUSTAINED and min(swings) > self.floor and min(swings) >= SUSTAIN_RATIO * max(swings):
            return (f"{self.what} oscillates without decaying: {len(p) // 2} periods swinging "
                    f"{min(swings):.3g}–{max(swings):.3g} {self.unit} peak to peak at about {self._frequency():.3g} Hz")
        return None

    def _frequency(self) -> float:
        n = self._lengths[-SUSTAINED:] or [1]
        return 1.0 / (2 * self.period * sum(n) / len(n))


def watchdog_for(sess: "CycleLoop", scale: float, what: str) -> OscillationWatchdog:
    """The oscillation watchdog of a closed-loop phase whose signal has size `scale`."""
    return OscillationWatchdog(sess.ts, max(WATCHDOG_FLOOR * scale, 6 * sess.noise), what)
