"""The run directory (docs/reference.md §5): append-only samples, events, atomic results.

Rows and events are flushed and fsync'd as each point completes, so a run
killed at any moment leaves a directory that can be analysed and resumed:
a torn last line is detected and ignored.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import json
import math
import os
import secrets
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import yaml

from orthod.documents.events import Event, Stop, parse_event
from orthod.errors import StorageError, UserInputError
from orthod.estimate.analysis import TrajectorySamples
from orthod.locks import FileLock, lock_run_dir
from orthod.safe_read import exists as safe_exists
from orthod.safe_read import read_bytes, read_text

SAMPLES_HEADER = (
    "trajectory,index,time_s,cmd_x_mm,cmd_y_mm,cmd_z_mm,enc_x_mm,enc_y_mm,enc_z_mm,"
    "u_mm,v_mm,w_mm,u_sd_mm,v_sd_mm,w_sd_mm,n,pass"
)
COLUMNS = SAMPLES_HEADER.split(",")
#: the header before the ``pass`` column existed (every row is pass 0); still read
SAMPLES_HEADER_V1 = SAMPLES_HEADER.removesuffix(",pass")


@dataclass(frozen=True)
class Sample:
    """One completed point: what samples.csv holds in one row."""

    trajectory: str
    index: int
    time_s: float
    cmd: tuple[float, float, float]
    enc: tuple[float, float, float] | None
    s: tuple[float, float, float]
    s_sd: tuple[float, float, float] | None
    n: int
    pass_: int = 0  # 0 on the way out, 1 on the way back (passes: 2)

    @property
    def key(self) -> tuple[str, int, int]:
        """What identifies a point: (trajectory, index, pass)."""
        return (self.trajectory, self.index, self.pass_)

    def as_dict(self) -> dict[str, Any]:
        """The row as a mapping with the file's column name ``pass``."""
        out = dict(self.__dict__)
        out["pass"] = out.pop("pass_")
        return out

    def row(self) -> str:
        def num(v: float | None) -> str:
            return "" if v is None else repr(float(v))

        enc = self.enc or (None, None, None)
        sd = self.s_sd or (None, None, None)
        fields = [self.trajectory, str(self.index), num(self.time_s)]
        fields += [num(v) for v in (*self.cmd, *enc, *self.s, *sd)]
        fields += [str(self.n), str(self.pass_)]
        return ",".join(fields) + "\n"


def fsync_write(fh: io.TextIOBase, text: str) -> None:
    fh.write(text)
    fh.flush()
    os.fsync(fh.fileno())


def atomic_write_text(path: Path, text: str) -> None:
    """Write via a temp file in the same directory and rename over the target."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = str(path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp")
    # os.open with 0o666 honours the umask (mkstemp would make it 0600): run
    # directories are read by colleagues and by the daemon's clients.
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _clean_json(obj: Any) -> Any:
    """NaN/inf are not JSON: write them as null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean_json(v) for v in obj]
    if isinstance(obj, np.generic):
        return _clean_json(obj.item())
    return obj


def dumps_json(obj: Any, **kw: Any) -> str:
    return json.dumps(_clean_json(obj), allow_nan=False, **kw)


def new_run_dir(output_dir: Path, name: str) -> Path:
    """<dir>/<UTC timestamp to the millisecond>-<name>/, -2, -3 … if taken."""
    output_dir.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%f")[:-3] + "Z"
    base = output_dir / f"{stamp}-{name}"
    candidate, n = base, 1
    while True:
        try:
            candidate.mkdir()
            return candidate
        except FileExistsError:
            n += 1
            candidate = Path(f"{base}-{n}")


def campaign_text(resolved: dict[str, Any]) -> str:
    """A run directory's campaign.yaml for a resolved campaign (bench inlined)."""
    return yaml.safe_dump(resolved, sort_keys=False)


#: the kind of record :meth:`RunStore.event` is given, and returns stamped
E = TypeVar("E", bound=Event)

