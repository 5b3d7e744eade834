"""Designs chosen by their predicted together steps: the pieces `together_design.improve_together`
searches with (docs/method.md §11b).

The KC tuner places the loop tangent to the forbidden circle at ω̄ from P(jω̄) and dP/dω; at
joint i's effective plant P_eff,i (every other tuned PID closed) the loop it places is the loop
that runs together. Which ω̄ is best is decided as the single-joint automatic ω̄ decides it — by
the predicted step — but on the together step (`together_predict`: the PID's step on the
effective plant, under the engine's limits). `kc_candidates` scans ω̄; `SetSearch` predicts the
sets' together steps in batches, each with its setpoint weight by `pick_weights` (the lowest
predicted IAE with at most TOGETHER_OVERSHOOT of overshoot), and scores a set by Σ_i log IAE_i:
every joint's relative gain counts alike, and the robot's own predicted steps — which the
matrix cannot predict (TOGETHER_OVERSHOOT) — do not enter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from urtune.calibration import SURPLUS
from urtune.errors import DesignError
from urtune.method.steps import step_metrics
from urtune.method.together_predict import StepBatch, StepMatrix
from urtune.method.predict import scan_band, simplest_weights

__all__ = ["SearchSpec", "SetSearch", "EffectivePoints", "pick_weights", "kc_candidates", "kc_at", "surplus_ok",
           "TOGETHER_OVERSHOOT", "TOGETHER_WEIGHTS", "SEARCH_WEIGHTS", "OMEGA_POINTS", "SWEEPS", "IMPROVE", "REPAIRS", "SLOWER", "SACRIFICE",
           "FINALISTS"]

#: ω̄ points scanned per joint (log-spaced over the band, as the single-joint automatic ω̄;
#: 16 over 12.6–83 rad/s: 12.5 % apart).
OMEGA_POINTS = 16
#: Gauss–Seidel sweeps over the joints at most (a sweep that changes nothing ends the search).
SWEEPS = 3
#: A candidate whose own loop falls short together (the effective plant's notch, where the other
#: loops cross over, can cut into the circle away from the tangency at ω̄) is tried slowed by these.
SLOWER = (0.9, 0.8, 0.7)
#: No joint's predicted together IAE may grow by more than this over the set the search started
#: from: Σ log IAE trades joints against each other, the verdict judges each against the robot's
#: own (on the simulator's exact matrices 19 → 22 of 29 accepted joints beating it).
SACRIFICE = 0.03
#: Rounds of repair of the joints a candidate leaves short (`together_design.improve_together`).
REPAIRS = 2
#: A change is kept when it lowers Σ log IAE by at least log(1 + IMPROVE).
IMPROVE = 0.01
#: Per joint, this many of the feasible candidates (lowest predicted IAE of the joint's own
#: together step) are judged on the whole set's objective.
FINALISTS = 3
#: The setpoint weights the search predicts each candidate with (the final choice uses
#: `predict.choose_weights`' full grid).
#: The most overshoot a together step is predicted with: the lowest predicted IAE within it is
#: taken. Not relative to the robot's own predicted step, which the matrix cannot predict (its
#: diagonal's step is decided below the joint's lowest tone: on eight simulated arms predicted
#: 0.9–3.6× its IAE, with the truth's values at the measured points still up to 1.6×), but
#: within BEATS_OVERSHOOT of any step of the robot's own controller: its together overshoot on
#: those arms was 2.2–16 %.
TOGETHER_OVERSHOOT = 5.0
#: (c has no effect on a predicted step: the reference is constant from the first cycle.)
SEARCH_WEIGHTS: tuple[tuple[float, float], ...] = tuple((round(float(b), 2), 0.0) for b in np.linspace(0.0, 1.0, 11))
#: The weights the final choice is made over (`together_design.together_weights`).
TOGETHER_WEIGHTS: tuple[tuple[float, float], ...] = tuple((round(float(b), 2), 0.0) for b in np.linspace(0.0, 1.0, 21))


@dataclass(frozen=True)
class SearchSpec:
    """What the search needs of the tune: the KC keywords, the PID's period and filter, the
    together step (size, duration) and the engine's limits it runs under."""

    kc: dict[str, Any]
    period: float
    n_filter: float
    duration: float
    step: float
    velocity: float
    acceleration: float
    omega_min: float = 1.0


