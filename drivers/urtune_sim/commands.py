"""Simulator commands: `response` (the model's exact frequency response) and `sweep`
(tune over a grid of shoulder/elbow poses and map how the PID and its true margins vary)."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any, Sequence

import anyio
import numpy as np

from urtune.app.context import CommandContext
from urtune.errors import ConfigError, UrtuneError
from urtune.inputs import ArgParser
from urtune.messages import complex_json, complex_value

__all__ = ["response", "sweep", "sweep_poses", "plot_sweep"]




def _dump(data: Any, target: str | None) -> None:
    from urtune.app.cli import dump_json

    dump_json(data, target)


def _pair(text: str, flag: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"{flag}: expected MIN,MAX in degrees, got {text!r}") from None
    if not (-360.0 <= a <= 360.0 and -360.0 <= b <= 360.0):
        raise ConfigError(f"{flag}: angles must be within [-360, 360] degrees")
    return a, b


# -- response ---------------------------------------------------------------------------
def response(ctx: CommandContext, argv: Sequence[str]) -> int:
    """urtune response: P and dP/dω of the linearised sampled model at the start pose (with
    --matrix, the frequency-response matrix of several joints)."""
    from urtune.inputs import parse_joint_list
    from urtune.spec import joint_index

    p = ArgParser(prog=ctx.prog, description="The simulator's exact small-signal response, velocity command → "
                "measured velocity of one joint (or, with --matrix, of every listed joint to every listed joint's "
                "command), from the linearised sampled closed model (no experiment).")
    p.add_argument("--joint", default=None, help="UR name or the paper's 1-based number (default 2); with --matrix "
                   "a list, e.g. 2,3 (default all six)")
    p.add_argument("--matrix", action="store_true", help="the frequency-response matrix of the --joint list: the "
                   "listed joints travelling (their friction out), the others held (theirs kept)")
    p.add_argument("--frictionless", action="store_true", help="with --matrix: every joint's Coulomb friction out "
                   "(all six moving), as the together-margins use")
    p.add_argument("--omega", type=float, default=22.0, help="frequency, rad/s (default 22)")
    p.add_argument("--sweep", action="store_true", help="also a logarithmic frequency grid")
    p.add_argument("--points", type=int, default=200, help="grid points with --sweep (default 200)")
    p.add_argument("--wmin", type=float, default=0.1, help="lowest grid frequency, rad/s (default 0.1)")
    p.add_argument("--wmax", type=float, default=None, help="highest grid frequency, rad/s (default 0.98·Nyquist)")
    p.add_argument("--pose", help="start pose: paper1 | paper2 | q1,..,q6 in degrees")
    p.add_argument("--json", metavar="PATH|-", help="write the response as JSON")
    ns = p.parse_args(list(argv))
    if ns.frictionless and not ns.matrix:
        raise ConfigError("--frictionless: only with --matrix (one joint's truth keeps the held joints' friction)")
    try:
        if ns.matrix:
            joints = [joint_index(j) for j in parse_joint_list(ns.joint)] if ns.joint is not None else list(range(6))
        else:
            joints = [joint_index(ns.joint if ns.joint is not None else "2")]
    except (ValueError, KeyError) as exc:
        raise ConfigError(f"--joint: {exc}") from None
    j = joints[0]
    if not (ns.omega > 0 and math.isfinite(ns.omega)):
        raise ConfigError(f"--omega: expected a positive frequency in rad/s, got {ns.omega}")
    if not 2 <= ns.points <= 100000:
        raise ConfigError(f"--points: expected 2..100000, got {ns.points}")
    if ns.pose:
        ctx.driver_options["pose"] = ns.pose
    cls = ctx.driver_class()
    driver = cls(ctx.driver_config())
    ctx.check_outputs(json=ns.json)

    async def run() -> dict[str, Any]:
        async with driver:
            info = driver.info
            if not info.has("truth"):
                raise ConfigError(f"driver {ctx.driver_name!r} does not know its true response")
            nyq = math.pi / info.period
            if ns.omega >= nyq:
                raise ConfigError(f"--omega: must be below the Nyquist frequency {nyq:.4g} rad/s")
            w = None
            if ns.sweep:
                wmax = ns.wmax if ns.wmax is not None else 0.98 * nyq
                if not 0 < ns.wmin < wmax < nyq:
                    raise ConfigError(f"--wmin/--wmax: need 0 < wmin < wmax < Nyquist {nyq:.4g} rad/s")
                w = np.logspace(math.log10(ns.wmin), math.log10(wmax), ns.points)
            state = await driver.read()
            out: dict[str, Any] = {"driver": ctx.driver_name, "model": info.model, "period": info.period}
            if ns.matrix:
                out.update(_matrix_json(await driver.true_response_matrix(joints, np.array([ns.omega]),
                                                                          frictionless=ns.frictionless)))
                out.update(joints=[i + 1 for i in joints], joint_names=[info.joint_names[i] for i in joints],
                           pose_deg=[math.degrees(x) for x in state.q], omega=ns.omega,
                           others=("moving: every joint's friction out" if ns.frictionless or len(joints) == 6
                                   else "held: their friction kept"))
                if w is not None:
                    Pg = await driver.true_response_matrix(joints, w, frictionless=ns.frictionless)
                    out["sweep"] = {"omega": w.tolist(), "P_re": Pg.real.tolist(), "P_im": Pg.imag.tolist()}
                return out
            P, dP = await driver.true_response(j, np.array([ns.omega]))
            out.update({
                "joint": j + 1, "joint_name": info.joint_names[j],
                "pose_deg": [math.degrees(x) for x in state.q],
                "omega": ns.omega, "P": complex_json(P[0]), "dP": complex_json(dP[0]),
            })
            if w is not None:
                Pg, dPg = await driver.true_response(j, w)
                out["sweep"] = {"omega": w.tolist(), "P_re": Pg.real.tolist(), "P_im": Pg.imag.tolist(),
                                "dP_re": dPg.real.tolist(), "dP_im": dPg.imag.tolist()}
            return out

    out = anyio.run(run)
    stream = sys.stderr if ns.json == "-" else ctx.stdout
    if ns.matrix:
        stream.write(format_matrix(out, ctx.driver_name))
    else:
        P, dP = complex_value(out["P"]), complex_value(out["dP"])
        stream.write(
            f"joint {out['joint']} ({out['joint_name']}) on {ctx.driver_name} ({out['model']}), Ts = {out['period']:g} s, "
            f"pose {', '.join(f'{x:.1f}' for x in out['pose_deg'])} deg\n"
            f"  P(e^jωTs) at ω = {ns.omega:g} rad/s: {P.real:+.6g}{P.imag:+.6g}j  "
            f"(|P| {abs(P):.4g}, {math.degrees(math.atan2(P.imag, P.real)):.2f}°)\n"
            f"  dP/dω: {dP.real:+.6g}{dP.imag:+.6g}j s\n"
        )
    if "sweep" in out:
        stream.write(f"  sweep: {len(out['sweep']['omega'])} points, {out['sweep']['omega'][0]:.3g}…{out['sweep']['omega'][-1]:.4g} rad/s\n")
    _dump(out, ns.json)
    return 0


def _matrix_json(P: np.ndarray) -> dict[str, Any]:
    """One ω's matrix (shape (1, n, n)) as rows of {re, im}, with each row's largest coupling."""
    M = P[0]
    n = M.shape[0]
    ratio = [max((abs(M[i, m]) / abs(M[i, i]) for m in range(n) if m != i), default=0.0) for i in range(n)]
    return {"P": [[complex_json(M[i, m]) for m in range(n)] for i in range(n)], "coupling": ratio}


def format_matrix(out: dict[str, Any], driver_name: str) -> str:
    """The matrix as text: |P_im| and its phase per entry (row: the measured joint, column:
    the commanded one), and each row's largest |P_im|/|P_ii|."""
    names = out["joint_names"]
    rows = [[complex_value(z) for z in row] for row in out["P"]]
    width = 17
    lines = [f"P(e^jωTs) at ω = {out['omega']:g} rad/s on {driver_name} ({out['model']}), Ts = {out['period']:g} s, "
             f"pose {', '.join(f'{x:.1f}' for x in out['pose_deg'])} deg; others {out['others']}",
             "  |P| ∠P(deg), row: measured velocity of, column: velocity command of",
             " " * 12 + "".join(f"{f'{j} {n}':>{width}}" for j, n in zip(out["joints"], names)) + "   max |Pij|/|Pii|"]
    for (j, name), row, r in zip(zip(out["joints"], names), rows, out["coupling"]):
        cells = "".join(f"{f'{abs(z):.3g} {math.degrees(math.atan2(z.imag, z.real)):+.0f}°':>{width}}" for z in row)
        lines.append(f"{f'{j} {name}':<12}{cells}   {r:.3g}")
    return "\n".join(lines) + "\n"


