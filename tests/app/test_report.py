"""The HTML/PNG report: files produced, valid non-blank images, html embeds them."""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from urtune.app.failure import FailedRun
from urtune.app.report import write_report
from urtune.results import TuneResult, Verdict
from result_support import lti_result

PNG_SIG = b"\x89PNG\r\n\x1a\n"


def cx(z: complex) -> dict:
    return {"re": float(z.real), "im": float(z.imag)}


def png_pixels(path: Path) -> tuple[int, int, np.ndarray]:
    """Signature and IHDR read by hand; pixels decoded by Pillow (0..255 ints)."""
    from PIL import Image

    data = path.read_bytes()
    assert data[:8] == PNG_SIG and data[12:16] == b"IHDR"
    w, h = struct.unpack(">II", data[16:24])
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        px = np.asarray(im.convert("RGBA"), dtype=np.int32)
    assert px.shape[:2] == (h, w)
    return w, h, px


TS, OMEGA, C_TEST, AMP, TAU = 0.002, 22.0, 2.0, 0.05, 0.05
KP, TI, TD, NF = 3.0, 0.2, 0.01, 10.0


def plant(w):
    """The exact sampled first-order lag with one sample of delay: (1 − a)/((z − a)·z)."""
    a = math.exp(-TS / TAU)
    z = np.exp(1j * np.asarray(w, dtype=float) * TS)
    return (1 - a) / (z - a) / z


def pid_c(w):
    """The discrete PID's feedback path from its difference equations (docs/method.md §4)."""
    z = np.exp(1j * np.asarray(w, dtype=float) * TS)
    beta, g = TD / (TD + NF * TS), TD * NF / (TD + NF * TS)
    return KP * (1 + TS / TI * z / (z - 1) + g * (1 - 1 / z) / (1 - beta / z))


