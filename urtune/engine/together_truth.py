"""The truth's together margins (simulator only): each tuned joint's true margins alone and
with every other tuned PID closed, and the true set's stability and disk margin, from the
driver's small-signal matrix with every joint's friction out (all joints moving). For
comparison only: the verdict never sees it (docs/method.md §11)."""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from urtune.engine.driver import Driver
from urtune.method.together import PIDGains, together_margins

__all__ = ["together_truth", "TRUTH_MODEL"]

TRUTH_MODEL = "the driver's small-signal matrix of the tuned joints, every joint's friction out (all joints moving)"


async def together_truth(driver: Driver, joints: Sequence[int], pids: Sequence[PIDGains], *, period: float,
                         n_filter: float, points: int = 1500) -> dict[str, Any] | None:
    """The arm result's `truth` section (urtune.results.TogetherTruth), or None when the
    driver has no truth or no matrix. The margins are read over 0.1 rad/s … 0.98·π/Ts, so the
    set's stability is counted on (almost) the whole unit circle."""
    if not driver.info.has("truth"):
        return None
    w = np.logspace(-1.0, math.log10(0.98 * math.pi / period), points)
    try:
        P = await driver.true_response_matrix(list(joints), w, frictionless=True)
    except NotImplementedError:
        return None
    tm = together_margins(w, np.asarray(P), pids, period=period, n_filter=n_filter, joints=joints)
    return {"model": TRUTH_MODEL,
            "joints": [{"joint": j + 1, "alone": a.to_dict(), "together": t.to_dict()}
                       for j, a, t in zip(joints, tm.alone, tm.together)],
            "stability": tm.stability.to_dict(), "disk": None if tm.disk is None else tm.disk.to_dict()}
