"""Regenerate the figures the docs quote from a run: `python docs/regen.py` rewrites them in
place from fresh runs (a sim and an lti default tune, `drivers lti`, the exports of both, the
result schema); `python docs/regen.py --check` only lists the stale ones (exit 1 if any).

Each figure is a `Figure`: where it is in which doc (a pattern whose group `v` is the figure's
text), how to compute it now, and the precision it holds to — the words exactly and every number
within one unit of its last printed digit (`DIGIT`), or a relative tolerance (`rel`: sizes in
bytes move with the digits of the floats). `tests/app/test_docs.py` checks every figure at its
precision on every run of the suite, so a fresh install whose last bits differ still passes
and a doc left stale fails.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import re
import sys
import tempfile
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]

#: numbers in a figure's text (thousands may be grouped with a space: "45 389")
NUMBER = re.compile(r"(?<![\w.])[-+]?\d{1,3}(?: \d{3})+(?![\d.])|(?<![\w.])[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")
#: the precision of a figure printed as the tool prints it: words exact, each number ±1 in its last digit
DIGIT = "digit"


def _grouped(n: int) -> str:
    """45389 → '45 389' (the docs group thousands with a space)."""
    return f"{n:,}".replace(",", " ")


def _numbers(text: str) -> tuple[list[str], list[str]]:
    """(the words between the numbers, the numbers), in order."""
    return NUMBER.split(text), NUMBER.findall(text)


def _value(token: str) -> float:
    return float(token.replace(" ", ""))


def _last_digit(token: str) -> float:
    """One unit in the last printed digit of `token` ('0.0963' → 1e-4, '448' → 1, '1.2e-03' → 1e-4)."""
    t = token.replace(" ", "").lstrip("+-")
    mantissa, _, exp = t.partition("e")
    decimals = len(mantissa.split(".")[1]) if "." in mantissa else 0
    return 10.0 ** (-decimals + (int(exp) if exp else 0))


def agrees(doc: str, now: str, precision: str | float) -> str | None:
    """None when the doc's text holds `now` at `precision`, else what differs (one line)."""
    if isinstance(precision, float):
        a, b = _value(NUMBER.findall(doc)[0]), _value(NUMBER.findall(now)[0])
        return None if abs(a - b) <= precision * abs(b) else f"{doc!r} against {now!r} (±{precision:g} relative)"
    words_d, nums_d = _numbers(doc)
    words_n, nums_n = _numbers(now)
    if words_d != words_n or len(nums_d) != len(nums_n):
        for k, (x, y) in enumerate(zip(doc.splitlines(), now.splitlines())):
            if NUMBER.sub("#", x) != NUMBER.sub("#", y):
                return f"line {k + 1}: {x!r} against {y!r}"
        return f"{len(doc.splitlines())} lines against {len(now.splitlines())}"
    for x, y in zip(nums_d, nums_n):
        if abs(_value(x) - _value(y)) > 1.001 * max(_last_digit(x), _last_digit(y)):
            return f"{x} against {y} (±1 in the last digit)"
    return None


def _run(argv: list[str]) -> tuple[int, str, str]:
    """`urtune ARGV` in this process: exit code, stdout, stderr."""
    from urtune.app.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


class Runs:
    """The runs the figures come from, each made once when first asked for."""

    def __init__(self) -> None:
        self.tmp = Path(tempfile.mkdtemp(prefix="urtune-docs-"))

    def _tune(self, driver: str) -> tuple[str, dict[str, Any], Path]:
        path = self.tmp / f"{driver}.json"
        code, out, err = _run(["--driver", driver, "tune", "--json", str(path), "--records", "full"])
        if code != 0:
            raise RuntimeError(f"urtune --driver {driver} tune exited {code}: {err[-500:]}")
        return out.rstrip("\n"), json.loads(path.read_text()), path

    @cached_property
    def sim(self) -> tuple[str, dict[str, Any], Path]:
        """`urtune --driver sim tune`: its summary (stdout), its full result and where it is."""
        return self._tune("sim")

    @cached_property
    def lti(self) -> tuple[str, dict[str, Any], Path]:
        return self._tune("lti")

    def size(self, driver: str, level: str) -> int:
        """Bytes of the --json file at --records `level`, as the CLI writes it (indent=1)."""
        from urtune.app.cliio import dump_json
        from urtune.results import slim_result

        _, result, _ = getattr(self, driver)
        path = self.tmp / f"{driver}-{level}.json"
        dump_json(slim_result(result, level), str(path))  # type: ignore[arg-type]
        return path.stat().st_size

    def export(self, driver: str, *argv: str) -> str:
        _, _, path = getattr(self, driver)
        code, out, err = _run(["export", str(path), *argv])
        if code != 0:
            raise RuntimeError(f"urtune export exited {code}: {err[-500:]}")
        return out

    @cached_property
    def schema(self) -> dict[str, Any]:
        from urtune.messages import result_json_schema

        return result_json_schema()


@dataclass(frozen=True)
class Figure:
    """One figure a doc quotes: in `doc`, the group `v` of `pattern` (one match)."""

    name: str
    doc: str
    pattern: str
    compute: Callable[[Runs], str]
    precision: str | float = DIGIT

    def where(self, text: str) -> re.Match[str]:
        found = list(re.finditer(self.pattern, text, re.S))
        if len(found) != 1:
            raise LookupError(f"{self.doc}: figure {self.name!r} found {len(found)} times")
        return found[0]


def _block(marker: str) -> str:
    """The fenced block after `marker`."""
    return re.escape(marker) + r".*?```\n(?P<v>.*?)\n```"