#: bytes kept in reserve in each run directory, freed when the disk fills so that
#: the run's ``stop`` event can still be written
RESERVE_BYTES = 16 * 1024
RESERVE_NAME = ".orthod.reserve"


def storage_error(exc: OSError, path: Path) -> StorageError:
    """One clear line for an environment failure: what, where, and the errno's name."""
    # a rename names its target second: that is the file the user knows
    where = exc.filename2 or exc.filename or path
    name = errno.errorcode.get(exc.errno or 0, "")
    why = exc.strerror or str(exc)
    hint = {
        errno.ENOSPC: "free some space",
        errno.EROFS: "the filesystem is read-only",
        errno.EACCES: "no permission to write there",
        errno.EPERM: "no permission to write there",
        errno.ENAMETOOLONG: "use a shorter output.dir or campaign name",
        errno.ENOTDIR: "a path component is a file, not a directory",
        errno.EEXIST: "a file of that name is in the way",
        errno.EISDIR: "a directory of that name is in the way",
    }.get(exc.errno or 0, "")
    return StorageError(
        f"cannot write {where}: {why}"
        + (f" ({name})" if name else "")
        + (f"; {hint}" if hint else "")
    )


class RunStore:
    """Writer of one run directory.

    Every OSError writing it (disk full, read-only, permission, name too long)
    becomes one :class:`~orthod.errors.StorageError` naming the path; rows
    already written stay on disk.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.samples_path = self.path / "samples.csv"
        self.events_path = self.path / "events.jsonl"
        self.results_path = self.path / "results.json"
        self._samples: io.TextIOWrapper | None = None
        self._events: io.TextIOWrapper | None = None
        self._events_dirty = False
        #: told every event written and every notice (the daemon's SSE feed)
        self.listeners: list[Callable[[Event], None]] = []
        self._lock: FileLock | None = None

    @classmethod
    def create(cls, output_dir: Path, name: str, campaign: dict[str, Any]) -> RunStore:
        try:
            store = cls(new_run_dir(output_dir, name))
            atomic_write_text(store.path / "campaign.yaml", campaign_text(campaign))
        except OSError as exc:
            raise storage_error(exc, Path(output_dir)) from None
        store.open(truncate_to_rows=None)
        return store

    def open(self, truncate_to_rows: int | None) -> None:
        """Open for appending; on resume first cut samples.csv to its complete rows.

        Locks the directory first (:func:`orthod.locks.lock_run_dir`): a second
        writer — two resumes of one run — is refused (exit 2) before it touches a file.
        """
        try:
            if self._lock is None:
                self._lock = lock_run_dir(self.path)
            self._open(truncate_to_rows)
        except OSError as exc:
            raise storage_error(exc, self.path) from None

    def _open(self, truncate_to_rows: int | None) -> None:
        reserve = self.path / RESERVE_NAME
        if not reserve.exists():
            with open(reserve, "wb") as fh:
                fh.write(b"\0" * RESERVE_BYTES)
        if truncate_to_rows is not None or not self.samples_path.exists():
            keep = complete_rows_text(self.samples_path) if self.samples_path.exists() else ""
            atomic_write_text(self.samples_path, SAMPLES_HEADER + "\n" + keep)
        if self.events_path.exists():
            repair_torn_tail(self.events_path)
        self._samples = open(self.samples_path, "a", encoding="utf-8", newline="")  # noqa: SIM115
        self._events = open(self.events_path, "a", encoding="utf-8")  # noqa: SIM115

    def append_sample(self, sample: Sample) -> None:
        """The point is complete: its row, and every event before it, reach the disk."""
        assert self._samples is not None and self._events is not None
        try:
            if self._events_dirty:
                self._events.flush()
                os.fsync(self._events.fileno())
                self._events_dirty = False
        except OSError as exc:
            raise storage_error(exc, self.events_path) from None
        try:
            fsync_write(self._samples, sample.row())
        except OSError as exc:
            raise storage_error(exc, self.samples_path) from None

    def event(self, record: E, *, durable: bool = True) -> E:
        """Append one event, stamped with the time now (UTC, to the ms); the record
        as written is what the listeners get. ``durable=False`` (events inside a
        point, such as corrections) defers the fsync to the point's completion."""
        assert self._events is not None
        stamped = record.stamped(datetime.now(UTC).isoformat(timespec="milliseconds"))
        line = dumps_json(stamped.to_json()) + "\n"
        try:
            if durable:
                fsync_write(self._events, line)
                self._events_dirty = False
            else:
                self._events.write(line)
                self._events.flush()
                self._events_dirty = True
        except OSError as exc:
            raise storage_error(exc, self.events_path) from None
        self._tell(stamped)
        return stamped

    def notify(self, record: Event) -> None:
        """Tell listeners without writing to events.jsonl (per-sample progress)."""
        self._tell(record)

    def _tell(self, record: Event) -> None:
        for listener in list(self.listeners):
            try:
                listener(record)
            except Exception:  # a slow or broken listener must never stop acquisition
                pass

    def write_results(self, results: dict[str, Any]) -> None:
        try:
            atomic_write_text(self.results_path, dumps_json(results, indent=2) + "\n")
        except OSError as exc:
            raise storage_error(exc, self.results_path) from None

    def stop_after_storage_failure(self, reason: str) -> None:
        """Free the reserve and record the ``stop`` event of a run the disk ended."""
        with contextlib.suppress(OSError):
            (self.path / RESERVE_NAME).unlink()
        with contextlib.suppress(StorageError, OSError, AssertionError):
            self.event(Stop(status="failed", reason=reason))

    def close(self) -> None:
        for fh in (self._samples, self._events):
            if fh is not None:
                # a flush the full disk refuses loses only an incomplete line
                with contextlib.suppress(OSError):
                    fh.close()
        self._samples = self._events = None
        if self._lock is not None:
            self._lock.release()
            self._lock = None


