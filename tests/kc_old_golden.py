"""Golden answers of the frozen pre-#9 KC solver (tests/kc_old_solver.py) on the cases
tests/method/test_kc_roots.py compares the solver with: the oracle never changes, so its
answers are computed once (≈35 s) and read back; its inputs are stored beside them and
checked, so a changed case list is noticed rather than compared against the wrong answer.

    python tests/kc_old_golden.py        # rewrite tests/data/kc_old_solver_golden.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

GOLDEN = Path(__file__).parent / "data" / "kc_old_solver_golden.json"


def answer(P: complex, dP: complex, w: float, period: float | None) -> dict[str, Any]:
    """The old solver's design at one case, as JSON (or the design error it raised)."""
    import kc_old_solver as old
    from urtune.errors import DesignError

    try:
        o = old.kc_design(P, dP, w, period=period)
    except DesignError as exc:
        return {"error": str(exc)[:200]}
    return {"kp": o.kp, "ti": o.ti, "td": o.td, "alpha_deg": o.alpha_deg, "roots": list(o.roots),
            "no_exact_tangency": any("no exact tangency" in n for n in o.notes)}


def case_key(P: complex, dP: complex, w: float, period: float | None) -> list[Any]:
    return [P.real, P.imag, dP.real, dP.imag, w, period]


def load() -> dict[str, list[dict[str, Any]]]:
    """period (as str) → [{case, answer}, …] in the order they were written."""
    return json.loads(GOLDEN.read_text())


def main() -> int:
    sys.path.insert(0, str(Path(__file__).parent))
    sys.path.insert(0, str(Path(__file__).parent / "method"))
    import test_kc_roots as t

    out: dict[str, list[dict[str, Any]]] = {}
    for period in (None, 0.002):  # the periods test_agrees_with_the_old_solver… runs
        out[str(period)] = [{"case": case_key(P, dP, w, period), "answer": answer(P, dP, w, period)}
                            for P, dP, w in t.old_solver_cases(period)]
    GOLDEN.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {GOLDEN} ({sum(len(v) for v in out.values())} cases)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
