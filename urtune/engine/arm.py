"""The whole arm at one pose: `tune_arm(driver, specs)` tunes several joints together.

One run, every tuned joint at once (docs/method.md §8):

1. pre-roll at rest (every joint's baseline and noise);
2. positioning: every tuned joint moves (at up to POSITION_SPEED) to where its two test legs
   are centred on the start pose;
3. the survey leg: every joint travels one way at its travel velocity (friction a constant
   torque), settles, and the joint survey runs (`urtune.engine.joint_survey`): the n × n
   matrix P(jω) of the tuned joints, the untuned ones held;
4. the sine leg: the travel reverses and settles while the matrix is fitted and each
   joint's ω̄ chosen from its own entry's picture (distinct frequencies); then every joint's
   closed-loop sine at its own ω̄, all at once (`urtune.method.coupled_sine`);
5. the together stage (`together`, the caller's: together margins, redesign, together
   validation; `ArmHandoff`), straight on from the sines' travel — no stop, no return before
   it: its legs stay within the excursion envelope, returning first only when none fits —
   the identification and KC design of every joint computed while the robot's own controller
   makes its first step (off the loop on a real-time driver); then the one return to the
   start pose. Without a together stage: to rest, the post-roll while the designs are
   computed, the return.

The robot time is every cycle the driver ran, counted once (`ArmLoop.robot_time`). One
joint tuned alone, and the one-at-a-time path, stay `urtune.engine.experiment.tune`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Awaitable, Callable, Sequence

import numpy as np

from urtune.engine.arm_motion import (RETURN_SPEED, LateRest, compute_while, measure_baselines,
                                      planned_return_seconds, post_roll_all, return_all, travel_all)
from urtune.engine.together_steps import planned_phases as together_phases
from urtune.engine.arm_loop import ArmLoop, ArmTrace
from urtune.engine.driver import Driver
from urtune.engine.joint_survey import fit_joint_survey, run_joint_survey
from urtune.engine.session import Abort, EventSink
from urtune.errors import ConfigError, SafetyError
from urtune.method.coupled_sine import GRID, CouplingTerms, PairedSines, assign_omegas, half_gap, identify_paired_sines, plan_pairs
from urtune.method.joint_survey import MOTION, JointMultisine, MatrixPicture, plan_joint_multisine
from urtune.engine.assemble import version
from urtune.engine.guard import stop_on_abort, timing
from urtune.method.margins import loop_margins
from urtune.method.pid import pid_response
from urtune.method.pipeline import DesignOutcome, StepLimits, choose_test_omega, combine_slope, design_from_point
from urtune.method.predict import OmegaChoice
from urtune.method.survey import FrequencyPicture
from urtune.results import TuneResult
from urtune.spec import TRAVEL_RAMP, TRAVEL_SETTLE, TuneSpec

__all__ = ["tune_arm", "ArmHandoff", "JointOutcome", "arm_plan", "planned_arm_phases", "plan_arm_multisine",
           "POSITION_SPEED"]

#: The positioning moves (before the survey leg, and the return) go at most this fast, rad/s.
POSITION_SPEED = 0.1
#: The sine amplitudes are lowered so that every joint's predicted velocity deviation
#: (its own sine and the others', through the matrix) stays this far short of its travel:
#: three times the friction's smoothing velocity (5 mm/s), where it is within 0.5 % of constant.
REVERSAL_MARGIN = 0.015
#: The arm's travel velocity when the spec gives none: as fast as the excursion allows, up to
#: this (rad/s). Every joint shares the motion its test loop may have with the others'
#: references reaching it, so the arm needs more room to move than one joint does.
ARM_OFFSET = 0.04
#: The joint survey's planned own motion per joint, as a fraction of the room to a reversal
#: (the others' references reach a coupled joint too: up to 3–4× its own on the sim).
SURVEY_SHARE = 0.4
#: The paired sines' phase, s: their settle and a window that resolves every pair twice over.
SINE_SECONDS = 3.5
#: At most this many joints' sines at once: the others' loops are open meanwhile (their
#: commands the travel alone), so each batch shares the room to a reversal among fewer.
BATCH = 3
#: The sine phase aborts when a joint's |e| exceeds this many times the sum of the amplitudes.
MAX_SENSITIVITY = 6.0


@dataclass(frozen=True)
class JointOutcome:
    """One tuned joint's part of the arm run: where it sits in the set, its ω̄ and how it was
    chosen, the pipeline's outcome (point, KC design, prediction, weights, error bound) on
    its own entry's picture, and how the coupling entered its sine test."""

    index: int  # position among the tuned joints
    joint: int  # 0-based joint index
    spec: TuneSpec
    omega: float
    choice: OmegaChoice | None
    outcome: DesignOutcome
    coupling: CouplingTerms
    amplitude: float

    @property
    def point(self) -> Any:
        return self.outcome.point

    @property
    def design(self) -> Any:
        return self.outcome.design