def repair_torn_tail(path: Path) -> None:
    """Drop an unterminated last line (a write cut by a crash)."""
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        with open(path, "r+b") as fh:
            fh.truncate(cut)


def _parse_row(fields: list[str]) -> Sample:
    def f(i: int) -> float | None:
        v = fields[i].strip()
        return None if v == "" else float(v)

    def vec(i: int) -> tuple[float, float, float] | None:
        x, y, z = f(i), f(i + 1), f(i + 2)
        if x is None and y is None and z is None:
            return None
        if x is None or y is None or z is None:
            raise ValueError("a vector has some of its three columns empty")
        return (x, y, z)

    cmd = vec(3)
    s = vec(9)
    if cmd is None or s is None:
        raise ValueError("cmd_* and u/v/w columns are required")
    time_s = f(2)
    pass_ = int(fields[16]) if len(fields) > 16 and fields[16].strip() else 0
    if pass_ not in (0, 1):
        raise ValueError(f"pass {pass_}: 0 (out) or 1 (back) expected")
    return Sample(
        trajectory=fields[0],
        index=int(fields[1]),
        time_s=0.0 if time_s is None else time_s,
        cmd=cmd,
        enc=vec(6),
        s=s,
        s_sd=vec(12),
        n=int(fields[15]) if fields[15].strip() else 1,
        pass_=pass_,
    )


#: the largest magnitude of any length in samples.csv, mm: no stage travels, and no
#: sensor reads, 10 m (drivers.config.MAX_TRAVEL_MM); beyond it a value is not a
#: measurement (1e300 would overflow the fit into NaN)
MAX_LENGTH_MM = 10_000.0
#: time_s beyond a year of bench time is not a run's clock
MAX_TIME_S = 366 * 86400.0
#: reads averaged at one point
MAX_READS = 1_000_000

