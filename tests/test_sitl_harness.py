"""The SITL harness's own parts, without SITL: intruder placement, process clean-up, bad input."""

from __future__ import annotations

import errno
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from daa_service.cli import EXIT_PORT_IN_USE, EXIT_UNUSABLE
from sim.sitl import processes
from sim.sitl.cli import main
from sim.sitl.encounter import START_ATTEMPTS, EncounterConfig, EncounterRun, run_encounter, service_lag_s
from sim.sitl.geometry import GEOMETRIES, MAX_MISS_M, TIME_TO_CPA_S, place
from sim.sitl.processes import SERVICE_NAME, ExitedEarly, Managed, SitlError


@pytest.mark.parametrize("vehicle", ["copter", "plane"])
@pytest.mark.parametrize("geometry", GEOMETRIES)
def test_unmitigated_closest_approach_is_within_the_drawn_miss(geometry, vehicle):
    """Flown straight, the two meet at the drawn time, ``miss_m`` apart and co-altitude: a loss of 50 m."""
    own, course, speed = np.array([30.0, 400.0, 50.0]), math.radians(20.0), 10.0
    own_velocity = np.array([speed * math.sin(course), speed * math.cos(course), 0.0])
    for seed in range(20):
        intruder = place(geometry, vehicle, seed, 100.0, own, course, speed)
        t = intruder.time_to_cpa_s
        assert TIME_TO_CPA_S[0] <= t <= TIME_TO_CPA_S[1]
        at_meeting = intruder.at(100.0 + t) - (own + own_velocity * t)
        assert np.linalg.norm(at_meeting) == pytest.approx(abs(intruder.miss_m), abs=1e-6)
        assert abs(at_meeting[2]) < 1e-6
        relative = np.asarray(intruder.velocity_mps) - own_velocity
        start = intruder.at(100.0) - own
        closest = np.linalg.norm(start - relative * (start @ relative) / (relative @ relative))
        assert closest <= abs(intruder.miss_m) + 1e-6 <= MAX_MISS_M + 1e-6
        assert (intruder.velocity_mps[2] > 0) == (geometry == "climbing")


def test_seeds_give_different_encounters_and_the_same_seed_the_same():
    args = ("crossing", "copter", 3, 0.0, np.zeros(3), 0.0, 10.0)
    assert place(*args) == place(*args)
    assert (
        len({place("crossing", "copter", s, 0.0, np.zeros(3), 0.0, 10.0).position_m for s in range(20)}) == 20
    )


def test_stop_ends_the_whole_process_group(tmp_path):
    """A child's own children die with it (SITL and MAVProxy fork helpers)."""
    sleep = "import time; time.sleep(60)"
    script = f"import subprocess, sys, time; subprocess.Popen([sys.executable, '-c', {sleep!r}]); {sleep}"
    managed = processes.start("sleeper", [sys.executable, "-c", script])
    time.sleep(0.5)
    group = managed.process.pid
    managed.stop()
    assert managed.process.poll() is not None
    assert not managed.workdir.exists()
    listing = subprocess.run(["ps", "-o", "stat=", "-g", str(group)], capture_output=True, text=True).stdout
    assert [state for state in listing.split() if not state.startswith("Z")] == []  # zombies are dead
    assert processes.live_processes() == []


def test_missing_binaries_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["--sitl-dir", str(tmp_path), "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("daa-sitl: no ArduPilot SITL in") and "\n" not in err
    assert processes.live_processes() == []


def test_bad_speedup_is_refused(capsys):
    assert main(["--speedup", "0", "--json"]) == 2
    assert "speedup" in capsys.readouterr().err


def test_a_port_taken_before_its_bind_starts_the_run_again(monkeypatch):
    """EADDRINUSE while starting: what was started is stopped and the run starts again on new ports."""
    attempts = []

    def start_once(run):
        attempts.append(run.tap)
        if len(attempts) == 1:
            raise OSError(errno.EADDRINUSE, "Address already in use")

    monkeypatch.setattr(EncounterRun, "_start_once", start_once)
    with EncounterRun(EncounterConfig(vehicle="copter", kind="head-on")) as run:
        run.start()
    assert len(attempts) == 2 and attempts[0] is not attempts[1]  # a fresh message log for the new start

    def always_taken(run):
        raise OSError(errno.EADDRINUSE, "Address already in use")

    monkeypatch.setattr(EncounterRun, "_start_once", always_taken)
    with EncounterRun(EncounterConfig(vehicle="copter", kind="head-on")) as run, pytest.raises(OSError):
        run.start()


def test_a_service_whose_port_was_taken_gets_the_run_started_again(monkeypatch, tmp_path):
    """The service exits at once when its port was taken: the whole run starts again, a limited
    number of times; any other failure to take off is not retried."""
    taken = _exited(
        SERVICE_NAME,
        EXIT_PORT_IN_USE,
        "cannot open MAVLink connection: [Errno 98] Address already in use",
        tmp_path,
    )
    failures = [taken]
    monkeypatch.setattr(EncounterRun, "start", lambda run: None)

    def take_off(run):
        if failures:
            raise failures.pop()

    monkeypatch.setattr(EncounterRun, "take_off", take_off)
    monkeypatch.setattr(EncounterRun, "fly", lambda run: {"flown": True})
    monkeypatch.setattr(EncounterRun, "tracks", {}, raising=False)
    result, _ = run_encounter(EncounterConfig(vehicle="copter", kind="head-on"))
    assert result["flown"] and not failures
    failures[:] = [taken] * START_ATTEMPTS
    with pytest.raises(SitlError, match="Address already in use"):
        run_encounter(EncounterConfig(vehicle="copter", kind="head-on"))
    failures[:] = [SitlError("no GPS fix")]
    with pytest.raises(SitlError, match="no GPS fix"):
        run_encounter(EncounterConfig(vehicle="copter", kind="head-on"))
    failures[:] = [
        _exited(SERVICE_NAME, EXIT_UNUSABLE, "policy: cannot be read", tmp_path)
    ]  # not a port: no retry
    with pytest.raises(ExitedEarly, match="cannot be read"):
        run_encounter(EncounterConfig(vehicle="copter", kind="head-on"))
    assert not failures


def _exited(name: str, status: int, output: str, directory: Path) -> ExitedEarly:
    """What the harness raises when ``name`` printed ``output`` and ended with ``status``."""
    log = directory / f"{name}-{status}.out"
    log.write_text(output)
    process = subprocess.Popen([sys.executable, "-c", f"raise SystemExit({status})"])
    process.wait(timeout=30)
    return ExitedEarly(Managed(name, process, directory, log, keep_workdir=True))


def test_service_lag_is_how_late_its_statustext_reached_the_link():
    commands = [
        (0.0, "SET_MESSAGE_INTERVAL", [33.0, 1e5]),
        (13.5, "STATUSTEXT", list("DAA engaged: 1 threat, CPA 330m in 30s")),
        (13.5, "DO_SET_MODE", [1.0, 15.0]),
        (40.2, "STATUSTEXT", list("DAA released (clear): resuming 000")),
    ]
    assert service_lag_s(commands, 10.0, 40.0) == 3.5  # engaged at 10 s by its log, told at 13.5 s
    assert service_lag_s(commands, None, None) is None
