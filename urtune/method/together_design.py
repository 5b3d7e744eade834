"""Designs that hold together: each joint's KC design judged with every other tuned PID
running, and where it fails, redesigned until the set meets the specification in both views.

The views of joint i's loop, each of which must meet the specification (docs/method.md §11):

- **held** — the other joints held still, as a single-joint test sees them: the joint's own
  survey picture (`FrequencyPicture`) when it has one, margins exactly as the single-joint
  verdict predicts them (`predicted_margins`);
- **alone, the others moving** — the matrix's diagonal P_ii, the other PIDs not running;
- **together** — the other tuned joints moving under their PIDs, as the joint survey sees
  them: the measured matrix with the other loops closed (`together.effective_plant`).

The design runs in three stages (`design_arm`):

1. `hold_together` slows each failing joint's KC design by a factor κ: Kp·κ, Ti/κ, Td/κ — for
   the ideal PID C(jω) → κ·C(jω/κ), the same loop shape the tangency gave, at a crossover κ
   times lower. From κ = 1 every joint that falls short is lowered one step at a time, together,
   until every joint meets the specification in every view and the set is stable; then each κ
   is raised back, one joint and one step at a time, as far as the set still holds
   (`_least_detuning`). This holds, and loses to the robot's own controller together.
2. `improve_together` redoes joints' KC designs at their effective plants, ω̄ scanned and chosen
   by the predicted together steps (`together_search`, `together_predict`), where every view
   still holds and the set's predicted steps gain. (KC at the effective plant gives the
   near-integrators an earlier attempt found only at low ω̄: on the simulator's paper pose the
   shoulder's is Kp 0.02–0.25 at 14–16 rad/s and Kp 3.8, 0.63× the robot's own IAE, at 22.)
3. `together_weights` chooses each joint's setpoint weight b for its together step.

docs/method.md §11b has the numbers of what was tried.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from urtune.method.margins import Margins
from urtune.method.predict import predicted_margins
from urtune.method.together import TogetherMargins, together_margins

__all__ = ["JointDesign", "MarginSpec", "Views", "ArmDesign", "hold_together", "design_arm", "margin_target",
           "MatrixLike", "together_weights", "improve_together", "search_spec", "SCALES", "BAND_POINTS"]

#: Points of the log grid the measured band is sampled on for the margins.
BAND_POINTS = 600

#: The factors κ the redesign may slow a joint's KC design by, largest first.
SCALES: tuple[float, ...] = (1.0, 0.95, 0.9, 0.85, 0.8, 0.75, 0.7, 0.65, 0.6, 0.55, 0.5, 0.45, 0.4, 0.35, 0.3, 0.25)


class MatrixLike(Protocol):
    """What the together design needs of the measured matrix (urtune.method.joint_survey.MatrixPicture)."""

    @property
    def joints(self) -> tuple[int, ...]: ...

    @property
    def band(self) -> tuple[float, float]: ...

    def response(self, omega: Any) -> np.ndarray: ...


class PictureLike(Protocol):
    """What the held view needs of a single-joint picture (urtune.method.survey.FrequencyPicture)."""

    @property
    def band(self) -> tuple[float, float]: ...

    def response(self, omega: Any) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class JointDesign:
    """One joint's design as the single-joint pipeline made it: the PID (ISA form, setpoint
    weights b, c) and, when it ran, the joint's own survey picture (the held view)."""

    joint: int  # 0-based joint index
    kp: float
    ti: float
    td: float
    b: float = 1.0
    c: float = 0.0
    picture: PictureLike | None = None

    def scaled(self, kappa: float) -> "JointDesign":
        """The design slowed by κ: Kp·κ, Ti/κ, Td/κ (the ideal PID's C(jω) becomes κ·C(jω/κ),
        the same loop shape at a crossover κ times lower); b raised to 1 when κ < 1 (the
        slower loop overshoots less, and b < 1 would only slow it further)."""
        if kappa == 1.0:
            return self
        return replace(self, kp=self.kp * kappa, ti=self.ti / kappa, td=self.td / kappa, b=1.0)

    @property
    def gains(self) -> tuple[float, float, float]:
        return (self.kp, self.ti, self.td)


