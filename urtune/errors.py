"""The exceptions urtune raises (the CLI maps them to exit codes: 2 bad input, 1 runtime)
and how bad input is reported: `format_validation_error` (one line per problem, the allowed
range read from the field's declaration), `one_line` and `shorten` (never a 20 kB dump).

Standard library only at import (pydantic is imported when a model is inspected), so every
module can raise these without pulling anything in.
"""

from __future__ import annotations

import re
import typing
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pydantic import BaseModel, ValidationError

__all__ = [
    "UrtuneError",
    "ConfigError",
    "DesignError",
    "TransientTooLong",
    "NoisySurvey",
    "DriverError",
    "DriverNotFound",
    "SafetyError",
    "ExperimentAborted",
    "IdentificationError",
    "format_validation_error",
    "allowed",
    "one_line",
    "shorten",
    "MAX_ECHO",
    "MAX_LINE",
]


class UrtuneError(Exception):
    """Base class of every error urtune raises on purpose."""


class ConfigError(UrtuneError, ValueError):
    """Bad input: an option, a spec or a file that cannot be used. CLI exit code 2."""


class DesignError(UrtuneError, ValueError):
    """The KC specification cannot be met with a positive PID; says why and what to try."""


class IdentificationError(UrtuneError, ValueError):
    """The record cannot give a frequency point (too short, no sine found, diverged)."""


class NoisySurvey(IdentificationError):
    """The survey's tones did not come out above the noise: `periods_needed` base periods
    would lift three of them above it (the fit's own standard errors, scaled as 1/√N)."""

    def __init__(self, message: str, *, periods_needed: int):
        super().__init__(message)
        self.periods_needed = periods_needed


class TransientTooLong(IdentificationError):
    """The sine's transient had not died out within the record: a longer sine would do
    (`tune` runs one itself where the excursion allows)."""


class DriverNotFound(ConfigError):
    """No driver or plugin of that name is installed."""


class DriverError(UrtuneError, RuntimeError):
    """The driver failed at run time (connection lost, protocol error, robot fault)."""


class SafetyError(ConfigError):
    """The experiment would exceed a declared limit; refused before anything moved."""


class ExperimentAborted(UrtuneError, RuntimeError):
    """The experiment was stopped mid-way. The arm was commanded to stop first.

    `partial` holds everything recorded up to the abort (a TuneResult-shaped dict), so no
    data is lost; `stopped` says whether the stop command was delivered.
    """

    def __init__(self, reason: str, *, partial: dict[str, Any] | None = None, stopped: bool = True):
        super().__init__(reason)
        self.reason = reason
        self.partial = partial or {}
        self.stopped = stopped


# -- reporting bad input ---------------------------------------------------------------------

#: The most characters of a user's input echoed back in an error message.
MAX_ECHO = 60
#: The longest error line printed (a message is cut, never wrapped).
MAX_LINE = 400


def shorten(value: Any, limit: int = MAX_ECHO, *, raw: bool = False) -> str:
    """`repr(value)` (or the text itself with `raw`), cut to `limit` characters with an
    ellipsis and the full length."""
    text = value if raw and isinstance(value, str) else repr(value)
    if len(text) <= limit:
        return text
    return f"{text[: limit - 1]}… ({len(text)} chars)"


def one_line(text: str, limit: int = MAX_LINE) -> str:
    """Collapse a message to one line (line breaks become '; ') no longer than `limit`."""
    parts = [p.strip() for p in str(text).splitlines() if p.strip()]
    line = "; ".join(parts)
    line = re.sub(r"\s+", " ", line)
    return line if len(line) <= limit else line[: limit - 1] + "…"


def _submodel(annotation: Any) -> "type[BaseModel] | None":
    """The pydantic model a field holds (None for any other type)."""
    from pydantic import BaseModel

    return annotation if isinstance(annotation, type) and issubclass(annotation, BaseModel) else None


def _field_info(model: type[BaseModel] | None, loc: tuple[Any, ...]) -> tuple[Any, type[BaseModel] | None]:
    """The pydantic FieldInfo at `loc` (walking nested models), and the model holding it."""
    info = None
    holder = None
    for part in loc:
        if model is None or not isinstance(part, str) or part not in model.model_fields:
            return None, model
        info = model.model_fields[part]
        holder = model
        ann = info.annotation
        model = _submodel(ann)
    return info, (holder if info is not None else None)


