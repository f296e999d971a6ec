"""One owner per run directory and per bench: advisory ``flock`` locks.

Two processes writing one run directory (two ``--resume`` of it) would
interleave rows, one of them into a file the other has replaced; two
processes driving one bench (``orthod run`` while ``orthod serve`` owns it)
would both transmit on its lines. Each takes a lock first:

- a **run directory** is locked by a ``.orthod.lock`` file inside it while a
  run or resume writes it (:func:`lock_run_dir`); a second writer is refused
  at once with exit 2 naming the holder's pid;
- a **bench** is locked in the runtime directory (``$ORTHOD_RUNTIME_DIR``,
  else ``$XDG_RUNTIME_DIR/orthod``, else ``/tmp/orthod-<uid>``) by one lock
  per serial port or socket URL it uses, or for a simulated bench by its
  file (:func:`lock_bench`); a second owner is refused with exit 1 naming the
  holder's pid and command. (Real serial ports are also opened exclusively,
  which covers programs other than orthod; ``socket://`` links are covered
  only by this lock.)

The locks are ``fcntl.flock`` locks on open files, so they vanish with the
process however it dies (SIGKILL included): nothing stale to clean up.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import os
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

from orthod.errors import RunFailed, UserInputError

if TYPE_CHECKING:
    from orthod.config import BenchConfig

RUN_LOCK_NAME = ".orthod.lock"


class RunDirBusy(UserInputError):
    """Another process is writing this run directory. Exit 2."""


class BenchBusy(RunFailed):
    """Another process owns this bench. Exit 1."""


class FileLock:
    """An exclusive ``flock`` held on ``path`` until :meth:`release` (or process end)."""

    def __init__(self, path: Path, fd: int) -> None:
        self.path = path
        self._fd: int | None = fd

    def release(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None

    def __enter__(self) -> FileLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _holder_text() -> str:
    cmd = " ".join(os.path.basename(a) if i == 0 else a for i, a in enumerate(sys.argv[:4]))
    return f"{os.getpid()} {cmd}".strip() + "\n"


def _describe_holder(path: Path) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        text = ""
    pid, _, cmd = text.partition(" ")
    if not pid.isdigit():
        return "another process"
    return f"pid {pid}" + (f" ({cmd})" if cmd else "")


def try_lock(path: Path) -> FileLock | str:
    """The lock on ``path`` (created if needed), or who holds it ("pid N (cmd)").

    Raises OSError when the lock file cannot be created at all.
    """
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        os.close(fd)
        if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EACCES):
            return _describe_holder(path)
        raise
    # who holds it, for the next one who asks
    os.ftruncate(fd, 0)
    os.pwrite(fd, _holder_text().encode(), 0)
    return FileLock(path, fd)


def lock_run_dir(run_dir: Path) -> FileLock:
    """Lock a run directory for writing; RunDirBusy (exit 2) if another process has it."""
    path = Path(run_dir) / RUN_LOCK_NAME
    got = try_lock(path)
    if isinstance(got, str):
        raise RunDirBusy(
            f"{run_dir}: the run directory is being written by {got}; "
            "wait for it to end (or stop it) before resuming"
        )
    return got


def runtime_dir() -> Path:
    """Where bench locks live (created 0700 if missing)."""
    env = os.environ.get("ORTHOD_RUNTIME_DIR")
    if env:
        path = Path(env)
    elif os.environ.get("XDG_RUNTIME_DIR"):
        path = Path(os.environ["XDG_RUNTIME_DIR"]) / "orthod"
    else:
        path = Path("/tmp") / f"orthod-{os.getuid()}"
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    return path


def port_key(port: str) -> str:
    """One name per line: a device file by its real path, a URL as written (lower case)."""
    if "://" in port:
        return port.strip().lower()
    return os.path.realpath(port)


class BenchLock:
    """Every lock of one bench; released together."""

    def __init__(self, locks: list[FileLock]) -> None:
        self.locks = locks

    def release(self) -> None:
        for lock in self.locks:
            lock.release()
        self.locks = []

    def __enter__(self) -> BenchLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def lock_bench(name: str, keys: Iterable[str]) -> BenchLock:
    """Lock a bench by its keys (ports, or a simulated bench's file); BenchBusy (exit 1)
    naming the holder when another process owns any of them."""
    base = runtime_dir()
    held: list[FileLock] = []
    for key in sorted(set(keys)):
        digest = hashlib.sha256(key.encode()).hexdigest()[:20]
        try:
            got = try_lock(base / f"bench-{digest}.lock")
        except OSError as exc:
            for lock in held:
                lock.release()
            raise RunFailed(f"cannot lock bench {name!r} in {base}: {exc.strerror}") from None
        if isinstance(got, str):
            for lock in held:
                lock.release()
            what = key.removeprefix("sim:") if key.startswith("sim:") else f"port {key}"
            raise BenchBusy(
                f"bench {name!r} is in use by {got} (it holds {what}); one process owns "
                "a bench at a time: stop it, or submit the campaign to the daemon "
                "(orthod submit)"
            )
        held.append(got)
    return BenchLock(held)


def bench_keys(cfg: BenchConfig, bench_file: Path | None, campaign_file: Path | None) -> list[str]:
    """What identifies a bench for locking: its ports and the endpoints of devices on
    their own transport (e.g. a controller's url), or a simulated bench's file (an
    inline simulated bench: its campaign file)."""
    if cfg.sim is not None:
        source = bench_file or campaign_file
        return [f"sim:{Path(source).resolve()}"] if source is not None else []
    keys = [port_key(bus.port) for bus in cfg.buses.values()]
    for section in (cfg.sensors, cfg.encoders, cfg.stage):
        endpoint = section.endpoint() if section is not None and section.bus is None else None
        if endpoint:
            keys.append(port_key(endpoint))
    return keys