def _schema_counts(runs: Runs) -> str:
    s = runs.schema
    models = [s, *s.get("$defs", {}).values()]
    fields = sum(1 for m in models for p in m.get("properties", {}).values() if "description" in p)
    size = len(json.dumps(s, separators=(",", ":")))
    return f"{len(models)} models and {fields} described fields\n({_grouped(size)} bytes"


def _kb(n: int) -> str:
    k = n / 1000
    return f"about {round(k, -int(math.floor(math.log10(k))) + 1):.0f} kB"


def _sim_pid(runs: Runs) -> dict[str, float]:
    text = runs.export("sim", "--format", "ros2", "--ros", "jazzy")
    import yaml

    gains = yaml.safe_load(text)["urtune_pid_controller"]["ros__parameters"]["gains"]
    return gains["shoulder_lift_joint"]  # type: ignore[no-any-return]


def _kick(runs: Runs) -> str:
    line = next(x for x in runs.export("sim", "--format", "ros2", "--ros", "jazzy").splitlines() if "derivative kick" in x)
    unclamped = re.search(r"clamped from ([\d.]+)", line)
    moved = re.search(r"moves the command by ([\d.]+)", line)
    own = re.search(r", ([\d.]+) with urtune\.PID", line)
    assert moved and own, line
    ros = float(unclamped.group(1)) if unclamped else float(moved.group(1))
    clamp = f" (clamped to {float(moved.group(1)):g})" if unclamped else ""
    return f"{ros:.2g} rad/s on the e-Series shoulder above{clamp}, against Kp·b·0.05 = {float(own.group(1)):.2g}"


def _lti_margins(runs: Runs) -> str:
    (e,) = json.loads(runs.export("lti", "--format", "json"))["joints"]
    t, r = e["predicted"]["urtune_pid"], e["predicted"]["ros2_pid_controller"]
    return (f"GM {t['gm']:.3g}, PM {t['pm_deg']:.1f}°, Ms {t['ms']:.3g} as tuned; GM {r['gm']:.3g}, PM {r['pm_deg']:.1f}°,\n"
            f"Ms {r['ms']:.3g} as pid_controller")


FIGURES: tuple[Figure, ...] = (
    Figure("drivers lti", "docs/cli.md", _block("`urtune drivers lti` prints:"),
           lambda r: _run(["drivers", "lti"])[1].rstrip("\n")),
    Figure("sim tune summary", "docs/cli.md", _block("`urtune --driver sim tune` prints:"), lambda r: r.sim[0]),
    *(Figure(f"--records {level} size", "docs/cli.md", rf"\| `--records LEVEL` \|.*?`{level}` \(.*?(?P<v>about \d+ kB)",
             (lambda lv: lambda r: _kb(r.size("sim", lv)))(level), 0.15)
      for level in ("none", "summary", "full")),
    Figure("schema counts", "docs/results.md", r"it has (?P<v>\d+ models and \d+ described fields\n\([\d ]+ bytes)",
           _schema_counts),
    *(Figure(f"{driver} {level} bytes", "docs/results.md",
             rf"\| {level} \|" + (r" (?P<v>[\d ]+) bytes \|" if driver == "sim" else r" [\d ]+ bytes \| (?P<v>[\d ]+) bytes \|"),
             (lambda d, lv: lambda r: _grouped(r.size(d, lv)))(driver, level), 0.005)
      for driver in ("sim", "lti") for level in ("full", "summary", "none")),
    Figure("sine samples", "docs/results.md", r"the sine test\) has (?P<v>[\d ]+) samples",
           lambda r: _grouped(len(r.sim[1]["records"]["sine"]["t"]))),
    *(Figure(f"applying {k}", "docs/applying.md", rf"\n        {k}: (?P<v>[\d.e-]+) ",
             (lambda key: lambda r: f"{_sim_pid(r)[key]:.6g}")(k), 1e-4) for k in ("p", "i", "d")),
    Figure("derivative kick", "docs/applying.md", r"in one cycle, (?P<v>.*?) with urtune\.PID", _kick),
    Figure("lti margins of both forms", "docs/applying.md", r"default plant: (?P<v>GM .*?Ms [\d.]+ as pid_controller)",
           _lti_margins),
)


def stale(runs: Runs | None = None) -> list[str]:
    """Every figure the docs hold that the runs no longer give (at its precision), in words."""
    runs = runs or Runs()
    out = []
    for f in FIGURES:
        text = (ROOT / f.doc).read_text(encoding="utf-8")
        why = agrees(f.where(text).group("v"), f.compute(runs), f.precision)
        if why:
            out.append(f"{f.doc}: {f.name}: {why}")
    return out


def regenerate(runs: Runs | None = None) -> list[str]:
    """Rewrite every figure from the runs; returns the ones that changed."""
    runs = runs or Runs()
    changed = []
    for f in FIGURES:
        path = ROOT / f.doc
        text = path.read_text(encoding="utf-8")
        m = f.where(text)
        now = f.compute(runs)
        if m.group("v") != now:
            path.write_text(text[:m.start("v")] + now + text[m.end("v"):], encoding="utf-8")
            changed.append(f"{f.doc}: {f.name}")
    return changed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python docs/regen.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="list the stale figures (exit 1 if any); write nothing")
    ns = ap.parse_args(argv)
    if ns.check:
        found = stale()
        print("\n".join(found) if found else "every figure in the docs is current")
        return 1 if found else 0
    for line in regenerate() or ["nothing to change"]:
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
