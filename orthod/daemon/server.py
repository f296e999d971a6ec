"""Starting and stopping ``orthod serve``: bench, worker, uvicorn, signals.

SIGTERM (and Ctrl-C) is graceful: the active run is aborted at once (stage
stopped; it ends ``aborted`` with its data and stop event kept), streams
close, the worker finishes, the bench is closed, and the process exits 0
(130 for Ctrl-C, docs/reference.md §4).
"""

from __future__ import annotations

import asyncio
import ipaddress
import os
import signal
import socket
import sys
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

import h11
import uvicorn
from uvicorn.protocols.http.h11_impl import H11Protocol

from drivers.errors import DeviceError
from orthod.campaign.bench_access import open_bench
from orthod.config import BenchConfig, load_bench
from orthod.daemon.app import create_app
from orthod.daemon.core import Daemon
from orthod.daemon.guard import BODY_TIMEOUT_S, split_host
from orthod.errors import RunFailed, UserInputError
from orthod.locks import bench_keys, lock_bench

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8750
TOKEN_ENV = "ORTHOD_TOKEN"
#: how long uvicorn waits for open connections (event streams) at shutdown (s)
GRACEFUL_TIMEOUT_S = 10
#: how long the worker may take to end the aborted run at shutdown (s)
WORKER_STOP_TIMEOUT_S = 120.0
#: GIL switch interval of the daemon process (s); see serve()
SWITCH_INTERVAL_S = 0.0005