@dataclass(frozen=True)
class MarginSpec:
    """What every view must meet: GM ≥ gm, PM ≥ pm_deg, Ms ≤ ms (the design target; the
    verdict then allows its tolerance below it), and the PID's period and filter."""

    gm: float
    pm_deg: float
    ms: float
    period: float
    n_filter: float

    def slack(self, m: Margins | None) -> float:
        """The margins' least surplus over the target, relative (negative: short by that
        much; None margins: 1, nothing to meet; not certified on the band: −inf)."""
        if m is None:
            return 1.0
        if math.isnan(m.pm_deg) or math.isnan(m.gm):
            return -math.inf
        pm = m.pm_deg if math.isfinite(m.pm_deg) else 180.0
        return min(m.gm / self.gm - 1.0, pm / self.pm_deg - 1.0, 1.0 - m.ms / self.ms)

    def shortfall(self, m: Margins | None) -> float:
        """How far the margins fall short, relative (0: all met)."""
        return max(-self.slack(m), 0.0)


@dataclass(frozen=True)
class Views:
    """A joint's margins in each view: held (None without its own picture), alone with the
    others moving (the matrix diagonal, their PIDs open) and together."""

    held: Margins | None
    moving: Margins
    together: Margins

    def to_dict(self) -> dict[str, Any]:
        return {"held": None if self.held is None else self.held.to_dict(), "moving": self.moving.to_dict(),
                "together": self.together.to_dict()}


@dataclass(frozen=True)
class ArmDesign:
    """The set of designs that hold together, and how they were found."""

    designs: tuple[JointDesign, ...]  # final, in the matrix's joint order
    scales: tuple[float, ...]  # κ per joint (1: the alone design kept)
    views: tuple[Views, ...]  # final margins per joint
    margins: TogetherMargins  # final: alone/together per joint, the set's stability and disk margin
    before: TogetherMargins  # the alone designs run together
    holds: bool  # every joint meets the target in both views and the set is stable
    spec: MarginSpec
    notes: tuple[str, ...] = field(default_factory=tuple)
    pm_spread: tuple[float, ...] | None = None  # together PM's standard deviation under the matrix's noise, °
    omegas: tuple[float | None, ...] | None = None  # ω̄ of each joint's KC design at its effective plant (None: kept)
    predicted: tuple[dict[str, Any] | None, ...] | None = None  # each joint's predicted together steps

    @property
    def changed(self) -> tuple[int, ...]:
        """0-based indices of the joints whose design was scaled."""
        return tuple(d.joint for d, k in zip(self.designs, self.scales) if k != 1.0)

    def to_dict(self) -> dict[str, Any]:
        """The arm result's `together` section (urtune.results.TogetherMargins)."""
        joints: list[dict[str, Any]] = []
        for d, k, v, before in zip(self.designs, self.scales, self.views, self.before.together):
            row: dict[str, Any] = {"joint": d.joint + 1, "alone": v.moving.to_dict(), "together": v.together.to_dict(),
                                   "certified": not math.isnan(v.together.pm_deg), "scale": k,
                                   "kp": d.kp, "ti": d.ti, "td": d.td, "b": d.b, "c": d.c, "before": before.to_dict()}
            if v.held is not None:
                row["held"] = v.held.to_dict()
            k_ = len(joints)
            if self.pm_spread is not None:
                sd = self.pm_spread[k_]
                row["together_pm_se"] = sd if math.isfinite(sd) else None
            if self.omegas is not None and self.omegas[k_] is not None:
                row["omega"] = self.omegas[k_]
            if self.predicted is not None and self.predicted[k_] is not None:
                row["predicted"] = self.predicted[k_]
            joints.append(row)
        return {"band": list(self.margins.band), "holds": self.holds, "joints": joints,
                "stability": self.margins.stability.to_dict(),
                "disk": None if self.margins.disk is None else self.margins.disk.to_dict(), "notes": list(self.notes)}


