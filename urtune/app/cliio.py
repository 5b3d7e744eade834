"""What the command line and its commands share, so neither imports the other: JSON out,
JSON and TOML in (bounded: size, nesting depth, number length; bad input is a one-line
ConfigError naming the flag, exit 2)."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

from urtune import bounded
from urtune.errors import ConfigError
from urtune.files import MAX_INPUT_BYTES, MAX_RESULT_BYTES, read_input, read_input_text

__all__ = ["dump_json", "load_toml", "load_json", "MAX_TOML_DEPTH"]

#: Deepest nesting of arrays and inline tables a TOML input may have (a config is 3 deep).
MAX_TOML_DEPTH = 32

# what may hold a bracket that is not one: strings (all four TOML kinds) and comments
_TOML_TEXT = re.compile(r'"""(?:[^\\]|\\.)*?"""|\'\'\'.*?\'\'\'|"(?:[^"\\\n]|\\.)*"|\'[^\'\n]*\'|#[^\n]*', re.S)


def dump_json(data: Any, target: str | None) -> None:
    """Write JSON to a path, or to stdout for '-' (nothing for None)."""
    if target is None:
        return
    text = json.dumps(data, indent=None if target == "-" else 1, allow_nan=False, default=str)
    if target == "-":
        sys.stdout.write(text + "\n")
        sys.stdout.flush()
    else:
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        Path(target).write_text(text + "\n")


def load_toml(path: Path, flag: str = "--config") -> dict[str, Any]:
    """A TOML file, read safely (a regular file, bounded in size and nesting depth); bad
    TOML is a ConfigError naming `flag`."""
    try:
        import tomllib  # type: ignore[import-not-found]
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    text = read_input_text(path, what=flag)
    if text.count("[") + text.count("{") > MAX_TOML_DEPTH:  # cheap test first
        nested = bounded.depth(_TOML_TEXT.sub("", text).encode())
        if nested > MAX_TOML_DEPTH:
            raise ConfigError(f"{flag} {path}: arrays or tables nested {nested} deep, more than the {MAX_TOML_DEPTH} allowed")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{flag} {path}: not valid TOML ({exc})") from None
    except RecursionError:  # deeper than the parser copes with, however it was spelled
        raise ConfigError(f"{flag} {path}: nested too deeply") from None


def load_json(path: Path, flag: str, *, saved_result: bool = True) -> Any:
    """A JSON file, read safely: a regular file of at most what the tool itself writes (a
    saved result: `MAX_RESULT_BYTES`; else `MAX_INPUT_BYTES`), nested at most
    `bounded.SAVED_RESULT.max_depth` deep, integers of at most 40 digits; NaN and
    Infinity are parsed, for the schema to refuse naming the field; anything else is a
    one-line ConfigError naming `flag`."""
    limit = MAX_RESULT_BYTES if saved_result else MAX_INPUT_BYTES
    data = read_input(path, what=flag, limit=limit)
    try:
        # NaN / Infinity parse (the schema refuses them naming the field); sizes, depth, digits do not
        return bounded.loads(data, f"{flag} {path}", bounded.Limits(limit, bounded.SAVED_RESULT.max_depth), ConfigError,
                             constants=True)
    except ConfigError as exc:  # worded as the file commands have always said it
        raise ConfigError(str(exc).replace(": not valid JSON (", ": not JSON (", 1)) from None
