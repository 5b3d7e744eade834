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
    "MAX_SURVEY_DISAGREEMENT", "MIN_PM_ERROR", "MAX_IAE_RATIO", "OVERSHOOT_ALLOWANCE", "BEATS_OVERSHOOT",
    "TIE", "WEIGHT_OVERSHOOT_MARGIN", "WEIGHT_OVERSHOOT_FLOOR", "WEIGHT_IAE_RATIO", "WEIGHT_OVERSHOOT_ABOVE",
    "SURPLUS", "AUTO_MS_FACTOR", "OMEGA_SCAN_RATIO", "ANCHOR_LEAD", "IAE_FLAT", "SURVEY_BASE_PERIOD", "SURVEY_PERIODS", "SURVEY_SECONDS", "AUTO_OMEGA_MIN",
    "MAX_TONE_NOISE", "ROLL_OFF", "SURVEY_PEAK", "RESONANCE_PEAK", "ENVELOPE_ROLL_OFF", "TONE_BOUND_SIGMAS",
    "HIGH_TONE_TOP", "HIGH_TONE_ACCELERATION", "BOUND_NOISE_SIGMAS", "BOUND_GAP_P", "BOUND_GAP_DP",
    "BOUND_DRIFT", "BOUND_FLOOR_P", "BOUND_FLOOR_DP", "UNCERTAINTY_SIGMAS", "COHERENCE_LIMIT",
    "MAX_SENSITIVITY", "SURVEY_SOFT_SENSITIVITY", "SURVEY_GROWTH", "SURVEY_GROWING", "SURVEY_GROWTH_FLOOR",
    "SURVEY_RING_FLOOR", "SURVEY_GAIN_STEP", "SURVEY_MAX_SCALE", "SURVEY_MAX_MOTION", "SURVEY_RETRIES",
    "TEST_MS_LIMIT", "TEST_MS_TARGET", "NOISE_REF", "NOISE_GAIN_MAX", "NOISE_HARMONICS", "NOISE_T_LOW", "NOISE_CORNER",
    "REVERSAL_MARGIN", "NOISE_MOTION_FACTOR", "NOISE_RATE_SIGMAS", "NOISE_RATE_SHARE", "NOISE_SINE_SE",
    "NOISE_SURVEY_SCALE", "NOISE_TONE_TARGET", "REMEASURES", "REMEASURE_NARROWING",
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
MAX_P_BOUND = 0.2
MAX_DP_BOUND = 2.0
#: A predicted PM's own error is at least this, degrees (issue 21: predicted PM −4.2° to +4.2°
#: off the truth on 103 designs); a check within its error of the limit is `uncertain`.
#: Figures: none (the decision is reported beside the check; acceptance is unchanged).
MIN_PM_ERROR = 2.0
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
#: The scan's points are AUTO_OMEGA_MIN·OMEGA_SCAN_RATIO^k, a fixed grid (16 per octave: ≈ 28
#: points over the default band 12.6–42 rad/s, 2·AUTO_OMEGA_MIN = 25.1 rad/s — the 125 Hz scan's
#: usual top — among them), whatever band the survey's noise leaves: before issue 21 item 4 the
#: 28 points spanned the band, so a tone kept or dropped moved every candidate. Figures: the ω̄
#: column, the seeds family.
OMEGA_SCAN_RATIO = 2.0 ** (1 / 16)
#: The phase anchor (predict.phase_anchor) is where the picture's phase reaches −180° + PM −
#: ANCHOR_LEAD, degrees: the rule prefers it inside the flat region. The picture's phase is its
#: best-measured feature (a fraction of a degree, falling 3–5° per scan step), so the anchor
#: moves ±2 % run to run at 500 Hz (±5 % at 125 Hz) where the margins' edge moves ±2 scan steps.
#: Calibrated on the grid (beats the default 71 % at 0°, 76 % at 5°, 80.5 % at 10°, 82 % at
#: 15°) against the seeds family (500 Hz Kp spread 8 % at 0°, 9 % at 5°, 14 % at 10°, 16 % at
#: 15°): docs/benchmarks.md § "A reproducible ω̄ and measuring again". Figures: the ω̄ column,
#: the seeds family, "beats the default".
ANCHOR_LEAD = 15.0
#: The flat region: the inner candidates whose predicted IAE is within IAE_FLAT of the lowest —
#: about twice the run-to-run spread of one design's predicted IAE on the seeds family (11 % at
#: 28 rad/s, 500 Hz): inside it the IAE cannot rank, and the anchor decides. Figures: as
#: ANCHOR_LEAD.
IAE_FLAT = 0.2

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
#: Beyond the picture's band its interpolation rolls |P| off as ω^−ROLL_OFF (the joint servo's
#: low-pass) for the predicted steps (setpoint weights, the ω̄ scan's IAE) only: the margins are
#: certified over the measured band and bounded above it (RESONANCE_PEAK, ENVELOPE_ROLL_OFF),
#: never read from this extrapolation (issue 21). Figures: the setpoint-weight and IAE columns.
ROLL_OFF = 2.0
#: The survey's high tones (urtune/method/survey.py HIGH_HARMONICS) reach HIGH_TONE_TOP of the
#: Nyquist frequency (1257 rad/s at 500 Hz, 314 at 125 Hz), sharing the reference acceleration
#: Σ a·ω = HIGH_TONE_ACCELERATION rad/s² equally (8 tones at 500 Hz, 3 at 125 Hz; the joint
#: barely moves there, the command C·w does, and stays well inside the acceleration limit).
#: Calibrated on issue 21's resonance family (resonances at 300–450 rad/s measured, not
#: extrapolated) against the default grid's acceptance. Figures: "resonance family", the
#: `unmeasured_gain` check, "accepted designs".
HIGH_TONE_TOP = 0.8
HIGH_TONE_ACCELERATION = 12.0
#: The certified margins above the picture's band (urtune/method/certify.py): the stated
#: assumption is that the joint's |P| keeps falling at least as ω^−ENVELOPE_ROLL_OFF beyond the
#: picture's top tone and that a resonance the survey's high tones cannot see (below their
#: noise) lifts it at most RESONANCE_PEAK above that (ζ ≈ 0.17); a high tone that shows more
#: than that by TONE_BOUND_SIGMAS standard errors replaces the assumption by its own upper bound.
#: Calibrated on the resonance family (true GM 1.5–2.8 rejected) and the default grid
#: (acceptance kept). Figures: the `unmeasured_gain` check, "accepted designs", the resonance
#: family's rows, predicted GM everywhere (no longer ∞ because the band ends).
RESONANCE_PEAK = 2.0
ENVELOPE_ROLL_OFF = 1.0
TONE_BOUND_SIGMAS = 2.5
#: Peak of the survey's multisine reference, rad/s (the joint moves |T|·that: ≈ 0.02 rad/s).
#: Chosen on the grid so the 12 tones stand above the default noise at 125 Hz while the joint
#: never reverses. Figures: the survey's tones in every case table, the ω̄ column.
SURVEY_PEAK = 0.1