class EffectivePoints:
    """Joints' effective plants at single frequencies from the matrix's entries' pictures
    (`matrix.response`, smooth in ω: what a KC design needs, P and dP/dω), the matrix's
    responses remembered per ω̄ (a search asks for the same ω̄ again and again)."""

    def __init__(self, matrix: Any) -> None:
        self.matrix = matrix
        self._memo: dict[float, np.ndarray] = {}

    def at(self, i: int, gains: Sequence[tuple[float, float, float]], omega: float, period: float,
           n_filter: float) -> tuple[complex, complex]:
        """P_eff,i(jω̄) and dP_eff,i/dω with every other PID in `gains` closed; the slope by a
        central difference."""
        from urtune.method.together import controller_matrix, effective_plant

        h = 1e-4 * omega
        w = np.array([omega - h, omega, omega + h])
        if omega not in self._memo:
            self._memo[omega] = np.asarray(self.matrix.response(w))
        C = controller_matrix(gains, w, period=period, n_filter=n_filter)
        Pe = effective_plant(self._memo[omega], C, i)
        return complex(Pe[1]), complex((Pe[2] - Pe[0]) / (2 * h))


def pick_weights(rows: Sequence[dict[str, Any]], weights: Sequence[tuple[float, float]]) -> tuple[int, str]:
    """The weights of a together step: the lowest predicted IAE with at most TOGETHER_OVERSHOOT
    of predicted overshoot, else the least overshoot; within `TIE` the largest b (the simplest,
    c = 0 first)."""
    from urtune.calibration import TIE

    def simplest(ks: list[int], value: Any) -> int:
        return simplest_weights(ks, list(weights), value)

    ok = [k for k, r in enumerate(rows) if r["iae"] is not None and (r["overshoot_pct"] or 0.0) <= TOGETHER_OVERSHOOT + TIE]
    if ok:
        return simplest(ok, lambda k: rows[k]["iae"]), (f"lowest predicted IAE with at most {TOGETHER_OVERSHOOT:g} % "
                                                        "predicted overshoot")
    return (simplest(list(range(len(rows))), lambda k: rows[k]["overshoot_pct"] or 0.0),
            f"no weights keep the predicted overshoot within {TOGETHER_OVERSHOOT:g} %; the least overshoot")


