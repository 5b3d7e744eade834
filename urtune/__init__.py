"""urtune: closed-loop single-sine identification and KC PID auto-tuning for UR arms.

`urtune.tune(driver, spec)` is a coroutine: await it with a connected driver, e.g.

    async def main():
        async with urtune_lti.LtiDriver() as driver:
            return await urtune.tune(driver, urtune.TuneSpec(joint="shoulder"))

    result = anyio.run(main)  # a urtune.TuneResult; result.model_dump(mode="json") is its JSON

The public names are loaded lazily so `import urtune` stays light (numpy/scipy load on
first use; no driver or plugin is ever imported here). `urtune.TuneResult` and its section
models come from `urtune.results`, which needs neither numpy nor scipy.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "identify_closed_loop": "method.identify",
    "identify_open_loop": "method.identify",
    "process_from_sensitivity": "method.identify",
    "FrequencyPoint": "method.identify",
    "kc_design": "method.kc",
    "forbidden_circle": "method.kc",
    "design_uncertainty": "method.kc",
    "PIDDesign": "method.kc",
    "PID": "method.pid",
    "pid_response": "method.pid",
    "loop_margins": "method.margins",
    "TuneSpec": "spec",
    "Limits": "spec",
    "tune": "engine.experiment",
    "validate": "engine.experiment",
    "TuneResult": "results",
    "slim_result": "results",
    "Driver": "engine.driver",
    "DriverConfig": "engine.driver",
    "JointState": "messages",
    "JointCommand": "messages",
    "JointLimits": "messages",
    "DriverInfo": "messages",
    "ExperimentEvent": "messages",
    "Reference": "messages",
    "Tap": "engine.taps",
    "TappedDriver": "engine.taps",
    "UrtuneError": "errors",
    "ConfigError": "errors",
    "DesignError": "errors",
    "DriverError": "errors",
    "SafetyError": "errors",
    "ExperimentAborted": "errors",
    "IdentificationError": "errors",
}

__all__ = ["__version__", *_EXPORTS]  # noqa: PLE0604  (the keys of _EXPORTS: names)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'urtune' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