@dataclass
class ArmHandoff:
    """What the together stage is given: the measured matrix, the session — the arm where the
    identification left it, within its excursion envelope, still travelling at `velocity`
    (per tuned joint, rad/s; zeros: at rest) — and `identify`, the identification and alone
    design of every joint (a pure computation: the stage runs it while the arm does something
    useful, and sets `outcomes` to its answer). The stage leaves the arm at rest, returned to
    the start pose as the spec asks: the arm tune's one return."""

    session: ArmLoop
    matrix: MatrixPicture
    specs: tuple[TuneSpec, ...]
    identify: Callable[[], list[JointOutcome]]
    velocity: np.ndarray
    outcomes: tuple[JointOutcome, ...] | None = None


#: The together stage: given the hand-off, it moves the arm (the together validation, the
#: return), sets the hand-off's `outcomes`, and returns the arm section's further fields and,
#: per joint, a verdict to replace the alone one (None: keep it) — see `tune_arm`.
Together = Callable[[ArmHandoff], Awaitable[tuple[dict[str, Any], list[dict[str, Any] | None]]]]


@dataclass
class _Legs:
    """The travel plan per joint: direction, velocity, where the survey leg starts (rad from
    the start pose, signed) and how long the positioning holds its speed."""

    direction: np.ndarray
    v0: np.ndarray
    start: np.ndarray
    hold: float
    v_position: np.ndarray
    extent: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _direction(info: Any, q: float, j: int) -> float:
    lo, hi = info.limits.position_lower, info.limits.position_upper
    if len(lo) != info.n_joints or len(hi) != info.n_joints:
        return 1.0
    return 1.0 if hi[j] - q >= q - lo[j] else -1.0


def arm_plan(specs: Sequence[TuneSpec], info: Any, q0: Sequence[float], ms: JointMultisine,
             sine_seconds: float) -> _Legs:
    """Where every joint travels: the survey leg (+v0: settle, survey) and the sine leg (−v0:
    settle, sines) centred on the start pose by a positioning move first."""
    n = len(specs)
    d = np.array([_direction(info, q0[s.joint_index], s.joint_index) for s in specs])
    v = travel_speeds(specs, info, ms, sine_seconds)
    v0 = d * v
    # displacements along each joint's direction (a symmetric reversal ramp moves it nowhere)
    l1, l2 = _leg_lengths(specs, ms, sine_seconds)
    leg1, leg2 = v * l1, v * l2
    # the survey's fitted window centred on the start pose (the plant changes with the pose
    # along the way: centred, its first-order change averages out), unless the sine leg then
    # leaves the room; then the two legs centred together
    centred = -v * (TRAVEL_SETTLE + ms.lead_in + ms.base_period * ms.periods / 2)
    room = 0.9 * np.array([s.limits.max_excursion for s in specs])
    ends = np.stack([centred, centred + leg1, centred + leg1 - leg2])
    lo = np.minimum(0.0, leg1 - leg2)
    hi = np.maximum(leg1, leg1 - leg2)
    start = np.where(np.abs(ends).max(axis=0) <= room, centred, -(lo + hi) / 2)
    vp = np.minimum(POSITION_SPEED, 0.5 * np.array([min(s.limits.max_velocity, info.limits.velocity[s.joint_index])
                                                   for s in specs]))
    # positioning: ramp to −vp (TRAVEL_RAMP), hold, reverse to +v0 over 2·TRAVEL_RAMP
    ramps = -vp * TRAVEL_RAMP / 2 + (v - vp) * TRAVEL_RAMP
    need = np.where(start < 0, (-start + ramps) / vp, 0.0)  # hold at −vp for this long
    hold = float(max(need.max(initial=0.0), 0.0))
    # one hold for every joint: each at its own speed so that all arrive together
    vpos = np.where(hold > 0, np.clip((-start + v * TRAVEL_RAMP) / (hold + 1.5 * TRAVEL_RAMP), 0.0, vp), 0.0)
    extent = np.maximum(np.abs(start), np.maximum(np.abs(start + leg1), np.abs(start + leg1 - leg2)))
    return _Legs(d, v0, d * start, hold, d * vpos, extent + 0.0 * np.ones(n))


