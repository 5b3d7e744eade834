"""The validation layer at the edge: every input (CLI option, spec, config, pid or driver
file) is checked here, once, before anything connects or moves.

- `InputModel`: the base of every pydantic model that holds user input: unknown keys are
  refused, numbers must be finite, and a JSON/TOML boolean is never taken for a number
  (`{"joint": true}` is not joint 1, `"kp": true` is not Kp = 1).
- `format_validation_error`: one line naming each field, what is wrong, the allowed range
  read from the field's own declaration, and the offending input shortened.
- `field_type`: an argparse converter that validates a flag against a model field, so a
  range is declared once (on the model) and shared by every command that takes it.
- `ArgParser`: argparse that turns every usage error into `ConfigError` (exit 2, one line)
  and refuses empty values (`--pose ""` is an error, not "no pose").
- `one_line`, `shorten`: how bad input is echoed back (never a 20 kB dump).

`format_validation_error`, `one_line` and `shorten` live in `urtune.errors` (re-exported here).
"""

from __future__ import annotations

import argparse
import contextvars
import functools
import math
import re
import types
import typing
from typing import Annotated, Any, Callable, Iterable, Sequence

from pydantic import BaseModel, ConfigDict, TypeAdapter, ValidationError, model_validator

from urtune.errors import MAX_ECHO, ConfigError, allowed, format_validation_error, one_line, shorten
from urtune.messages import UR_JOINT_NAMES

__all__ = [
    "InputModel", "format_validation_error", "field_type", "ArgParser", "one_line", "shorten",
    "parse_joint_list", "joint_index", "finite_float", "check_host", "check_port", "MAX_ECHO", "GLOBAL_FLAGS",
]

# -- models -------------------------------------------------------------------------------