def _held(design: JointDesign, spec: MarginSpec) -> Margins | None:
    if design.picture is None:
        return None
    return predicted_margins(design.picture, design.kp, design.ti, design.td, spec.period,  # type: ignore[arg-type]
                             spec.n_filter)


def _evaluate(omega: np.ndarray, P: np.ndarray, designs: Sequence[JointDesign], spec: MarginSpec,
              disk: bool = False) -> tuple[TogetherMargins, list[Views], list[float], float]:
    """Margins of the set in every view, each joint's shortfall (worst view) and the set's
    (1 when it is not stable)."""
    tm = together_margins(omega, P, [d.gains for d in designs], period=spec.period, n_filter=spec.n_filter,
                          joints=[d.joint for d in designs], disk=disk)
    views = [Views(_held(d, spec), a, t) for d, a, t in zip(designs, tm.alone, tm.together)]
    short = [max(spec.shortfall(v.held), spec.shortfall(v.moving), spec.shortfall(v.together)) for v in views]
    unstable = 0.0 if tm.stability.stable else 1.0
    return tm, views, short, unstable


def hold_together(omega: np.ndarray, P: np.ndarray, designs: Sequence[JointDesign], spec: MarginSpec
                  ) -> ArmDesign:
    """Judge the alone designs together on the measured matrix P (sampled on `omega`, the
    measured band; joints in `designs` order) and slow the failing ones until every joint
    meets `spec` in every view and the set is stable (see the module docstring)."""
    designs = tuple(designs)
    if P.shape[1:] != (len(designs), len(designs)):
        raise ValueError(f"the matrix is {P.shape[1]}×{P.shape[2]} but {len(designs)} designs are given")
    n = len(designs)
    before, views, short, unstable = _evaluate(omega, P, designs, spec, disk=True)

    def worst(sh: list[float], un: float) -> float:
        return max(max(sh, default=0.0), un)

    def worst_slack(slack: list[float], un: float) -> float:
        return worst([max(-x, 0.0) for x in slack], un)

    notes: list[str] = []
    held: dict[tuple[int, int], Margins | None] = {}

    def at(k: tuple[int, ...]) -> tuple[list[float], float]:
        scaled = [d.scaled(SCALES[i]) for d, i in zip(designs, k)]
        for j, (d, i) in enumerate(zip(scaled, k)):
            if (j, i) not in held:
                held[(j, i)] = _held(d, spec)
        tm = together_margins(omega, P, [d.gains for d in scaled], period=spec.period, n_filter=spec.n_filter,
                              disk=False)
        slack = [min(spec.slack(held[(j, i)]), spec.slack(a), spec.slack(t))
                 for j, (i, a, t) in enumerate(zip(k, tm.alone, tm.together))]
        return slack, (0.0 if tm.stability.stable else 1.0)

    kappa = tuple([0] * n)
    if worst(short, unstable) > 0.0:
        kappa = _least_detuning(at, n, [s > 0 for s in short], worst_slack)
    final = tuple(d.scaled(SCALES[i]) for d, i in zip(designs, kappa))
    tm, views, short, unstable = _evaluate(omega, P, final, spec, disk=True)
    holds = bool(worst(short, unstable) <= 0.0)
    scales = tuple(SCALES[i] for i in kappa)
    if any(k != 1.0 for k in scales):
        notes.append("scaled to hold together: " + ", ".join(
            f"joint {d.joint + 1} slowed ×{k:g}" for d, k in zip(designs, scales) if k != 1.0))
    if not holds:
        notes.append(f"no scaling down to ×{SCALES[-1]:g} makes the set meet the target together: "
                     + ", ".join(f"joint {d.joint + 1} " + (f"{s:.0%} short" if math.isfinite(s) else
                                                             "not certified on the measured band")
                                 for d, s in zip(designs, short) if s > 0)
                     + ("" if not unstable else "; the set is not stable"))
    return ArmDesign(final, scales, tuple(views), tm, before, holds, spec, tuple(notes))


Evaluate = Callable[[tuple[int, ...]], tuple[list[float], float]]  # scales → (slack per joint, unstable)


