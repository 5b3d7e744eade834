"""Validation together: a step on each tuned joint in turn while the others hold their
reference, with every tuned PID running at once, against the robot's own controller doing
the same (every joint on it, the stepped one's command stepped).

As the single-joint validation does, the steps run travelling when the tests did (every
tuned joint at its own travel velocity, so Coulomb friction is a constant torque and the
loop is the one the joint survey measured). They are chained on legs, one step each, with
no stop between: a leg is the change of travel (a reversal over 2·TRAVEL_RAMP, or the
direction held as long), the settle (STEP_SETTLE) and the step's window (T); the next leg's
change begins where a window ends, so what follows a step (its fall back to the travel)
settles for 2·TRAVEL_RAMP + STEP_SETTLE before the next step starts, as long as a travel
reversal's does (a step that did not settle within its window: STEP_REST longer). The order:
the first joint's robot's own step (while the PIDs are computed), then every other joint's
pair — its PIDs' step, then its robot's own step on the mirrored leg (every joint reversed:
the two controllers compared under the same conditions, and the pair ends about where it
began) — and last the first joint's PIDs' step, its robot's own step's mirror. A PIDs' step
never follows its own joint's robot's own step: with every PID running, the whole set acts
on what that step leaves in the coupled joints (on the simulator's linear model the PIDs'
IAE read 10–14 % low right after it, 1–2 % in this order; docs/method.md §11d). Each pair's
first leg heads every joint back towards its start position (what is left over adds up:
the robot's own controller and the PIDs do not travel exactly alike), from wherever the arm
is — no return first (the identification leaves the arm within its envelope) unless a leg
would take a joint beyond EXCURSION_USE of its excursion limit (`pair_extent`), when the arm
stops and returns to the start pose first. At rest (v0 = 0, a linear plant) the step goes
up, rests, down and rests. Each step reports the stepped joint's IAE, overshoot and settling
(`step_metrics`, over its window) and the cross-talk: the largest |velocity| of the other
tuned joints per unit step.

The PIDs need not be known before the first leg: `together_steps_designing` computes them
while the robot's own controller runs the first step (off the control loop on a real-time
driver; a computation still running when that step ends waits at rest, spending no
excursion).

On a real robot, a set whose predicted together margins fail is not run (given the PIDs,
nothing moves; computed during the first step, the arm stops after it), and the result
says why.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence, TypeVar

import numpy as np

from urtune.calibration import BEATS_OVERSHOOT
from urtune.engine.arm_loop import ArmLoop, ArmTrace
from urtune.engine.arm_motion import LateRest, compute_at_rest, compute_while, return_all, travel_all
from urtune.engine.validation import step_profile
from urtune.method.pid import PID
from urtune.method.steps import PEAK_SMOOTHING, step_metrics
from urtune.spec import STEP_REST, STEP_SETTLE, TRAVEL_RAMP

__all__ = ["together_steps", "together_steps_designing", "planned_seconds", "planned_phases", "crosstalk",
           "pair_extent", "EXCURSION_USE", "GAP", "DRIFT"]

T = TypeVar("T")

#: The steps may take a joint at most this fraction of its excursion limit from the start pose.
EXCURSION_USE = 0.9
#: From the end of one step's window to the next step, travelling: the change of travel and the settle, s.
GAP = 2 * TRAVEL_RAMP + STEP_SETTLE
#: At rest: the rest after each step's profile, s.
REST_TAIL = 0.3


def planned_phases(joints: Sequence[int], step_duration: float, travelling: bool, *,
                   moving: bool = False) -> list[tuple[str, float]]:
    """The together steps' phases for these joints (0-based, in the order stepped) and their
    planned robot time, s: what `together_steps` runs when no leg needs a return first and
    every step settles within its window; `moving`: the chain starts from a travel."""
    if not joints:
        return []
    T = step_duration
    if not travelling:
        per = 3 * T + REST_TAIL
        head = joints[0] + 1
        out = [(f"together_default_j{head}", per)]
        for j in joints[1:]:
            out += [(f"together_pid_j{j + 1}", per), (f"together_default_j{j + 1}", per)]
        return out + [(f"together_pid_j{head}", per)]
    head = joints[0] + 1
    out = [(f"together_travel_j{head}", (2 * TRAVEL_RAMP if moving else TRAVEL_RAMP) + STEP_SETTLE),
           (f"together_default_j{head}", T)]
    for j in joints[1:]:
        out += [(f"together_travel_j{j + 1}", GAP), (f"together_pid_j{j + 1}", T),
                (f"together_reverse_j{j + 1}", GAP), (f"together_default_j{j + 1}", T)]
    return out + [(f"together_reverse_j{head}", GAP), (f"together_pid_j{head}", T),
                  (f"together_stop_j{head}", TRAVEL_RAMP)]


def planned_seconds(n: int, step_duration: float, travelling: bool, *, moving: bool = False) -> float:
    """Robot time of the together steps of n joints (the plan, for the budget and the ETA)."""
    return sum(d for _, d in planned_phases(list(range(n)), step_duration, travelling, moving=moving))


def crosstalk(y: np.ndarray, stepped: int, step: float, ts: float) -> tuple[float | None, int | None]:
    """The largest change of the other joints' velocity from its value at the step's start,
    per unit step, over the record (y: (N, n)), read from its PEAK_SMOOTHING moving average
    as the overshoot is (the raw record's peak is the noise's; what is left of the travel's
    settling at the start is not the step's), and which (matrix index); None with one joint."""
    others = [k for k in range(y.shape[1]) if k != stepped]
    if not others or step == 0 or y.shape[0] == 0:
        return None, None
    width = max(int(round(PEAK_SMOOTHING / ts)), 1)
    kernel = np.ones(width) / width
    smooth = np.column_stack([np.convolve(y[:, k], kernel, mode="valid") for k in others])
    peaks = np.max(np.abs(smooth - smooth[0]), axis=0) / abs(step)
    k = int(np.argmax(peaks))
    return float(peaks[k]), others[k]


async def _step(sess: ArmLoop, stepped: int, mode: str, pids: Sequence[PID | None] | None, v0: np.ndarray,
                step: float, duration: float, name: str) -> dict[str, Any]:
    """One step on matrix joint `stepped`: the robot's own controllers (pids None: commands
    v0 plus the step) or every tuned PID closing its loop round the robot's (references 0
    but the stepped joint's), relative to each joint's travel velocity; the metrics.
    Travelling, the phase is the step's window alone (what follows is the next leg's)."""
    n = sess.n_tuned
    travelling = bool(np.any(v0))
    sign = -1.0 if v0[stepped] < 0 else 1.0
    n1 = int(round(duration / sess.ts))
    if travelling:
        profile = sign * np.full(n1, step)
    else:
        profile = sign * step_profile(sess.spec.model_copy(update={"step": step, "step_duration": duration}),
                                      sess.ts, travelling=False)
    joint = sess.joints[stepped]
    trace: ArmTrace = sess.enter_arm(name, f"together step on joint {joint + 1}, {mode} controller"
                                     + (" (every tuned PID running)" if pids is not None else ""), step=step)
    assert sess.state is not None
    if pids is not None:  # the PIDs take over bumpless: their first command is the robot's (v0)
        y0 = sess.measured_all(sess.state, v0)
        for k, pid in enumerate(pids):
            if pid is not None:
                pid.reset(0.0, float(y0[k]), reference=0.0)
    zeros = np.zeros(n)
    for w in profile:
        assert sess.state is not None
        y = sess.measured_all(sess.state, v0)
        ref = zeros.copy()
        ref[stepped] = float(w)
        if pids is None:
            u = v0 + ref
        else:  # a joint without a PID (no design) stays on the robot's own controller
            u = v0 + np.array([float(ref[k]) if pid is None else pid.update(float(ref[k]), float(y[k]))
                               for k, pid in enumerate(pids)])
        await sess.cycle_all(u, ref, trace, y)
        if pids is not None:
            for k, pid in enumerate(pids):
                if pid is not None:
                    pid.track(float(sess.u_prev_all[k] - v0[k]))  # what was sent: the limits may have cut it
    if not travelling:
        for _ in range(int(round(REST_TAIL / sess.ts))):
            assert sess.state is not None
            await sess.cycle_all(zeros, zeros, trace, sess.measured_all(sess.state))
    t = np.asarray(trace.t[:n1])
    Y = trace.array("y")
    m = step_metrics(t, sign * Y[:n1, stepped], step, float(sess.noises[stepped]))
    x, k = crosstalk(Y[:n1], stepped, step, sess.ts)
    return {**m, "crosstalk": x, "crosstalk_joint": None if k is None else sess.joints[k] + 1}


def _beats(default: dict[str, Any], pid: dict[str, Any] | None) -> bool | None:
    if pid is None or default.get("iae") is None or pid.get("iae") is None:
        return None
    if default.get("overshoot_pct") is None or pid.get("overshoot_pct") is None:
        return None
    return bool(pid["iae"] < default["iae"] and pid["overshoot_pct"] <= default["overshoot_pct"] + BEATS_OVERSHOOT)


#: A joint this far from its start position (rad) starts its next pair's first leg back towards it;
#: nearer, in the direction its last pair started.
DRIFT = 0.01


def pair_extent(offsets: np.ndarray, now: np.ndarray, first: np.ndarray, speeds: np.ndarray, stepped: int,
                step: float, duration: float, *, mirror: bool = True) -> np.ndarray:
    """How far from its start position (|rad|) each joint gets over a pair of legs: from
    `offsets`, travelling in direction `now` (0: at rest), the first leg in direction `first`
    (the change of travel — from rest one ramp, a reversal 2·TRAVEL_RAMP that turns after
    2·TRAVEL_RAMP·v/π, or the direction held as long — the settle and the window, the stepped
    joint `step·T` further), the second its mirror (`mirror` False: one leg, then the stop)."""
    v, R = np.abs(speeds), TRAVEL_RAMP
    window = v * (STEP_SETTLE + duration)
    extra = np.zeros_like(v)
    extra[stepped] = abs(step) * duration
    at_rest = now == 0
    same = now == first
    gap = np.where(at_rest, first * v * R / 2, np.where(same, first * v * 2 * R, 0.0))
    turn = np.where(at_rest | same, 0.0, np.abs(offsets + now * v * 2 * R / np.pi))
    mid = offsets + gap + first * (window + extra)
    if not mirror:
        out: np.ndarray = np.max(np.stack([np.abs(offsets), turn, np.abs(mid + first * v * R / 2)]), axis=0)
        return out
    back = np.abs(mid + first * v * 2 * R / np.pi)  # the mirror's reversal turns after this
    end = mid - first * (window + extra)
    reach: np.ndarray = np.max(np.stack([np.abs(offsets), turn, np.abs(mid), back, np.abs(end)]), axis=0)
    return reach


class _Legs:
    """The travelling chain's state: each joint's travel speed and its direction now (0: at
    rest) and the direction its current pair started in."""

    def __init__(self, sess: ArmLoop, speed: np.ndarray, step: float, duration: float,
                 moving: np.ndarray | None = None) -> None:
        self.sess, self.speed, self.step, self.duration = sess, speed, step, duration
        now = np.zeros(sess.n_tuned) if moving is None else np.asarray(moving, dtype=float)
        self.direction = np.sign(now)  # each joint's direction now (0: at rest)
        self._start: np.ndarray | None = now if np.any(now) else None  # the travel the chain starts from
        self.pair = np.ones(sess.n_tuned)  # the current pair's first leg's directions
        self.extra = 0.0  # the next leg's settle beyond STEP_SETTLE
        self.limits = EXCURSION_USE * np.array([float(lim["excursion"]) for lim in sess.arm_limits])

    @property
    def velocity(self) -> np.ndarray:
        if self._start is not None:  # still the travel the chain was handed
            return self._start
        out: np.ndarray = self.direction * self.speed
        return out

    def _offsets(self) -> np.ndarray:
        s = self.sess.state
        assert s is not None
        return np.array([s.q[j] - self.sess.q0[j] for j in self.sess.joints])

    def _first(self, offsets: np.ndarray) -> np.ndarray:
        out: np.ndarray = np.where(offsets > DRIFT, -1.0, np.where(offsets < -DRIFT, 1.0, self.pair))
        return out

    async def stop(self, name: str) -> None:
        if np.any(self.direction):
            await travel_all(self.sess, self.velocity, np.zeros_like(self.speed), 0.0, name, TRAVEL_RAMP)
        self.rested()

    def rested(self) -> None:
        """The arm is at rest now (stopped, or a late design's wait)."""
        self.direction = np.zeros_like(self.direction)
        self._start = None

    async def into_pair(self, stepped: int, name: str) -> np.ndarray:
        """The change of travel before a pair's first step: each joint heading back towards
        its start position (`DRIFT`), the arm first stopped and returned to the start pose if
        the pair would take a joint beyond EXCURSION_USE of its limit; then the settle.
        Returns the leg's velocity."""
        offsets = self._offsets()
        first = self._first(offsets)
        if np.any(pair_extent(offsets, self.direction, first, self.speed, stepped, self.step, self.duration)
                  > self.limits):
            joint = self.sess.joints[stepped] + 1
            await self.stop(f"together_stop_j{joint}")
            await return_all(self.sess, f"together_return_j{joint}")
            first = np.ones(self.sess.n_tuned)
        self.pair = first
        return await self._leg(first, name)

    async def into_solo(self, direction: np.ndarray, stepped: int, name: str) -> np.ndarray:
        """The change of travel before a step with no mirror after it (the last): each joint in
        `direction`, the arm first stopped and returned if the leg would take a joint beyond
        EXCURSION_USE of its limit; then the settle."""
        if np.any(pair_extent(self._offsets(), self.direction, direction, self.speed, stepped, self.step,
                              self.duration, mirror=False) > self.limits):
            joint = self.sess.joints[stepped] + 1
            await self.stop(f"together_stop_j{joint}")
            await return_all(self.sess, f"together_return_j{joint}")
        self.pair = np.asarray(direction, dtype=float)
        return await self._leg(self.pair, name)

    async def into_mirror(self, name: str) -> np.ndarray:
        """The change of travel before a pair's second step: every joint the other way from its
        first (from rest, should a late design have stopped the arm), the settle."""
        return await self._leg(-self.pair, name)

    def after(self, metrics: dict[str, Any]) -> None:
        """A step that did not settle within its window: the next leg settles STEP_REST longer."""
        self.extra = STEP_REST if metrics.get("settling_time") is None else 0.0

    async def _leg(self, direction: np.ndarray, name: str) -> np.ndarray:
        start = self.velocity
        self.direction = np.asarray(direction, dtype=float)
        self._start = None
        ramp = TRAVEL_RAMP if not np.any(start) else 2 * TRAVEL_RAMP
        await travel_all(self.sess, start, self.velocity, STEP_SETTLE + self.extra, name, ramp)
        self.extra = 0.0
        return self.velocity


async def _sequence(sess: ArmLoop, stepped: Sequence[int], design: Callable[[], T] | None,
                    pids_of: Callable[[T | None], tuple[Sequence[PID | None], bool]], v0: np.ndarray, step: float,
                    duration: float, moving: np.ndarray | None = None) -> tuple[dict[str, Any], T | None]:
    """The steps (see the module) of the `stepped` joints (matrix indices) that get a PID, the
    chain starting from the travel `moving` (None: at rest): the first joint's robot's own
    step, the PIDs computed meanwhile (`design`, then `pids_of`: the PIDs and whether the set
    is predicted to hold; given, `design` None: `pids_of(None)` at once); every other joint's
    pair, its PIDs' step, then the robot's own, mirrored; last, the first joint's PIDs' step,
    its robot's own step's mirror. A joint whose PID turns out None has no steps (the first's
    robot's own step, run while computing, is left in the records)."""
    out: dict[str, Any] = {"step": step, "duration": duration, "travelling": [float(abs(x)) for x in v0],
                           "joints": [], "beats_default": 0}
    travelling = bool(np.any(v0))
    legs = _Legs(sess, np.abs(v0), step, duration, moving) if travelling else None
    if legs is None and moving is not None and np.any(moving):  # at rest from here on
        await travel_all(sess, moving, np.zeros(sess.n_tuned), 0.0, "together_stop", TRAVEL_RAMP)
    zeros = np.zeros(sess.n_tuned)
    value: T | None = None
    pids: Sequence[PID | None] | None = pids_of(None)[0] if design is None else None
    order = [i for i in stepped if pids is None or pids[i] is not None]
    defaults: dict[int, dict[str, Any]] = {}
    tuned: dict[int, dict[str, Any]] = {}

    def name(kind: str, i: int) -> str:
        return f"together_{kind}_j{sess.joints[i] + 1}"

    async def finish() -> None:
        if legs is not None:
            await legs.stop(name("stop", order[0] if order else stepped[0]))

    if not order:
        await finish()
        return out, value
    head = order[0]
    v = await legs.into_pair(head, name("travel", head)) if legs is not None else zeros
    if design is not None:  # the robot's own step while the PIDs are computed
        wait = LateRest(sess, "together_wait", "the design is late: the arm at rest until it is done")

        async def first(done: Callable[[], bool]) -> None:
            defaults[head] = await _step(sess, head, "default", None, v, step, duration, name("default", head))

        value = await compute_while(sess, design, first, wait)
        pids, holds = pids_of(value)
        if wait.stopped and legs is not None:
            legs.rested()
        if not holds and sess.info.has("real_robot"):
            out["skipped"] = ("together steps not run on the real robot: the set's predicted together margins fail "
                              "(the robot's own controller's first step ran while they were computed)")
            await finish()
            return out, value
        order = [i for i in order if pids[i] is not None]
    else:
        defaults[head] = await _step(sess, head, "default", None, v, step, duration, name("default", head))
    assert pids is not None
    head_direction = legs.pair.copy() if legs is not None else zeros
    if legs is not None:
        legs.after(defaults[head])
    for i in order:
        if i == head:
            continue
        v = await legs.into_pair(i, name("travel", i)) if legs is not None else zeros
        tuned[i] = await _step(sess, i, "pid", pids, v, step, duration, name("pid", i))
        if legs is not None:
            legs.after(tuned[i])
            v = await legs.into_mirror(name("reverse", i))
        defaults[i] = await _step(sess, i, "default", None, v, step, duration, name("default", i))
        if legs is not None:
            legs.after(defaults[i])
    if order and order[0] == head:  # the first joint's PIDs' step: its robot's own step's mirror
        v = await legs.into_solo(-head_direction, head, name("reverse", head)) if legs is not None else zeros
        tuned[head] = await _step(sess, head, "pid", pids, v, step, duration, name("pid", head))
    for i in sorted(order):
        beats = _beats(defaults[i], tuned[i])
        out["joints"].append({"joint": sess.joints[i] + 1, "default": defaults[i], "pid": tuned[i],
                              "beats_default": beats})
        out["beats_default"] += int(bool(beats))
    await finish()
    return out, value


async def together_steps(sess: ArmLoop, pids: Sequence[PID | None], v0: Sequence[float], *, step: float,
                         duration: float, holds: bool) -> dict[str, Any]:
    """The together validation (see the module): `pids` one per tuned joint (in the session's
    order; None: a joint without a design, on the robot's own controller and not stepped), `v0`
    each joint's travel velocity (0: at rest), `holds` whether the set's predicted together
    margins pass (a real robot runs nothing when they do not). Returns the arm result's
    `validation` section (urtune.results.TogetherValidation)."""
    v = np.asarray(v0, dtype=float)
    if len(pids) != sess.n_tuned or v.size != sess.n_tuned:
        raise ValueError(f"one PID and one travel velocity per tuned joint ({sess.n_tuned})")
    if not holds and sess.info.has("real_robot"):
        return {"step": step, "duration": duration, "travelling": [float(abs(x)) for x in v], "joints": [],
                "beats_default": 0,
                "skipped": "together steps not run on the real robot: the set's predicted together margins fail"}
    given = list(pids)
    out, _ = await _sequence(sess, [k for k, p in enumerate(given) if p is not None], None,
                             lambda _: (given, holds), v, step, duration)
    return out


async def together_steps_designing(sess: ArmLoop, stepped: Sequence[int], design: Callable[[], T],
                                   pids_of: Callable[[T], tuple[Sequence[PID | None], bool]], v0: Sequence[float], *,
                                   step: float, duration: float, moving: Sequence[float] | None = None
                                   ) -> tuple[dict[str, Any], T]:
    """The together validation with the PIDs not yet known: `design()` runs while the robot's
    own controller makes the first step (off the control loop on a real-time driver), then
    `pids_of(its value)` gives the PIDs (one per tuned joint, None where a joint has none:
    `stepped` are the candidates, in order) and whether the set is predicted to hold. The chain
    starts from the travel `moving` (per joint, rad/s; None: at rest) and ends at rest. Returns
    the `validation` section and the design's value."""
    v = np.asarray(v0, dtype=float)
    if v.size != sess.n_tuned:
        raise ValueError(f"one travel velocity per tuned joint ({sess.n_tuned})")
    now = None if moving is None else np.asarray(moving, dtype=float)
    if not stepped:
        if now is not None and np.any(now):
            await travel_all(sess, now, np.zeros(sess.n_tuned), 0.0, "together_stop", TRAVEL_RAMP)
        value = await compute_at_rest(sess, design, "together_wait", "computing the design: the arm at rest")
        return ({"step": step, "duration": duration, "travelling": [float(abs(x)) for x in v], "joints": [],
                 "beats_default": 0}, value)
    out, value = await _sequence(sess, list(stepped), design, pids_of, v, step, duration,  # type: ignore[arg-type]
                                 now)
    assert value is not None
    return out, value