def _leg_lengths(specs: Sequence[TuneSpec], ms: JointMultisine, sine_seconds: float) -> tuple[float, float]:
    """The survey leg's and the sine leg's durations at their travel velocity, s."""
    reverse = max(s.reverse_settle for s in specs)
    return TRAVEL_SETTLE + ms.duration, reverse + sine_seconds + TRAVEL_RAMP / 2


def travel_speeds(specs: Sequence[TuneSpec], info: Any, ms: JointMultisine, sine_seconds: float) -> np.ndarray:
    """Each joint's travel velocity: the spec's offset when given (0 on a linear plant), else
    ARM_OFFSET, lowered so that both legs centred together fit in 90 % of the excursion."""
    l1, l2 = _leg_lengths(specs, ms, sine_seconds)
    reach = max(l1, l2) / 2  # the legs centred together reach half the longer one each way (per rad/s)
    out = []
    for s in specs:
        if s.offset is not None or info.has("linear"):
            out.append(s.travel_velocity(info))
            continue
        fit = 0.85 * s.limits.max_excursion / reach  # 90 % of the room, less the tests' own swing
        out.append(min(ARM_OFFSET, fit))
    return np.array(out)


def _tones_of(w: float) -> tuple[float, float]:
    d = half_gap(w)
    return (w - d, w + d)


def _distinct_omegas(choices: Sequence[OmegaChoice], pictures: Sequence[FrequencyPicture],
                     joints: Sequence[int]) -> tuple[list[float], list[str]]:
    """Each joint's ω̄ on the paired sines' grid (`assign_omegas`), nearest its own choice,
    within the band its picture supports; a move says so."""
    bands = [(p.band[0] + GRID, p.band[1] / 1.5) for p in pictures]  # each pair's lower tone inside its band
    got = assign_omegas([c.omega for c in choices], bands)
    notes = [f"joint {joints[k] + 1}: ω̄ {c.omega:.4g} → {w:.4g} rad/s (the sines run at once: each pair on "
             f"a {GRID:g} rad/s grid, no two tones on one point)" for k, (c, w) in enumerate(zip(choices, got))
             if abs(w - c.omega) > 0.5 * GRID]
    return got, notes


def _batches(matrix: MatrixPicture, n: int) -> list[list[int]]:
    """The joints' sines in batches of at most BATCH, the most coupled pairs apart: each
    joint, in order of its strongest coupling, into the batch whose members it is least
    coupled to (|P_im·P_mi|/|P_ii·P_mm| at 25 rad/s), while the batch has room."""
    if n <= BATCH:
        return [list(range(n))]
    nb = math.ceil(n / BATCH)
    size = math.ceil(n / nb)
    P = matrix.response(25.0)[0]
    d = np.abs(np.diag(P))
    c = np.abs(P * P.T) / np.outer(d, d)
    np.fill_diagonal(c, 0.0)
    order = sorted(range(n), key=lambda k: -float(c[k].max()))
    out: list[list[int]] = [[] for _ in range(nb)]
    for k in order:
        room = [b for b in out if len(b) < size]
        best = min(room, key=lambda b: (max((float(c[k, m]) for m in b), default=0.0), len(b)))
        best.append(k)
    return [sorted(b) for b in out if b]


def _sine_amplitudes(specs: Sequence[TuneSpec], matrix: MatrixPicture, omegas: Sequence[float],
                     v0: np.ndarray, seconds: float, ts: float, batch: Sequence[int] | None = None
                     ) -> tuple[np.ndarray, list[str]]:
    """Each joint's tone amplitude: half its spec amplitude (its pair then peaks at it), all
    lowered alike so that no joint's predicted velocity deviation — Σ over every joint's two
    tones of |T_im(ω)|·a_m·sin(ω·t + ∠T_im(ω)) over the sine phase, T = I − (I + C·P)⁻¹ from
    the matrix — comes closer than REVERSAL_MARGIN to its travel velocity (it would reverse,
    and friction with it)."""
    n = len(specs)
    batch = list(range(n)) if batch is None else list(batch)
    a = np.array([specs[m].amplitude / 2 for m in batch])
    C = np.zeros(n)
    C[batch] = [specs[m].test_gain for m in batch]  # the other joints' loops are open meanwhile
    notes: list[str] = []
    if not np.any(v0):
        return a, notes
    tones = [w for om in omegas for w in _tones_of(float(om))]
    owner = [m for m in batch for _ in range(2)]
    T = np.empty((n, len(tones)), dtype=complex)
    for k, (w, m) in enumerate(zip(tones, owner)):
        P = matrix.response(w)[0]
        T[:, k] = (np.linalg.inv(np.eye(n) + P * C[None, :]) @ P * C[None, :])[:, m]  # y = (I + PC)⁻¹PC·w
    t = np.arange(int(round(seconds / ts))) * ts
    arg = np.outer(t, tones)
    amp = np.repeat(a, 2)
    dev = np.array([float(np.max(np.abs(np.sin(arg + np.angle(T[i])) @ (np.abs(T[i]) * amp)))) for i in range(n)])
    room = np.abs(v0) - REVERSAL_MARGIN
    scale = float(np.min(np.divide(room, dev, out=np.full(n, np.inf), where=dev > 0)))
    if scale < 1.0:
        scale = max(scale, 0.2)
        a = a * scale
        notes.append(f"sine amplitudes lowered ×{scale:.2f} so that no joint reverses (their coupled motion "
                     "predicted from the joint survey's matrix)")
    return a, notes


