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
    "identify_closed_loop": "identify",
    "identify_open_loop": "identify",
    "process_from_sensitivity": "identify",
    "FrequencyPoint": "identify",
    "kc_design": "kc",
    "forbidden_circle": "kc",
    "design_uncertainty": "kc",
    "PIDDesign": "kc",
    "PID": "pid",
    "pid_response": "pid",
    "loop_margins": "margins",
    "TuneSpec": "spec",
    "Limits": "spec",
    "tune": "experiment",
    "validate": "experiment",
    "TuneResult": "results",
    "slim_result": "results",
    "Driver": "driver",
    "DriverConfig": "driver",
    "JointState": "messages",
    "JointCommand": "messages",
    "JointLimits": "messages",
    "DriverInfo": "messages",
    "ExperimentEvent": "messages",
    "Reference": "messages",
    "Tap": "taps",
    "TappedDriver": "taps",
    "UrtuneError": "errors",
    "ConfigError": "errors",
    "DesignError": "errors",
    "DriverError": "errors",
    "SafetyError": "errors",
    "ExperimentAborted": "errors",
    "IdentificationError": "errors",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'urtune' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
