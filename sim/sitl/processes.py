"""The processes of a SITL run: ArduPilot SITL, MAVProxy and ``daa-service``, always stopped.

Each process runs in its own session (process group), from a temporary working directory that
is removed afterwards; stopping sends SIGTERM to the whole group, then SIGKILL after a grace
period. Every process still alive when the interpreter exits is stopped by an ``atexit`` hook,
so an exception or an interrupted test leaves nothing running.

Network: loopback only, ports chosen by the kernel (ephemeral). SITL's serial ports are
outgoing UDP clients to those ports (``--serial0 udpclient:127.0.0.1:PORT``), which replaces its
default TCP listeners on 0.0.0.0:5760/5762/5763. The one socket SITL binds on 0.0.0.0 without an
option to change the address is its RC-input UDP port; it gets an ephemeral port number.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

SITL_DIR_ENV = "DAA_SITL_DIR"
PROJECT_ROOT = Path(__file__).resolve().parents[2]
BINARIES = {"copter": "arducopter", "plane": "arduplane"}
MODELS = {"copter": "+", "plane": "plane"}
DEFAULT_HOME = (47.397742, 8.545594, 488.0, 0.0)
"""ArduPilot SITL's usual home (lat, lon, alt MSL, heading): the loopback's origin too."""
STOP_GRACE_S = 5.0

_live: set[subprocess.Popen] = set()
_stopping = False


class SitlError(Exception):
    """SITL (or a helper process) cannot be used; the message is for the user."""


class ExitedEarly(SitlError):
    """A started process ended before the run did; ``status`` is its exit status."""

    def __init__(self, managed: Managed) -> None:
        super().__init__(f"{managed.name} exited early:\n{managed.tail()}")
        self.name = managed.name
        self.status = managed.process.returncode


def sitl_dir(override: str | Path | None = None) -> Path:
    """Where the SITL binaries are: ``override``, else $DAA_SITL_DIR, else ../shared/sitl from the root."""
    chosen = override or os.environ.get(SITL_DIR_ENV)
    return Path(chosen) if chosen else PROJECT_ROOT.parent / "shared" / "sitl"


def missing_binaries(directory: Path, vehicles=("copter", "plane")) -> list[str]:
    """The binaries (and default parameter files) of ``vehicles`` that ``directory`` lacks."""
    wanted = [BINARIES[v] for v in vehicles] + [f"params/{v}.parm" for v in vehicles]
    return [name for name in wanted if not (directory / name).is_file()]


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def stop_process(process: subprocess.Popen, grace_s: float = STOP_GRACE_S) -> None:
    """SIGTERM to the process's group, SIGKILL after ``grace_s``; waits for it, then kills what is left."""
    _live.discard(process)
    if process.poll() is None:
        _signal_group(process, signal.SIGTERM)
        try:
            process.wait(grace_s)
        except subprocess.TimeoutExpired:
            _signal_group(process, signal.SIGKILL)
            process.wait(grace_s)
    _signal_group(process, signal.SIGKILL)  # children that outlived their parent


def _signal_group(process: subprocess.Popen, signum: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, signum)


@atexit.register
def stop_all() -> None:
    """Stop every process started here that is still running, and start no more."""
    global _stopping
    _stopping = True
    for process in list(_live):
        stop_process(process, grace_s=1.0)


def live_processes() -> list[subprocess.Popen]:
    """Processes started here and not yet stopped (tests check it is empty)."""
    return [p for p in _live if p.poll() is None]


@dataclass
class Managed:
    """A started child process, its working directory and its output file."""

    name: str
    process: subprocess.Popen
    workdir: Path
    output: Path
    keep_workdir: bool = False

    def alive(self) -> bool:
        return self.process.poll() is None

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.output.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def stop(self) -> None:
        stop_process(self.process)
        if not self.keep_workdir:
            shutil.rmtree(self.workdir, ignore_errors=True)