class _HeaderDeadlineProtocol(H11Protocol):
    """uvicorn's h11 protocol with a deadline on a request's head.

    uvicorn times out an idle keep-alive connection, and the guard times out a
    body that trickles in, but nothing bounds a request line and headers sent a
    byte at a time (or a connection opened and left silent): each would hold a
    connection, and a handful would exhaust them. Here a connection that has
    not completed a request head within ``head_timeout_s`` of opening (or of
    the first byte of its next request) is answered 408 and closed.
    """

    head_timeout_s: float = BODY_TIMEOUT_S
    _head_timer: asyncio.TimerHandle | None = None

    # typeshed's BaseProtocol takes a BaseTransport; a stream server always hands a
    # Transport, whose write and pause_reading this protocol uses
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_head_timer()

    def data_received(self, data: bytes) -> None:
        if self.conn.their_state is h11.IDLE and self._head_timer is None:
            self._arm_head_timer()  # the first bytes of a keep-alive connection's next request
        super().data_received(data)
        if self.conn.their_state is not h11.IDLE:
            self._cancel_head_timer()  # the head is in: the body has its own deadline

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_head_timer()
        super().connection_lost(exc)

    def _arm_head_timer(self) -> None:
        self._head_timer = self.loop.call_later(self.head_timeout_s, self._head_too_slow)

    def _cancel_head_timer(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_too_slow(self) -> None:
        self._head_timer = None
        if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
            text = f"request head not received within {self.head_timeout_s:g} s\n".encode()
            self.transport.write(
                b"HTTP/1.1 408 Request Timeout\r\ncontent-type: text/plain\r\n"
                b"content-length: %d\r\nconnection: close\r\n\r\n%s" % (len(text), text)
            )
            self.transport.close()


@dataclass(frozen=True)
class ServeOptions:
    """``orthod serve`` options."""

    bench_file: Path
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    token: str | None = None
    runs_dir: Path = Path("runs")
    public_read: bool = False
    log_level: str = "info"
    campaigns_dir: Path | None = None
    #: Host names answered besides the loopback names and the address served
    allowed_hosts: tuple[str, ...] = ()
    #: how long a client may take to send a request's head, and then its body (s)
    body_timeout_s: float = BODY_TIMEOUT_S


def is_loopback(host: str) -> bool:
    """True when every address ``host`` names is a loopback address."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    if not host:
        return False
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


def read_token(token_file: Path | None, env: Mapping[str, str] | None = None) -> str | None:
    """The token from ``--token-file`` (stripped) or ``ORTHOD_TOKEN``; None if neither."""
    environ: Mapping[str, str] = os.environ if env is None else env
    if token_file is not None:
        from orthod.safe_read import UnreadableFile, read_text

        try:
            token = read_text(token_file, "record").strip()
        except UnreadableFile as exc:
            raise UserInputError(f"--token-file {exc}") from None
        if not token:
            raise UserInputError(f"--token-file {token_file}: the file is empty")
        mode = Path(token_file).stat().st_mode
        if mode & 0o077:
            # like ssh with a private key: a secret others can read is no secret
            print(
                f"warning: --token-file {token_file} is readable by others "
                f"(mode {mode & 0o777:o}); chmod 600 it",
                file=sys.stderr,
            )
        return token
    token = environ.get(TOKEN_ENV, "").strip()
    return token or None


def check_runs_dir(runs_dir: Path) -> None:
    """Make ``--runs-dir`` (exit 2 if it cannot be a directory), before the bench opens."""
    try:
        runs_dir.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise UserInputError(f"--runs-dir {runs_dir}: a file, not a directory") from None
    except (OSError, ValueError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise UserInputError(f"--runs-dir {runs_dir}: cannot make the directory: {why}") from None
    if not runs_dir.is_dir():
        raise UserInputError(f"--runs-dir {runs_dir}: not a directory")


def check_bind(host: str, token: str | None) -> None:
    """Refuse (exit 2) a non-loopback bind without a token."""
    if token is None and not is_loopback(host):
        raise UserInputError(
            f"--host {host}: binding to a non-loopback address needs a token "
            f"(--token-file FILE or {TOKEN_ENV}); refusing to start"
        )


class _Server(uvicorn.Server):
    """uvicorn's server, aborting the active run as soon as a stop signal arrives."""

    def __init__(self, config: uvicorn.Config, daemon: Daemon) -> None:
        super().__init__(config)
        self.daemon = daemon

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        self.daemon.begin_shutdown(f"daemon shutdown ({signal.Signals(sig).name})")
        super().handle_exit(sig, frame)


def check_allowed_hosts(names: tuple[str, ...]) -> None:
    """Refuse (exit 2) an ``--allowed-host`` that is not ``name`` or ``name:port``."""
    for name in names:
        try:
            split_host(name)
        except ValueError:
            raise UserInputError(
                f"--allowed-host {name!r}: expected a host name or address, optionally :port"
            ) from None


def build(options: ServeOptions) -> tuple[Daemon, _Server]:
    """Load and open the bench, start its worker, make the server (not yet listening)."""
    check_bind(options.host, options.token)
    if options.campaigns_dir is not None and not Path(options.campaigns_dir).is_dir():
        raise UserInputError(f"--campaigns-dir {options.campaigns_dir}: no such directory")
    check_allowed_hosts(options.allowed_hosts)
    check_runs_dir(Path(options.runs_dir))
    cfg: BenchConfig = load_bench(options.bench_file)
    # one owner per bench: not while an `orthod run` (or another daemon) drives it
    bench_lock = lock_bench(cfg.name, bench_keys(cfg, Path(options.bench_file), None))
    try:
        bench = open_bench(cfg)
    except DeviceError as exc:
        bench_lock.release()
        raise RunFailed(f"cannot open the bench {cfg.name!r}: {exc}") from exc
    except BaseException:
        bench_lock.release()
        raise
    daemon = Daemon(cfg, bench, options.runs_dir)
    daemon.bench_lock = bench_lock
    daemon.start()
    app = create_app(
        daemon,
        token=options.token,
        public_read=options.public_read,
        campaigns_dir=options.campaigns_dir,
        allowed_hosts=options.allowed_hosts,
        body_timeout_s=options.body_timeout_s,
    )
    config = uvicorn.Config(
        app,
        host=options.host,
        port=options.port,
        log_level=options.log_level,
        access_log=False,
        timeout_graceful_shutdown=GRACEFUL_TIMEOUT_S,
        lifespan="off",
        http=type(
            "HeaderDeadlineProtocol",
            (_HeaderDeadlineProtocol,),
            {"head_timeout_s": options.body_timeout_s},
        ),
    )
    return daemon, _Server(config, daemon)


def serve(options: ServeOptions) -> int:
    """Run the daemon in the foreground until SIGTERM or Ctrl-C; returns the exit code."""
    daemon, server = build(options)
    # The bench worker waits on its devices (sleeps, serial reads) many times per
    # point and each time needs the GIL back from the event loop serving clients;
    # CPython forces a hand-over only every switch interval (5 ms by default).
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    received: list[int] = []

    def note(sig: int, frame: FrameType | None) -> None:
        received.append(sig)

    # uvicorn re-raises the signal that stopped it once it has shut down; land it
    # here rather than in the default handler, which would kill us with it.
    previous = {s: signal.signal(s, note) for s in (signal.SIGINT, signal.SIGTERM)}
    print(
        f"orthod serve: bench {daemon.bench_cfg.name!r} on http://{options.host}:{options.port} "
        f"(operator's page at /, API docs at /docs); runs in {daemon.runs_dir}",
        file=sys.stderr,
        flush=True,
    )
    try:
        server.run()
    finally:
        daemon.close(WORKER_STOP_TIMEOUT_S)
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 130 if signal.SIGINT in received else 0


class RunningDaemon:
    """A daemon serving on a background thread (tests, benchmarks): ``url``, ``stop()``."""

    def __init__(self, options: ServeOptions) -> None:
        self.daemon, self.server = build(options)
        self._stopped = False
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind((options.host, options.port))
        self.port = self._sock.getsockname()[1]
        self.url = f"http://{options.host}:{self.port}"
        self._thread = threading.Thread(
            target=self.server.run, kwargs={"sockets": [self._sock]}, daemon=True
        )
        self._thread.start()
        while not self.server.started:
            if not self._thread.is_alive():
                raise RuntimeError("the daemon's server did not start")
            threading.Event().wait(0.01)

    def stop(self) -> None:
        """What SIGTERM does, without a signal. Idempotent."""
        if self._stopped:
            return
        self._stopped = True
        self.daemon.begin_shutdown("daemon shutdown (stop)")
        self.server.should_exit = True
        self._thread.join(GRACEFUL_TIMEOUT_S + 5)
        self.daemon.close(WORKER_STOP_TIMEOUT_S)
        self._sock.close()

    def __enter__(self) -> RunningDaemon:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
