"""An engine exception carried across the network as the same exception (type, message,
partial record, stop status), so the station's exit status follows an edge outcome exactly as a
local run's would."""

from __future__ import annotations

from typing import Any, Mapping

from urtune.errors import ConfigError, DesignError, DriverError, ExperimentAborted, IdentificationError, SafetyError

__all__ = ["ERROR_TYPES", "error_body", "raise_error"]

#: Exceptions an edge tune may end with, rebuilt as themselves at the station.
ERROR_TYPES: dict[str, type[Exception]] = {
    "ExperimentAborted": ExperimentAborted,
    "DesignError": DesignError,
    "IdentificationError": IdentificationError,
    "SafetyError": SafetyError,
    "ConfigError": ConfigError,
    "DriverError": DriverError,
}


def error_body(exc: BaseException) -> dict[str, Any]:
    """An engine exception as JSON: its type, message, partial record and stop status."""
    name = next((n for n, t in ERROR_TYPES.items() if type(exc) is t), None)
    if name is None:
        name = next((n for n, t in ERROR_TYPES.items() if isinstance(exc, t)), "DriverError")
    message = getattr(exc, "reason", None) or str(exc) or type(exc).__name__
    body: dict[str, Any] = {"type": name, "message": message, "stopped": bool(getattr(exc, "stopped", True))}
    partial = getattr(exc, "partial", None)
    if isinstance(partial, dict):
        body["partial"] = partial
    return body


def raise_error(body: Mapping[str, Any], where: str = "") -> None:
    """Raise the exception `error_body` described (unknown types as DriverError)."""
    cls = ERROR_TYPES.get(str(body.get("type")), DriverError)
    message = f"{where}{body.get('message', 'edge tune failed')}"
    partial = body.get("partial") if isinstance(body.get("partial"), dict) else None
    if cls is ExperimentAborted:
        raise ExperimentAborted(message, partial=partial, stopped=bool(body.get("stopped", True)))
    exc = cls(message)
    if partial is not None:
        exc.partial = partial  # type: ignore[attr-defined]
    raise exc
