"""The calibrated coefficients, in one place: every number the method was tuned on.

Each constant says what it was calibrated on and which figures of docs/benchmarks.md depend
on it: change one and those figures must be measured again ("the grid" is the 144-case
grid of docs/benchmarks.md § "Tuning quality over a grid": 4 poses × 3 payloads × 6 joints ×
500/125 Hz on the Pinocchio sim, `python benchmarks/bench_tuning.py`). Plain numbers only, no
imports: the contract (spec), the method, the engine and the app all read them from here.
"""

from __future__ import annotations

import math

__all__ = [
    "MARGIN_TOLERANCE", "VERDICT_MS_FACTOR", "MAX_SLOPE_MISMATCH_DEG", "MAX_P_BOUND", "MAX_DP_BOUND",
    "MAX_SURVEY_DISAGREEMENT", "MAX_IAE_RATIO", "OVERSHOOT_ALLOWANCE", "BEATS_OVERSHOOT",
    "TIE", "WEIGHT_OVERSHOOT_MARGIN", "WEIGHT_OVERSHOOT_FLOOR", "WEIGHT_IAE_RATIO", "WEIGHT_OVERSHOOT_ABOVE",
    "SURPLUS", "AUTO_MS_FACTOR",
    "SURVEY_BASE_PERIOD", "SURVEY_PERIODS", "SURVEY_SECONDS", "AUTO_OMEGA_MIN", "MAX_TONE_NOISE", "ROLL_OFF",
    "SURVEY_PEAK", "BOUND_NOISE_SIGMAS", "BOUND_GAP_P", "BOUND_GAP_DP", "BOUND_DRIFT", "BOUND_FLOOR_P", "BOUND_FLOOR_DP",
    "COHERENCE_LIMIT", "MAX_SENSITIVITY",
]

# -- the verdict (urtune/method/verdict.py) ------------------------------------------------

#: A predicted margin may fall this far below the specification before the design is
#: rejected. Calibrated on the grid: no accepted design has a true PM < 40.5° or GM < 1.8
#: (0.9 of the specification). Figures: "accepted designs", "accepted with true PM < 40.5°",
#: the by-rate acceptance row, and every verdict column of the case tables.
MARGIN_TOLERANCE = 0.95
#: The predicted peak sensitivity may exceed the forbidden circle's own Ms by this factor.
#: Calibrated on the grid (the resonant 125 Hz cases it rejects). Figures: as MARGIN_TOLERANCE.
VERDICT_MS_FACTOR = 1.15
#: Largest angle between the loop's Nyquist slope and the circle at ω̄, degrees (KC's
#: tangency, after refinement ≈ 1e-9°: only a failed root solve reaches it). Figures: none
#: on the grid (never binding); docs/method.md §3.
MAX_SLOPE_MISMATCH_DEG = 1.0
#: Largest acceptable error bounds on P and dP/dω (relative). The margins are predicted with
#: the PID as designed on the measured picture, so an error in the slope only moves the PID
#: (whose margins are then checked): the slope's bound rejects only a slope barely measured.
#: Calibrated on the grid (P bound median 4 %, worst 8 %; dP/dω bound up to 58 %). Figures:
#: "accepted designs" and the by-rate acceptance row.
MAX_P_BOUND = 0.15
MAX_DP_BOUND = 1.0
#: The sine test and the survey must agree on P(jω̄) this well (relative): the picture the
#: margins are predicted from is then within a few degrees of the truth (measured ±5° on the
#: grid). Figures: "accepted designs", "accepted with true PM < 40.5°".
MAX_SURVEY_DISAGREEMENT = 0.15
#: A design is rejected when its validation step is worse than the robot's own controller's
#: beyond the measurement's resolution: IAE above this ratio, or overshoot this many points
#: above. Between "beats the default" (lower IAE, overshoot at most BEATS_OVERSHOOT points
#: above) and these limits the design is accepted and the verdict says it does not beat the
#: default. Calibrated on the grid's run-to-run spread of the step IAE (≈ 5 %). Figures:
#: "accepted designs", "accepted designs that beat the robot's own controller", the "IAE
#: PID/def" and verdict columns (cases at 1.07–1.15 flip), the edge table's "rejected: IAE".
MAX_IAE_RATIO = 1.07
OVERSHOOT_ALLOWANCE = 10.0
BEATS_OVERSHOOT = 5.0

# -- setpoint weights (urtune/method/predict.py, choose_weights) ----------------------------

