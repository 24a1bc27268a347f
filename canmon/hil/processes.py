"""The rig's processes: children with their output in files, and python-can-remote's bus server on loopback.

The bus is python-can-remote's server (``python -m can_remote``) serving one ``virtual`` channel,
bound to a loopback address only; every process is a ``remote`` client of it (``ws://127.0.0.1:PORT/``).
Every client opens its bus with ``preserve_timestamps=True`` (:func:`open_remote_bus`): the server then
keeps the sender's timestamp (its wire format carries a float64) instead of stamping each frame with
its own clock when it relays it, so the monitor runs on the emulator's sample grid, as it would on a log.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can

from canmon.errors import CanmonError

__all__ = ["LOOPBACK_HOSTS", "Child", "HilError", "RemoteServer", "close_bus", "open_remote_bus"]

LOOPBACK_HOSTS = ("127.0.0.1", "::1", "localhost")


class HilError(CanmonError):
    """The rig itself failed: a process did not start, exited early, or the bus did not come up."""


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Linux: the child gets SIGTERM when the process (thread) that started it dies."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except Exception:
        pass


class Child:
    """One process of the rig: stdout and stderr go to files in ``workdir``; ``stop()`` is idempotent.

    Children run in their own session (a Ctrl-C reaches the harness only, which stops them in
    order) and, on Linux, are sent SIGTERM if the harness dies.
    """

    def __init__(self, name: str, argv: Sequence[str], workdir: Path, env: dict[str, str] | None = None) -> None:
        self.name = name
        self.argv = list(argv)
        self.stdout_path = workdir / f"{name}.out"
        self.stderr_path = workdir / f"{name}.err"
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.proc: subprocess.Popen[bytes] | None = None
        self.returncode: int | None = None
        self.stopped_by_us = False

    def start(self) -> Child:
        with open(self.stdout_path, "wb") as out, open(self.stderr_path, "wb") as err:
            pdeath = sys.platform.startswith("linux") and threading.current_thread() is threading.main_thread()
            self.proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=out, stderr=err, env=self.env,
                                         start_new_session=True, preexec_fn=_die_with_parent if pdeath else None)
        return self

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def poll(self) -> int | None:
        if self.proc is not None and self.returncode is None:
            self.returncode = self.proc.poll()
        return self.returncode

    def alive(self) -> bool:
        return self.proc is not None and self.poll() is None

    def wait(self, timeout: float) -> int | None:
        if self.proc is None:
            return None
        try:
            self.returncode = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None
        return self.returncode

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout``; returns the exit status."""
        if self.proc is None or self.poll() is not None:
            return self.returncode
        self.stopped_by_us = True
        with contextlib.suppress(ProcessLookupError):
            self.proc.send_signal(signal.SIGTERM)
        if self.wait(timeout) is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.kill()
            self.wait(5.0)
        return self.returncode

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace") if self.stdout_path.exists() else ""

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""

    def tail(self, n: int = 5) -> str:
        lines = (self.stderr() + self.stdout()).strip().splitlines()
        return " | ".join(lines[-n:]) if lines else "(no output)"

    def wait_for_output(self, pattern: str, timeout: float, *, stream: str = "stdout") -> re.Match[str]:
        """Poll the output file until ``pattern`` matches; HilError if the process exits or time runs out."""
        rx = re.compile(pattern, re.M)
        deadline = time.monotonic() + timeout
        while True:
            m = rx.search(self.stdout() if stream == "stdout" else self.stderr())
            if m:
                return m
            if not self.alive():
                raise HilError(f"{self.name} exited with status {self.returncode} before it was ready: {self.tail()}")
            if time.monotonic() > deadline:
                raise HilError(f"{self.name} was not ready within {timeout:g} s: {self.tail()}")
            time.sleep(0.02)

    def __enter__(self) -> Child:
        return self.start() if self.proc is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _free_port(host: str) -> int:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class RemoteServer:
    """python-can-remote's server on a loopback address, serving one ``virtual`` channel.

    Its default host is 0.0.0.0 (every interface): this class passes ``-H`` always and refuses
    any address that is not loopback. ``port=None`` picks a free port (and retries if it was
    taken in between). A context manager; ``stop()`` is idempotent.
    """

    def __init__(self, workdir: Path, *, host: str = "127.0.0.1", port: int | None = None,
                 python: str = sys.executable, name: str = "server") -> None:
        if host not in LOOPBACK_HOSTS:
            raise HilError(f"remote CAN server host {host!r} is not a loopback address ({', '.join(LOOPBACK_HOSTS)})")
        self.workdir, self.host, self.port, self.python, self.name = workdir, host, port, python, name
        self.child: Child | None = None

    @property
    def url(self) -> str:
        h = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{h}:{self.port}/"

    def start(self, timeout: float = 15.0) -> RemoteServer:
        fixed = self.port is not None
        for _attempt in range(1 if fixed else 5):
            port = self.port if fixed else _free_port(self.host)
            assert port is not None
            argv = [self.python, "-m", "can_remote", "-i", "virtual", "-c", "0", "-H", self.host, "-p", str(port)]
            child = Child(self.name, argv, self.workdir).start()
            deadline = time.monotonic() + timeout
            while child.alive() and time.monotonic() < deadline:
                try:
                    socket.create_connection((self.host, port), timeout=0.5).close()
                except OSError:
                    time.sleep(0.05)
                    continue
                self.child, self.port = child, port
                return self
            child.stop()
        raise HilError(f"remote CAN server did not come up on {self.host}:{self.port or '<free port>'}: "
                       f"{child.tail()}")

    def stop(self) -> None:
        if self.child is not None:
            self.child.stop(5.0)

    def __enter__(self) -> RemoteServer:
        return self.start() if self.child is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def open_remote_bus(url: str, **kwargs: Any) -> can.BusABC:
    """A python-can ``remote`` client that keeps its frames' timestamps across the server."""
    return can.Bus(interface="remote", channel=url, preserve_timestamps=True, **kwargs)


def close_bus(bus: can.BusABC, timeout: float = 5.0) -> None:
    """``RemoteBus.shutdown`` waits for the server's close handshake: never let that hang the harness."""
    t = threading.Thread(target=bus.shutdown, daemon=True)
    t.start()
    t.join(timeout)