def _least_detuning(at: Evaluate, n: int, failing: list[bool], worst: Callable[[list[float], float], float]
                    ) -> tuple[int, ...]:
    """Scales (indices into SCALES) that make the set hold with little detuning: every joint
    that falls short lowered one step at a time, together, until none does (a joint stops as
    soon as it meets the target; a joint not certified on the band — its crossover below it —
    is not lowered further; an unstable set with no joint short lowers them all); then each
    joint raised back while the set still holds (`_raise_back`). Without a set that holds, the
    one with the least worst shortfall."""
    k = tuple([0] * n)
    best: tuple[float, tuple[int, ...]] = (math.inf, k)
    while True:
        slack, un = at(k)
        w = worst(slack, un)
        if w < best[0]:
            best = (w, k)
        if w <= 0.0:
            return _raise_back(at, k, worst)
        short = [j for j in range(n) if slack[j] < 0.0]
        movable = [j for j in short if math.isfinite(slack[j]) and k[j] + 1 < len(SCALES)]
        if not short and un:
            movable = [j for j in range(n) if k[j] + 1 < len(SCALES)]
        if not movable:
            return best[1]
        k = tuple(k[j] + 1 if j in movable else k[j] for j in range(n))


def _raise_back(at: Evaluate, k: tuple[int, ...], worst: Callable[[list[float], float], float]
                ) -> tuple[int, ...]:
    """Raise single joints' scales one step at a time while the set holds; among the raises
    that hold, the one that leaves the set the most slack (the smallest over the joints)."""
    while True:
        options = []
        for j in range(len(k)):
            if k[j] > 0:
                trial = k[:j] + (k[j] - 1,) + k[j + 1:]
                slack, un = at(trial)
                if worst(slack, un) <= 0.0:
                    options.append((-min(slack), j, trial))
        if not options:
            return k
        k = min(options)[2]


def margin_target(spec: Any, period: float) -> MarginSpec:
    """The design target for a TuneSpec: its GM and PM, and the Ms the automatic ω̄ asks for
    (AUTO_MS_FACTOR × the forbidden circle's), with the PID's period and filter."""
    from urtune.calibration import AUTO_MS_FACTOR
    from urtune.method.verdict import _circle_ms

    return MarginSpec(float(spec.gm), float(spec.pm), AUTO_MS_FACTOR * _circle_ms(spec.gm, spec.pm), period,
                      float(spec.n_filter))


def design_arm(matrix: MatrixLike, designs: Sequence[JointDesign], spec: Any, period: float,
               limits: tuple[float, float] | None = None, points: int = BAND_POINTS) -> ArmDesign:
    """The entry point of an arm tune: `hold_together` on the measured matrix sampled over its
    band (`together.sample_matrix`; the designs in any order; the result in the matrix's joint
    order), then, given the engine's (velocity, acceleration) limits and a step to validate
    with, `improve_together` (each joint's KC design redone at its effective plant where the
    predicted together steps gain) and `together_weights` for the together steps."""
    from urtune.method.together import sample_matrix, together_pm_spread

    by_joint = {d.joint: d for d in designs}
    missing = [j + 1 for j in matrix.joints if j not in by_joint]
    if missing:
        raise ValueError(f"no design for joint(s) {missing} of the matrix")
    w, P = sample_matrix(matrix, points)
    target = margin_target(spec, period)
    arm = hold_together(w, P, [by_joint[j] for j in matrix.joints], target)
    if limits is not None and float(spec.step or 0.0) > 0:
        fixed = None if spec.b is None else [(float(spec.b), float(spec.c))]
        arm = improve_together(w, P, matrix, arm, search_spec(spec, period, *limits), fixed,
                               alone=[by_joint[j] for j in matrix.joints])
    spread = together_pm_spread(matrix, [d.gains for d in arm.designs], period=period, n_filter=float(spec.n_filter))
    if spread is not None:
        arm = replace(arm, pm_spread=tuple(spread))
    if limits is not None:
        arm = together_weights(matrix, arm, spec, period, *limits)
    return arm


