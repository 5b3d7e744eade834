"""docs/applying.md: its example runs as written on a real exported PID, and the loop it
runs is the closed loop python-control computes from the plant and the PID's difference
equations (written here from docs/method.md §4, not from urtune.method.pid)."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
from pathlib import Path

import numpy as np
import pytest

from urtune.app.cli import main

DOC = Path(__file__).resolve().parents[2] / "docs" / "applying.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), re.S)


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    """A real lti tune (the doc's plant), exported with `urtune export --format json`."""
    d = tmp_path_factory.mktemp("apply")
    res = d / "result.json"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert main(["--driver", "lti", "tune", "--json", str(res)]) == 0
        assert main(["export", str(res), "--format", "json", "--output", str(d / "pid.json")]) == 0
    return d


def run_doc(directory: Path) -> dict:
    blocks = python_blocks()
    assert len(blocks) == 1
    ns: dict = {}
    cwd = os.getcwd()
    os.chdir(directory)
    try:
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            exec(compile(blocks[0], str(DOC), "exec"), ns)
    finally:
        os.chdir(cwd)
    ns["_stdout"] = out.getvalue()
    return ns


def test_doc_example_tracks_the_step_as_python_control_predicts(exported):
    import control

    ns = run_doc(exported)
    g = json.loads((exported / "pid.json").read_text())["joints"][0]
    kp, ti, td, n, ts, b, c = (g["isa"]["kp"], g["isa"]["ti_s"], g["isa"]["td_s"], g["n_filter"], g["period_s"],
                               g["b"], g["c"])
    assert c == 0.0  # the reference path below has no derivative kick at the start (the PID's reset)
    y_doc = np.asarray(ns["y_log"])
    u_doc = np.asarray(ns["u_log"])
    step = ns["step"]
    assert np.max(np.abs(u_doc)) < g["limits"]["u_max_rad_s"]  # linear: no saturation

    # the plant, ZOH of 2/(0.05 s + 1) with a 0.01 s delay
    a = math.exp(-ts / 0.05)
    delay = round(0.01 / ts)
    P = control.tf([2 * (1 - a)], [1, -a], ts) * control.tf([1], [1] + [0] * delay, ts)
    # the PID's difference equations: I[k] = I[k-1] + Kp·Ts/Ti·e[k];
    # D[k] = β·D[k-1] + Kp·g·(v[k] - v[k-1]), v = c·r - y; u = Kp·(b·r - y) + I + D
    beta = td / (td + n * ts)
    gd = td * n / (td + n * ts)
    integ = control.tf([kp * ts / ti, 0], [1, -1], ts)
    deriv = control.tf([kp * gd, -kp * gd], [1, -beta], ts)
    C = kp + integ + deriv
    Cr = kp * b + integ + c * deriv
    T = control.minreal(P * Cr / (1 + P * C), verbose=False)
    k = np.arange(y_doc.size)
    _, y_ref = control.forced_response(T, T=k * ts, U=np.full(k.size, step))
    assert np.max(np.abs(y_doc - y_ref)) < 1e-9 * step
    # it tracks: the final error is what the loop's DC gain says (integral action: zero)
    assert abs(step - y_doc[-1]) < 1e-3 * step
    assert abs(complex(T(1.0)) - 1.0) < 1e-9
    assert "final error" in ns["_stdout"]
    # and it did move: the response rose through 90 % of the step well inside the record
    assert np.argmax(y_doc >= 0.9 * step) * ts < 0.5


def test_doc_yaml_example_matches_an_export_layout(exported, tmp_path):
    """The ros2 example in the doc has the keys `urtune export --format ros2 --ros jazzy`
    writes: the top level, a tuned joint's gains and a pass-through joint's."""
    yaml = pytest.importorskip("yaml")
    doc_yaml = re.findall(r"```yaml\n(.*?)```", DOC.read_text(encoding="utf-8"), re.S)[0]
    shown = yaml.safe_load(doc_yaml)
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert main(["export", str(exported / "result.json"), "--format", "ros2", "--ros", "jazzy",
                     "--output", str(tmp_path / "p.yaml")]) == 0
    real = yaml.safe_load((tmp_path / "p.yaml").read_text())
    name = "urtune_pid_controller"
    shown_p, real_p = shown[name]["ros__parameters"], real[name]["ros__parameters"]
    assert set(shown_p) == set(real_p) and shown_p["dof_names"] == real_p["dof_names"]

    def split(gains: dict) -> tuple[dict, dict]:
        tuned = {k: v for k, v in gains.items() if v["p"] > 0}
        return next(iter(tuned.values())), next(v for v in gains.values() if v["p"] == 0)

    (t_shown, pt_shown), (t_real, pt_real) = split(shown_p["gains"]), split(real_p["gains"])
    assert set(t_shown) == set(t_real) and pt_shown == pt_real
