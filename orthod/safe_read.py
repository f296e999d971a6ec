"""Reading a file someone handed us, without blocking and without bound.

``Path.read_text`` on a FIFO waits for a writer forever; on ``/dev/zero``
it reads until memory runs out; on a symlink loop, a name with a NUL byte
or a directory it raises something that is not orthod's. Every file orthod
reads as input (campaign, bench, analysis and study files, samples.csv,
events.jsonl, results.json, a G-code program) goes through
:func:`read_bytes` / :func:`read_text` / :func:`open_text` instead:

- the path is ``stat``-ed first and must be a regular file (a FIFO, a
  device, a socket or a directory is refused, naming what it is);
- its size is capped per kind (:data:`CAPS`); the read itself is bounded by
  the cap too, so a file that grows between the ``stat`` and the read (or a
  ``/proc`` file that reports size 0) cannot exceed it;
- the file is opened ``O_NONBLOCK`` and checked again with ``fstat``, so a
  FIFO put in its place after the ``stat`` cannot block the open.

Every refusal is an :class:`UnreadableFile` (a
:class:`~orthod.errors.UserInputError`, exit 2) whose message names the file
and the reason.
"""

from __future__ import annotations

import errno
import io
import os
import stat
from pathlib import Path
from typing import Literal

from orthod.errors import UserInputError

Kind = Literal["settings", "samples", "events", "results", "program", "record"]

MiB = 1024 * 1024
#: the largest file of each kind orthod reads, bytes
CAPS: dict[Kind, int] = {
    # campaign, bench, analysis and study files (orthod.yamlio's own bound)
    "settings": 1 * MiB,
    # samples.csv: ~200 bytes a row, so 256 MiB is over a million points
    "samples": 256 * MiB,
    # events.jsonl: a few events per point
    "events": 256 * MiB,
    # results.json of a run (lines, angles, budget): tens of kB
    "results": 16 * MiB,
    # a G-code program, streamed line by line (a large 3-D print is ~100 MB)
    "program": 1024 * MiB,
    # small records a run directory keeps (compensation.json, a token file)
    "record": 1 * MiB,
}

_WHAT = {
    "settings": "settings file",
    "samples": "samples.csv",
    "events": "events.jsonl",
    "results": "results document",
    "program": "G-code program",
    "record": "record",
}


class UnreadableFile(UserInputError):
    """A file that is not there, not a regular file, too large or unreadable.

    ``path`` is the file as given; ``reason`` the refusal without the path
    (for callers that put it in their own message, such as a ConfigError).
    """

    def __init__(self, path: str | os.PathLike[str], reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


def _kind_of_node(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _os_reason(exc: OSError) -> str:
    """An OSError reaching a path, in words (the errno's name for anything else)."""
    reasons = {
        errno.ENOENT: "file not found",
        errno.ELOOP: "a loop of symbolic links",
        errno.ENAMETOOLONG: "the name is too long",
        errno.ENOTDIR: "a component of the path is a file, not a directory",
        errno.EACCES: "no permission to read it",
        errno.EPERM: "no permission to read it",
    }
    if exc.errno in reasons:
        return reasons[exc.errno]
    name = errno.errorcode.get(exc.errno or 0, "")
    return f"cannot read: {exc.strerror or exc}" + (f" ({name})" if name else "")


def check_regular(path: str | os.PathLike[str], kind: Kind) -> os.stat_result:
    """The ``stat`` of ``path`` if it is a regular file no larger than the cap of ``kind``."""
    try:
        st = os.stat(path)
    except ValueError:  # os.stat's answer to an embedded NUL byte
        raise UnreadableFile(repr(str(path)).strip("'"), "the path contains a NUL byte") from None
    except OSError as exc:
        raise UnreadableFile(path, _os_reason(exc)) from None
    if not stat.S_ISREG(st.st_mode):
        raise UnreadableFile(
            path, f"is {_kind_of_node(st.st_mode)}, not a regular file: give a {_WHAT[kind]}"
        )
    _check_size(path, st.st_size, kind)
    return st


def _check_size(path: str | os.PathLike[str], size: int, kind: Kind) -> None:
    cap = CAPS[kind]
    if size > cap:
        raise UnreadableFile(
            path,
            f"{size} bytes is larger than the limit of {cap} bytes for a {_WHAT[kind]}",
        )


def _open_fd(path: str | os.PathLike[str], kind: Kind) -> int:
    check_regular(path, kind)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise UnreadableFile(path, _os_reason(exc)) from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):  # swapped for a FIFO or a device since the stat
        os.close(fd)
        raise UnreadableFile(path, f"is {_kind_of_node(st.st_mode)}, not a regular file")
    return fd


def read_bytes(path: str | os.PathLike[str], kind: Kind) -> bytes:
    """The whole content of a regular file of at most ``CAPS[kind]`` bytes."""
    fd = _open_fd(path, kind)
    cap = CAPS[kind]
    try:
        with os.fdopen(fd, "rb") as fh:
            data = fh.read(cap + 1)
    except OSError as exc:
        raise UnreadableFile(path, _os_reason(exc)) from None
    _check_size(path, len(data), kind)
    return data


def read_text(path: str | os.PathLike[str], kind: Kind, *, errors: str = "strict") -> str:
    """:func:`read_bytes` decoded as UTF-8; undecodable bytes are refused (``errors``
    as for ``bytes.decode``)."""
    data = read_bytes(path, kind)
    try:
        return data.decode("utf-8", errors=errors)
    except UnicodeDecodeError as exc:
        raise UnreadableFile(
            path, f"cannot read: not UTF-8 text (byte {exc.start}: {exc.reason})"
        ) from None


def open_text(path: str | os.PathLike[str], kind: Kind) -> tuple[io.TextIOWrapper, int]:
    """(a text stream, its size in bytes) of a regular file, for reading line by line.

    Bounded like :func:`read_bytes` at the open; the caller reads it as it
    goes (a G-code program is rewritten as a stream).
    """
    fd = _open_fd(path, kind)
    size = os.fstat(fd).st_size
    raw = os.fdopen(fd, "rb")
    return io.TextIOWrapper(raw, encoding="utf-8", errors="strict", newline=""), size


def input_path(text: str | os.PathLike[str]) -> Path:
    """A path argument as given, refused (exit 2) if it holds a NUL byte, which no
    system call accepts."""
    s = os.fspath(text)
    if "\0" in str(s):
        raise UnreadableFile(repr(str(s)).strip("'"), "the path contains a NUL byte")
    return Path(s)


def exists(path: str | os.PathLike[str]) -> bool:
    """``Path.exists`` that answers False, not ValueError, for a name with a NUL
    byte, and False for a symlink loop (Python 3.11 raises for neither but may)."""
    try:
        os.stat(path)
    except (OSError, ValueError):
        return False
    return True


def is_dir(path: str | os.PathLike[str]) -> bool:
    """``Path.is_dir`` that answers False for a name with a NUL byte or a link loop."""
    try:
        return stat.S_ISDIR(os.stat(path).st_mode)
    except (OSError, ValueError):
        return False


def is_file(path: str | os.PathLike[str]) -> bool:
    """``Path.is_file``, False for a NUL byte or a link loop."""
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except (OSError, ValueError):
        return False