def _admits_bool(annotation: Any) -> bool:
    if annotation is bool or annotation is Any:
        return True
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _admits_bool(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        return any(_admits_bool(a) for a in typing.get_args(annotation))
    return False


class _Boolean:
    """Stands in for a JSON/TOML boolean given to a field that takes none: no validator
    accepts it, so the error names the field (and shows the input as true/false)."""

    __slots__ = ("value",)

    def __init__(self, value: bool) -> None:
        self.value = value

    def __repr__(self) -> str:
        return "true" if self.value else "false"


def _debool(value: Any) -> Any:
    """A boolean becomes a `_Boolean` that no number (or string) field accepts; lists are
    treated item by item."""
    if isinstance(value, bool):
        return _Boolean(value)
    if isinstance(value, list):
        return [_debool(v) for v in value]
    return value


class InputModel(BaseModel):
    """Base of the models that hold user input: unknown keys refused, numbers finite, a
    boolean never read as a number."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _no_bool_numbers(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        out = dict(data)
        for name, value in data.items():
            f = cls.model_fields.get(name)
            if f is not None and not _admits_bool(f.annotation):
                out[name] = _debool(value)
        return out


@functools.lru_cache(maxsize=None)  # one converter per field: building a TypeAdapter costs ~1 ms
def field_type(model: type[BaseModel], name: str, flag: str | None = None) -> Any:
    """An argparse `type=` converter that validates a flag against `model.name`'s
    declaration (type, finite, range), so the range is declared once, on the model."""
    info = model.model_fields[name]
    ann = info.annotation
    args = typing.get_args(ann)
    if typing.get_origin(ann) in (typing.Union, types.UnionType) and type(None) in args:
        ann = next(a for a in args if a is not type(None))
    # Any: pydantic's own annotation of `FieldInfo.annotation` changed across 2.x (TypeForm in 2.14)
    target: Any = Annotated[(ann, *info.metadata)] if info.metadata else ann  # type: ignore[syntax]
    adapter: TypeAdapter[Any] = TypeAdapter(target, config=ConfigDict(allow_inf_nan=False))
    label = flag or "--" + name.replace("_", "-")
    rng = allowed(name, info)

    def convert(text: str) -> Any:
        try:
            return adapter.validate_python(text.strip() if isinstance(text, str) else text)
        except ValidationError as exc:
            msg = str(exc.errors()[0]["msg"]).removeprefix("Value error, ")
            raise argparse.ArgumentTypeError(
                f"{msg}" + (f" (allowed: {rng})" if rng else "") + f"; got {shorten(text, raw=True)}") from None

    convert.__name__ = label  # argparse names the converter in some messages
    return convert


def finite_float(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
                 hi_open: bool = False, name: str = "value") -> Any:
    """An argparse converter for a finite number in a range (for flags with no model)."""

    def convert(text: str) -> float:
        try:
            if not str(text).isascii():  # float() reads "٣" as 3; no other input path does
                raise ValueError(text)
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {shorten(text, raw=True)}") from None
        ok = math.isfinite(v)
        if ok and lo is not None:
            ok = v > lo if lo_open else v >= lo
        if ok and hi is not None:
            ok = v < hi if hi_open else v <= hi
        if not ok:
            left = "" if lo is None else f"{lo:g} {'<' if lo_open else '≤'} "
            right = "" if hi is None else f" {'<' if hi_open else '≤'} {hi:g}"
            raise argparse.ArgumentTypeError(f"must be finite{', ' if left or right else ''}"
                                             f"{left}{name if left or right else ''}{right}; got {shorten(text, raw=True)}")
        return v

    return convert


# -- argparse -----------------------------------------------------------------------------

#: Set by the command line while a command runs: given the command's parser and its
#: arguments, takes out the global flags given after the command (those the command has no
#: option of the same name for), applies them, and returns the rest (`urtune.app.cli`).
GLOBAL_FLAGS: contextvars.ContextVar[Callable[["ArgParser", list[str]], list[str]] | None] = contextvars.ContextVar(
    "urtune_global_flags", default=None)


class ArgParser(argparse.ArgumentParser):
    """argparse for urtune commands: a usage error raises ConfigError (exit 2, one line,
    never the whole usage), an option given an empty value is refused, and the global flags
    may follow the command (`GLOBAL_FLAGS`)."""

    def error(self, message: str) -> typing.NoReturn:
        raise ConfigError(one_line(f"{self.prog}: {message}"))

    def own_options(self) -> dict[str, bool]:
        """Every option string of this parser and its sub-commands' parsers, and whether it
        takes a value (the command's own flags: a global flag of the same name is not
        taken from its arguments)."""
        out: dict[str, bool] = {}
        for action in self._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub in action.choices.values():
                    if isinstance(sub, ArgParser):
                        out.update(sub.own_options())
                continue
            for s in action.option_strings:
                out[s] = action.nargs != 0
        return out

    def parse_known_args(self, args: Sequence[str] | None = None, namespace: Any = None) -> Any:  # type: ignore[override]
        if args is not None:
            hoist = GLOBAL_FLAGS.get()
            if hoist is not None:
                args = hoist(self, list(args))
            args = self._join_negative_values(list(args))
        ns, rest = super().parse_known_args(args, namespace)
        for action in self._actions:
            value = getattr(ns, action.dest, None) if action.dest != argparse.SUPPRESS else None
            if action.nargs == argparse.REMAINDER:
                continue
            if type(action) is argparse._StoreAction and action.nargs is None and isinstance(value, list):
                self.error(f"{'/'.join(action.option_strings) or action.dest}: expected one value")  # '--opt=--'
            values: Iterable[Any] = value if isinstance(value, list) else [value]
            if any(isinstance(v, str) and not v.strip() for v in values):
                what = "/".join(action.option_strings) or action.dest
                self.error(f"{what}: empty value")
        return ns, rest


    def _join_negative_values(self, args: list[str]) -> list[str]:
        """`--pose -45,-90,…`, `--P -0.024+0.0145j`, `--amplitude -1e-3`: a value that starts
        with '-' and a digit (or '.', inf, nan) after an option taking one value is that
        option's value (as `--opt=value`), not an unknown option (argparse alone accepts only
        plain negative numbers such as -5 or -0.5)."""
        one_value = {s for a in self._actions if type(a) is argparse._StoreAction and a.nargs is None
                     for s in a.option_strings}
        out: list[str] = []
        i = 0
        while i < len(args):
            a = args[i]
            if a == "--":
                out.extend(args[i:])
                break
            if a in one_value and i + 1 < len(args) and _NEGATIVE_VALUE.match(args[i + 1]):
                out.append(f"{a}={args[i + 1]}")
                i += 2
                continue
            out.append(a)
            i += 1
        return out


#: A value that starts with a minus sign: a negative number, a complex or a list of numbers.
_NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)


def _is_number(text: str) -> bool:
    """ASCII digits only: int() would take "٣" but not "²", both of which isdigit() calls digits."""
    t = text.strip()
    return t.isascii() and t.isdigit()


def joint_index(joint: int | str, names: tuple[str, ...] = UR_JOINT_NAMES) -> int:
    """0-based index of a joint given by UR name or by the paper's 1-based number."""
    if isinstance(joint, bool):
        raise ConfigError(f"joint: expected a name ({', '.join(names)}) or a number 1..{len(names)}")
    if isinstance(joint, int) or (isinstance(joint, str) and _is_number(joint)):
        k = int(joint)
        if not 1 <= k <= len(names):
            raise ConfigError(f"joint: number {k} outside 1..{len(names)}")
        return k - 1
    name = str(joint).strip().lower()
    if name in names:
        return names.index(name)
    raise ConfigError(f"joint: unknown joint {shorten(joint)} (use one of {', '.join(names)} or 1..{len(names)})")