# -- the error bounds on P and dP/dω (urtune/method/pipeline.py, error_bound) ---------------

#: bound = BOUND_NOISE_SIGMAS standard errors + BOUND_GAP_P (P) or BOUND_GAP_DP (dP/dω) times the
#: disagreement between the sine test and the survey, measured so that the bound reaches the
#: other estimate (|x − x_other|/|x_other|: whichever is right is covered; issue 21 — before, half
#: and a quarter of the gap, calibrated on the grid, left a 71 % disagreement with a 25 % bound)
#: + BOUND_DRIFT times the change of S between where the slope is measured and where P is
#: reported + a floor for what neither sees. Figures: "P bound coverage", "dP/dω bound
#: coverage", the P/dP bound columns, and the verdict wherever a bound limit binds
#: (MAX_P_BOUND, MAX_DP_BOUND).
BOUND_NOISE_SIGMAS = 2.5
BOUND_GAP_P = 1.0
BOUND_GAP_DP = 1.0
BOUND_DRIFT = 2.0
BOUND_FLOOR_P = 0.01
BOUND_FLOOR_DP = 0.03

#: The reported spread of Kp, Ti, Td (`pid.uncertainty`) perturbs P and dP/dω by their error
#: bounds taken as this many standard errors (a bound covers ≥ 90 %: 1.645σ one-sided; 2 keeps
#: it a little wide), or by the noise's standard errors when larger — the run-to-run spread
#: comes from the bias and the disagreement the bounds hold, not only from the noise (issue 21
#: item 4). Figures: the seeds family ("Kp within the reported uncertainty").
UNCERTAINTY_SIGMAS = 2.0

