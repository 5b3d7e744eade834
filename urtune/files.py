"""Files at the edge: input files read safely, output paths checked before anything moves.

- `read_input`: only a regular file is read (a named pipe, a device, a directory or a
  socket is refused at once, without blocking on it), and never more than a bound.
- `check_output_file`, `check_output_dir`: an output (`--json`, `--report`, `--record`)
  is proven writable *before* the robot moves, so a finished experiment is never lost to
  a bad path: no special file, no special filesystem (/proc, /sys, /dev), a directory we
  can create a file in.
- `same_file`: whether two paths name one file (`--record` onto the log being replayed).
- `check_apart`: no output of a run is one of its inputs or another of its outputs — the
  same path, a hard link to it or a symlink to it — so a run never destroys what it reads
  (`--driver replay --log v.mcap tune --json v.mcap`) or one output another.
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from pathlib import Path

from urtune.errors import ConfigError
from urtune.inputs import MAX_ECHO

__all__ = ["read_input", "read_input_text", "check_output_file", "check_output_dir", "same_file", "check_apart",
           "MAX_INPUT_BYTES", "MAX_RESULT_BYTES", "kind_of"]

#: The largest spec, config or pid file read (they are a few hundred bytes).
MAX_INPUT_BYTES = 1 << 20
#: The largest saved result read as an input (`--pid`, `--spec`, `export`): what `tune --json`
#: itself writes — a 6-joint result is 1.5 MB with the summary records, a fleet's with full
#: records hundreds of MB.
MAX_RESULT_BYTES = 256 << 20

#: Filesystems that hold no user data: a path there is never an output.
_SPECIAL_ROOTS = ("/proc", "/sys", "/dev")


def kind_of(mode: int) -> str:
    """'a named pipe', 'a character device', ... for an st_mode."""
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a named pipe"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def _short_path(path: str | os.PathLike[str]) -> str:
    text = str(path)
    return text if len(text) <= MAX_ECHO else text[: MAX_ECHO - 1] + "…"


def _label(path: str | os.PathLike[str], what: str) -> str:
    return f"{what} {_short_path(path)}".strip()


def read_input(path: str | os.PathLike[str], *, what: str = "", limit: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of a regular file, at most `limit`; ConfigError (one line) otherwise.

    Opened non-blocking, so a named pipe with no writer cannot hang the command, and
    checked with fstat on the open descriptor, so what is read is what was checked."""
    label = _label(path, what)
    if str(path) == "":
        raise ConfigError(f"{what}: empty path")
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except FileNotFoundError:
        raise ConfigError(f"{label}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{label}: is a directory, not a file") from None
    except OSError as exc:
        raise ConfigError(f"{label}: cannot read ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{label}: is {kind_of(st.st_mode)}, not a regular file")
        if st.st_size > limit:
            raise ConfigError(f"{label}: {st.st_size} bytes, more than the {limit} bytes allowed")
        chunks: list[bytes] = []
        total = 0
        while True:  # the size may change under us: read to EOF, but never past the bound
            try:
                block = os.read(fd, min(1 << 20, limit + 1 - total))
            except BlockingIOError:  # pragma: no cover - regular files do not block
                continue
            except OSError as exc:
                raise ConfigError(f"{label}: cannot read ({exc.strerror or exc})") from None
            if not block:
                break
            chunks.append(block)
            total += len(block)
            if total > limit:
                raise ConfigError(f"{label}: more than the {limit} bytes allowed")
        return b"".join(chunks)
    finally:
        os.close(fd)


def read_input_text(path: str | os.PathLike[str], *, what: str = "", limit: int = MAX_INPUT_BYTES) -> str:
    """`read_input` decoded as UTF-8 (a binary file is refused, naming it)."""
    data = read_input(path, what=what, limit=limit)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{_label(path, what)}: not UTF-8 text (byte {exc.start})") from None


def _special(path: Path) -> bool:
    text = str(path)
    if text == "/dev/shm" or text.startswith("/dev/shm/"):  # a tmpfs for user files
        return False
    return any(text == r or text.startswith(r + "/") for r in _SPECIAL_ROOTS)