async def _run_sines(sess: ArmLoop, v: np.ndarray, sines: PairedSines, batch: Sequence[int]) -> ArmTrace:
    """The batch's closed-loop pairs of sines at once, every tuned joint travelling at v (the
    others' loops open: their commands the travel alone)."""
    C = np.zeros(sess.n_tuned)
    C[list(batch)] = [sess.specs[m].test_gain for m in batch]
    W = np.zeros((int(round(sines.seconds / sess.ts)), sess.n_tuned))
    W[:, list(batch)] = sines.samples(sess.ts)
    e_max = MAX_SENSITIVITY * 2 * float(np.sum(sines.amplitude))
    trace = sess.enter_arm("arm_sines", "closed-loop sine pairs at once: " + ", ".join(
        f"joint {sess.joints[m] + 1} 2×{a:.3g} rad/s at {w:.4g}±{d:.3g} rad/s"
        for m, a, w, d in zip(batch, sines.amplitude, sines.omega, sines.delta)),
        samples=int(W.shape[0]), omegas=sines.omega.tolist(), joints=[sess.joints[m] + 1 for m in batch])
    limited = sess.limited
    for n in range(W.shape[0]):
        assert sess.state is not None
        y = sess.measured_all(sess.state, v)
        e = W[n] - y
        if float(np.max(np.abs(e))) > e_max:
            k = int(np.argmax(np.abs(e)))
            raise Abort(f"the test loops amplify the sines: joint {sess.joints[k] + 1}'s |e| {abs(e[k]):.3g} rad/s > "
                        f"{MAX_SENSITIVITY:g}·ΣA: unstable or nearly so together; lower --test-gain")
        await sess.cycle_all(v + C * e, W[n], trace, y)
        if sess.limited != limited:
            raise Abort(f"a test command hit the {sess.last_limit} limit, so u ≠ C·e and the sine tests would be "
                        "invalid; lower --test-gain or --amplitude")
    return trace


def _design_joint(k: int, sess: ArmLoop, matrix: MatrixPicture, sines: ArmTrace, pairs: PairedSines,
                  batch: Sequence[int], choices: Sequence[OmegaChoice | None]) -> JointOutcome:
    """Joint k's identification (the paired sines, the coupling out) and the single-joint
    pipeline's design on its own entry's picture (`urtune.method.pipeline.design_from_point`)."""
    spec = sess.specs[k]
    j = sess.joints[k]
    t = np.asarray(sines.t)
    cols = list(batch)
    W = sines.array("w")[:, cols]
    E = W - sines.array("y")[:, cols]
    q = sines.array("q")[:, k]
    i = cols.index(k)
    loop = np.zeros(sess.n_tuned)
    loop[cols] = [sess.specs[m].test_gain for m in cols]
    win = (t - t[0]) >= pairs.settle
    at_k = int(np.argmin(np.abs(q[win] - sess.q0[j])))  # where the joint passes its start pose
    at = at_k / max(int(win.sum()) - 1, 1)
    picture = matrix.picture(k, k)
    assert picture is not None
    fp, terms = identify_paired_sines(t, W, E, i, pairs, [sess.specs[m].test_gain for m in cols], matrix, at=at,
                                      matrix_index=k, loop_gains=loop)
    fp = combine_slope(fp, picture)
    lim = sess.arm_limits[k]
    outcome = design_from_point(spec, fp, sess.ts, picture, StepLimits(lim["velocity"], lim["acceleration"]))
    return JointOutcome(k, j, spec, float(pairs.omega[i]), choices[k], outcome, terms, float(pairs.amplitude[i]))