# -- the single-sine test (urtune/method/identify.py, urtune/engine/motion.py) ---------------

#: A block's projection on e^{−jΩn}, in units of its noise-only scale, above which the
#: transient is taken to be still alive (the transient length K). Under noise alone the ratio is
#: Rayleigh(1): 2.5 is exceeded with p ≈ 4 % (a false alarm costs one more period in the sum),
#: while a real tail a period too long (≈ 4–5 units on the friction sim) is rarely missed.
#: Figures: the dP/dω error and bound columns, "dP/dω bound coverage".
COHERENCE_LIMIT = 2.5
#: The survey's watchdog (urtune/engine/motion.py SurveyWatch): the survey is given up (and run
#: again at a lower test gain, SURVEY_GAIN_STEP lower, when the excursion allows) when |e|
#: exceeds SURVEY_SOFT_SENSITIVITY × the reference's peak, or when the error's change from one
#: base period to the next grows by SURVEY_GROWTH in each of SURVEY_GROWING quarter periods
#: above the noise (4√2σ) and SURVEY_GROWTH_FLOOR × the peak. Calibrated on the light-damping
#: family (|z| = 1.0006–1.005 caught before any limit) against the default grid (never trips).
#: Figures: the light-damping family's rows; none on the default grid.
SURVEY_SOFT_SENSITIVITY = 2.5
SURVEY_GROWTH = 1.15
SURVEY_GROWING = 3
SURVEY_GROWTH_FLOOR = 0.02
SURVEY_GAIN_STEP = 2.0
#: A survey run again at a lower gain has its reference scaled up by as much, at most this
#: (the command C·w stays near as planned; the cap keeps a resonant joint's |T|·w bounded),
#: and the watchdog gives it up when the joint's velocity exceeds SURVEY_MAX_MOTION of the run's
#: announced peak velocity (its motion envelope, which the monitor enforces).
SURVEY_MAX_SCALE = 2.0
SURVEY_MAX_MOTION = 0.6
#: At the survey's end, a period-to-period change of its error above the noise (4√2σ) and
#: SURVEY_RING_FLOOR × the peak means the test loop still rings: at rest the survey runs again
#: at a lower gain. Figures: the light-damping family (noise-free rows).
SURVEY_RING_FLOOR = 0.01
SURVEY_RETRIES = 3
#: Above NOISE_REF rad/s of pre-roll noise (and when the spec does not set the gain) the test
#: gain is raised as σ/NOISE_REF, at most NOISE_GAIN_MAX× and never past what the spec's limits
#: allow the test command (urtune/method/noise_plan.py noise_plan), so the tones' command
#: stands above the noise. Figures: the noise family; none on the default grid (σ ≈ 1e-3).
NOISE_REF = 1.5e-3
NOISE_GAIN_MAX = 3.0

# -- the plan for a noisy joint (urtune/method/noise_plan.py; above NOISE_REF only) ----------
# None of these moves a figure of the default grid (its pre-roll noise is ≈ 1e-3 < NOISE_REF);
# the noise family's rows (docs/benchmarks.md § "Off the happy path") move with every one.

