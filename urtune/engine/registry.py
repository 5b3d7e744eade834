"""Entry-point registry of drivers, plugins and extra CLI commands, loaded lazily.

Listing reads only package metadata (and, for the one-line description, the first line
of the target package's docstring, parsed from source without importing it), so
`urtune drivers` and `urtune --help` never import Pinocchio or zenoh.
"""

from __future__ import annotations

import ast
import functools
import importlib.util
import types
import typing
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from urtune.errors import DriverNotFound

__all__ = ["DRIVERS", "PLUGINS", "COMMANDS", "Registered", "OptionDoc", "available", "load", "find", "driver_options"]

DRIVERS = "urtune.drivers"
PLUGINS = "urtune.plugins"
COMMANDS = "urtune.commands"


@dataclass(frozen=True)
class Registered:
    """One entry point: its name, target, the distribution that provides it, and a line
    describing it (from the target module's docstring, read without importing)."""

    name: str
    target: str
    distribution: str
    summary: str


def _entry_points(group: str) -> list[EntryPoint]:
    return sorted(entry_points(group=group), key=lambda ep: ep.name)


def _first_paragraph(doc: str | None) -> str:
    if not doc:
        return ""
    para = doc.strip().split("\n\n")[0]
    line = " ".join(part.strip() for part in para.splitlines())
    return line if len(line) <= 110 else line[:107].rstrip() + "..."


@functools.lru_cache(maxsize=256)  # the source does not change while we run
def _summary(module: str, attr: str | None = None) -> str:
    """The docstring summary of `attr` in `module` (or of the module), read from source."""
    top = module.split(".")[0]
    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError):
        spec = None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return "(not installed)"
    path = spec.origin
    if module != top and spec.submodule_search_locations:
        sub = module.split(".")[1:]
        for base in spec.submodule_search_locations:
            for cand in ("/".join([base, *sub]) + ".py", "/".join([base, *sub, "__init__.py"])):
                try:
                    open(cand).close()
                    path = cand
                    break
                except OSError:
                    continue
            if path != spec.origin:
                break
    try:
        with open(path, encoding="utf-8") as fh:
            tree = ast.parse(fh.read())
    except (OSError, SyntaxError):
        return ""
    if attr:
        for node in tree.body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and node.name == attr:
                doc = _first_paragraph(ast.get_docstring(node))
                if doc:
                    return doc
    return _first_paragraph(ast.get_docstring(tree))


def available(group: str) -> list[Registered]:
    """Everything registered in `group`, without importing any of it."""
    out = []
    for ep in _entry_points(group):
        dist = f"{ep.dist.name} {ep.dist.version}" if ep.dist is not None else "?"
        out.append(Registered(ep.name, ep.value, dist, _summary(ep.module, ep.attr)))
    return out


def find(group: str, name: str) -> EntryPoint | None:
    for ep in _entry_points(group):
        if ep.name == name:
            return ep
    return None


def load(group: str, name: str) -> Any:
    """Import and return the object registered as `name` in `group` (only now)."""
    ep = find(group, name)
    kind = {DRIVERS: "driver", PLUGINS: "plugin", COMMANDS: "command"}.get(group, group)
    if ep is None:
        names = ", ".join(e.name for e in _entry_points(group)) or "none"
        raise DriverNotFound(f"no {kind} named {name!r} is installed (installed: {names})")
    try:
        return ep.load()
    except ImportError as exc:
        raise DriverNotFound(f"{kind} {name!r} is registered but cannot be imported: {exc}") from None


@dataclass(frozen=True)
class OptionDoc:
    """One `-o KEY=VALUE` option of a driver, read from its pydantic config model."""

    name: str
    type: str
    default: str
    allowed: str
    description: str


def _type_name(annotation: Any) -> str:
    """'float', 'list[float]', 'auto|peer|client', 'float | None' — as a user types the value."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Literal:
        return "choice"
    if origin is typing.Annotated:
        return _type_name(args[0])
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in args)
    if origin in (list, tuple, set):
        inner = [_type_name(a) for a in args if a is not Ellipsis]
        return f"list[{inner[0] if inner else 'any'}]"
    if annotation is type(None):
        return "None"
    if annotation is bool:
        return "bool"
    name = getattr(annotation, "__name__", str(annotation))
    return "path" if name in ("Path", "PurePath") else name


def _default_text(info: Any) -> str:
    from pydantic_core import PydanticUndefined

    if info.default is PydanticUndefined and info.default_factory is None:
        return "required"
    value = info.get_default(call_default_factory=True)
    if isinstance(value, (list, tuple)):
        return ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value) or "(empty)"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    if value is None:
        return "none"
    if value == "":
        return "(empty)"
    return str(value)


def driver_options(name: str) -> tuple[Any, list[OptionDoc]]:
    """The driver class registered as `name` (imported now, nothing connected) and its
    options: field name, type, default, allowed range and description, from its Config."""
    from urtune.engine.driver import Driver
    from urtune.inputs import allowed

    cls = load(DRIVERS, name)
    if not (isinstance(cls, type) and issubclass(cls, Driver)):
        raise DriverNotFound(f"driver {name!r} does not implement urtune.Driver")
    rows = []
    for field, info in cls.Config.model_fields.items():
        rows.append(OptionDoc(field, _type_name(info.annotation), _default_text(info), allowed(field, info),
                              " ".join((info.description or "").split())))
    return cls, rows
