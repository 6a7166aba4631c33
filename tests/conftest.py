"""Shared fixtures: ephemeral loopback ports and child processes that never outlive their test."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHILD_ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


@pytest.fixture(scope="session")
def udp_port():
    """A function returning a UDP port on 127.0.0.1 that was free a moment ago."""

    def pick() -> int:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind(("127.0.0.1", 0))
            return sock.getsockname()[1]

    return pick


class Processes:
    """Child processes, each in its own process group; ``stop_all`` ends every group started."""

    def __init__(self) -> None:
        self.started: list[subprocess.Popen] = []

    def __call__(self, args: list[str], **kwargs) -> subprocess.Popen:
        kwargs.setdefault("stdout", subprocess.PIPE)
        kwargs.setdefault("stderr", subprocess.PIPE)
        kwargs.setdefault("cwd", ROOT)
        process = subprocess.Popen(args, env=CHILD_ENV, text=True, start_new_session=True, **kwargs)
        self.started.append(process)
        return process

    def stop_all(self) -> None:
        for process in self.started:
            stop(process)


@pytest.fixture
def spawn():
    """Start a child process (``spawn(args, **popen_kwargs)``); it ends with the test."""
    processes = Processes()
    yield processes
    processes.stop_all()


@pytest.fixture(scope="module")
def module_spawn():
    """As ``spawn``, for processes shared by the tests of one module."""
    processes = Processes()
    yield processes
    processes.stop_all()


def stop(process: subprocess.Popen, sig: int = signal.SIGTERM, timeout_s: float = 5.0) -> None:
    """Signal the process group, wait for it, and kill it if it lingers."""
    if process.poll() is None:
        try:
            os.killpg(process.pid, sig)
            process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout_s)
        except ProcessLookupError:
            pass
    for stream in (process.stdin, process.stdout, process.stderr):
        if stream is not None:
            stream.close()
