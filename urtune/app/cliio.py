"""What the command line and its commands share, so neither imports the other: JSON out,
TOML in."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from urtune.errors import ConfigError
from urtune.files import read_input_text

__all__ = ["dump_json", "load_toml"]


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
    """A TOML file, read safely (a regular file, bounded); bad TOML is a ConfigError naming `flag`."""
    try:
        import tomllib  # type: ignore[import-not-found]
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    text = read_input_text(path, what=flag)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{flag} {path}: not valid TOML ({exc})") from None