async def _truth(driver: Driver, sess: ArmLoop, matrix: MatrixPicture, outcomes: Sequence[JointOutcome]
                 ) -> tuple[list[dict[str, Any] | None], dict[str, Any] | None]:
    """The simulator's exact answer: per joint its own entry (the tuned joints travelling,
    the others held) at ω̄ and the loop with its PID alone; for the arm the true matrix on
    the measured grid in both variants and the measured one's errors."""
    if not driver.info.has("truth"):
        return [None] * len(outcomes), None
    try:
        held = await driver.true_response_matrix(sess.joints, matrix.omega)
        free = await driver.true_response_matrix(sess.joints, matrix.omega, frictionless=True)
    except NotImplementedError:
        return [None] * len(outcomes), None
    rel = np.divide(np.abs(matrix.P - held), np.abs(held), out=np.full(held.shape, np.inf), where=np.abs(held) > 0)
    n = matrix.n
    diag = np.einsum("fii->fi", np.abs(held))
    kept = np.array([[matrix.pictures[i][m] is not None and True for m in range(n)] for i in range(n)])
    arm_truth = {
        "omega": matrix.omega.tolist(),
        "P_re": held.real.tolist(), "P_im": held.imag.tolist(),
        "P_frictionless_re": free.real.tolist(), "P_frictionless_im": free.imag.tolist(),
        "P_rel_error": rel.tolist(),
        "diagonal_rel_error_median": float(np.median(np.einsum("fii->fi", rel))),
        "coupled_rel_error": [float(x) for x in rel[(np.abs(held) >= 0.1 * diag[:, :, None])
                                                     & ~np.eye(n, dtype=bool)[None] & kept[None]]],
    }
    per: list[dict[str, Any] | None] = []
    ts = sess.ts
    grid = np.unique(np.concatenate([np.logspace(-1, math.log10(0.98 * math.pi / ts), 800),
                                     [o.omega for o in outcomes]]))
    for o in outcomes:
        h = 1e-3
        Pw = await driver.true_response_matrix(sess.joints, np.array([o.omega - h, o.omega, o.omega + h]))
        P, dP = complex(Pw[1, o.index, o.index]), complex((Pw[2, o.index, o.index] - Pw[0, o.index, o.index]) / (2 * h))
        row: dict[str, Any] = {"P": {"re": P.real, "im": P.imag}, "dP": {"re": dP.real, "im": dP.imag},
                               "omega_bar": o.omega}
        if o.design is not None:
            Pg = (await driver.true_response_matrix(sess.joints, grid))[:, o.index, o.index]
            Cg, _ = pid_response(o.design.kp, o.design.ti, o.design.td, grid, period=ts, n_filter=o.spec.n_filter)
            L = Pg * Cg
            row.update(loop_margins(grid, L).to_dict())
            row.update(omega=grid.tolist(), L_re=L.real.tolist(), L_im=L.imag.tolist())
        row["P_rel_error"] = abs(o.point.P - P) / abs(P)
        row["dP_rel_error"] = abs(o.point.dP - dP) / abs(dP)
        row["bound_covers_P"] = row["P_rel_error"] <= o.outcome.bound["P_rel"]
        row["bound_covers_dP"] = row["dP_rel_error"] <= o.outcome.bound["dP_rel"]
        per.append(row)
    return per, arm_truth


def planned_arm_phases(specs: Sequence[TuneSpec], info: Any, *, together: bool = True) -> list[tuple[str, float]]:
    """The arm's phases in order and their planned robot time, s (the progress display's
    plan): what `tune_arm` runs, with the together stage's steps when `together` (the CLI's
    tune) and the spec steps, every joint designed, and no leg needing a return first."""
    n = len(specs)
    spec = specs[0]
    ms = plan_arm_multisine(specs, info)
    legs = arm_plan(specs, info, [0.0] * info.n_joints, ms, SINE_SECONDS)
    reverse = max(s.reverse_settle for s in specs)
    phases: list[tuple[str, float]] = [("pre_roll", max(round(spec.pre_roll / info.period), 2) * info.period)]
    if legs.hold > 0:
        phases += [("position", TRAVEL_RAMP + legs.hold), ("travel_out", 2 * TRAVEL_RAMP + TRAVEL_SETTLE)]
    else:
        phases.append(("travel_out", TRAVEL_RAMP + TRAVEL_SETTLE))
    phases += [("joint_survey", ms.duration), ("travel_back", 2 * TRAVEL_RAMP + reverse)]
    for b in range(1 if n <= BATCH else math.ceil(n / BATCH)):
        if b > 0:
            phases.append(("travel_turn", 2 * TRAVEL_RAMP + reverse))
        phases.append(("arm_sines", SINE_SECONDS))
    travelling = any(s.travel_velocity(info) for s in specs)
    end = float(np.max(np.abs(legs.start + legs.v0 * (TRAVEL_SETTLE + ms.duration))))  # the survey leg's end
    if together and spec.step > 0:  # straight on from the sines' travel
        phases += together_phases([s.joint_index for s in specs], spec.step_duration, travelling,
                                  moving=bool(np.any(legs.v0)))
    else:
        phases += [("travel_end", TRAVEL_RAMP)] + ([] if together else [("post_roll", spec.post_roll)])
    if spec.return_to_start:
        name = "together_return" if together else "return"
        speed = min(RETURN_SPEED, 0.5 * min(s.limits.max_velocity for s in specs),
                    min(s.envelope(info).return_speed for s in specs))
        phases.append((name, planned_return_seconds(end, speed)))
    return [(name, round(sec, 6)) for name, sec in phases]