# -- sweep ------------------------------------------------------------------------------
async def sweep_poses(driver_cls: type, base_options: dict[str, Any], spec: Any, q2_deg: np.ndarray,
                      q3_deg: np.ndarray, *, base_pose_deg: Sequence[float], progress=None,
                      name: str = "sim") -> list[dict[str, Any]]:
    """Tune `spec` at every (q2, q3) of the grid, the other joints at `base_pose_deg`;
    one row per pose with the PID, the identified and true P, and the true margins."""
    from urtune import tune

    rows: list[dict[str, Any]] = []
    for a in q2_deg:
        for b in q3_deg:
            pose = list(base_pose_deg)
            pose[1], pose[2] = float(a), float(b)
            row: dict[str, Any] = {"q2_deg": float(a), "q3_deg": float(b)}
            driver = driver_cls(driver_cls.Config.from_options(
                {**base_options, "pose": ",".join(f"{x:g}" for x in pose)}, driver=name))
            try:
                async with driver:
                    res = (await tune(driver, spec)).model_dump(mode="json")
                pid, truth = res["pid"], res.get("truth") or {}
                row.update(kp=pid["kp"], ti=pid["ti"], td=pid["td"], alpha_deg=pid.get("alpha_deg"),
                           P=res["identification"]["P"], dP=res["identification"]["dP"],
                           P_true=truth.get("P"), dP_true=truth.get("dP"),
                           gm=truth.get("gm"), pm_deg=truth.get("pm_deg"), ms=truth.get("ms"))
            except (UrtuneError, ValueError) as exc:
                row["error"] = str(exc)
            rows.append(row)
            if progress is not None:
                progress(row)
    return rows


