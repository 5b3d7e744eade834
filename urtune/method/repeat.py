"""Measuring again: the pictures of surveys of one joint at one pose, run with the same
multisine and test gain, averaged tone by tone into one picture with smaller errors.

Each survey measures P at the same tones with its own standard errors; the average is the
inverse-variance mean P = Σ P_k/se_k² / Σ 1/se_k² with se = (Σ 1/se_k²)^(−1/2) (n equal
surveys: se/√n), the static gain the surveys' mean. The tones kept for the interpolation
follow the survey's own rule (`urtune.method.survey.fit_multisine`): a main tone whose averaged
P has a standard error within MAX_TONE_NOISE of |P| — a tone too noisy in one survey may be
kept in the average. Pure numerics: `tune` calls it after a re-survey, `analyze` on the
surveys it reads back from the log, so both get the same picture to the last bit.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from urtune.calibration import MAX_TONE_NOISE
from urtune.errors import IdentificationError
from urtune.method.survey import HARMONICS, FrequencyPicture, Tones

__all__ = ["average_pictures"]


def average_pictures(pictures: Sequence[FrequencyPicture]) -> FrequencyPicture:
    """One picture from several surveys of the same multisine (in the order measured); a
    single picture is returned as it is."""
    if not pictures:
        raise ValueError("average_pictures: no picture")
    if len(pictures) == 1:
        return pictures[0]
    tones = [p.tones for p in pictures]
    if any(t is None for t in tones):
        raise IdentificationError("the surveys cannot be averaged: a picture without its tones (recorded before "
                                  "the high tones)")
    w0 = tones[0].omega  # type: ignore[union-attr]
    if any(t.omega.shape != w0.shape or not np.array_equal(t.omega, w0) for t in tones):  # type: ignore[union-attr]
        raise IdentificationError("the surveys cannot be averaged: they measured different tones")
    weight = np.zeros(w0.size)
    total = np.zeros(w0.size, dtype=complex)
    for t in tones:
        wk = 1.0 / np.square(t.se_P)  # type: ignore[union-attr]
        weight = weight + wk
        total = total + wk * t.P  # type: ignore[union-attr]
    P = total / weight
    se = 1.0 / np.sqrt(weight)
    dc = float(np.mean([p.dc_gain for p in pictures]))
    main = w0 <= HARMONICS[-1] * float(np.min(w0)) * (1 + 1e-9)
    keep = (se <= MAX_TONE_NOISE * np.abs(P)) & main
    if int(np.sum(keep)) < 3:
        raise IdentificationError(f"the averaged surveys have only {int(np.sum(keep))} tones above the noise")
    if not math.isfinite(dc) or dc <= 0:
        dc = float(np.abs(P[keep][0]))
    return FrequencyPicture(w0[keep].copy(), P[keep], se[keep], dc, Tones(w0.copy(), P, se))