def _bound(v: Any) -> str:
    return f"{v:g}" if isinstance(v, (int, float)) else str(v)


def allowed(name: str, info: Any) -> str:
    """'4 ≤ periods ≤ 500', 'one of a, b', or '' — from the field's own declaration."""
    lo = hi = ""
    for m in getattr(info, "metadata", ()):
        for attr, sym in (("ge", "≤"), ("gt", "<")):
            v = getattr(m, attr, None)
            if v is not None:
                lo = f"{_bound(v)} {sym} "
        for attr, sym in (("le", "≤"), ("lt", "<")):
            v = getattr(m, attr, None)
            if v is not None:
                hi = f" {sym} {_bound(v)}"
    if lo or hi:
        return f"{lo}{name}{hi}"
    ann = getattr(info, "annotation", None)
    if typing.get_origin(ann) is typing.Literal:
        return "one of " + ", ".join(map(str, typing.get_args(ann)))
    return ""


def _field_path(model: type[BaseModel] | None, loc: tuple[Any, ...]) -> tuple[Any, ...]:
    """`loc` without pydantic's union-branch and validator labels ('int', 'str',
    'function-after[...]'): only model fields, dict keys and list indices are kept."""
    out: list[Any] = []
    for part in loc:
        if isinstance(part, int):
            out.append(part)
            continue
        if model is not None:
            out.append(part)  # a field, or an unknown key of this model (extra_forbidden)
            f = model.model_fields.get(part)
            ann = f.annotation if f is not None else None
            model = _submodel(ann)
        elif part not in _TYPE_LABELS and "[" not in part:
            out.append(part)  # a key inside a dict-valued field
    return tuple(out)


_TYPE_LABELS = {"int", "str", "float", "bool", "list", "dict", "tuple", "none", "literal", "is-instance"}


#: A validator's message that already echoes the input ("... (got 201)").
_ECHOES_INPUT = re.compile(r"\bgot\b")


def format_validation_error(exc: ValidationError, *, prefix: str = "", model: type[BaseModel] | None = None) -> str:
    """One line: per problem the field, what is wrong, what is allowed (both bounds, or
    the choices, read from the model's own field declarations) and the input, shortened."""
    by_name: dict[str, list[Any]] = {}
    order: list[str] = []
    for err in exc.errors():
        loc = _field_path(model, tuple(err["loc"])) if model is not None else tuple(err["loc"])
        name = ".".join(str(p) for p in loc)
        msg = str(err["msg"]).removeprefix("Value error, ")
        field_loc = tuple(p for p in loc if isinstance(p, str))  # list items: the list's field
        info, holder = _field_info(model, field_loc)
        if err["type"] == "extra_forbidden":
            known = ", ".join(sorted(holder.model_fields)) if holder is not None else ""
            if holder is None and model is not None and len(loc) == 1:
                known = ", ".join(sorted(model.model_fields))
            msg = "unknown option" + (f" (options: {known})" if known else "")
        if name not in by_name:
            got = ""
            if "input" in err and err["type"] not in ("missing", "extra_forbidden") and not isinstance(err["input"], dict):
                got = shorten(err["input"])
            rng = allowed(str(field_loc[-1]) if field_loc else name, info) if info is not None else ""
            by_name[name] = [[msg], rng, got]
            order.append(name)
        elif msg not in by_name[name][0]:
            by_name[name][0].append(msg.removeprefix("Input should be "))  # a union: "a valid integer or a valid string"
    problems = []
    for name in order:
        msgs, rng, got = by_name[name]
        msg = " or ".join(msgs)
        line = f"{prefix}{name}: {msg}" if name else f"{prefix.rstrip()}: {msg}"
        if rng:
            line += f" (allowed: {rng})"
        if got and got not in msg and not _ECHOES_INPUT.search(msg):  # a validator that says what it got: once
            line += f"; got {got}"
        problems.append(line)
    if len(problems) > 3:
        problems = problems[:3] + [f"and {len(problems) - 3} more problems"]
    return one_line("; ".join(problems))
