"""An independent brute-force KC tangency scan for the tests: every α on a fine grid, the
PID from the closed-form ideal solution or (discrete) from a log-grid scan of its free time
constant refined by bisection, and the tangency angle's sign changes. Slow and simple; shares
no code with urtune.method.kc."""

from __future__ import annotations

import numpy as np


def circle(gm: float, pm_deg: float) -> tuple[float, float]:
    pm = np.radians(pm_deg)
    cc = (1 - 1 / gm**2) / (2 * (np.cos(pm) - 1 / gm))
    return cc, cc - 1 / gm


def _discrete_F(td: np.ndarray, ti: np.ndarray, w: float, ts: float, nf: float) -> np.ndarray:
    """The discrete PID's C/Kp written from its difference equations' z-transform."""
    z = np.exp(1j * w * ts)
    integ = (ts / ti) * z / (z - 1)
    beta = td / (td + nf * ts)
    der = (td * nf / (td + nf * ts)) * (1 - 1 / z) / (1 - beta / z)
    return 1 + integ + der


def _discrete_dF(td: np.ndarray, ti: np.ndarray, w: float, ts: float, nf: float) -> np.ndarray:
    h = 1e-6 * w
    return (_discrete_F(td, ti, w + h, ts, nf) - _discrete_F(td, ti, w - h, ts, nf)) / (2 * h)


def evaluate(P: complex, dP: complex, w: float, alpha_deg: np.ndarray, *, ratio: float = 4.0,
             period: float | None = None, nf: float = 10.0, gm: float = 2.0, pm: float = 45.0) -> dict[str, np.ndarray]:
    """The KC PID (Ti = ratio·Td) and its folded slope mismatch at each α (degrees)."""
    cc, R = circle(gm, pm)
    a = np.radians(np.atleast_1d(np.asarray(alpha_deg, dtype=float)))
    L = -cc + R * np.cos(a) - 1j * R * np.sin(a)
    c = L / P
    kp = c.real
    x = c.imag / np.where(kp > 0, kp, 1.0)
    td = (x + np.sqrt(x * x + 4 / ratio)) / (2 * w)  # ideal PID, Ti = ratio·Td
    ok = kp > 0
    if period is None:
        ti = ratio * td
        C = kp * (1 + 1 / (1j * w * ti) + 1j * w * td)
        dC = 1j * kp * (1 / (w * w * ti) + td)
    else:
        # Im(c̄·F(p)) = 0 with F real-positive against c: scan p on a log grid, bisect each sign change
        p = np.logspace(-6, 2, 320)
        G = np.imag(np.conj(c)[:, None] * _discrete_F(p[None, :], ratio * p[None, :], w, period, nf))
        best = np.full(a.size, np.nan)
        for k in range(p.size - 1):
            s = G[:, k] * G[:, k + 1] < 0
            if not s.any():
                continue
            lo, hi = np.full(s.sum(), p[k]), np.full(s.sum(), p[k + 1])
            cs = c[s]
            glo = np.imag(np.conj(cs) * _discrete_F(lo, ratio * lo, w, period, nf))
            for _ in range(56):
                mid = np.sqrt(lo * hi)
                gm_ = np.imag(np.conj(cs) * _discrete_F(mid, ratio * mid, w, period, nf))
                left = np.sign(gm_) == np.sign(glo)
                lo, glo, hi = np.where(left, mid, lo), np.where(left, gm_, glo), np.where(left, hi, mid)
            root = np.sqrt(lo * hi)
            F = _discrete_F(root, ratio * root, w, period, nf)
            kpr = (cs / F).real
            cand = np.where(kpr > 0, root, np.nan)
            idx = np.nonzero(s)[0]
            cur = best[idx]
            pc = td[idx]
            better = np.isfinite(cand) & (~np.isfinite(cur) | (np.abs(np.log(cand / pc)) < np.abs(np.log(np.where(np.isfinite(cur), cur, 1) / pc))))
            best[idx] = np.where(better, cand, cur)
        ok = ok & np.isfinite(best)
        td = np.where(ok, best, 1.0)
        ti = ratio * td
        F = _discrete_F(td, ti, w, period, nf)
        kp = np.where(ok, (c / F).real, 0.0)
        C = kp * F
        dC = kp * _discrete_dF(td, ti, w, period, nf)
    dL = P * dC + C * dP
    t = -np.sin(a) - 1j * np.cos(a)
    ang = np.angle(dL * np.conj(t))
    ang = np.where(ang > np.pi / 2, ang - np.pi, np.where(ang <= -np.pi / 2, ang + np.pi, ang))
    return {"ok": ok, "kp": kp, "ti": ratio * td, "td": td, "ang": ang, "dL": dL, "t": t,
            "clockwise": (dL * np.conj(t)).real < 0}


def scan(P: complex, dP: complex, w: float, *, step_deg: float = 0.01, **kw: float | None) -> list[float]:
    """Tangency angles (degrees) seen as sign changes of the folded slope mismatch between
    neighbouring feasible grid points (folds at ±90° and branch jumps excluded)."""
    alpha = np.arange(0.0, 90.0 + step_deg / 2, step_deg)
    e = evaluate(P, dP, w, alpha, **kw)  # type: ignore[arg-type]
    ok, ang = e["ok"], e["ang"]
    roots = []
    for k in range(alpha.size - 1):
        if ok[k] and ok[k + 1] and ang[k] * ang[k + 1] < 0 and abs(ang[k] - ang[k + 1]) < np.radians(5):
            roots.append(float(alpha[k] - ang[k] * (alpha[k + 1] - alpha[k]) / (ang[k + 1] - ang[k])))
    return roots
