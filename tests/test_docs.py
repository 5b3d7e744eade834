"""The example driver in docs/drivers.md runs as written and gives a sane PID."""

import re
from pathlib import Path

import anyio
import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "drivers.md"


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
