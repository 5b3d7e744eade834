"""The arm's report page: the measured matrix (a magnitude grid, every entry against its
row's diagonal, each joint's together crossover marked), the coupling at crossover, and the
together steps, from the arm section of a result as JSON (its `matrix`: joints, omega, P_re,
P_im, se_P; its `together` and `validation`) and the together steps' records (the per-cycle
arm trace dicts, by phase name).

`write_arm_report(arm, directory, traces)` writes `arm.html` with `matrix.png`,
`coupling.png` and `together_steps.png` beside it; the data behind each plot comes from a
public function (`matrix_data`, `crossover_coupling`, `together_step_data`), testable without
images. matplotlib is imported only when the page is written.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["matrix_data", "crossover_coupling", "together_step_data", "write_arm_report"]


def matrix_data(arm: Mapping[str, Any]) -> dict[str, Any] | None:
    """The matrix as arrays: omega (F,), P (F, n, n) complex, se (F, n, n), joints (1-based)."""
    m = arm.get("matrix")
    if not m:
        return None
    P = np.asarray(m["P_re"], dtype=float) + 1j * np.asarray(m["P_im"], dtype=float)
    return {"omega": np.asarray(m["omega"], dtype=float), "P": P, "se": np.asarray(m["se_P"], dtype=float),
            "joints": [int(j) for j in m["joints"]]}


def _crossovers(arm: Mapping[str, Any]) -> list[float | None]:
    rows = (arm.get("together") or {}).get("joints") or []
    return [(r.get("together") or {}).get("w_pm") for r in rows]


def crossover_coupling(arm: Mapping[str, Any]) -> dict[str, Any] | None:
    """|P_ij|/|P_ii| at row i's together crossover (n×n, diagonal 1): how much joint i's loop
    feels each other joint's command where it matters most. NaN where the crossover is unknown."""
    d = matrix_data(arm)
    if d is None:
        return None
    n = len(d["joints"])
    out = np.full((n, n), np.nan)
    w_c = _crossovers(arm)
    for i in range(n):
        wc = w_c[i] if i < len(w_c) else None
        if wc is None:
            continue
        row = np.array([np.interp(np.log(wc), np.log(d["omega"]), np.abs(d["P"][:, i, m])) for m in range(n)])
        out[i] = row / row[i]
    return {"joints": d["joints"], "omega_c": w_c, "ratio": out}


