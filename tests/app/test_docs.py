"""The example driver in docs/drivers.md runs as written and gives a sane PID."""

import re
from pathlib import Path

import anyio
import pytest

DOC = Path(__file__).resolve().parents[2] / "docs" / "drivers.md"


def test_minimal_driver_example_runs():
    code = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)[0]
    ns: dict = {}
    exec(compile(code, str(DOC), "exec"), ns)
    import urtune

    async def run():
        async with ns["LagDriver"](tau=0.05) as d:
            return await urtune.tune(d, urtune.TuneSpec(joint=1))

    r = anyio.run(run)
    # the exact sampled response: P(z) = (1 − a)·z^(−d)/(z − a), d = 10
    import cmath
    import math

    ts = 1 / 500
    a = math.exp(-ts / 0.05)
    z = cmath.exp(1j * r.omega * ts)  # the automatically chosen ω̄
    P = (1 - a) * z**-10 / (z - a)
    got = complex(r.identification.P.re, r.identification.P.im)
    assert abs(got - P) / abs(P) < 1e-6
    assert r.pid is not None and r.pid.kp > 0


def test_bad_option_names_the_field():
    code = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)[0]
    ns: dict = {}
    exec(compile(code, str(DOC), "exec"), ns)
    from urtune.errors import ConfigError

    with pytest.raises(ConfigError, match="tau"):
        ns["LagDriver"](tau=-1)


# -- the numbers the docs quote are the ones the tool prints -------------------------------

import contextlib  # noqa: E402
import io  # noqa: E402
import shlex  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
METHOD = ROOT / "docs" / "method.md"
CLI = ROOT / "docs" / "cli.md"


def _run(argv: list[str]) -> tuple[int, str, str]:
    """`urtune ARGV` in this process: exit code, stdout, stderr."""
    from urtune.app.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def _command(doc: Path, start: str) -> list[str]:
    """The first command line of `doc` that starts with `start` (its comment dropped)."""
    line = next(ln.strip() for ln in doc.read_text().splitlines() if ln.strip().startswith(start))
    return shlex.split(line.split("  #")[0])[1:]


def _block_after(doc: Path, marker: str) -> str:
    """The fenced block that follows `marker` in `doc`."""
    text = doc.read_text()
    rest = text[text.index(marker):]
    return re.search(r"```\n(.*?)\n```", rest, re.S).group(1)


def _gains(text: str) -> dict[str, str]:
    return {k: re.search(rf"\b{k} = (\d[0-9.e+-]*)", text).group(1).rstrip(".") for k in ("Kp", "Ti", "Td")}


def test_readme_kc_example_prints_what_the_readme_shows():
    code, out, _ = _run(_command(README, "urtune kc "))
    assert code == 0
    assert out.rstrip("\n") == _block_after(README, "The paper's worked example, as printed")
    g = _gains(out)
    assert (g["Kp"], g["Td"]) == ("9.564", "0.2077")


def test_method_quotes_the_untruncated_design_and_says_why_the_readme_differs():
    method = METHOD.read_text()
    code, out, _ = _run(_command(METHOD, "urtune kc "))
    assert code == 0
    g = _gains(out)
    for k in ("Kp", "Ti", "Td"):
        assert f"{k} = {g[k]}" in method, k
    assert f"Kp = {g['Kp']}, Td = {g['Td']}" in README.read_text()
    # the README's example: the truncated point, its printed figures, and why
    _, readme_out, _ = _run(_command(README, "urtune kc "))
    r = _gains(readme_out)
    assert f"prints Kp = {r['Kp']}, Td = {r['Td']}" in method and "truncat" in method


def test_cli_doc_shows_what_drivers_lti_prints():
    code, out, _ = _run(["drivers", "lti"])
    assert code == 0 and out.rstrip("\n") == _block_after(CLI, "`urtune drivers lti` prints:")


def test_cli_doc_progress_line_is_one_the_tool_prints():
    """The doc's example line came from a paced (real-time) run; its ETA is wall time. Its
    text is the one a virtual-time run prints for the same phase."""
    doc_line = _block_after(CLI, "Elsewhere each phase is a").strip()
    eta = re.compile(r" \(ETA \d+:\d\d\)$")
    assert eta.search(doc_line)
    code, _, err = _run(["--driver", "sim", "tune", "--joint", "2,3", "--one-at-a-time"])
    assert code == 0
    assert eta.sub("", doc_line) in [eta.sub("", ln) for ln in err.splitlines()]


# -- every figure the docs quote from a run: `python docs/regen.py` writes them --------------

import importlib.util  # noqa: E402
import shutil  # noqa: E402


def _load_regen():
    spec = importlib.util.spec_from_file_location("urtune_docs_regen", ROOT / "docs" / "regen.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look the module up by name
    spec.loader.exec_module(mod)
    return mod


import sys  # noqa: E402

REGEN = _load_regen()


@pytest.fixture(scope="module")
def runs():
    """The runs the figures come from (a sim and an lti default tune, their exports), made once."""
    return REGEN.Runs()


@pytest.mark.parametrize("name", [f.name for f in REGEN.FIGURES])
def test_every_figure_the_docs_quote_is_what_a_run_gives_now(runs, name):
    """At the figure's stated precision (words exactly and each number within one unit of its
    last printed digit, or a relative tolerance for sizes): a fresh install whose last bits
    differ passes, a stale doc fails; `python docs/regen.py` rewrites it."""
    f = next(f for f in REGEN.FIGURES if f.name == name)
    text = (ROOT / f.doc).read_text(encoding="utf-8")
    why = REGEN.agrees(f.where(text).group("v"), f.compute(runs), f.precision)
    assert why is None, f"{f.doc} is stale ({why}): run python docs/regen.py"


@pytest.mark.parametrize("doc,now,ok", [
    ("Kp = 1.77, K = 448 samples", "Kp = 1.78, K = 449 samples", True),   # the last printed digit moved
    ("Kp = 1.77", "Kp = 1.79", False),
    ("Kp = 1.77 s", "Kp = 1.77 ms", False),                                # the words are exact
    ("gain margin 3.8, 45°", "gain margin 3.8 (no phase crossover), 45°", False),
    ("45 389 bytes", "45 390 bytes", True),                                # grouped thousands: one number
    ("0.0963 s", "0.0964 s", True),
    ("1.2e-03", "1.3e-03", True),
])
def test_the_precision_a_figure_is_held_to(doc, now, ok):
    assert (REGEN.agrees(doc, now, REGEN.DIGIT) is None) is ok
    assert REGEN.agrees("812 852 bytes", "816 000 bytes", 0.005) is None
    assert REGEN.agrees("812 852 bytes", "904 661 bytes", 0.005) is not None


def test_regen_rewrites_a_stale_figure(runs, tmp_path, monkeypatch):
    """On a copy of the docs: a figure made stale is found, rewritten, and current after."""
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    monkeypatch.setattr(REGEN, "ROOT", tmp_path)
    results = tmp_path / "docs" / "results.md"
    results.write_text(re.sub(r"it has \d+ models", "it has 7 models", results.read_text(encoding="utf-8")),
                       encoding="utf-8")
    assert [x for x in REGEN.stale(runs) if "schema counts" in x]
    assert REGEN.regenerate(runs) == ["docs/results.md: schema counts"]
    assert REGEN.stale(runs) == []
