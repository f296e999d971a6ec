"""Running real daemons in tests and benchmarks: a child ``orthod serve`` process.

(:class:`orthod.daemon.server.RunningDaemon` serves on a thread of the
calling process instead.)
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from orthod.daemon.client import DaemonClient, DaemonUnreachable

T = TypeVar("T")


def free_port() -> int:
    """A TCP port free on loopback right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(
    fn: Callable[[], T], timeout_s: float = 30.0, interval_s: float = 0.02, what: str = ""
) -> T:
    """Poll ``fn`` until it returns something truthy; that value. TimeoutError otherwise."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = fn()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_s:g} s waiting for {what or fn}")
        time.sleep(interval_s)


def orthod_process(*args: str, cwd: Path) -> subprocess.Popen[str]:
    """``orthod ARGS`` as a child process in ``cwd``, its output piped as text."""
    return subprocess.Popen(
        [sys.executable, "-m", "orthod.cli.main", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


class ServeProcess:
    """``orthod serve BENCH --port P --runs-dir DIR [extra]`` as a child process."""

    def __init__(
        self,
        bench: Path,
        runs_dir: Path,
        *extra: str,
        port: int | None = None,
        token: str | None = None,
        cwd: Path | None = None,
    ) -> None:
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.client = DaemonClient(self.url, token, timeout_s=10)
        cmd = [sys.executable, "-m", "orthod.cli.main", "serve", str(bench)]
        cmd += ["--port", str(self.port), "--runs-dir", str(runs_dir), *extra]
        # a file, not a pipe: nobody reads while it runs, and a full pipe would block it
        self._log = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115 - lives as long as the child
        self.proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=self._log)

    def wait_ready(self, timeout_s: float = 60.0) -> ServeProcess:
        """Block until ``GET /v1/status`` answers (any status code)."""

        def up() -> bool:
            if self.proc.poll() is not None:
                raise RuntimeError(f"orthod serve exited {self.proc.returncode}: {self.stderr()}")
            try:
                self.client.get("/v1/status")
                return True
            except DaemonUnreachable:
                return False

        wait_until(up, timeout_s, 0.05, "orthod serve to answer")
        return self

    def stderr(self) -> str:
        """What the daemon wrote to stderr so far."""
        self._log.flush()
        self._log.seek(0)
        return self._log.read()

    def terminate(self, timeout_s: float = 60.0) -> int:
        """SIGTERM; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout_s)
        finally:
            self.kill()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)

    def __enter__(self) -> ServeProcess:
        return self.wait_ready()

    def __exit__(self, *exc: object) -> None:
        self.terminate()