def _probe_dir(directory: Path, label: str) -> None:
    """Prove a file can be created in `directory` (root ignores permission bits, so
    os.access alone says nothing): create and remove an empty temporary file."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".urtune-probe-", dir=directory)
    except OSError as exc:
        raise ConfigError(f"{label}: cannot write in {_short_path(directory)} ({exc.strerror or exc})") from None
    os.close(fd)
    try:
        os.unlink(tmp)
    except OSError:
        pass


def _existing_parent(path: Path, label: str) -> Path:
    """The nearest existing ancestor of `path`, which must be a directory."""
    parent = path.parent
    while not parent.exists():
        if parent == parent.parent:
            break
        parent = parent.parent
    if not parent.is_dir():
        raise ConfigError(f"{label}: {_short_path(parent)} is not a directory")
    return parent


def _output_path(path: str | os.PathLike[str], what: str, kind: str) -> tuple[Path, str, Path]:
    """The path, its label for messages and its resolved form; refuses an empty path and one
    on a special filesystem (/dev, /proc, /sys)."""
    if str(path) == "":
        raise ConfigError(f"{what}: empty path")
    p = Path(path)
    label = _label(p, what)
    resolved = Path(os.path.realpath(p))
    if _special(resolved):
        raise ConfigError(f"{label}: on a special filesystem (/{resolved.parts[1]}), not a place for {kind}")
    return p, label, resolved


def check_output_file(path: str | os.PathLike[str], *, what: str, allow_existing: bool = True,
                      stream: bool = False) -> Path:
    """Refuse (ConfigError) an output file that could not be written: a special file or
    filesystem, a directory, an unwritable place; `allow_existing=False` refuses an
    existing file too. Creates nothing (a probe file in the directory is removed again).

    `stream`: the output is written once, front to back, with open-and-write (a JSON or
    YAML text, not a log that is locked, or a file replaced by renaming): an existing
    character device or named pipe that opens for writing is accepted too (`--json
    /dev/null`, `/dev/stdout`, a FIFO with a reader); a block device, `/dev/full` and the
    kernel's memory devices never."""
    if stream and str(path) != "":
        device = _writable_stream(path, _label(path, what))
        if device:
            return Path(path)
    p, label, resolved = _output_path(path, what, "an output file")
    try:
        st = os.stat(resolved)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise ConfigError(f"{label}: cannot write ({exc.strerror or exc})") from None
    if st is not None:
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{label}: is {kind_of(st.st_mode)}, not a regular file")
        if not allow_existing:
            raise ConfigError(f"{label}: exists; pass --overwrite to replace it")
        try:  # an existing file: open it for appending (writes nothing) to prove access
            os.close(os.open(resolved, os.O_WRONLY | os.O_APPEND))
        except OSError as exc:
            raise ConfigError(f"{label}: cannot write ({exc.strerror or exc})") from None
        return p
    _probe_dir(_existing_parent(resolved, label), label)
    return p


#: Linux's memory character devices (major 1), of which only null (1, 3) and zero (1, 5)
#: swallow what is written: full (1, 7) fails every write, mem, kmem, port, kmsg are the kernel's.
_MEMORY_DEVICES = 1
_SINKS = frozenset({3, 5})


def _writable_stream(path: str | os.PathLike[str], label: str) -> bool:
    """Whether `path` is an existing character device or named pipe (followed through
    symlinks) that opens for writing now; ConfigError when it is one that does not (a
    pipe with no reader, a device without permission). False for anything else."""
    try:
        st = os.stat(path)
    except OSError:
        return False
    if not (stat.S_ISCHR(st.st_mode) or stat.S_ISFIFO(st.st_mode)):
        return False
    if stat.S_ISCHR(st.st_mode) and os.major(st.st_rdev) == _MEMORY_DEVICES and os.minor(st.st_rdev) not in _SINKS:
        # /dev/full refuses every write, /dev/mem, /dev/port, /dev/kmsg are no place for a result
        raise ConfigError(f"{label}: a character device that takes no output file (of the memory devices only "
                          "/dev/null and /dev/zero do)")
    try:  # non-blocking: a pipe without a reader fails at once (ENXIO) instead of hanging
        os.close(os.open(path, os.O_WRONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)))
    except OSError as exc:
        fifo = stat.S_ISFIFO(st.st_mode)
        why = "no process reads it" if fifo and exc.errno == errno.ENXIO else (exc.strerror or str(exc))
        raise ConfigError(f"{label}: {kind_of(st.st_mode)} that cannot be written ({why})") from None
    return True