def search_spec(spec: Any, period: float, velocity: float, acceleration: float) -> Any:
    """The search's settings from a TuneSpec (`together_search.SearchSpec`)."""
    from urtune.method.pipeline import kc_options
    from urtune.method.together_search import SearchSpec

    return SearchSpec(kc_options(spec), period, float(spec.n_filter), float(spec.step_duration),
                      float(spec.step or 0.05), velocity, acceleration, float(spec.auto_omega_min()))


def improve_together(omega: np.ndarray, P: np.ndarray, matrix: MatrixLike, arm: ArmDesign, sspec: Any,
                     weights: Sequence[tuple[float, float]] | None = None,
                     alone: Sequence[JointDesign] | None = None) -> ArmDesign:
    """Each joint's KC design redone at its effective plant where that improves the set's
    predicted together steps (`together_search`; `alone`: the designs before any scaling, in
    the matrix's order — the reference of the objective and what a scaled joint is slowed from).

    Each sweep proposes, per joint, its best candidate against the set as the sweep found it —
    KC designs at its effective plant over a scan of ω̄ — and then takes the proposals best
    first, each judged again against the set the earlier ones left. A candidate that leaves
    other joints short of the target is **repaired** (`REPAIRS` rounds): a redesigned joint's
    KC design redone at its own ω̄ on its new effective plant (the tangency restored), a scaled
    one slowed one step further. A candidate is kept only if then every joint meets the target
    in every view with the set stable (the candidate's together GM and PM with SURPLUS to
    spare) — or, while the set does not hold, if it lowers the set's worst shortfall — and it
    lowers the objective (`SetSearch.objectives`) by IMPROVE with no joint's predicted together
    step slower than before the search by more than SACRIFICE. A redesigned joint's PID is the KC
    design at its effective plant as the set was when it joined (later changes move that plant a
    little; the margins of the final set are what is checked: restoring every tangency on the
    final set — Gauss–Seidel at fixed ω̄ — predicted 3 % slower steps on the coupled 2×2 test
    plant). The setpoint weights are left to
    `together_weights`; the search predicts with SEARCH_WEIGHTS, or `weights` when the spec
    fixes them."""
    from urtune.method.together_predict import StepMatrix
    from urtune.method.together_search import (FINALISTS, IMPROVE, REPAIRS, SACRIFICE, SEARCH_WEIGHTS, SLOWER,
                                               SWEEPS, EffectivePoints, SetSearch, kc_at, kc_candidates, surplus_ok)

    spec = arm.spec
    base = list(alone) if alone is not None else list(arm.designs)
    search = SetSearch(StepMatrix(matrix), sspec, SEARCH_WEIGHTS if weights is None else weights)
    points = EffectivePoints(matrix)
    n = len(arm.designs)
    band = (float(omega[0]), float(omega[-1]))
    gain_drop = math.log(1 + IMPROVE)

    @dataclass
    class State:
        designs: list[JointDesign]
        omegas: list[float | None]  # ω̄ of a redesigned joint's KC design at its effective plant
        kappas: list[int]  # index into SCALES of a scaled (not redesigned) joint

        def copy(self) -> "State":
            return State(list(self.designs), list(self.omegas), list(self.kappas))

        def gains(self) -> list[tuple[float, float, float]]:
            return [d.gains for d in self.designs]

    def shortfalls(st: State) -> tuple[list[float], float, TogetherMargins]:
        tm, _, short, unstable = _evaluate(omega, P, st.designs, spec)
        return short, unstable, tm

    def admissible(st: State, J: int, limit: float) -> float | None:
        """The state's worst shortfall after repairing the joints other than J it leaves
        short (None: J itself short or without its surplus, or still worse than `limit`)."""
        for _ in range(REPAIRS + 1):
            short, unstable, tm = shortfalls(st)
            worst = max(max(short), unstable)
            if short[J] > 0.0 or (worst <= 0.0 and not surplus_ok(tm.together[J], spec.gm, spec.pm_deg)):
                return None
            if worst <= limit + 1e-12:
                return worst
            bad = [K for K in range(n) if K != J and short[K] > 0.0]
            if not bad:
                return None  # the set is unstable with every joint meeting the target: no repair
            for K in bad:
                w = st.omegas[K]
                if w is not None:
                    g = kc_at(points, K, st.gains(), w, sspec)
                    if g is None:
                        return None
                    k = SCALES[st.kappas[K]]
                    st.designs[K] = replace(st.designs[K], kp=g[0] * k, ti=g[1] / k, td=g[2] / k)
                elif st.kappas[K] + 1 < len(SCALES):
                    st.kappas[K] += 1
                    st.designs[K] = replace(base[K].scaled(SCALES[st.kappas[K]]), b=st.designs[K].b, c=st.designs[K].c)
                else:
                    return None
        return None

    cur = State(list(arm.designs), [None] * n, [SCALES.index(k) if k in SCALES else 0 for k in arm.scales])
    short0, unstable0, _ = shortfalls(cur)
    cur_short = max(max(short0), unstable0)
    cur_obj = search.objectives([cur.gains()])[0]
    start = cur.copy()
    start_iae = [x[0] for x in search.steps([(start.gains(), i) for i in range(n)])]

    def no_joint_worse(st: State) -> bool:
        """No joint's predicted together step slower than the search found it (by SACRIFICE):
        the objective trades joints against each other, the verdict judges each alone."""
        return all(x[0] <= (1 + SACRIFICE) * b
                   for x, b in zip(search.steps([(st.gains(), i) for i in range(n)]), start_iae))
    for _sweep in range(SWEEPS):
        # every joint's best candidate against the set as the sweep found it ...
        proposals: list[tuple[float, float, int, float, int, JointDesign]] = []
        for J in range(n):
            trials = []
            for w, g in kc_candidates(points, J, cur.gains(), sspec, band):
                st = cur.copy()
                st.designs[J] = replace(cur.designs[J], kp=g[0], ti=g[1], td=g[2])
                st.omegas[J], st.kappas[J] = w, 0
                trials.append(st)
            if not trials:
                continue
            own = search.steps([(st.gains(), J) for st in trials])
            ranked = [st for _, st in sorted(zip([o[0] for o in own], trials), key=lambda c: c[0])]
            kept = []
            for st in ranked:
                for kappa in (1.0,) + SLOWER:  # a candidate short on its own loop, slowed as the alone designs are
                    trial = st.copy()
                    trial.designs[J] = replace(st.designs[J].scaled(kappa), b=st.designs[J].b, c=st.designs[J].c)
                    trial.kappas[J] = SCALES.index(kappa)
                    short = admissible(trial, J, cur_short)
                    if short is not None:
                        kept.append((short, trial))
                        break
                    if shortfalls(trial)[0][J] <= 0.0:
                        break  # not J's own loop: slowing it does not help
                if len(kept) == FINALISTS:
                    break
            if not kept:
                continue
            objs = search.objectives([st.gains() for _, st in kept])
            options = [(short, obj, st) for (short, st), obj in zip(kept, objs)
                       if (short < cur_short - 1e-12 or obj < cur_obj - gain_drop) and no_joint_worse(st)]
            if options:
                short, obj, st = min(options, key=lambda o: (o[0], o[1]))
                proposals.append((short, obj, J, float(st.omegas[J]), st.kappas[J], st.designs[J]))  # type: ignore[arg-type]
        # ... taken best first, each again against the set as the others left it
        changed = False
        for _, _, J, w, k, d in sorted(proposals, key=lambda p: (p[0], p[1])):
            st = cur.copy()
            st.designs[J], st.omegas[J], st.kappas[J] = d, w, k
            short = admissible(st, J, cur_short)
            if short is None:
                continue
            obj = search.objectives([st.gains()])[0]
            if (short < cur_short - 1e-12 or obj < cur_obj - gain_drop) and no_joint_worse(st):
                cur, cur_short, cur_obj, changed = st, short, obj, True
        if not changed:
            break
    if cur.designs == start.designs:
        return arm
    final = tuple(cur.designs)
    tm, views, shorts, unstable = _evaluate(omega, P, final, spec, disk=True)
    holds = bool(max(max(shorts, default=0.0), unstable) <= 0.0)
    scales = tuple(SCALES[k] for k in cur.kappas)
    before = start_iae
    after = [x[0] for x in search.steps([(cur.gains(), i) for i in range(n)])]
    mean = math.exp(sum(math.log(a / b) for a, b in zip(after, before)) / n)
    notes = [x for x in arm.notes if not x.startswith("no scaling down") or not holds]
    notes = [x for x in notes if not x.startswith("scaled to hold together")]
    slowed = [(d, k) for d, k, w in zip(final, scales, cur.omegas) if k != 1.0 and w is None]
    if slowed:
        notes.insert(0, "scaled to hold together: " + ", ".join(f"joint {d.joint + 1} slowed ×{k:g}" for d, k in slowed))
    notes.append("redesigned at the effective plant (KC with the other tuned PIDs closed, ω̄ chosen by the "
                 "predicted together steps): " + ", ".join(
                     f"joint {d.joint + 1} at ω̄ = {w:.3g} rad/s" + (f", slowed ×{k:g}" if k != 1.0 else "")
                     for d, w, k in zip(final, cur.omegas, scales) if w is not None)
                 + f"; predicted together IAE ×{mean:.2f} (geometric mean over the joints)")
    return replace(arm, designs=final, scales=scales, views=tuple(views), margins=tm, holds=holds,
                   notes=tuple(notes), omegas=tuple(cur.omegas))