def start(name: str, args: list[str], env: dict | None = None, keep_workdir: bool = False) -> Managed:
    """Start ``args`` in a new session from a fresh temporary directory, output to a file there."""
    if _stopping:
        raise SitlError(f"not starting {name}: stopping")
    workdir = Path(tempfile.mkdtemp(prefix=f"daa-sitl-{name}-"))
    output = workdir / f"{name}.out"
    with output.open("wb") as sink:
        try:
            process = subprocess.Popen(
                args,
                cwd=workdir,
                stdin=subprocess.DEVNULL,
                stdout=sink,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                env={**os.environ, **(env or {})},
            )
        except OSError as error:
            shutil.rmtree(workdir, ignore_errors=True)
            raise SitlError(f"cannot start {name} ({args[0]}): {error}") from None
    _live.add(process)
    return Managed(name, process, workdir, output, keep_workdir)


def start_sitl(
    vehicle: str,
    serial_ports: dict[int, int],
    speedup: float,
    directory: Path,
    home=DEFAULT_HOME,
    extra_defaults: list[Path] = (),
    keep_workdir: bool = False,
) -> Managed:
    """ArduCopter or ArduPlane SITL with SERIALn as UDP clients of 127.0.0.1:``serial_ports[n]``."""
    missing = missing_binaries(directory, (vehicle,))
    if missing:
        raise SitlError(
            f"no ArduPilot SITL in {directory} (missing {', '.join(missing)}); set {SITL_DIR_ENV}"
        )
    defaults = [directory / "params" / f"{vehicle}.parm", *extra_defaults]
    args = [
        str(directory / BINARIES[vehicle]),
        "--model", MODELS[vehicle],
        "--speedup", f"{speedup:g}",
        "--defaults", ",".join(str(p) for p in defaults),
        "--home", ",".join(f"{v:.7f}".rstrip("0").rstrip(".") for v in home),
        "--wipe",
        "--rc-in-port", str(free_udp_port()),
        "--sim-port-in", str(free_udp_port()),
        "--sim-port-out", str(free_udp_port()),
    ]  # fmt: skip
    for serial, port in sorted(serial_ports.items()):
        args += [f"--serial{serial}", f"udpclient:127.0.0.1:{port}"]
    return start(f"sitl-{vehicle}", args, keep_workdir=keep_workdir)


def start_mavproxy(master_port: int, out_ports: list[int]) -> Managed:
    """MAVProxy as a router: SITL sends to ``master_port``; every ``out_port`` gets the vehicle's traffic."""
    executable = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")
    if not Path(executable).is_file():
        raise SitlError("MAVProxy is not installed (pip install MAVProxy, in the test extra)")
    args = [
        sys.executable, executable,
        f"--master=udpin:127.0.0.1:{master_port}",
        "--daemon", "--non-interactive", "--nowait",
        "--default-modules=", "--streamrate=-1",
        "--state-basedir", ".",
    ]  # fmt: skip
    args += [f"--out=udpout:127.0.0.1:{port}" for port in out_ports]
    return start("mavproxy", args)


SERVICE_COMMAND = (sys.executable, "-m", "daa_service")
SERVICE_NAME = "daa-service"
"""This checkout's daa-service, run by this interpreter."""


def start_service(
    mavlink: str,
    extra_args: list[str],
    decision_log: Path | None = None,
    command: tuple[str, ...] = SERVICE_COMMAND,
) -> Managed:
    """``daa-service`` (``command``) on ``mavlink``, JSON log lines to its output file."""
    args = [*command, "--mavlink", mavlink, "--log-format", "json", *extra_args]
    if decision_log is not None:
        args += ["--decision-log", str(decision_log)]
    env = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(PROJECT_ROOT), os.environ.get("PYTHONPATH")]))
    return start(SERVICE_NAME, args, env=env)


def wait_until(predicate, timeout_s: float, poll_s: float = 0.05) -> bool:
    """Poll ``predicate`` until it is true or ``timeout_s`` (wall) has passed."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(poll_s)
    return bool(predicate())