def check_output_dir(path: str | os.PathLike[str], *, what: str) -> Path:
    """Refuse (ConfigError) an output directory that could not be written into."""
    p, label, resolved = _output_path(path, what, "output files")
    if resolved.exists():
        if not resolved.is_dir():
            try:
                kind = kind_of(os.stat(resolved).st_mode)
            except OSError:
                kind = "not a directory"
            raise ConfigError(f"{label}: is {kind if kind != 'not a regular file' else 'a file'}, not a directory")
        _probe_dir(resolved, label)
    else:
        _probe_dir(_existing_parent(resolved, label), label)
    return p


def same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """Whether `a` and `b` are one file (both must exist), or resolve to one path."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)

#: what a report directory gets written into it: pages, plots, report.json, and a folder per result
_REPORT_SUFFIXES = (".html", ".png", ".svg", ".md")


def _relation(a: str, b: str) -> str | None:
    """How path `a` is path `b`: 'the same file as', 'a symlink to', 'a hard link to'; None
    when they are different files (a path that does not exist yet is compared by where it
    resolves to, so a dangling symlink onto an input is caught too)."""
    ra, rb = os.path.realpath(a), os.path.realpath(b)
    if ra == rb:
        if os.path.islink(a) or os.path.islink(b):
            return "a symlink to" if os.path.abspath(a) != os.path.abspath(b) else "the same file as"
        return "the same file as"
    try:
        sa, sb = os.stat(a), os.stat(b)
    except OSError:
        return None
    if (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino) and stat.S_ISREG(sa.st_mode):
        return "a hard link to"
    return None


def _in_report(path: str, directory: str) -> bool:
    """Whether `path` lies where a report written into `directory` may write."""
    d = os.path.realpath(directory)
    r = os.path.realpath(path)
    if not r.startswith(d.rstrip(os.sep) + os.sep):
        return False
    rel = os.path.relpath(r, d)
    return os.sep in rel or rel.endswith(_REPORT_SUFFIXES) or rel == "report.json"


def check_apart(outputs: "dict[str, str | os.PathLike[str] | None]", inputs: "dict[str, str | os.PathLike[str] | None] | None" = None,
                *, directories: "dict[str, str | os.PathLike[str] | None] | None" = None) -> None:
    """Refuse (ConfigError, exit 2, before anything connects) an output file that is an
    input of the run or another output — the same path, a symlink or a hard link — and
    an input or output where an output directory (`--report`) writes. Keys are the flags
    that name the paths (for the message); None and '-' (stdout) are skipped."""
    def named(d: "dict[str, str | os.PathLike[str] | None] | None") -> list[tuple[str, str]]:
        return [(k, os.fspath(v)) for k, v in (d or {}).items() if v is not None and os.fspath(v) not in ("", "-")]

    outs, ins, dirs = named(outputs), named(inputs), named(directories)
    for i, (flag, path) in enumerate(outs):
        for other, opath in ins:
            how = _relation(path, opath)
            if how:
                raise ConfigError(f"{flag} {_short_path(path)}: is {how} {other} {_short_path(opath)}, an input of this "
                                  "run: writing it would destroy what the run reads; write elsewhere")
        for other, opath in outs[i + 1:]:
            how = _relation(path, opath)
            if how:
                raise ConfigError(f"{flag} {_short_path(path)}: is {how} {other} {_short_path(opath)}: two outputs of "
                                  "this run cannot share a file; give each its own path")
    for flag, directory in dirs:
        for other, opath in [*outs, *ins]:
            if _relation(directory, opath):
                raise ConfigError(f"{flag} {_short_path(directory)}: is {other} {_short_path(opath)} too; the report "
                                  "needs a directory of its own")
            if _in_report(opath, directory):
                raise ConfigError(f"{other} {_short_path(opath)}: lies where {flag} {_short_path(directory)} writes its "
                                  "pages and plots; put it elsewhere")