#: Two predicted figures closer than this (relative) are a tie: the step simulations of weights
#: the limits make equivalent (a c whose kick the velocity clamp cuts off) differ only in the
#: last bits, which a different numpy/scipy build decides differently. Not a tuning knob: it
#: makes the choice reproducible. Figures: none change (the default sim tune's c is stable).
TIE = 1e-6
#: The weight rule's first tier: overshoot this many points below the robot's own (the
#: measured step reads a little above the predicted one), but at least WEIGHT_OVERSHOOT_FLOOR
#: percent, with an IAE at most WEIGHT_IAE_RATIO of the robot's own; the second tier: overshoot
#: at most WEIGHT_OVERSHOOT_ABOVE points above it. Calibrated on the grid's predicted versus
#: measured steps. Figures: "accepted designs that beat the robot's own controller", "paper's
#: configurations … 4 of 4", the "OS def/PID" and "IAE PID/def" columns.
WEIGHT_OVERSHOOT_MARGIN = 1.5
WEIGHT_OVERSHOOT_FLOOR = 1.0
WEIGHT_IAE_RATIO = 0.92
WEIGHT_OVERSHOOT_ABOVE = 3.0

# -- the automatic test frequency (urtune/method/predict.py, choose_omega) -------------------

#: The automatic ω̄ needs this surplus on the predicted margins (the design from the sine's
#: own P and dP/dω lands a little away from the picture's). Calibrated on the grid. Figures:
#: the ω̄ column of the case tables and everything downstream of it.
SURPLUS = 1.02
#: The automatic ω̄'s designs must keep the predicted Ms within this factor of the circle's
#: own (stricter than the verdict's VERDICT_MS_FACTOR, so a choice is not rejected later).
#: Figures: as SURPLUS.
AUTO_MS_FACTOR = 1.05

# -- the frequency survey (urtune/method/survey.py) ------------------------------------------

#: The multisine's base period T_b (s; its lowest tone is 2π/T_b) and the base periods
#: fitted after one lead-in period. Chosen so the lowest tone (12.6 rad/s) is below every
#: test frequency the grid picks and the survey fits in 2 s. Figures: "robot motion time per
#: tune", the ω̄ column, the dP/dω bound column (the survey's slope is combined in).
SURVEY_BASE_PERIOD = 0.5
SURVEY_PERIODS = 3
#: The survey's length, s (lead-in + fitted periods): the timeline and the progress ETA.
SURVEY_SECONDS = SURVEY_BASE_PERIOD * (SURVEY_PERIODS + 1)
#: The lowest test frequency the automatic choice scans, rad/s: the survey's lowest tone.
AUTO_OMEGA_MIN = 2 * math.pi / SURVEY_BASE_PERIOD
#: A tone whose P has a standard error above this fraction of |P| is left out of the picture.
#: Calibrated on the grid's 125 Hz cases (high tones near the noise). Figures: "accepted
#: designs" at 125 Hz, the predicted-margin checks.
MAX_TONE_NOISE = 0.15
#: Beyond the survey's band |P| is assumed to fall at least as ω^−ROLL_OFF (the joint servo's
#: low-pass). Figures: the predicted GM (the phase crossover often lies beyond the band).
ROLL_OFF = 2.0
#: Peak of the survey's multisine reference, rad/s (the joint moves |T|·that: ≈ 0.02 rad/s).
#: Chosen on the grid so the 12 tones stand above the default noise at 125 Hz while the joint
#: never reverses. Figures: the survey's tones in every case table, the ω̄ column.
SURVEY_PEAK = 0.1

# -- the error bounds on P and dP/dω (urtune/method/pipeline.py, error_bound) ---------------

#: bound = BOUND_NOISE_SIGMAS standard errors + BOUND_GAP_P (P) or BOUND_GAP_DP (dP/dω) of the
#: disagreement between the sine test and the survey + BOUND_DRIFT times the change of S between
#: where the slope is measured and where P is reported + a floor for what neither sees.
#: Calibrated on the grid so the bounds cover the true error (P 144/144, dP/dω 143/144).
#: Figures: "P bound coverage", "dP/dω bound coverage", the P/dP bound columns, and the
#: verdict wherever a bound limit binds (MAX_P_BOUND, MAX_DP_BOUND).
BOUND_NOISE_SIGMAS = 2.5
BOUND_GAP_P = 0.5
BOUND_GAP_DP = 0.25
BOUND_DRIFT = 2.0
BOUND_FLOOR_P = 0.01
BOUND_FLOOR_DP = 0.03

# -- the single-sine test (urtune/method/identify.py, urtune/engine/motion.py) ---------------

#: A block's projection on e^{−jΩn}, in units of its noise-only scale, above which the
#: transient is taken to be still alive (the transient length K). Under noise alone the ratio is
#: Rayleigh(1): 2.5 is exceeded with p ≈ 4 % (a false alarm costs one more period in the sum),
#: while a real tail a period too long (≈ 4–5 units on the friction sim) is rarely missed.
#: Figures: the dP/dω error and bound columns, "dP/dω bound coverage".
COHERENCE_LIMIT = 2.5
#: The sine test aborts when |e| exceeds this many times the amplitude: |S| that large means the
#: test loop is unstable or nearly so (a closed-loop sensitivity peak above 6). A safety limit;
#: never reached on the grid. Figures: none.
MAX_SENSITIVITY = 6.0
