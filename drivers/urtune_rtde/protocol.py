"""RTDE wire format (protocol version 2): package header, control messages, data packages.

Every package is `uint16 size | uint8 type | payload`, big-endian, `size` counting the
header. A data package is `uint8 recipe id` followed by the recipe's values packed in
order. This module only encodes and decodes bytes; sockets live in `client.py` and in the
emulator. Malformed input always raises `RtdeProtocolError` (a `DriverError`), never anything
else, and a reader never buffers more than one maximum-size package.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Iterator, Sequence

from urtune.errors import DriverError

__all__ = [
    "RtdeProtocolError", "PackageType", "TYPE_FORMATS", "TYPE_WIDTH", "Recipe", "PackageReader",
    "encode", "encode_text_message", "decode_text_message", "encode_setup_outputs",
    "decode_setup_outputs", "encode_setup_reply", "decode_setup_reply", "encode_names",
    "decode_names", "encode_version_reply", "decode_version_reply", "encode_u8", "decode_u8",
    "encode_u16", "decode_u16", "MAX_PACKAGE", "HEADER_SIZE", "PROTOCOL_VERSION",
    "TextLevel",
]

PROTOCOL_VERSION = 2
HEADER = struct.Struct(">HB")
HEADER_SIZE = HEADER.size
MAX_PACKAGE = 0xFFFF


class RtdeProtocolError(DriverError):
    """Bytes that are not a valid RTDE package (or not the one expected)."""


class PackageType(IntEnum):
    """RTDE package types (the ASCII letter of each)."""

    REQUEST_PROTOCOL_VERSION = 86  # 'V'
    GET_URCONTROL_VERSION = 118  # 'v'
    TEXT_MESSAGE = 77  # 'M'
    DATA_PACKAGE = 85  # 'U'
    CONTROL_PACKAGE_SETUP_OUTPUTS = 79  # 'O'
    CONTROL_PACKAGE_SETUP_INPUTS = 73  # 'I'
    CONTROL_PACKAGE_START = 83  # 'S'
    CONTROL_PACKAGE_PAUSE = 80  # 'P'


_KNOWN_TYPES = frozenset(int(t) for t in PackageType)


class TextLevel(IntEnum):
    """Warning level of an RTDE text message."""

    EXCEPTION = 0
    ERROR = 1
    WARNING = 2
    INFO = 3


#: struct format and number of scalars of every RTDE data type.
TYPE_FORMATS: dict[str, tuple[str, int]] = {
    "BOOL": ("?", 1),
    "UINT8": ("B", 1),
    "UINT32": ("I", 1),
    "UINT64": ("Q", 1),
    "INT32": ("i", 1),
    "DOUBLE": ("d", 1),
    "VECTOR3D": ("3d", 3),
    "VECTOR6D": ("6d", 6),
    "VECTOR6INT32": ("6i", 6),
    "VECTOR6UINT32": ("6I", 6),
}
#: bytes per value of each type.
TYPE_WIDTH: dict[str, int] = {k: struct.calcsize(">" + f) for k, (f, _) in TYPE_FORMATS.items()}


def encode(ptype: int, payload: bytes = b"") -> bytes:
    """One whole package: header + payload."""
    size = HEADER_SIZE + len(payload)
    if size > MAX_PACKAGE:
        raise RtdeProtocolError(f"package of {size} bytes exceeds the RTDE maximum {MAX_PACKAGE}")
    return HEADER.pack(size, ptype) + payload


def encode_u8(v: int) -> bytes:
    return struct.pack(">B", v)


def decode_u8(payload: bytes, what: str) -> int:
    if len(payload) != 1:
        raise RtdeProtocolError(f"{what}: expected 1 byte, got {len(payload)}")
    return payload[0]


def encode_u16(v: int) -> bytes:
    return struct.pack(">H", v)


def decode_u16(payload: bytes, what: str) -> int:
    if len(payload) != 2:
        raise RtdeProtocolError(f"{what}: expected 2 bytes, got {len(payload)}")
    return struct.unpack(">H", payload)[0]


def encode_version_reply(major: int, minor: int, bugfix: int, build: int) -> bytes:
    return struct.pack(">IIII", major, minor, bugfix, build)


def decode_version_reply(payload: bytes) -> tuple[int, int, int, int]:
    if len(payload) != 16:
        raise RtdeProtocolError(f"controller version reply: expected 16 bytes, got {len(payload)}")
    return struct.unpack(">IIII", payload)  # type: ignore[return-value]


def _ascii(data: bytes, what: str) -> str:
    try:
        return data.decode("ascii")
    except UnicodeDecodeError:
        raise RtdeProtocolError(f"{what}: not ASCII text") from None


def encode_names(names: Sequence[str]) -> bytes:
    return ",".join(names).encode("ascii")


def decode_names(payload: bytes, what: str = "variable names") -> list[str]:
    text = _ascii(payload, what)
    names = [n.strip() for n in text.rstrip(", \x00").split(",")]  # clients may end with a comma
    if not text or any(not n for n in names):
        raise RtdeProtocolError(f"{what}: empty name in {text[:80]!r}")
    return names


def encode_setup_outputs(frequency: float, names: Sequence[str]) -> bytes:
    return struct.pack(">d", frequency) + encode_names(names)


def decode_setup_outputs(payload: bytes) -> tuple[float, list[str]]:
    if len(payload) < 9:
        raise RtdeProtocolError(f"setup outputs: payload of {len(payload)} bytes is too short")
    (freq,) = struct.unpack_from(">d", payload)
    return freq, decode_names(payload[8:], "setup outputs")


def encode_setup_reply(recipe_id: int, types: Sequence[str]) -> bytes:
    return encode_u8(recipe_id) + ",".join(types).encode("ascii")


def decode_setup_reply(payload: bytes) -> tuple[int, list[str]]:
    if len(payload) < 1:
        raise RtdeProtocolError("setup reply: empty payload")
    text = _ascii(payload[1:], "setup reply")
    return payload[0], text.split(",") if text else []


def encode_text_message(message: str, source: str = "urtune", level: int = TextLevel.INFO) -> bytes:
    """Protocol-2 text message: len+message, len+source, level (strings cut to 255 bytes)."""
    m = message.encode("utf-8", "replace")[:255]
    s = source.encode("utf-8", "replace")[:255]
    return bytes([len(m)]) + m + bytes([len(s)]) + s + bytes([int(level) & 0xFF])


def decode_text_message(payload: bytes) -> tuple[str, str, int]:
    """(message, source, level) of a protocol-2 text message."""
    try:
        n = payload[0]
        msg = payload[1 : 1 + n]
        k = payload[1 + n]
        src = payload[2 + n : 2 + n + k]
        level = payload[2 + n + k]
    except IndexError:
        raise RtdeProtocolError("text message: truncated") from None
    if len(msg) != n or len(src) != k or len(payload) != 3 + n + k:
        raise RtdeProtocolError("text message: lengths do not match the payload")
    return msg.decode("utf-8", "replace"), src.decode("utf-8", "replace"), level


@dataclass(frozen=True)
class Recipe:
    """A negotiated list of variables with their types: packs and unpacks data packages."""

    recipe_id: int
    names: tuple[str, ...]
    types: tuple[str, ...]

    def __post_init__(self) -> None:
        if len(self.names) != len(self.types):
            raise RtdeProtocolError("recipe: names and types differ in length")
        fmt = ">B"
        slices: list[tuple[int, int, bool]] = []
        i = 0
        for name, t in zip(self.names, self.types):
            if t not in TYPE_FORMATS:
                raise RtdeProtocolError(f"recipe: variable {name!r} has unknown type {t!r}")
            f, n = TYPE_FORMATS[t]
            fmt += f
            slices.append((i, i + n, n > 1))
            i += n
        object.__setattr__(self, "_struct", struct.Struct(fmt))
        object.__setattr__(self, "_slices", tuple(slices))

    def index(self, name: str) -> int:
        return self.names.index(name)

    def pack(self, values: Sequence[Any]) -> bytes:
        """A whole DATA_PACKAGE for these values (vectors as sequences)."""
        flat: list[Any] = [self.recipe_id]
        for (a, b, vec), v in zip(self._slices, values):  # type: ignore[attr-defined]
            if vec:
                if len(v) != b - a:
                    raise RtdeProtocolError(f"recipe: expected {b - a} values, got {len(v)}")
                flat.extend(v)
            else:
                flat.append(v)
        try:
            body = self._struct.pack(*flat)  # type: ignore[attr-defined]
        except struct.error as exc:
            raise RtdeProtocolError(f"recipe {self.recipe_id}: cannot pack values ({exc})") from None
        return HEADER.pack(HEADER_SIZE + len(body), PackageType.DATA_PACKAGE) + body

    def unpack(self, payload: bytes) -> list[Any]:
        """Values of a DATA_PACKAGE payload (recipe id checked, vectors as tuples)."""
        s: struct.Struct = self._struct  # type: ignore[attr-defined]
        if len(payload) != s.size:
            raise RtdeProtocolError(
                f"data package for recipe {self.recipe_id}: {len(payload)} bytes, expected {s.size}")
        flat = s.unpack(payload)
        if flat[0] != self.recipe_id:
            raise RtdeProtocolError(f"data package has recipe id {flat[0]}, expected {self.recipe_id}")
        data = flat[1:]
        return [data[a:b] if vec else data[a] for a, b, vec in self._slices]  # type: ignore[attr-defined]


class PackageReader:
    """Splits a byte stream into (type, payload) packages, validating each header.

    Memory is bounded: at most one package (≤ 65535 bytes) plus one read is buffered,
    whatever a length field claims.
    """

    def __init__(self, known_types: frozenset[int] = _KNOWN_TYPES) -> None:
        self._buf = bytearray()
        self._known = known_types

    def feed(self, data: bytes) -> Iterator[tuple[int, bytes]]:
        """Add bytes; yield every complete package now available. (Whole packages are cut
        straight out of `data`; only a partial one at its end is buffered, so the usual
        read of one whole package copies nothing but its payload.)"""
        if self._buf:
            self._buf += data
            data = bytes(self._buf)
            self._buf.clear()
        end = len(data)
        off = 0
        try:
            while end - off >= HEADER_SIZE:
                size, ptype = HEADER.unpack_from(data, off)
                if size < HEADER_SIZE:
                    raise RtdeProtocolError(f"package header claims {size} bytes (less than the header)")
                if ptype not in self._known:
                    raise RtdeProtocolError(f"unknown package type {ptype} ({chr(ptype)!r})")
                if end - off < size:
                    break
                payload = data[off + HEADER_SIZE:off + size]
                off += size
                yield ptype, payload
        finally:
            if off < end:
                self._buf += data[off:]

    @property
    def pending(self) -> int:
        """Bytes buffered that do not yet make a whole package."""
        return len(self._buf)

    def eof(self) -> None:
        """The stream ended: an incomplete package left over is an error."""
        if self._buf:
            raise RtdeProtocolError(f"connection closed inside a package ({len(self._buf)} bytes pending)")