#: a check of one parsed row: the reason it is refused, or None
RowCheck = Callable[[Sample], "str | None"]


def read_samples(path: Path, check: RowCheck | None = None) -> list[Sample]:
    """All complete rows of a samples.csv; a torn last line is ignored.

    Files written before the ``pass`` column existed read as all pass 0. Any
    other bad row is an error naming the file and line: a field that is no
    number, a non-finite or implausible value (beyond :data:`MAX_LENGTH_MM`),
    a repeated point, and whatever ``check`` refuses (the caller's knowledge of
    the run: a reading outside the sensor's range, a point not in the plan).
    The file is read bounded (:mod:`orthod.safe_read`): a FIFO or a device is
    refused, not waited on.
    """
    path = Path(path)
    raw = read_bytes(path, "samples")
    text = raw.decode("utf-8", errors="replace")
    lines = text.split("\n")
    torn = not text.endswith("\n")
    header = lines[0].strip() if lines else ""
    if header not in (SAMPLES_HEADER, SAMPLES_HEADER_V1):
        raise UserInputError(
            f"{path}:1: not an orthod samples.csv (header differs from docs/reference.md §5)"
        )
    ncols = len(header.split(","))
    body = lines[1:]
    if torn and body:
        body = body[:-1]  # the last line was cut by a crash: ignore it
    samples = []
    seen: dict[tuple[str, int, int], int] = {}
    for lineno, line in enumerate(body, start=2):
        if not line.strip():
            continue
        try:
            fields = next(csv.reader([line]))
        except csv.Error as exc:  # e.g. a field over csv's 128 KiB limit
            raise UserInputError(f"{path}:{lineno}: not a CSV row ({exc})") from None
        if len(fields) != ncols:
            raise UserInputError(f"{path}:{lineno}: {len(fields)} columns, expected {ncols}")
        try:
            sample = _parse_row(fields)
            _check_row(sample)
        except ValueError as exc:
            raise UserInputError(f"{path}:{lineno}: {_short(exc)}") from None
        why = check(sample) if check is not None else None
        if why:
            raise UserInputError(f"{path}:{lineno}: {why}")
        # a point counted twice would shrink U as if it had been measured twice
        key = sample.key
        if key in seen:
            raise UserInputError(
                f"{path}:{lineno}: point (trajectory {key[0]!r}, index {key[1]}, pass {key[2]}) "
                f"repeats line {seen[key]}"
            )
        seen[key] = lineno
        samples.append(sample)
    return samples


def _short(exc: ValueError) -> str:
    """A parse error's message with the offending text cut to a readable length."""
    text = str(exc)
    return text if len(text) <= 200 else text[:160] + f"… ({len(text)} characters)"


def _check_row(s: Sample) -> None:
    """A row's numbers mean something: finite and plausible, n ≥ 1, index ≥ 0
    (ValueError why not)."""
    if s.index < 0:
        raise ValueError(f"index {s.index} is negative")
    if not 1 <= s.n <= MAX_READS:
        raise ValueError(f"n = {s.n}: a point averages 1 to {MAX_READS} reads")
    if not s.trajectory.strip() or len(s.trajectory) > 200:
        raise ValueError("trajectory: a name of 1 to 200 characters expected")
    groups = {
        "cmd_*_mm": s.cmd,
        "enc_*_mm": s.enc or (),
        "u/v/w_mm": s.s,
        "*_sd_mm": s.s_sd or (),
    }
    if not math.isfinite(s.time_s):
        raise ValueError("time_s: a value that is not a finite number")
    if not 0 <= s.time_s <= MAX_TIME_S:
        raise ValueError(f"time_s = {s.time_s!r}: seconds since the run's start, 0 to a year")
    for name, values in groups.items():
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"{name}: a value that is not a finite number")
        # readings are bounded by the estimator's gross-error rule, not here
        big = next((v for v in values if abs(v) > MAX_LENGTH_MM), None)
        if big is not None and name in ("cmd_*_mm", "enc_*_mm"):
            raise ValueError(
                f"{name}: {big!r} mm is beyond ±{MAX_LENGTH_MM:g} mm, no stage position "
                "or sensor reading"
            )
    if s.s_sd is not None and min(s.s_sd) < 0:
        raise ValueError("*_sd_mm: a negative standard deviation")