def plan_arm_multisine(specs: Sequence[TuneSpec], info: Any) -> JointMultisine:
    """The joint survey's multisine `tune_arm` plays: each joint's motion a share of the room
    its travel leaves to a reversal (`SURVEY_SHARE`), or MOTION."""
    n = len(specs)
    ts = info.period
    gain = float(specs[0].test_gain)
    accel = min(min(s.limits.max_acceleration, info.limits.acceleration[s.joint_index]) for s in specs)
    ms = plan_joint_multisine(n, ts, MOTION, controller_gain=gain, max_rate=0.5 * accel)
    speeds = travel_speeds(specs, info, ms, SINE_SECONDS)
    if np.all(speeds > 0):
        motion = np.maximum(SURVEY_SHARE * (speeds - REVERSAL_MARGIN), 0.2 * MOTION)
        ms = plan_joint_multisine(n, ts, motion, controller_gain=gain, max_rate=0.5 * accel)
    return ms


def _check_specs(specs: Sequence[TuneSpec], info: Any) -> None:
    joints = [s.joint_index for s in specs]
    if len(specs) < 2:
        raise ConfigError("the arm path tunes two joints or more at one pose (one joint: urtune.tune)")
    if len(set(joints)) != len(joints):
        raise ConfigError(f"--joint: every joint once (got {', '.join(str(j + 1) for j in joints)})")
    if len({s.test_gain for s in specs}) != 1:
        raise ConfigError("--test-gain: the joints tuned together share one test gain")
    for s in specs:
        s.check_against(info)
        if not s.survey:
            raise ConfigError("the arm path needs the joint survey (survey = true); --one-at-a-time tunes without it")
        if not s.auto_omega:
            raise ConfigError("the arm path chooses every joint's ω̄ from the joint survey (omega = auto); "
                              "--one-at-a-time runs a given ω̄")