def together_weights(matrix: MatrixLike, arm: ArmDesign, spec: Any, period: float, velocity: float,
                     acceleration: float) -> ArmDesign:
    """Each joint's setpoint weight b chosen for its together step (`together_search.pick_weights`:
    the lowest predicted IAE with at most TOGETHER_OVERSHOOT of predicted overshoot, over b ∈
    {0, 0.05, …, 1}, c = 0), on the step as it runs together (`together_predict`: the PIDs' step
    on the joint's effective plant, every other PID closed, under the engine's limits). b and c
    shape only the response to the reference, so every margin stays as designed. A spec that
    gives b keeps it. Each joint's predicted steps are recorded, the robot's own beside them
    (on P_ii: every joint on it, as it really runs; reported, not used: see TOGETHER_OVERSHOOT)."""
    from urtune.method.steps import step_metrics
    from urtune.method.together_predict import StepBatch, StepMatrix
    from urtune.method.together_search import TOGETHER_WEIGHTS, pick_weights

    gains = [d.gains for d in arm.designs]
    step = float(spec.step or 0.05)
    batch = StepBatch(StepMatrix(matrix), period=period, n_filter=float(spec.n_filter),
                      duration=float(spec.step_duration), step=step, v_limit=velocity, a_limit=acceleration)
    out = []
    predicted: list[dict[str, Any] | None] = []
    notes = list(arm.notes)
    for i, d in enumerate(arm.designs):
        weights = list(TOGETHER_WEIGHTS) if spec.b is None else [(d.b, d.c)]
        Y = batch.pid_steps(np.repeat(batch.effective(gains, i)[:, None], len(weights), axis=1), [d.gains] * len(weights),
                            weights)
        rows = [step_metrics(batch.t, Y[:, k], 1.0, 0.0) for k in range(len(weights))]
        k, why = pick_weights(rows, weights) if spec.b is None else (0, "the spec's weights")
        b, c = weights[k]
        predicted.append({"b": float(b), "c": float(c), "reason": why,
                          "default": _scaled(step_metrics(batch.t, batch.own(i), 1.0, 0.0), step),
                          "pid": _scaled(rows[k], step)})
        if spec.b is None and (b, c) != (d.b, d.c):
            notes.append(f"joint {d.joint + 1}: setpoint weights b = {b:g}, c = {c:g} for the together step ({why})")
        out.append(replace(d, b=float(b), c=float(c)))
    return replace(arm, designs=tuple(out), notes=tuple(notes), predicted=tuple(predicted))


def _scaled(m: dict[str, Any], step: float) -> dict[str, Any]:
    """A unit step's predicted metrics for the step size (the IAE scales, the rest do not)."""
    return {"iae": None if m.get("iae") is None else float(m["iae"]) * abs(step),
            "overshoot_pct": m.get("overshoot_pct"), "settling_time": m.get("settling_time")}
