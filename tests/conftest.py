"""Shared test helpers: independent discrete-time truth for LTI loops (numpy/scipy only),
and the session's shared runs (one default tune each, for the many tests that read it)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from scipy import signal


class DiscretePlant:
    """P(z) = B(z⁻¹)/A(z⁻¹) with an input delay of d samples, built with scipy (ZOH)."""

    def __init__(self, num, den, ts, delay_samples=0):
        nb, a, _ = signal.cont2discrete((num, den), ts, method="zoh")
        # coefficients come in descending powers of z, equal length: the same as ascending z^-1
        self.b = np.concatenate([np.zeros(delay_samples), np.atleast_1d(np.squeeze(nb))])
        a = np.atleast_1d(np.squeeze(a))
        self.a = np.concatenate([a, np.zeros(self.b.size - a.size)])
        self.ts = ts

    def response(self, omega):
        """P(e^{jωTs}) and dP/dω from the polynomial ratio and its z-derivative."""
        w = np.atleast_1d(np.asarray(omega, float))
        zi = np.exp(-1j * w * self.ts)  # z^-1
        n = np.arange(self.b.size)
        B = np.sum(self.b[None, :] * zi[:, None] ** n, axis=1)
        A = np.sum(self.a[None, :] * zi[:, None] ** n, axis=1)
        # d/dω of z^-n = -j n Ts z^-n
        dB = np.sum(self.b[None, :] * (-1j * n * self.ts) * zi[:, None] ** n, axis=1)
        dA = np.sum(self.a[None, :] * (-1j * n * self.ts) * zi[:, None] ** n, axis=1)
        return B / A, (dB * A - B * dA) / A**2

    def closed_loop_error(self, w, C):
        """e = S·w with S = 1/(1 + C·P) = A/(A + C·B), by scipy's lfilter."""
        return signal.lfilter(self.a, self.a + C * self.b, w)

    def open_loop(self, u):
        return signal.lfilter(self.b, self.a, u)


def survey_record(plant, ts, C=0.5, noise=0.0, seed=0, peak=0.1):
    """The default survey (`plan_multisine(ts, peak)`) run on `plant` in closed loop at the test
    gain C: its first base period faded in as the engine does, white noise of `noise` rad/s
    (seeded) added to the error. Returns (multisine, t, reference w, error e)."""
    from urtune.method.survey import plan_multisine

    ms = plan_multisine(ts, peak)
    n = int(round(ms.duration / ts))
    t = np.arange(n) * ts
    fade = np.where(t < ms.base_period, 0.5 * (1 - np.cos(np.pi * t / ms.base_period)), 1.0)
    w = fade * (np.sin(np.outer(t, ms.omega) + ms.phase) @ ms.amplitude)
    e = plant.closed_loop_error(w, C) + np.random.default_rng(seed).standard_normal(n) * noise
    return ms, t, w, e


def sine(n, omega, ts, amp, pre=0):
    x = np.zeros(n + pre)
    x[pre:] = amp * np.sin(omega * ts * np.arange(n))
    return x


@pytest.fixture
def fopdt500():
    return DiscretePlant([2.0], [0.05, 1.0], 1 / 500, delay_samples=5)


def rel(a, b):
    return abs(complex(a) - complex(b)) / abs(complex(b))


__all__ = ["DiscretePlant", "sine", "rel", "math"]


@pytest.fixture(scope="module")
def edge(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """One real-time bridge (lti paced at 500 Hz, lease timeout 0.3 s) with a jobs dir, for the
    edge tests (zenoh is imported only when a test asks for it). One per module, not per
    session: test_zenoh_edge's first test compares the edge's PID with a local run's to 1e-9,
    which holds for a plant that has only rested (its state ~1e-16 from 0), not for one that
    ran another module's tune before (measured 3.5e-9)."""
    from zenoh_support import EDGE_LEASE, bridge_process, endpoint, free_port, raw_session, wait_alive

    jobs = tmp_path_factory.mktemp("jobs")
    port = free_port()
    with bridge_process(["--driver", "lti"], "e/rt", "--listen", endpoint(port), "--allow-commands", "--realtime",
                        "--lease-timeout", str(EDGE_LEASE), "--jobs-dir", str(jobs)) as proc:
        s = raw_session(connect=(endpoint(port),))
        try:
            wait_alive(s, "e/rt")
            yield {"ep": endpoint(port), "session": s, "jobs": jobs, "proc": proc}
        finally:
            s.close()


def _default_tune(driver_cls: Any) -> Any:
    import anyio

    import urtune

    async def go() -> Any:
        async with driver_cls() as d:
            return await urtune.tune(d, urtune.TuneSpec())

    return anyio.run(go)


@pytest.fixture(scope="session")
def sim_default_tune() -> Any:
    """The simulator's default tune (`urtune.tune(SimDriver(), TuneSpec())`), run once per
    session: a TuneResult the tests that read it share (read it, never change it)."""
    from urtune_sim import SimDriver

    return _default_tune(SimDriver)