def parse_joint_list(text: str, flag: str = "--joint") -> list[str]:
    """'2,elbow' → ['2', 'elbow']: no empty item, no joint named twice (by any name)."""
    items = [j.strip() for j in str(text).split(",")]
    if not items or any(not j for j in items):
        raise ConfigError(f"{flag} {shorten(text)}: expected joint names or numbers separated by commas, "
                          "with no empty item")
    seen: dict[int, str] = {}
    for j in items:
        try:
            k = joint_index(j)
        except ConfigError as exc:
            raise ConfigError(f"{flag} {shorten(text)}: {str(exc).removeprefix('joint: ')}") from None
        if k in seen:
            raise ConfigError(f"{flag} {shorten(text)}: joint {k + 1} given twice ({seen[k]!r} and {j!r})")
        seen[k] = j
    return items


_LABEL = re.compile(r"^(?!-)[A-Za-z0-9-]{1,63}(?<!-)$")


def check_host(host: str) -> str:
    """A network host: an IPv4/IPv6 literal or a DNS name that IDNA can encode (labels of
    1–63 letters, digits or hyphens, 253 characters in all); ValueError otherwise."""
    import ipaddress

    text = str(host).strip()
    if not text:
        raise ValueError("empty host name")
    try:
        ipaddress.ip_address(text.strip("[]"))
        return text
    except ValueError:
        pass
    try:
        ascii_name = text.encode("idna").decode("ascii")
        ascii_name.encode("ascii").decode("idna")  # and back: an "xn--" label must be valid punycode
        if not text.isascii():
            _idna2008(text)  # what the connection will use (anyio): IDNA 2008 refuses more than the codec
    except (UnicodeError, ValueError):
        raise ValueError(f"not an IP address nor a valid (IDNA) host name: {shorten(text)}") from None
    name = ascii_name[:-1] if ascii_name.endswith(".") else ascii_name
    if len(name) > 253 or not all(_LABEL.match(label) for label in name.split(".")):
        raise ValueError(f"not an IP address nor a valid host name: {shorten(text)}")
    if re.fullmatch(r"[0-9.]+", name):
        raise ValueError(f"not a valid IPv4 address: {shorten(text)}")
    return text


def _idna2008(text: str) -> None:
    """Raise ValueError when IDNA 2008 (UTS 46), as the socket layer applies it, refuses the name."""
    try:
        import idna
    except ImportError:  # no idna package: the stdlib codec's check above is all there is
        return
    try:
        idna.encode(text, uts46=True)
    except idna.IDNAError as exc:
        raise ValueError(str(exc)) from None


def check_port(value: Any, *, allow_zero: bool = False, what: str = "port") -> int:
    """A TCP/UDP port number (1..65535, or 0 = any free port when `allow_zero`)."""
    lo = 0 if allow_zero else 1
    try:
        port = int(str(value).strip()) if not isinstance(value, bool) else None
    except ValueError:
        port = None
    if port is None or not lo <= port <= 65535:
        raise ValueError(f"{what} must be an integer {lo}..65535, got {shorten(value, raw=True)}")
    return port
