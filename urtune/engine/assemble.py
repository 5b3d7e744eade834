"""The last phase of `tune`: the result assembled from what the phases found — the
driver's truth beside it (sim, lti: never used by the verdict), the notes, the timing, the
per-cycle records — validated into the typed TuneResult once and handed to the taps."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from urtune.engine.driver import Driver
from urtune.engine.guard import timing
from urtune.engine.session import CycleLoop, Trace
from urtune.messages import complex_json
from urtune.method.kc import PIDDesign
from urtune.method.margins import loop_margins
from urtune.method.pid import pid_response
from urtune.method.pipeline import DesignOutcome
from urtune.results import TuneResult

__all__ = ["assemble_result", "version"]



def version() -> str:
    from urtune import __version__

    return __version__


async def assemble_result(sess: CycleLoop, driver: Driver, sine: Trace, omega: float, amplitude: float,
                          outcome: DesignOutcome, sections: dict[str, Any], notes: list[str], *,
                          truth: bool = True) -> TuneResult:
    """The TuneResult of a finished run (`sections`: baseline, survey, identification, pid,
    validation, verdict as the phases found them); the driver's truth beside it when it has
    one and `truth` asks for it (nobody reads it otherwise: it is not computed)."""
    spec, j, fp = sess.spec, sess.j, outcome.point
    found_truth: dict[str, Any] | None = None
    if truth and driver.info.has("truth"):
        found_truth = t = await _truth(driver, j, omega, outcome.design, sess.ts, spec.n_filter)
        tP, tdP = complex(t["P"]["re"], t["P"]["im"]), complex(t["dP"]["re"], t["dP"]["im"])
        t["P_rel_error"] = abs(fp.P - tP) / abs(tP)
        t["dP_rel_error"] = abs(fp.dP - tdP) / abs(tdP)
        t["bound_covers_P"] = t["P_rel_error"] <= outcome.bound["P_rel"]
        t["bound_covers_dP"] = t["dP_rel_error"] <= outcome.bound["dP_rel"]
    notes = list(notes)
    out = dict(sections)
    if sess.limited:
        notes.append(f"command limited by velocity/acceleration limits in {sess.limited} cycles")
    found = timing(sess, driver)
    if found:
        out["timing"] = found
        note = _timing_note(found)
        if note:
            notes.append(note)
    out["notes"] = notes
    motion = sess.cycles * sess.ts  # every cycle driven (equal to the traces' samples, repeated phases too)
    # the sections are built as JSON-shaped dicts and validated into the typed models once
    result = TuneResult.model_validate(dict(
        urtune_version=version(),
        spec=spec.model_dump(mode="json"),
        driver=driver.info.to_dict(),
        joint=j + 1,
        joint_name=driver.info.joint_names[j],
        start_pose=list(sess.q0),
        truth=found_truth,
        records=_records(sess, sine, omega, amplitude, outcome),
        events=sess.events,
        omega=omega,
        motion_time=motion,
        envelope={**sess.envelope.to_dict(), "measured_velocity": sess.peak_velocity,
                  "measured_command_acceleration": sess.peak_command_acceleration},
        **out,
    ))
    if sess.taps is not None:
        sess.taps.result(result.model_dump(mode="json"))
    return result


def _records(sess: CycleLoop, sine: Trace, omega: float, amplitude: float, outcome: DesignOutcome) -> dict[str, Any]:
    """Every phase's trace; the sine's with its error and the error's transient part."""
    fp = outcome.point
    sine_rec: dict[str, Any] = dict(sine.to_dict())
    e = np.asarray(sine.w) - np.asarray(sine.y)
    sine_rec["e"] = e.tolist()
    S = fp.S or 0j
    n = np.arange(e.size)
    ess = amplitude * np.imag(S * np.exp(1j * omega * sess.ts * n))
    sine_rec["e_tr"] = (e - ess - fp.bias).tolist()
    records: dict[str, Any] = {
        "sine": sine_rec,
        "steps": {k[len("validate_"):]: v.to_dict() for k, v in sess.traces.items() if k.startswith("validate_")},
    }
    for name, trace in sess.traces.items():  # pre_roll, survey, travel, post_roll, design, return
        if name != "sine" and not name.startswith("validate_"):
            records[name] = trace.to_dict()
    return records


async def _truth(driver: Driver, j: int, omega: float, design: PIDDesign | None, ts: float, nf: float) -> dict[str, Any]:
    grid = np.unique(np.concatenate([np.logspace(-1, math.log10(0.98 * math.pi / ts), 1200), [omega]]))
    P, dP = await driver.true_response(j, grid)
    P, dP = np.asarray(P), np.asarray(dP)
    k = int(np.flatnonzero(grid == omega)[0])
    out: dict[str, Any] = {"P": complex_json(complex(P[k])), "dP": complex_json(complex(dP[k])), "omega_bar": omega}
    if design is None:
        return out
    C, _ = pid_response(design.kp, design.ti, design.td, grid, period=ts, n_filter=nf)
    L = P * C
    m = loop_margins(grid, L)
    return {**out, **m.to_dict(), "omega": grid.tolist(), "L_re": L.real.tolist(), "L_im": L.imag.tolist()}


def _timing_note(found: dict[str, Any]) -> str | None:
    if not found or not (found["late"] or found["missed"]):
        return None
    per = ", ".join(f"{k} {v['late']}/{v['missed']}" for k, v in found["phases"].items() if v["late"] or v["missed"])
    return (f"real-time loop: {found['late']} late and {found['missed']} missed controller cycles "
            f"(late/missed per phase: {per}); see the result's timing")