def _laid_over(base: dict, top: dict) -> dict:
    """`base` with every key of `top` in it, objects merged key by key (anything else replaced)."""
    out = dict(base)
    for k, v in top.items():
        out[k] = _laid_over(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


def synthetic_result(*, truth: bool = True, steps: bool = True, design: bool = True, survey: bool = True,
                     records: bool = True) -> TuneResult:
    """A realistic, complete TuneResult: a first-order-plus-delay velocity loop at 500 Hz, tested
    with a P controller (C = 2), the paper's circle for GM 2 / PM 45°, and a discrete PID;
    the sine recorded at absolute times from 18 s, the PID's step travelling at −0.04 rad/s.
    Every number a plot draws is set here from the analytic plant; the fields no plot reads
    (and the ones the schema requires besides) are a real lti tune's."""
    ts, omega, c_test, amp = TS, OMEGA, C_TEST, AMP
    a = math.exp(-ts / TAU)
    n = int(30 * 2 * math.pi / omega / ts)
    k = np.arange(n)
    w = amp * np.sin(omega * ts * k)
    y = np.zeros(n)
    u = np.zeros(n)
    v0 = -0.04
    for i in range(n - 1):
        u[i] = c_test * (w[i] - y[i])
        y[i + 1] = a * y[i] + (1 - a) * u[i - 1 if i else 0]
    e = w - y
    P = complex(plant(omega))
    S = 1 / (1 + c_test * P)
    e_ss = np.imag(amp * S * np.exp(1j * omega * ts * k))
    gm, pm = 2.0, math.radians(45.0)
    Cc = (1 - 1 / gm**2) / (2 * (math.cos(pm) - 1 / gm))
    R = Cc - 1 / gm
    C0 = complex(pid_c(omega))
    L = P * C0
    h = 1e-5
    dL = P * complex((pid_c(omega + h) - pid_c(omega - h)) / (2 * h)) + C0 * (-0.004 + 0.01j)
    wgrid = np.logspace(-1, math.log10(0.98 * math.pi / ts), 300)
    Lg = pid_c(wgrid) * plant(wgrid)
    tones = 2 * math.pi / 0.5 * np.array([1, 2, 3, 4, 5, 6, 7, 8, 10, 12])
    Pt = plant(tones)
    t_step = (np.arange(500) * ts).tolist()
    step_w = [0.05] * 500
    travel = 0.04
    result = {
        "spec": {"joint": 2, "omega": omega, "amplitude": amp, "test_gain": c_test, "gm": 2.0, "pm": 45.0,
                 "limits": {"max_velocity": 0.5}},
        "driver": {"name": "lti", "period": ts, "joint_names": ["base", "shoulder", "elbow", "wrist1", "wrist2", "wrist3"],
                   "limits": {"velocity": [3.0] * 6}},
        "joint": 2,
        "joint_name": "shoulder",
        "start_pose": [0.0, -math.pi / 2, 0.3, 0.0, 1.0, 0.0],
        "omega": omega,
        "identification": {"omega": omega, "S": cx(S), "dS": cx(0.01 - 0.02j), "P": cx(P), "dP": cx(-0.004 + 0.01j),
                           "controller_gain": c_test,
                           "error_bound": {"P_rel": 0.05, "dP_rel": 0.2},
                           "error_bound_terms": {"P_rel": 0.05, "dP_rel": 0.2, "noise_P_rel": 0.008217690116426738},
                           "diagnostics": {"K": 120, "transient_length": 286, "bias": 1e-5, "noise_std": 0.0,
                                           "window": [286, n], "window_s": [0.571999999999937, n * ts],
                                           "se_P": 0.0014361498217195067, "amplitude": amp}},
        "pid": {"kp": KP, "ti": TI, "td": TD, "ki": KP / TI, "kd": KP * TD, "alpha_deg": 40.0, "L": cx(L),
                "dL": cx(dL), "C": cx(C0), "omega": omega, "third_condition": "ti_ratio",
                "setpoint_weight": {"b": 0.85, "c": 0.0, "reason": "given"},
                "slope_mismatch": 1e-4, "slope_mismatch_deg": 1e-4, "rule": "ti=4td", "gm": 2.0, "pm_deg": 45.0,
                "Cc": Cc, "R": R, "period": ts, "n_filter": NF, "b": 0.85, "c": 0.0, "notes": ["another tangency at α = 61°"],
                "uncertainty": {"samples": 40, "infeasible_fraction": 0.0, "kp_rel_std": 0.04143459950427913,
                                "ti_rel_std": 0.025416276398635418, "td_rel_std": 0.025416276398635418},
                "predicted": {"gm": 6.315319391918105, "pm_deg": 43.75805340777177, "ms": 1.7773495793142868}},
        "verdict": {"accepted": True, "reasons": [], "beats_default": True, "checks": {
            "predicted_pm": {"value": 43.75805340777177, "limit": 42.75, "passed": True,
                             "what": "phase margin predicted from the measured picture, °"},
            "P_error_bound": {"value": 0.05, "limit": 0.15, "passed": True, "what": "error bound of P(jω̄), relative"}}},
        "survey": {"picture": {"omega": tones.tolist(), "P_re": Pt.real.tolist(), "P_im": Pt.imag.tolist(),
                               "se_P": (0.01 * np.abs(Pt)).tolist(), "dc_gain": 1.0}},
        "validation": {"step": 0.05, "travelling": travel,
                       "default": {"overshoot_pct": 12.0, "rise_time": 0.05, "settling_time": 0.3, "iae": 0.01,
                                   "final_error": 0.0001719856495855654},
                       "pid": {"overshoot_pct": 4.0, "rise_time": 0.03, "settling_time": 0.12, "iae": 0.004,
                               "final_error": 6.0174444994516574e-05}},
        "truth": ({"P": cx(P), "dP": cx(-0.004 + 0.01j), "gm": 2.1, "pm_deg": 47.0, "ms": 1.6,
                   "omega": wgrid.tolist(), "L_re": Lg.real.tolist(), "L_im": Lg.imag.tolist()} if truth else None),
        "notes": ["sine amplitude lowered to 0.0552 rad/s so the joint never reverses"],
        "records": {
            "sine": {"t": (18.0 + k * ts).tolist(), "w": w.tolist(), "y": y.tolist(), "e": e.tolist(),
                     "u": (v0 + u).tolist(), "e_tr": (e - e_ss)[:200].tolist()},
            "steps": ({"default": {"t": [12.3 + t for t in t_step], "w": step_w,
                                   "y": [0.05 * (1 - math.exp(-t / 0.03)) for t in t_step],
                                   "u": [travel + v for v in step_w]},
                       "pid": {"t": [14.4 + t for t in t_step], "w": [-v for v in step_w],
                               "y": [-0.05 * (1 - math.exp(-t / 0.02)) for t in t_step],
                               "u": [-travel - 0.05 - 0.02 * math.exp(-t / 0.02) for t in t_step]}} if steps else {}),
        },
    }
    top = json.loads(json.dumps(result))  # exactly what a JSON file holds
    typed = _laid_over(lti_result(), top)
    typed["records"] = top["records"] if records else {}
    if not design:
        typed["pid"] = None
    if not survey:
        typed["survey"] = None
    if not records:
        typed["validation"] = None
    return TuneResult.model_validate(typed)


def check_png(path: Path) -> np.ndarray:
    assert path.stat().st_size > 5000
    w, h, px = png_pixels(path)
    assert 300 <= w <= 2000 and 300 <= h <= 2000
    # not blank: many distinct colours and a good share of non-white pixels
    rgb = px[..., :3].reshape(-1, 3)
    assert len({tuple(p) for p in rgb[:: max(1, len(rgb) // 20000)]}) > 20
    assert (rgb.min(axis=1) < 200).mean() > 0.02
    return px


@pytest.fixture(scope="module")
def full_report(tmp_path_factory):
    """The synthetic result's report, rendered once for the tests that read it (matplotlib
    takes about a second a report)."""
    out = tmp_path_factory.mktemp("rep")
    return out, write_report(synthetic_result(), out)


def test_full_report(full_report):
    out, index = full_report
    assert index == out / "index.html"
    page = index.read_text()
    for name in ("nyquist.png", "sine.png", "steps.png"):
        assert f'src="{name}"' in page
        check_png(out / name)
    assert "shoulder" in page and "ti=4td" in page and "true GM" in page
    assert "overshoot" in page and "12" in page


def test_nyquist_has_the_red_circle_and_blue_true_loop(full_report, tmp_path):
    px = check_png(full_report[0] / "nyquist.png")[..., :3]
    r, g, b = px[..., 0], px[..., 1], px[..., 2]
    redish = (r > 180) & (g < 120) & (b < 120)  # circle outline (tab:red)
    blueish = (b > 150) & (r < 80)  # true loop (tab:blue)
    assert redish.sum() > 200 and blueish.sum() > 100
    write_report(synthetic_result(truth=False), tmp_path / "nt")
    px2 = check_png(tmp_path / "nt" / "nyquist.png")[..., :3]
    assert ((px2[..., 2] > 150) & (px2[..., 0] < 80)).sum() < blueish.sum() / 5


def test_missing_parts_are_tolerated(tmp_path):
    index = write_report(synthetic_result(truth=False, steps=False), tmp_path)
    page = index.read_text()
    assert 'src="steps.png"' not in page and not (tmp_path / "steps.png").exists()
    assert 'src="nyquist.png"' in page and "true GM" not in page
    bare = synthetic_result(truth=False, design=False, survey=False, records=False)
    page = write_report(bare, tmp_path / "bare").read_text()
    assert page.count("<img") == 1 and 'src="bode.png"' in page  # the identified point alone
    assert "no design" in page and "Validation (step tests)" not in page and "Noise sensitivity" not in page


def test_report_imports_matplotlib_only_when_called():
    code = "import sys, urtune.app.report; assert 'matplotlib' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


# -- the data behind the plots, against independent truth --------------------------------

from urtune.app.report import bode_data, frequency_ticks, nyquist_data, sine_data, step_data, write_reports  # noqa: E402


def test_bode_truth_plant_is_the_analytic_plant():
    """true P = true L / C: with C the discrete PID as it runs, it is the analytic plant."""
    d = bode_data(synthetic_result())
    w = d["truth"]["omega"]
    np.testing.assert_allclose(d["truth"]["P"], plant(w), rtol=1e-9)
    np.testing.assert_allclose(d["truth"]["C"], pid_c(w), rtol=1e-12)
    # the measured picture passes through its tones; its loop is picture × C
    pic, tones = d["picture"], d["tones"]
    P_at_tones = np.interp(np.log(tones["omega"]), np.log(pic["omega"]), pic["P"].real)
    assert np.max(np.abs(P_at_tones - plant(tones["omega"]).real)) < 0.02
    np.testing.assert_allclose(pic["L"], pic["P"] * pid_c(pic["omega"]), rtol=1e-12)
    assert d["point"]["omega"] == OMEGA and d["point"]["P_rel"] == 0.05
    assert abs(d["point"]["P"] - plant(OMEGA)) < 1e-12


def test_nyquist_disc_and_tangent_from_first_principles():
    r = synthetic_result()
    d = nyquist_data(r)
    P, C = complex(plant(OMEGA)), complex(pid_c(OMEGA))
    L = P * C
    assert abs(d["point"]["L"] - L) < 1e-12
    assert d["point"]["radius"] == pytest.approx(0.05 * abs(L), rel=1e-12)
    # dC/dω by a central difference of the PID's own difference-equation response
    h = 1e-5
    dC = complex((pid_c(OMEGA + h) - pid_c(OMEGA - h)) / (2 * h))
    dP = -0.004 + 0.01j
    assert abs(d["tangent"]["dL"] - (P * dC + C * dP)) < 1e-6 * abs(P * dC + C * dP)
    bound = abs(dC) * 0.05 * abs(P) + abs(C) * 0.2 * abs(dP)
    assert d["tangent"]["dL_bound"] == pytest.approx(bound, rel=1e-6)
    assert d["circle"] == (r.pid.Cc, r.pid.R)
    assert set(d["curves"]) == {"truth", "picture"}


def test_frequency_ticks_sit_on_the_curve_at_round_frequencies():
    w = np.logspace(0, 3, 2000)
    L = plant(w) * pid_c(w)
    ticks = frequency_ticks(w, L)
    assert [x for x, _ in ticks] == [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000]
    for x, z in ticks:
        exact = complex(plant(x) * pid_c(x))
        assert abs(z - exact) < 2e-3 * abs(exact)


def test_sine_is_in_time_from_its_start_and_u_less_the_travel():
    r = synthetic_result()
    s = sine_data(r)
    assert s["t"][0] == 0.0 and s["t"][1] == pytest.approx(TS)  # the record starts at 18 s
    assert s["window_s"] == pytest.approx((286 * TS, len(s["t"]) * TS))
    assert s["K_s"] == pytest.approx(286 * TS)
    assert s["u_offset"] == pytest.approx(-0.04, abs=1e-12)
    e = np.asarray(r.records.sine.e)
    np.testing.assert_allclose(s["u"][:-1], C_TEST * e[:-1], atol=1e-12)  # u = v0 + C·e


def test_steps_overlay_in_the_step_direction_with_the_command():
    steps = step_data(synthetic_result())
    assert [s["name"] for s in steps] == ["default", "pid"]
    for s in steps:
        assert s["t"][0] == 0.0 and np.all(s["w"] == 0.05)
        assert s["y"][-1] == pytest.approx(0.05, rel=1e-6)  # both rise towards +step
    d, p = steps
    assert p["sign"] == -1.0
    np.testing.assert_allclose(d["u"], 0.05, atol=1e-12)  # the robot's own: the command is the reference
    t = np.arange(500) * TS
    np.testing.assert_allclose(p["u"], 0.05 + 0.02 * np.exp(-t / 0.02), atol=1e-12)


# -- the pages ----------------------------------------------------------------------------

def _text(page: str) -> str:
    import html as _html
    import re

    return _html.unescape(re.sub(r"<[^>]+>", " ", page))


def _too_many_digits(text: str) -> list[str]:
    """Numbers printed with more than 6 significant digits (float noise like 0.571999999999937)."""
    import re

    bad = []
    for tok in re.findall(r"\d+(?:\.\d+)?(?:e[−+-]?\d+)?", text):
        mant = tok.split("e")[0]
        sig = mant.replace(".", "").lstrip("0")
        if "." in mant and len(sig) > 6:
            bad.append(tok)
    return bad


def test_page_has_verdict_checks_noise_notes_and_units(full_report):
    tmp_path, index = full_report
    page = index.read_text()
    text = _text(page)
    assert "ACCEPTED" in text and "predicted_pm" in text and "P_error_bound" in text
    assert "phase margin predicted from the measured picture, °" in text and "42.75" in text
    assert "Noise sensitivity" in text and "Kp (%)" in text and "4.1" in text
    assert "sine amplitude lowered" in text and "another tangency" in text  # result and design notes
    for unit in ("IAE (rad)", "final error (rad/s)", "rise time 10–90 % (s)", "settling time (s)", "overshoot (%)",
                 "window_s (s)", "Ti (s)", "Td (s)", "ω̄ (rad/s)"):
        assert unit in text, unit
    assert "0.572" in text and "0.5719999" not in text
    assert "shoulder_lift_joint" in text  # the UR ROS 2 name
    assert _too_many_digits(text) == []
    for name in ("bode.png", "nyquist.png", "sine.png", "steps.png"):
        assert f'src="{name}"' in page
        check_png(tmp_path / name)


def test_the_digit_check_catches_float_noise():
    assert _too_many_digits("window 0.571999999999937 s") == ["0.571999999999937"]
    assert _too_many_digits("Kp 1.766, N 10, 1799 samples, 6.017e−05") == []


def test_rejected_verdict_shows_reasons_and_failed_checks(tmp_path):
    r = synthetic_result()
    r.verdict = Verdict.model_validate({"accepted": False, "reasons": ["predicted PM 30° below 42.75°"], "checks": {
        "predicted_pm": {"value": 30.0, "limit": 42.75, "passed": False, "what": "phase margin, °"}}})
    text = _text(write_report(r, tmp_path).read_text())
    assert "REJECTED" in text and "predicted PM 30° below 42.75°" in text and "FAIL" in text


def _links(page: str) -> list[str]:
    import re

    return re.findall(r'(?:href|src)="([^"]+)"', page)


@pytest.mark.slow
def test_several_results_get_an_index_whose_links_resolve(tmp_path):
    a, b = synthetic_result(), synthetic_result()
    b.joint, b.joint_name = 3, "elbow"
    c = synthetic_result()
    c.start_pose = [0.0, -1.0, 0.5, 0.0, 1.0, 0.0]  # joint 2 again, at another pose
    fleet = synthetic_result()
    fleet.robot = "cell1/ur10"
    aborted = FailedRun({"joint": 4, "joint_name": "wrist1", "aborted": "velocity beyond the limit"})
    index = write_reports([a, b, c, fleet, aborted], tmp_path / "out")
    assert index == tmp_path / "out" / "index.html"
    page = index.read_text()
    links = _links(page)
    assert sorted(links) == sorted(["joint2-shoulder-pose1/index.html", "joint3-elbow/index.html",
                                    "joint2-shoulder-pose2/index.html", "cell1/ur10/joint2-shoulder/index.html"])
    for link in links:
        sub = (index.parent / link).resolve()
        assert sub.is_file()
        sub_page = sub.read_text()
        for inner in _links(sub_page):
            assert (sub.parent / inner).resolve().is_file(), inner  # plots and the way back to the index
        assert (sub.parent / "bode.png").is_file()
    text = _text(page)
    assert "aborted: velocity beyond the limit" in text and "accepted" in text
    assert _too_many_digits(text) == []


def test_one_result_is_a_flat_page(tmp_path):
    index = write_reports([synthetic_result()], tmp_path)
    assert index == tmp_path / "index.html" and (tmp_path / "nyquist.png").is_file()
    assert "all joints" not in index.read_text()


@pytest.mark.slow
def test_cli_tune_two_joints_writes_the_index(tmp_path, capsys):
    """`tune --joint 2,3 --one-at-a-time --report out/` gives out/index.html linking both joints."""
    from urtune.app.cli import main

    out = tmp_path / "out"
    assert main(["--driver", "lti", "tune", "--joint", "2,3", "--one-at-a-time", "--report", str(out)]) == 0
    assert f"report: {out / 'index.html'}" in capsys.readouterr().err
    links = _links((out / "index.html").read_text())
    assert links == ["joint2-shoulder/index.html", "joint3-elbow/index.html"]
    for link in links:
        page = (out / link).read_text()
        assert _too_many_digits(_text(page)) == []
        for name in ("bode.png", "nyquist.png", "sine.png", "steps.png"):
            check_png(out / link.rsplit("/", 1)[0] / name)


# -- the plots' marks and layout (issue 23, finding 8) -------------------------------------------

def _with_margins() -> TuneResult:
    """The synthetic result with each loop's margins as python-control finds them on the very
    curves the plot draws: the true loop (analytic plant × discrete PID) and the picture's."""
    import control

    r = synthetic_result()
    d = bode_data(r)
    data = r.model_dump(mode="json")
    for key, where in (("truth", data["truth"]), ("picture", data["pid"]["predicted"])):
        w, L = d[key]["omega"], d[key]["L"]
        gm, pm, _sm, wpc, wgc, _wms = control.stability_margins(control.frd(L, w))
        where.update(gm=float(gm), pm_deg=float(pm), w_gm=float(wpc), w_pm=float(wgc))
    return TuneResult.model_validate(data)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _gid(ax, gid: str):
    (line,) = [x for x in ax.lines if x.get_gid() == gid]
    return line


def test_bode_marks_each_loops_margins_on_its_curves_at_its_crossovers():
    from urtune.app.report import bode_figure

    r = _with_margins()
    d = bode_data(r)
    plt = _plt()
    fig = bode_figure(plt, r)
    am, ap = fig.axes[:2]
    for key, m in (("truth", r.truth), ("picture", r.pid.predicted)):
        w, L = d[key]["omega"], d[key]["L"]
        lw, drawn_db, drawn_deg = np.log(w), 20 * np.log10(np.abs(L)), np.degrees(np.unwrap(np.angle(L)))

        def mag_db(x: float, lw=lw, drawn_db=drawn_db) -> float:
            return float(np.interp(math.log(x), lw, drawn_db))

        def phase(x: float, lw=lw, drawn_deg=drawn_deg) -> float:
            return float(np.interp(math.log(x), lw, drawn_deg))
        pm_bar = _gid(ap, f"pm:{key}")
        if not math.isfinite(m.gm):  # the picture's loop never reaches −180° on its band: no GM to mark
            assert key == "picture" and not [x for x in am.lines if x.get_gid() == f"gm:{key}"]
        else:
            # GM: a bar at the phase crossover from |L| up to 0 dB, where the curve drawn is at −20·log10(GM)
            gm_bar = _gid(am, f"gm:{key}")
            assert list(gm_bar.get_xdata()) == [m.w_gm, m.w_gm] and f"GM {m.gm:.3g}" in gm_bar.get_label()
            low, top = gm_bar.get_ydata()
            assert top == 0.0 and low == pytest.approx(-20 * math.log10(m.gm), rel=1e-12)
            assert mag_db(m.w_gm) == pytest.approx(low, abs=0.05), key
            assert phase(m.w_gm) % 360 == pytest.approx(180.0, abs=0.5), key
            assert list(_gid(ap, f"w_gm:{key}").get_ydata()) == [-180.0]
        # PM: a bar at the gain crossover from −180° to the curve drawn, |L| = 1 (0 dB) there
        base, tip = pm_bar.get_ydata()
        assert list(pm_bar.get_xdata()) == [m.w_pm, m.w_pm] and (base + 180) % 360 == 0
        assert tip - base == pytest.approx(m.pm_deg, rel=1e-12) and phase(m.w_pm) == pytest.approx(tip, abs=0.5)
        assert abs(mag_db(m.w_pm)) < 0.05, key
        assert f"PM {m.pm_deg:.3g}°" in pm_bar.get_label() and list(_gid(am, f"w_pm:{key}").get_ydata()) == [0.0]
    plt.close(fig)


def _off_curve(curve: np.ndarray, z: complex) -> float:
    """The distance from z to the polyline through the curve's points."""
    a, b = curve[:-1], curve[1:]
    f = np.clip(((z - a) * np.conj(b - a)).real / np.maximum(np.abs(b - a) ** 2, 1e-300), 0.0, 1.0)
    return float(np.min(np.abs(a + f * (b - a) - z)))


def test_nyquist_zoom_hides_no_tick_label_and_the_margins_sit_on_the_loop():
    from urtune.app.report import nyquist_figure

    r = _with_margins()
    plt = _plt()
    fig = nyquist_figure(plt, r)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    main_ax, zoom = fig.axes[:2]
    zb = zoom.get_tightbbox(renderer)
    labels = [t for t in [*main_ax.get_xticklabels(), *main_ax.get_yticklabels()] if t.get_text()]
    assert labels and not any(t.get_window_extent(renderer).overlaps(zb) for t in labels)
    assert not main_ax.get_tightbbox(renderer).overlaps(zb)  # the zoom covers nothing of the plot
    _w, L = nyquist_data(r)["curves"]["truth"]
    m = r.truth
    arc = _gid(main_ax, "pm:truth")
    x, y = arc.get_xdata(), arc.get_ydata()
    assert (x[0], y[0]) == pytest.approx((-1.0, 0.0), abs=1e-12)  # from −1 along |L| = 1 ...
    np.testing.assert_allclose(np.hypot(x, y), 1.0, atol=1e-12)
    end = complex(x[-1], y[-1])  # ... to where the true loop crosses it, PM away from −1
    assert math.degrees(np.angle(end)) + 180 == pytest.approx(m.pm_deg, abs=1e-9)
    assert _off_curve(L, end) < 1e-3
    gm = _gid(main_ax, "gm:truth")
    cross = complex(gm.get_xdata()[0], gm.get_ydata()[0])
    assert cross == pytest.approx(-1 / m.gm) and _off_curve(L, cross) < 1e-3  # the loop passes −1/GM
    plt.close(fig)


def test_the_steps_legends_cover_no_trace():
    from urtune.app.report import steps_figure

    plt = _plt()
    fig = steps_figure(plt, synthetic_result())
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        legend = ax.get_legend()
        assert legend is not None and not legend.get_window_extent(renderer).overlaps(ax.get_window_extent(renderer))
    plt.close(fig)


def test_the_sine_plot_says_the_travel_velocity_was_removed():
    from urtune.app.report import sine_figure

    plt = _plt()
    r = synthetic_result()
    fig = sine_figure(plt, r)
    title = fig.get_suptitle()
    assert "the travel velocity (-0.04 rad/s) removed" in title, title  # the synthetic record's v0
    assert {line.get_label() for line in fig.axes[0].lines} >= {"measured y (travel removed)", "command u (travel removed)"}
    plt.close(fig)
    data = r.model_dump(mode="json")  # at rest: u = C·e, nothing to remove, and it says so
    data["records"]["sine"]["u"] = [C_TEST * v for v in data["records"]["sine"]["e"]]
    fig = sine_figure(plt, TuneResult.model_validate(data))
    assert "at rest (no travel velocity to remove)" in fig.get_suptitle()
    plt.close(fig)


def test_a_slim_sine_record_keeps_the_transient_in_seconds():
    """The diagnostics count samples of the driver period: a record slimmed to every third
    point keeps K and the window where they were (not three times later)."""
    data = synthetic_result().model_dump(mode="json")
    sine = data["records"]["sine"]
    for key in ("t", "w", "y", "u", "e"):
        sine[key] = sine[key][::3]
    s = sine_data(TuneResult.model_validate(data))
    assert s["K_s"] == pytest.approx(286 * TS) and s["window_s"][0] == pytest.approx(286 * TS)
