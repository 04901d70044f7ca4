"""A process started inside a network namespace, in its own process group, logging to a file."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from mrmap.deploy.netns.errors import NetnsError
from mrmap.deploy.netns.shell import in_netns


class ManagedProcess:
    """One OS process in a namespace; can be killed with -9, terminated, and restarted.

    The process is started with `ip netns exec NS argv...`, which enters the namespace and
    execs `argv`, so `pid` is the program itself. It leads its own process group (signals go
    to the group, so its children die with it) and its stdout+stderr append to `log_path`.
    Signals are only ever sent while the group leader is still unreaped, so a recycled pid
    can never be hit.
    """

    def __init__(
        self,
        namespace: str,
        argv: Sequence[str],
        *,
        log_path: Path,
        env: Mapping[str, str] | None = None,
        cwd: Path | None = None,
        name: str | None = None,
    ) -> None:
        if not argv:
            raise NetnsError(f"spawn in {namespace}: empty argv")
        self.namespace = namespace
        self.argv = list(argv)
        self.log_path = Path(log_path)
        self.env = dict(env or {})
        self.cwd = cwd
        self.name = name or Path(self.argv[0]).name
        self.starts = 0
        self._run_offset = 0  # where the current run's output starts in the log
        self._popen: subprocess.Popen | None = None

    # -- lifecycle -------------------------------------------------------------------------

    def start(self) -> ManagedProcess:
        """Start (or start again); the log file is appended to, with a header per start."""
        if self.alive:
            raise NetnsError(f"{self.name} in {self.namespace} is already running (pid {self.pid})")
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "ab") as log:
            self._run_offset = log.tell()
            header = f"=== start #{self.starts + 1} at {time.time():.3f}: {' '.join(self.argv)}\n"
            log.write(header.encode())
            log.flush()
            try:
                self._popen = subprocess.Popen(
                    in_netns(self.namespace, self.argv),
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    env={**os.environ, **self.env},
                    cwd=self.cwd,
                    start_new_session=True,  # own process group: kill the program and its children
                )
            except OSError as exc:
                raise NetnsError(f"cannot start {self.argv!r} in {self.namespace}: {exc}") from exc
        self.starts += 1
        return self

    def kill9(self, timeout: float = 5.0) -> int | None:
        """SIGKILL the process group and reap it; returns the exit code (None if not started)."""
        self._signal(signal.SIGKILL)
        return self.wait(timeout)

    def terminate(self, timeout: float = 5.0) -> int | None:
        """SIGTERM the group, wait up to `timeout` seconds, then SIGKILL; returns the exit code."""
        if not self.alive:
            return self.returncode
        self._signal(signal.SIGTERM)
        try:
            return self.wait(timeout)
        except NetnsError:
            return self.kill9()

    def restart(self, timeout: float = 5.0) -> ManagedProcess:
        """Terminate if still running, then start the same argv with the same env and log."""
        self.terminate(timeout)
        return self.start()

    def wait(self, timeout: float | None = None) -> int | None:
        """Wait for exit; returns the exit code. Raises NetnsError when `timeout` s pass first."""
        if self._popen is None:
            return None
        try:
            return self._popen.wait(timeout)
        except subprocess.TimeoutExpired as exc:
            raise NetnsError(
                f"{self.name} (pid {self.pid}) in {self.namespace} still running after {timeout} s"
            ) from exc

    # -- state ------------------------------------------------------------------------------

    @property
    def pid(self) -> int | None:
        return None if self._popen is None else self._popen.pid

    @property
    def alive(self) -> bool:
        return self._popen is not None and self._popen.poll() is None

    @property
    def returncode(self) -> int | None:
        return None if self._popen is None else self._popen.poll()

    def log_text(self, current_run: bool = False) -> str:
        """The log so far: all of it, or only since the latest (re)start."""
        try:
            with open(self.log_path, "rb") as log:
                log.seek(self._run_offset if current_run else 0)
                return log.read().decode(errors="replace")
        except FileNotFoundError:
            return ""

    def _signal(self, sig: signal.Signals) -> None:
        if self._popen is None or self._popen.poll() is not None:
            return  # reaped (or never started): its pid may belong to someone else now
        try:
            os.killpg(self._popen.pid, sig)
        except ProcessLookupError:
            pass

    def __repr__(self) -> str:
        state = "alive" if self.alive else f"exit {self.returncode}"
        return f"ManagedProcess({self.name!r}, ns={self.namespace}, pid={self.pid}, {state})"