#: The noise survey's tones (harmonics of 2π/T_b, 12.6–62.8 rad/s at T_b = 0.5 s): where every
#: joint of the grid has its crossover and its automatic ω̄ (17–38 rad/s) and where the band its
#: margins are certified over ends (50–75 rad/s); fewer tones, each larger, for the same motion.
NOISE_HARMONICS = (1, 2, 3, 4, 5)
#: The noise survey's model of the test loop's |T| = |C·P/(1 + C·P)|, to share the joint's motion
#: out among the tones: NOISE_T_LOW·C/(1 + C) up to NOISE_CORNER rad/s, falling as 1/ω² above it
#: (a velocity servo with its command filter). Calibrated on the sim's six joints (measured |T| at
#: C = 0.5: 0.40, 0.31, 0.14, 0.074, 0.044 at the shoulder; the model is at or above them).
NOISE_T_LOW = 1.25
NOISE_CORNER = 25.0
#: While travelling, the joint's velocity deviation stays this far short of the offset, so
#: friction (whose smooth region is a few mm/s wide) never sees a reversal, rad/s: the sine's
#: amplitude at every noise, and the noise survey's joint motion.
REVERSAL_MARGIN = 0.025
#: The noise survey's tones share the joint motion v0 − REVERSAL_MARGIN as a sum Σ a_i·|T_i| on the
#: model; their phases never line up, so the peak the joint reaches is lower: the sum is this many
#: times the budget (calibrated on the sim's six joints at paper2, 500 and 125 Hz, noise 3e-3:
#: the measured peak deviation 0.007–0.011 rad/s at a sum of 0.015; 0.010–0.017 at 1.4×).
NOISE_MOTION_FACTOR = 1.4
#: The command's noise C·σ·√2/Ts (rad/s² per cycle) reaches this many of its standard
#: deviations over a test (p ≈ 7e-6 per cycle: a few thousand cycles rarely pass it), and with
#: the sine's planned rate it stays within NOISE_RATE_SHARE of the acceleration limit (the engine
#: clamps at the limit, and a clamped command is no C·e: at 500 Hz a gain of 0.68 feeding 1e-2
#: rad/s of noise back hit 20 rad/s² in the sine).
NOISE_RATE_SIGMAS = 4.5
NOISE_RATE_SHARE = 0.8
#: The sine runs long enough for its P to have this relative standard error at the sine's joint
#: motion (2σ/(√N·motion) over N cycles), at most as long as the way back allows.
NOISE_SINE_SE = 0.02
#: The noise survey's third-best tone has a relative standard error of about
#: NOISE_SURVEY_SCALE·σ/(√N·motion) over N fitted cycles at the joint motion v0 − REVERSAL_MARGIN
#: (measured 8.3–9.6 on the sim's joints at paper2, 500 and 125 Hz, noise 3e-3 and 1e-2, 3–40
#: periods); the survey's length is chosen for NOISE_TONE_TARGET of MAX_TONE_NOISE there (the
#: run after the advice has its own noise realisation: it needs room to pass).
NOISE_SURVEY_SCALE = 9.0
NOISE_TONE_TARGET = 0.8
#: The sine's test gain is lowered from the survey's when the test loop's sensitivity at the
#: survey's tones, max|1/(1 + C·P_i)|, exceeds TEST_MS_LIMIT: to the largest gain that keeps it
#: within TEST_MS_TARGET (lightly damped modes lower it; `test_gain.reason` says so). Figures:
#: the light-damping family; none on the default grid (its test loops have Ms ≈ 1.1–1.6).
TEST_MS_LIMIT = 2.0
TEST_MS_TARGET = 1.7
#: A predicted margin within its own error of its limit (the verdict's `uncertain`) makes the
#: tuner survey once more and average the pictures (urtune/engine/experiment.py measure_again),
#: at most this many times; then the verdict decides on the values. Each costs 4.2–7.6 s of robot
#: time; on the grid a second repeat cleared 1 of the 14 checks still uncertain after the first.
#: Figures: "measured again" in the grid, the robot time's mean.
REMEASURES = 1
#: A repeat that leaves every uncertain check's error above this fraction of what it was (two
#: surveys of pure noise narrow the survey's share by 1/√2) is the last: the sine and the
#: survey disagree by more than their noise, which more surveys do not average away.
REMEASURE_NARROWING = 0.9
#: The sine test aborts when |e| exceeds this many times the amplitude: |S| that large means the
#: test loop is unstable or nearly so (a closed-loop sensitivity peak above 6). A safety limit;
#: never reached on the grid. Figures: none.
MAX_SENSITIVITY = 6.0