def complete_rows_text(path: Path) -> str:
    """The complete data rows of samples.csv as text (for resume truncation)."""
    return "".join(s.row() for s in read_samples(path))


def to_trajectories(
    samples: list[Sample], order: Sequence[str] | None = None
) -> list[TrajectorySamples]:
    """Group rows by trajectory, each in the order taken: the way out by index,
    then the way back (pass 1) by descending index.

    Trajectories come in ``order`` (the campaign's: pairs are named by it,
    docs/reference.md §3) when given; otherwise in the order they were
    acquired (each one's earliest ``time_s``), never in the order the file's
    rows happen to be in: shuffled rows must not rename a pair ``yx``.
    Names in ``order`` without rows are left out.
    """
    groups: dict[str, list[Sample]] = {}
    for s in samples:
        groups.setdefault(s.trajectory, []).append(s)
    if order is not None:
        unknown = [name for name in groups if name not in order]
        if unknown:
            raise UserInputError(
                f"samples of trajectory {unknown[0]!r}, which the campaign does not have "
                f"(its trajectories: {', '.join(order)})"
            )
        names = [name for name in order if name in groups]
    else:
        first = {name: min(r.time_s for r in rows) for name, rows in groups.items()}
        names = sorted(groups, key=lambda name: first[name])  # stable: ties keep file order
    out: list[TrajectorySamples] = []
    for name in names:
        rows = groups[name]
        rows = sorted(rows, key=lambda r: (r.pass_, -r.index if r.pass_ else r.index))
        has_enc = all(r.enc is not None for r in rows)
        has_sd = all(r.s_sd is not None for r in rows)
        out.append(
            TrajectorySamples(
                name=name,
                index=np.array([r.index for r in rows]),
                cmd=np.array([r.cmd for r in rows], dtype=float),
                enc=np.array([r.enc for r in rows], dtype=float) if has_enc else None,
                s=np.array([r.s for r in rows], dtype=float),
                s_sd=np.array([r.s_sd for r in rows], dtype=float) if has_sd else None,
                n=np.array([r.n for r in rows]),
                time_s=np.array([r.time_s for r in rows], dtype=float),
                pass_=np.array([r.pass_ for r in rows], dtype=int),
            )
        )
    return out


def read_events(path: Path, skipped: list[int] | None = None) -> list[dict[str, Any]]:
    """events.jsonl's events (JSON objects), read bounded; a torn last line is ignored.

    A line that is not a JSON object (a hand edit, a foreign tool) is not an
    event: it is left out, and its line number appended to ``skipped`` when
    given, so that a caller can say so. A missing file has no events. The same
    records typed, as orthod itself reads them: :func:`read_run_events` (this
    untyped form is kept for the tests and outside tools).
    """
    out: list[dict[str, Any]] = []
    if not safe_exists(path):
        return out
    text = read_text(path, "events", errors="replace")
    lines = text.split("\n")
    if not text.endswith("\n"):
        lines = lines[:-1]
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            event = json.loads(line)
        except (json.JSONDecodeError, RecursionError):
            event = None
        if isinstance(event, dict):
            out.append(event)
        elif skipped is not None:
            skipped.append(lineno)
    return out


def read_run_events(path: Path, skipped: list[int] | None = None) -> list[Event]:
    """events.jsonl's records as typed events (:mod:`orthod.documents.events`), read
    as :func:`read_events` reads them: a kind orthod does not model, or a record
    that does not fit its kind's model, is an :class:`~orthod.documents.events.OtherEvent`."""
    return [parse_event(d) for d in read_events(path, skipped)]