class SetSearch:
    """Predicted together steps of sets of gains on one step matrix, batched (`StepBatch`) and
    cached (a joint's step depends on every joint's gains; the robot's own on none)."""

    def __init__(self, step_matrix: StepMatrix, spec: SearchSpec, weights: Sequence[tuple[float, float]] = SEARCH_WEIGHTS
                 ) -> None:
        self.spec, self.weights = spec, list(weights)
        self.batch = StepBatch(step_matrix, period=spec.period, n_filter=spec.n_filter, duration=spec.duration,
                               step=spec.step, v_limit=spec.velocity, a_limit=spec.acceleration)
        self._cache: dict[tuple[Any, ...], tuple[float, float, tuple[float, float]]] = {}
        self._own: dict[int, dict[str, Any]] = {}

    def own(self, i: int) -> dict[str, Any]:
        """The robot's own predicted unit step on joint i (metrics)."""
        if i not in self._own:
            self._own[i] = step_metrics(self.batch.t, self.batch.own(i), 1.0, 0.0)
        return self._own[i]

    def steps(self, requests: Sequence[tuple[Sequence[tuple[float, float, float]], int]]
              ) -> list[tuple[float, float, tuple[float, float]]]:
        """For each (gains, i): joint i's predicted together step with its weights chosen by
        `pick_weights` — (IAE, overshoot %, (b, c)), unit step. The missing ones are simulated
        in one batch."""
        keys = [(i,) + tuple(tuple(g) for g in gains) for gains, i in requests]
        todo = [(k, r) for k, r in zip(keys, requests) if k not in self._cache]
        todo = list({k: r for k, r in todo}.items())
        if todo:
            W = len(self.weights)
            plants = np.column_stack([self.batch.effective(gains, i) for _, (gains, i) in todo])
            cols = np.repeat(plants, W, axis=1)
            col_gains = [(float(gains[i][0]), float(gains[i][1]), float(gains[i][2])) for _, (gains, i) in todo
                         for _ in range(W)]
            Y = self.batch.pid_steps(cols, col_gains, self.weights * len(todo))
            for n_, (k, _) in enumerate(todo):
                rows = [step_metrics(self.batch.t, Y[:, n_ * W + q], 1.0, 0.0) for q in range(W)]
                j, _ = pick_weights(rows, self.weights)
                row = rows[j]
                self._cache[k] = (float(row["iae"]) if row["iae"] is not None else math.inf,
                                  float(row["overshoot_pct"] or 0.0), self.weights[j])
        return [self._cache[k] for k in keys]

    def objectives(self, sets: Sequence[Sequence[tuple[float, float, float]]]) -> list[float]:
        """Σ_i log IAE_i of each set's predicted together steps."""
        out = self.steps([(g, i) for g in sets for i in range(len(g))])
        k, res = 0, []
        for g in sets:
            res.append(float(sum(math.log(max(x[0], 1e-12)) for x in out[k:k + len(g)])))
            k += len(g)
        return res


def kc_candidates(points: EffectivePoints, i: int, gains: Sequence[tuple[float, float, float]], spec: SearchSpec,
                  band: tuple[float, float]) -> list[tuple[float, tuple[float, float, float]]]:
    """KC designs (as they will run) at joint i's effective plant over a log grid of ω̄ in the
    band (up to band top / 1.5 and 0.2·π/Ts, as the single-joint scan), non-degenerate ones
    only: [(ω̄, (Kp, Ti, Td))]."""

    wmin, wmax = scan_band(band, spec.omega_min, spec.period)
    out: list[tuple[float, tuple[float, float, float]]] = []
    if not wmin < wmax:
        return out
    for w in np.logspace(math.log10(wmin), math.log10(wmax), OMEGA_POINTS):
        g = kc_at(points, i, gains, float(w), spec)
        if g is not None:
            out.append((float(w), g))
    return out


def kc_at(points: EffectivePoints, i: int, gains: Sequence[tuple[float, float, float]], omega: float,
          spec: SearchSpec) -> tuple[float, float, float] | None:
    """Joint i's KC design (as it will run) at ω̄ on its effective plant, None when there is none."""
    from urtune.method.kc import _solve_design

    P, dP = points.at(i, gains, float(omega), spec.period, spec.n_filter)
    try:
        d = _solve_design(P, dP, float(omega), period=spec.period, alpha_max_deg=90.0, grid_deg=0.1, probe=False,
                          **spec.kc)
    except (DesignError, ArithmeticError, np.linalg.LinAlgError):
        return None
    if d.kp > 0 and d.ti > 0 and d.td >= 0 and math.isfinite(d.kp * d.ti * d.td):
        return (float(d.kp), float(d.ti), float(d.td))
    return None


def surplus_ok(m: Any, gm: float, pm: float) -> bool:
    """A redesigned loop's together margins with SURPLUS to spare (as the automatic ω̄ asks)."""
    g = m.gm if math.isfinite(m.gm) else math.inf
    p = m.pm_deg if math.isfinite(m.pm_deg) else 180.0
    return not math.isnan(m.gm) and not math.isnan(m.pm_deg) and g >= SURPLUS * gm and p >= SURPLUS * pm