def together_step_data(arm: Mapping[str, Any], traces: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per stepped joint: time from the step and every tuned joint's velocity (deviation, in
    the step's direction) for the robot's own controller and for the PIDs together."""
    joints = [int(j) for j in arm.get("joints") or []]
    out = []
    for i, j in enumerate(joints):
        row: dict[str, Any] = {"joint": j, "index": i}
        for mode in ("default", "pid"):
            tr = traces.get(f"together_{mode}_j{j}")
            if not tr or not tr.get("t"):
                continue
            t = np.asarray(tr["t"], dtype=float)
            y = np.asarray(tr["y"], dtype=float)
            w = np.asarray(tr["w"], dtype=float)
            sign = 1.0 if np.sum(w[:, i]) >= 0 else -1.0
            row[mode] = {"t": t - t[0], "y": sign * y, "w": sign * w[:, i]}
        if len(row) > 2:
            out.append(row)
    return out


def _plot_matrix(plt: Any, arm: Mapping[str, Any], path: Path) -> bool:
    d = matrix_data(arm)
    if d is None:
        return False
    n = len(d["joints"])
    w_c = _crossovers(arm)
    fig, axes = plt.subplots(n, n, figsize=(2.2 * n + 1, 1.8 * n + 1), sharex=True, squeeze=False)
    for i in range(n):
        for m in range(n):
            ax = axes[i][m]
            mag = np.abs(d["P"][:, i, m])
            ax.loglog(d["omega"], np.abs(d["P"][:, i, i]), color="0.75", lw=1)
            ax.loglog(d["omega"], np.maximum(mag, 1e-6), color="C0" if i == m else "C1", lw=1.4)
            ax.fill_between(d["omega"], np.maximum(mag - 2 * d["se"][:, i, m], 1e-6), mag + 2 * d["se"][:, i, m],
                            color="C0" if i == m else "C1", alpha=0.2, lw=0)
            wc = w_c[i] if i < len(w_c) else None
            if wc:
                ax.axvline(wc, color="k", lw=0.7, ls="--")
            if i == n - 1:
                ax.set_xlabel(f"cmd joint {d['joints'][m]}, rad/s", fontsize=7)
            if m == 0:
                ax.set_ylabel(f"joint {d['joints'][i]} |P|", fontsize=7)
            ax.tick_params(labelsize=6)
    fig.suptitle("measured |P_ij(jω)| (row: the joint that moves; grey: its own |P_ii|; "
                 "dashed: its together crossover; band ±2 s.e.)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def _plot_coupling(plt: Any, arm: Mapping[str, Any], path: Path) -> bool:
    c = crossover_coupling(arm)
    if c is None:
        return False
    n = len(c["joints"])
    fig, ax = plt.subplots(figsize=(1.0 * n + 2.5, 0.9 * n + 1.8))
    im = ax.imshow(c["ratio"], cmap="magma_r", vmin=0, vmax=max(1.0, float(np.nanmax(c["ratio"]))))
    for i in range(n):
        for m in range(n):
            v = c["ratio"][i, m]
            ax.text(m, i, "-" if np.isnan(v) else f"{v:.2f}", ha="center", va="center", fontsize=8,
                    color="w" if v > 0.6 else "k")
    ax.set_xticks(range(n), [f"cmd {j}" for j in c["joints"]])
    ax.set_yticks(range(n), [f"joint {j}" for j in c["joints"]])
    fig.colorbar(im, ax=ax, label="|P_ij| / |P_ii| at joint i's together crossover")
    ax.set_title("coupling at crossover", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def _plot_together_steps(plt: Any, arm: Mapping[str, Any], traces: Mapping[str, Mapping[str, Any]],
                         path: Path) -> bool:
    data = together_step_data(arm, traces)
    if not data:
        return False
    fig, axes = plt.subplots(len(data), 2, figsize=(9, 2.0 * len(data) + 0.8), squeeze=False, sharex=True)
    for r, row in enumerate(data):
        for c, mode in enumerate(("default", "pid")):
            ax = axes[r][c]
            part = row.get(mode)
            if part is None:
                ax.set_visible(False)
                continue
            ax.plot(part["t"], part["w"], color="k", lw=0.8, ls="--", label="reference")
            for k, j in enumerate(arm.get("joints") or []):
                ax.plot(part["t"], part["y"][:, k], lw=1.6 if k == row["index"] else 0.9,
                        label=f"joint {j}" + (" (stepped)" if k == row["index"] else ""))
            ax.set_title(f"step on joint {row['joint']}: " + ("robot's own controller" if mode == "default"
                                                              else "every tuned PID running"), fontsize=8)
            ax.tick_params(labelsize=7)
            if r == 0 and c == 1:
                ax.legend(fontsize=6, loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("time from the step, s", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def write_arm_report(arm: Mapping[str, Any], directory: str | Path,
                     traces: Mapping[str, Mapping[str, Any]] | None = None) -> Path:
    """Write `arm.html` and its plots into `directory`; returns the page's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from urtune.app.arm_summary import format_arm

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    figures = []
    if _plot_matrix(plt, arm, out / "matrix.png"):
        figures.append(("matrix.png", "the measured frequency-response matrix"))
    if _plot_coupling(plt, arm, out / "coupling.png"):
        figures.append(("coupling.png", "the coupling at each joint's together crossover"))
    if _plot_together_steps(plt, arm, traces or {}, out / "together_steps.png"):
        figures.append(("together_steps.png", "the together steps"))
    body = "".join(f'<figure><img src="{name}" alt="{html.escape(alt)}"><figcaption>{html.escape(alt)}</figcaption>'
                   f"</figure>\n" for name, alt in figures)
    page = ("<!doctype html><meta charset='utf-8'><title>urtune: the arm together</title>"
            "<h1>The tuned joints together</h1>\n"
            f"<pre>{html.escape(format_arm(arm))}</pre>\n{body}")
    path = out / "arm.html"
    path.write_text(page, encoding="utf-8")
    return path