async def tune_arm(driver: Driver, specs: Sequence[TuneSpec], *, events: EventSink | None = None,
                   on_abort: Callable[[dict[str, Any]], None] | None = None,
                   together: Together | None = None) -> list[TuneResult]:
    """Tune several joints of one robot together at its current pose (see the module); one
    TuneResult per joint, each with the `arm` section they share."""
    specs = list(specs)
    info = driver.info
    _check_specs(specs, info)
    sess = ArmLoop(driver, specs, events)
    n = len(specs)
    ts = sess.ts
    sine_seconds = SINE_SECONDS
    ms = plan_arm_multisine(specs, info)
    for s in specs:  # as the single path does: a recorder keeps each spec, a replay runs them again
        sess.emit("info", "spec", spec=s.model_dump(mode="json"))
    sess.emit("info", "arm", joints=[j + 1 for j in sess.joints])
    notes: list[str] = []
    found: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    verdicts: list[dict[str, Any] | None] = [None] * n

    def sections() -> dict[str, Any]:
        return {"arm": {"records": {k: v.to_dict() for k, v in sess.arm_traces.items()},
                        "robot_time": sess.robot_time(), "notes": notes,
                        **({"matrix": found["matrix"].to_dict()} if "matrix" in found else {})}}

    async with stop_on_abort(sess, on_abort, sections):
        await sess.first()
        legs = arm_plan(specs, info, sess.q0, ms, sine_seconds)
        worst = float(np.max(legs.extent / np.array([s.limits.max_excursion for s in specs])))
        if worst > 0.9:
            raise SafetyError(f"experiment refused before motion: the arm's test legs reach {worst:.0%} of the excursion "
                              "limit (at most 90 %); raise --max-excursion or lower --offset")
        await measure_baselines(sess)
        v0 = legs.v0
        if legs.hold > 0:
            await travel_all(sess, np.zeros(n), -legs.v_position, legs.hold, "position", TRAVEL_RAMP)
            settle = await travel_all(sess, -legs.v_position, v0, TRAVEL_SETTLE, "travel_out", 2 * TRAVEL_RAMP)
        else:
            settle = await travel_all(sess, np.zeros(n), v0, TRAVEL_SETTLE, "travel_out", TRAVEL_RAMP)
        survey = await run_joint_survey(sess, v0, ms)
        dev = np.abs(survey.array("y")).max(axis=0)
        close = [f"joint {sess.joints[k] + 1} ({dev[k]:.3g} rad/s of {abs(v0[k]):.3g})" for k in range(n)
                 if v0[k] and dev[k] > abs(v0[k]) - REVERSAL_MARGIN]
        if close:
            notes.append("joint survey: the others' references moved " + ", ".join(close) + " close to a reversal, "
                         "where friction is no longer constant: its entries may be biased (a larger --offset, or a "
                         "lower --amplitude)")

        def fit_and_choose() -> tuple[MatrixPicture, list[OmegaChoice]]:
            mp = fit_joint_survey(sess, settle, survey, v0, ms)
            chosen = []
            for k, s in enumerate(specs):
                pic = mp.picture(k, k)
                assert pic is not None
                chosen.append(choose_test_omega(s, pic, ts))
            return mp, chosen

        reverse = max(s.reverse_settle for s in specs)
        matrix, choices = await compute_while(
            sess, fit_and_choose,
            lambda done: travel_all(sess, v0, -v0, reverse, "travel_back", 2 * TRAVEL_RAMP, until=done))
        found["matrix"] = matrix
        diag_pics = [matrix.picture(k, k) for k in range(n)]
        batches = _batches(matrix, n)
        runs: list[tuple[list[int], PairedSines, ArmTrace]] = []
        v = -v0
        for b, batch in enumerate(batches):
            picks, moved = _distinct_omegas([choices[k] for k in batch],
                                            [p for p in (diag_pics[k] for k in batch) if p is not None],
                                            [sess.joints[k] for k in batch])
            notes += moved
            for k, o in zip(batch, picks):
                sess.emit("info", "omega", joint=sess.joints[k] + 1, omega=o, reason=choices[k].reason)
            amps, lowered = _sine_amplitudes(specs, matrix, picks, v0, sine_seconds, ts, batch)
            notes += [f"joints {', '.join(str(sess.joints[k] + 1) for k in batch)}: {x}" for x in lowered]
            pairs = plan_pairs(picks, amps, sine_seconds)
            if b > 0:  # each batch on a leg of its own: reverse and settle first
                await travel_all(sess, v, -v, reverse, "travel_turn", 2 * TRAVEL_RAMP)
                v = -v
            runs.append((batch, pairs, await _run_sines(sess, v, pairs, batch)))
        where = {k: r for r in runs for k in r[0]}

        def identify_and_design() -> list[JointOutcome]:
            return [_design_joint(k, sess, matrix, where[k][2], where[k][1], where[k][0], choices) for k in range(n)]

        if together is not None:  # the stage goes on from the sines' travel; it computes the designs
            handoff = ArmHandoff(sess, matrix, tuple(specs), identify_and_design, v.copy())
            extra, verdicts = await together(handoff)
            if handoff.outcomes is None:
                raise RuntimeError("the together stage left the joints' designs uncomputed")
            outcomes = list(handoff.outcomes)
        else:
            await travel_all(sess, v, np.zeros(n), 0.0, "travel_end", TRAVEL_RAMP)

            async def post_roll(done: Callable[[], bool]) -> None:
                await post_roll_all(sess)

            outcomes = await compute_while(sess, identify_and_design, post_roll, LateRest(
                sess, "design", "identification and KC design of every joint; the arm at rest"))
            if specs[0].return_to_start:
                await return_all(sess)
        sess.phase = "done"
        await sess.stop()
    truths, arm_truth = await _truth(driver, sess, matrix, outcomes)
    robot = sess.robot_time()
    arm: dict[str, Any] = {
        "joints": [j + 1 for j in sess.joints],
        "matrix": matrix.to_dict(),
        "multisine": ms.to_dict(),
        "sines": {"omega": [o.omega for o in outcomes], "delta": [float(where[o.index][1].delta[0]) for o in outcomes],
                  "amplitude": [o.amplitude for o in outcomes], "seconds": sine_seconds,
                  "settle": runs[0][1].settle, "fade": runs[0][1].fade,
                  "batches": [[sess.joints[k] + 1 for k in r[0]] for r in runs],
                  "coupling": [o.coupling.to_dict() for o in outcomes]},
        "robot_time": robot,
        "baselines": sess.baselines.tolist(), "noise_std": sess.noises.tolist(),
        "records": {name: tr.to_dict() for name, tr in sess.arm_traces.items()},
        "notes": notes,
        **({"truth": arm_truth} if arm_truth is not None else {}),
        **extra,
    }
    found_timing = timing(sess, driver)
    results = [_joint_result(sess, o, matrix, ms, truth, verdict, arm, robot["total"], found_timing, notes)
               for o, truth, verdict in zip(outcomes, truths, verdicts)]
    if sess.taps is not None:
        for r in results:
            sess.taps.result(r.model_dump(mode="json"))
    return results


