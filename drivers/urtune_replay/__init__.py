"""Replay a recorded MCAP session as a driver: recorded states in, commands checked.

`urtune --driver replay --log PATH tune` feeds the engine the joint states of a log in
the recorded time base (virtual time) and compares every command the engine writes with
the recorded one for that cycle. With the recorded spec (the default) the engine does
exactly what it did when recording, so its result is bit-identical; the first command
that differs stops the replay with a DriverError naming the cycle, the time and both
commands, because from there on the log cannot answer.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from urtune.engine.driver import Driver, DriverConfig
from urtune.errors import ConfigError, DriverError
from urtune.messages import DriverInfo, JointCommand, JointState
from urtune.spec import TRAVEL_RAMP

__all__ = ["ReplayDriver", "ReplayConfig", "ReplayDivergence"]

#: Capabilities of the recorded driver that a replay does not offer ("truth" only when the
#: log recorded the driver's true_response answers).
_DROPPED = ("real_robot", "truth")


class ReplayConfig(DriverConfig):
    """Options of the replay driver (`--log PATH` maps onto `log`)."""

    log: Path = Field(description="the urtune MCAP session log to replay")
    check: bool = Field(True, description="compare each command with the recorded one")
    info: Literal["recorded", "replay"] = Field(
        "recorded",
        description="'recorded': report the recorded DriverInfo (the replayed result is then "
        "bit-identical, its driver section included, except that a real-time recording gains the "
        "virtual_time capability); 'replay': name 'replay', capabilities virtual_time+replay, the "
        "recorded driver in extra",
    )


class ReplayDivergence(DriverError):
    """The engine commanded something other than what the log recorded."""

    def __init__(self, message: str, *, cycle: int, t: float, recorded: tuple[float, ...] | None,
                 computed: tuple[float, ...] | None) -> None:
        super().__init__(message)
        self.cycle, self.t, self.recorded, self.computed = cycle, t, recorded, computed


class ReplayDriver(Driver):
    """A driver whose robot is a log: deterministic, virtual time, as fast as you like."""

    name: ClassVar[str] = "replay"
    Config: ClassVar[type[DriverConfig]] = ReplayConfig

    def __init__(self, config: DriverConfig | dict[str, Any] | None = None, **options: Any) -> None:
        super().__init__(config, **options)
        self.log: Any = None  # urtune_mcap.SessionLog after connect
        self._pos = 0
        self._cycle = -1
        self._last_state: JointState | None = None
        self.recorded_info: DriverInfo | None = None
        self._loaded = False

    # -- contract ------------------------------------------------------------------
    def _load(self) -> None:
        if self._loaded:
            return
        from urtune_mcap import SessionLog  # heavy import only when replaying

        cfg: ReplayConfig = self.config  # type: ignore[assignment]
        log = SessionLog.load(cfg.log)
        if not log.states:
            raise ConfigError(f"{cfg.log}: the log holds no joint states: nothing to replay")
        rec = log.driver_info
        assert rec is not None
        has_truth = bool(log.truths or log.truth_matrices)
        if cfg.info == "recorded":
            caps = rec.capabilities if has_truth else tuple(c for c in rec.capabilities if c != "truth")
            if "virtual_time" not in caps:
                # a real-time recording (robot, paced sim): the replay itself runs in virtual
                # time, and the engine must know, so that it computes inline and holds for its
                # fixed cycle count instead of racing a worker thread against instant reads
                caps = (*caps, "virtual_time")
            self._info = rec if caps == rec.capabilities else DriverInfo(
                name=rec.name, joint_names=rec.joint_names, period=rec.period, limits=rec.limits,
                capabilities=caps, model=rec.model, extra=rec.extra,
            )
        else:
            caps = tuple(c for c in rec.capabilities if c not in _DROPPED or (c == "truth" and has_truth))
            caps += tuple(c for c in ("virtual_time", "replay") if c not in caps)
            extra = {**rec.extra, "recorded_driver": rec.name, "recorded_capabilities": list(rec.capabilities),
                     "log": str(cfg.log)}
            self._info = DriverInfo(
                name="replay", joint_names=rec.joint_names, period=rec.period, limits=rec.limits,
                capabilities=caps, model=rec.model, extra=extra,
            )
        self.recorded_info = rec
        self.log = log
        self._loaded = True

    async def connect(self) -> None:
        """Load and check the log (ConfigError when it cannot be replayed)."""
        self._load()
        self._pos = 0
        self._cycle = -1
        self._last_state = None

    def _next(self) -> Any:
        seq = self.log.sequence
        if self._pos >= len(seq):
            return None
        item = seq[self._pos]
        self._pos += 1
        return item

    async def read(self) -> JointState:
        """The next recorded state; the log must have one here (else DriverError)."""
        seq = self.log.sequence
        if not self.config.check:  # type: ignore[attr-defined]
            while self._pos < len(seq) and seq[self._pos].kind == "command":
                self._pos += 1  # unchecked replay: commands are not compared
        item = self._next()
        if item is None:
            t = self._last_state.t if self._last_state else 0.0
            raise DriverError(
                f"replay: the log ends after cycle {self._cycle} (t = {t!r} s): the engine asked for "
                f"more cycles than were recorded (a longer experiment than the recorded spec?)"
            )
        if item.kind != "state":
            raise ReplayDivergence(
                f"replay diverged at cycle {self._cycle + 1}: the engine read a state where the recording "
                f"wrote command {list(item.message.qd)} (t = {item.message.t!r} s)",
                cycle=self._cycle + 1, t=item.message.t, recorded=item.message.qd, computed=None,
            )
        self._cycle += 1
        self._last_state = item.message
        return item.message  # type: ignore[no-any-return]

    def _joint_names(self) -> tuple[str, ...]:
        """Joint names for messages (numbers only when the log has fewer names than joints)."""
        names = self.info.joint_names if self._info is not None else ()
        return tuple(names) + tuple(f"joint{k + 1}" for k in range(len(names), 64))

    async def write(self, command: JointCommand) -> None:
        """Compare with the recorded command of this cycle; the first difference raises."""
        if not self.config.check:  # type: ignore[attr-defined]
            return
        item = self._next()
        t = self._last_state.t if self._last_state else 0.0
        if item is None or item.kind != "command":
            what = "the log ends" if item is None else f"the recording read the next state (t = {item.message.t!r} s)"
            self._pos -= item is not None
            raise ReplayDivergence(
                f"replay diverged at cycle {self._cycle} (t = {t!r} s): the engine wrote {list(command.qd)} "
                f"where {what}",
                cycle=self._cycle, t=t, recorded=None, computed=command.qd,
            )
        rec: JointCommand = item.message  # type: ignore[assignment]
        if rec.qd != tuple(command.qd) or rec.t != command.t:
            diff = [
                f"joint {i + 1} ({name}): recorded {a!r}, computed {b!r}"
                for i, (a, b, name) in enumerate(zip(rec.qd, command.qd, self._joint_names())) if a != b
            ]
            if len(rec.qd) != len(command.qd):
                diff.append(f"{len(rec.qd)} joints recorded, {len(command.qd)} computed")
            if rec.t != command.t:
                diff.append(f"command time: recorded {rec.t!r}, computed {command.t!r}")
            raise ReplayDivergence(
                f"replay diverged at cycle {self._cycle} (t = {t!r} s): " + "; ".join(diff)
                + " — the log cannot answer a different experiment (use the recorded spec)",
                cycle=self._cycle, t=t, recorded=rec.qd, computed=tuple(command.qd),
            )

    async def stop(self) -> None:
        """Nothing moves in a replay."""

    async def close(self) -> None:
        """Nothing to release (the log is read whole at connect)."""

    # -- extras --------------------------------------------------------------------
    def suggested_spec(self) -> dict[str, Any] | None:
        """The spec the session was recorded with: replaying it reproduces the result."""
        self._load()
        spec = self.log.spec
        if spec is None:
            return None
        spec = dict(spec)
        # on a real robot the engine holds the arm until identification and design are done,
        # which can outlast `design_hold`, and settles after reversing until the test frequency
        # is chosen; the replay must hold for as many cycles as recorded
        period = self.info.period if self._info is not None else None
        for phase, field, default, ramp in (("design", "design_hold", 0.5, 0.0),
                                            ("travel_back", "reverse_settle", 0.8, 2 * TRAVEL_RAMP)):
            runs = self._phase_runs(phase)
            if runs and period and len(set(runs)) == 1:
                n_ramp = max(int(round(ramp / period)), 1) if ramp else 0
                held = runs[0] - n_ramp
                if round(float(spec.get(field, default)) / period) != held:
                    spec[field] = held * period
        return spec

    def recorded_cycles(self, phase: str, run: int, joint: int) -> int | None:
        """The cycles the session spent in joint `joint`'s `run`-th run of `phase` (a hold
        that outlasted its plan in real time is replayed as long), None when it has none."""
        self._load()
        runs = self._phase_runs(phase, joint)
        return runs[run] if 0 <= run < len(runs) else None

    def _phase_runs(self, phase: str, joint: int | None = None) -> list[int]:
        """Cycles recorded in each run of `phase` (one run per tuned joint), or of one joint's."""
        runs: list[int] = []
        previous = ""
        for r in self.log.references:
            if joint is not None and r.joint != joint:
                continue
            if r.phase == phase:
                if previous != phase:
                    runs.append(0)
                runs[-1] += 1
            previous = r.phase
        return runs

    async def true_response_matrix(self, joints: Any, omega: np.ndarray, *, frictionless: bool = False) -> np.ndarray:
        """The recorded driver's answer to the same question, exactly as recorded."""
        self._load()
        grid = np.asarray(omega, dtype=float)
        want = [int(j) for j in joints]
        for doc in self.log.truth_matrices:
            if (doc["joints"] == want and doc["frictionless"] == bool(frictionless) and len(doc["omega"]) == grid.size
                    and np.array_equal(doc["omega"], grid)):
                n = len(want)
                P = np.empty(len(doc["P_re"]), dtype=complex)  # re and im set apart: a −0.0 keeps its sign
                P.real, P.imag = doc["P_re"], doc["P_im"]
                return P.reshape(grid.size, n, n)
        raise NotImplementedError(
            f"replay: the log has no true response matrix of joints {want} on this frequency grid "
            f"({len(self.log.truth_matrices)} recorded)")

    async def true_response(self, joint: int, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The recorded driver's answer to the same question, exactly as recorded."""
        self._load()
        grid = np.asarray(omega, dtype=float)
        for doc in self.log.truths:
            if doc["joint"] == joint and len(doc["omega"]) == grid.size and np.array_equal(doc["omega"], grid):
                P = np.asarray(doc["P_re"], dtype=float) + 1j * np.asarray(doc["P_im"], dtype=float)
                dP = np.asarray(doc["dP_re"], dtype=float) + 1j * np.asarray(doc["dP_im"], dtype=float)
                return P, dP
        raise NotImplementedError(
            f"replay: the log has no true response of joint {joint} on this frequency grid "
            f"({len(self.log.truths)} recorded)"
        )

    @property
    def cycles(self) -> int:
        """How many recorded states have been served."""
        return self._cycle + 1