def plot_sweep(rows: list[dict[str, Any]], q2_deg: np.ndarray, q3_deg: np.ndarray, path: str | Path,
               title: str = "") -> Path:
    """Heat maps of Kp, Ti, Td and the true GM, PM, Ms over the (q2, q3) grid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [("kp", "Kp"), ("ti", "Ti (s)"), ("td", "Td (s)"), ("gm", "true GM"), ("pm_deg", "true PM (deg)"), ("ms", "true Ms")]
    n2, n3 = len(q2_deg), len(q3_deg)
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    for ax, (key, label) in zip(axes.flat, keys):
        grid = np.full((n2, n3), np.nan)
        for i in range(n2):
            for k in range(n3):
                v = rows[i * n3 + k].get(key)
                if isinstance(v, (int, float)) and math.isfinite(v):
                    grid[i, k] = v
        im = ax.imshow(grid.T, origin="lower", aspect="auto", cmap="viridis",
                       extent=_extent(q2_deg, q3_deg))
        fig.colorbar(im, ax=ax)
        for i in range(n2):
            for k in range(n3):
                if np.isfinite(grid[i, k]):
                    ax.text(q2_deg[i], q3_deg[k], f"{grid[i, k]:.3g}", ha="center", va="center", fontsize=7, color="w")
        ax.set_title(label)
        ax.set_xlabel("q2 (deg)")
        ax.set_ylabel("q3 (deg)")
    fig.suptitle(title or "PID and true margins over the pose")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return Path(path)


def _extent(a: np.ndarray, b: np.ndarray) -> list[float]:
    da = (a[1] - a[0]) / 2 if len(a) > 1 else 5.0
    db = (b[1] - b[0]) / 2 if len(b) > 1 else 5.0
    return [a[0] - da, a[-1] + da, b[0] - db, b[-1] + db]


def _sweep_html(out: dict[str, Any], image: str) -> str:
    def f(v: Any) -> str:
        return f"{v:.4g}" if isinstance(v, (int, float)) else ("—" if v is None else str(v))

    head = "<tr><th>q2 (deg)</th><th>q3 (deg)</th><th>Kp</th><th>Ti (s)</th><th>Td (s)</th><th>true GM</th><th>true PM (deg)</th><th>Ms</th><th>note</th></tr>"
    body = "".join(
        f"<tr><td>{f(r['q2_deg'])}</td><td>{f(r['q3_deg'])}</td><td>{f(r.get('kp'))}</td><td>{f(r.get('ti'))}</td>"
        f"<td>{f(r.get('td'))}</td><td>{f(r.get('gm'))}</td><td>{f(r.get('pm_deg'))}</td><td>{f(r.get('ms'))}</td>"
        f"<td>{r.get('error', '')}</td></tr>" for r in out["table"])
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>urtune sweep joint {out['joint']}</title>"
            "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}td,th{border:1px solid #ccc;padding:3px 6px}"
            "table{border-collapse:collapse}img{max-width:100%}</style></head><body>"
            f"<h1>Pose sweep, joint {out['joint']} ({out['joint_name']})</h1><img src='{image}' alt='heat maps'>"
            f"<table>{head}{body}</table></body></html>\n")


def sweep(ctx: CommandContext, argv: Sequence[str]) -> int:
    """urtune sweep: tune over an N×N grid of (q2, q3); table in --json, heat maps in --report."""
    from urtune.app.commands import spec_arguments, spec_from_args
    from urtune.spec import joint_index

    from .config import parse_pose

    p = ArgParser(prog=ctx.prog, description="Tune one joint at every pose of an N×N (q2, q3) grid and report "
                "how Kp, Ti, Td and the true margins vary (simulator only).")
    spec_arguments(p)
    p.add_argument("--grid", type=int, default=3, help="N: grid points per axis (default 3)")
    p.add_argument("--q2", default="-135,-15", help="q2 range MIN,MAX in degrees, written --q2=-135,-15 (the default)")
    p.add_argument("--q3", default="-135,-15", help="q3 range MIN,MAX in degrees, written --q3=-135,-15 (the default)")
    p.add_argument("--json", metavar="PATH|-", help="write the table as JSON")
    p.add_argument("--report", type=Path, metavar="DIR", help="write sweep.png (heat maps) and index.html")
    ns = p.parse_args(list(argv))
    if not 1 <= ns.grid <= 25:
        raise ConfigError(f"--grid: expected 1..25 points per axis, got {ns.grid}")
    q2r, q3r = _pair(ns.q2, "--q2"), _pair(ns.q3, "--q3")
    cls = ctx.driver_class()
    if "pose" not in cls.Config.model_fields:
        raise ConfigError(f"sweep needs a driver that can set its start pose (the simulator); got {ctx.driver_name!r}")
    base: dict[str, Any] = {"return_to_start": False}
    if ns.step is None:
        base["step"] = 0.0  # the sweep maps the design; validation steps are optional
    specs = spec_from_args(ctx, ns, base)
    if len(specs) != 1:
        raise ConfigError("--joint: sweep tunes one joint")
    spec = specs[0]
    options = ctx.options(cls)
    base_pose = parse_pose(ns.pose or options.get("pose", "paper1"))
    cls.Config.from_options({**options, "pose": ns.pose or options.get("pose", "paper1")}, driver=ctx.driver_name)
    ctx.check_outputs(json=ns.json, report=ns.report)  # before the first pose is tuned
    n = ns.grid
    q2 = np.linspace(q2r[0], q2r[1], n) if n > 1 else np.array([0.5 * (q2r[0] + q2r[1])])
    q3 = np.linspace(q3r[0], q3r[1], n) if n > 1 else np.array([0.5 * (q3r[0] + q3r[1])])
    stream = sys.stderr if ns.json == "-" else ctx.stdout
    j = joint_index(spec.joint)

    def progress(row: dict[str, Any]) -> None:
        if "error" in row:
            stream.write(f"  q2 {row['q2_deg']:7.1f}  q3 {row['q3_deg']:7.1f}  failed: {row['error']}\n")
        else:
            stream.write(f"  q2 {row['q2_deg']:7.1f}  q3 {row['q3_deg']:7.1f}  Kp {row['kp']:.4g}  Ti {row['ti']:.4g}  "
                         f"Td {row['td']:.4g}  true GM {_g(row['gm'])}  PM {_g(row['pm_deg'])}°  Ms {_g(row['ms'])}\n")
        stream.flush()

    stream.write(f"sweep: joint {j + 1}, {n}×{n} poses, q2 {q2r[0]:g}…{q2r[1]:g}°, q3 {q3r[0]:g}…{q3r[1]:g}°\n")
    rows = anyio.run(lambda: sweep_poses(cls, {k: v for k, v in options.items() if k != "pose"}, spec, q2, q3,
                                          base_pose_deg=base_pose, progress=progress, name=ctx.driver_name))
    from urtune.messages import UR_JOINT_NAMES

    out = {"driver": ctx.driver_name, "joint": j + 1, "joint_name": UR_JOINT_NAMES[j],
           "spec": spec.model_dump(mode="json"), "base_pose_deg": list(base_pose),
           "grid": {"q2_deg": q2.tolist(), "q3_deg": q3.tolist()}, "table": rows}
    ok = [r for r in rows if "error" not in r]
    if ok:
        kp = [r["kp"] for r in ok]
        stream.write(f"Kp varies {min(kp):.4g}…{max(kp):.4g} over {len(ok)} poses ({len(rows) - len(ok)} failed)\n")
    _dump(out, ns.json)
    if ns.report is not None:
        ns.report.mkdir(parents=True, exist_ok=True)
        plot_sweep(rows, q2, q3, ns.report / "sweep.png", f"joint {j + 1}: PID and true margins over (q2, q3)")
        (ns.report / "index.html").write_text(_sweep_html(out, "sweep.png"), encoding="utf-8")
        ctx.say(f"report: {ns.report / 'index.html'}")
    return 0 if ok else 1


def _g(v: Any) -> str:
    return f"{v:.3g}" if isinstance(v, (int, float)) else "—"