def _pid_run_together(pid: dict[str, Any] | None, joint: int, arm: dict[str, Any]) -> dict[str, Any] | None:
    """The joint's PID as it runs with the others (the together stage's: slowed by κ, or
    redesigned at its effective plant, and its setpoint weights chosen for the together step):
    the gains the verdict judged and export writes. The KC fields (α, L, the circle) stay those
    of the alone design; `predicted` is the running PID's margins on the joint's own entry of
    the matrix."""
    rows = {r["joint"]: r for r in (arm.get("together") or {}).get("joints", [])}
    row = rows.get(joint + 1)
    if pid is None or row is None or all(float(row.get(k, pid[k])) == float(pid[k]) for k in ("kp", "ti", "td", "b", "c")):
        return pid
    kp, ti, td = float(row["kp"]), float(row["ti"]), float(row["td"])
    slowed = f"slowed by κ = {row['scale']:g}" if row.get("scale", 1.0) != 1.0 else ""
    how = (f"redesigned by KC at its effective plant (every other tuned PID closed) at ω̄ = {row['omega']:.4g} rad/s"
           + (f", {slowed}" if slowed else "") if row.get("omega") is not None
           else slowed or "its setpoint weights chosen for the together step")
    notes = [*pid.get("notes", []), f"{how} so that it holds with every tuned PID running (alone: Kp {pid['kp']:.4g}, "
             f"Ti {pid['ti']:.4g} s, Td {pid['td']:.4g} s, b {pid['b']:g}); the KC fields describe that alone design"]
    out = {**pid, "kp": kp, "ti": ti, "td": td, "ki": kp / ti, "kd": kp * td, "b": float(row["b"]),
           "c": float(row["c"]), "notes": notes}
    if pid.get("predicted") is not None and row.get("alone") is not None:
        out["predicted"] = {k: row["alone"].get(k) for k in pid["predicted"]}  # the slowed PID on its own entry
    return out


def _joint_result(sess: ArmLoop, o: JointOutcome, matrix: MatrixPicture, ms: JointMultisine,
                  truth: dict[str, Any] | None, verdict: dict[str, Any] | None, arm: dict[str, Any],
                  motion: float, found_timing: dict[str, Any], notes: list[str]) -> TuneResult:
    """Joint o's TuneResult: the single-joint schema, its records the joint's columns of the
    arm's traces, its survey its own entry of the matrix, and the arm section."""
    k = o.index
    spec = o.spec
    picture = matrix.picture(k, k)
    assert isinstance(picture, FrequencyPicture)
    ident = o.outcome.identification()
    ident["coupling"] = o.coupling.to_dict()
    if verdict is None:
        verdict = o.outcome.verdict(spec)
    records: dict[str, Any] = {}
    for name, tr in sess.arm_traces.items():
        records["sine" if name == "arm_sines" else name] = tr.column(k)
    sine = records.get("sine")
    if sine is not None:
        sine["e"] = (np.asarray(sine["w"]) - np.asarray(sine["y"])).tolist()
    own_ms = {"omega": ms.omega[k].tolist(), "amplitude": ms.amplitude[k].tolist(), "phase": ms.phase[k].tolist(),
              "base_period": ms.base_period, "periods": ms.periods}
    data: dict[str, Any] = dict(
        urtune_version=version(),
        spec=spec.model_dump(mode="json"),
        driver=sess.info.to_dict(),
        joint=o.joint + 1,
        joint_name=sess.info.joint_names[o.joint],
        start_pose=list(sess.q0),
        baseline={"velocity": float(sess.baselines[k]), "noise_std": float(sess.noises[k])},
        omega=o.omega,
        identification=ident,
        pid=_pid_run_together(o.outcome.pid, o.joint, arm),
        verdict=verdict,
        motion_time=motion,
        survey={"multisine": own_ms, "picture": picture.to_dict()},
        omega_choice=o.choice.to_dict() if o.choice is not None else None,
        truth=truth,
        records=records,
        events=sess.events,
        notes=[x for x in notes if not x.startswith("joint ") or x.startswith(f"joint {o.joint + 1}:")],
        arm=arm,
    )
    if found_timing:
        data["timing"] = found_timing
    return TuneResult.model_validate(data)
