"""One encounter on ArduPilot SITL: take off, fly the AUTO mission, meet an intruder, measure.

Topology (all loopback UDP, ephemeral ports)::

    SITL SERIAL0 ──────────────────────────────► harness (ground station: set-up, ADS-B in, truth)
    SITL SERIAL2 ──[MAVProxy]──► tap (relay) ──► daa-service (udpin)

The tap is ``sim.loopback.relay.Relay`` without faults: it forwards both ways and records every
message the service and the autopilot exchange (setpoints, mode changes, COMMAND_ACKs), each
stamped with the vehicle time of the latest GLOBAL_POSITION_INT the service had been given.
With ``router="mavproxy"`` MAVProxy sits between SERIAL2 and the tap, as on a companion
computer that shares one telemetry port. The service is started as ``python -m daa_service``
with its defaults plus ``service_args`` (by default the NMAC volume and its shipped policy).

Measurements (vehicle time, SI): the smallest slant and horizontal range between the vehicle's
true position (SIM_STATE) and the intruder's scripted position; a loss of separation below
``LOSS_M``; an NMAC (152.4 m horizontally and 30.5 m vertically at once); the service's
engagement, release, its commands and the autopilot's answers; the reaction time from the
engagement (the first ADS-B report that made the threat HIGH arrived just before the fix that
engaged) to a measurable change of the true track (course by more than ``TRACK_CHANGE_DEG``,
ground speed by more than ``TRACK_CHANGE_MPS`` or vertical speed by more than
``TRACK_CHANGE_VERTICAL_MPS``); the hand-back: the mode the vehicle returns to,
the delay from release to AUTO, and whether it then reaches the mission item it was flying to.
"""

from __future__ import annotations

import bisect
import contextlib
import errno
import json
import math
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np

from daa_service.cli import EXIT_PORT_IN_USE
from sim.loopback.relay import MessageLog, Relay
from sim.sitl import processes
from sim.sitl.geometry import GEOMETRIES, Intruder, place
from sim.sitl.processes import DEFAULT_HOME, SERVICE_NAME, ExitedEarly, SitlError
from sim.sitl.vehicle import Autopilot, Waypoint, enum_name, result_name

LOSS_M = 50.0
NMAC_HORIZONTAL_M, NMAC_VERTICAL_M = 152.4, 30.5
SETUP_TIMEOUT_S = 240.0
"""Wall-clock limit of each set-up step (GPS, arming, mission start): generous, load slows SITL."""
MAX_LISTED = 500
"""At most this many commands and log events are listed in a result."""
HANDBACK_SLACK_S = 1.0
"""A log line's vehicle time is that of the next fix the harness heard: up to this much late."""
TRACK_CHANGE_DEG = 5.0
TRACK_CHANGE_VERTICAL_MPS = 1.0
TRACK_CHANGE_MPS = 2.0
SIM_ADSB = "sim-adsb"
_LOG_KEYS_DROPPED = frozenset({"timestamp", "event", "level", "vehicle_time_s"})
KINDS = (*GEOMETRIES, SIM_ADSB)
ADSB_REPORT_PERIOD_S = 1.0
"""Vehicle seconds between two reports of one intruder from the simulated receiver."""
CRUISE_HEIGHT_M = {"copter": 50.0, "plane": 60.0}


@dataclass(frozen=True)
class Plan:
    """A vehicle's mission (east, north, height from home) and where the encounter happens on it."""

    items: tuple[Waypoint, ...]
    leg: int
    """The mission item (1-based) flown when the intruder appears; the hand-back must reach it."""
    start_north_m: float
    """The intruder appears once the vehicle is this far north on the leg."""


PLANS = {
    "copter": Plan(
        (
            Waypoint(0.0, 0.0, 50.0, command=22),  # MAV_CMD_NAV_TAKEOFF
            Waypoint(0.0, 150.0, 50.0),
            Waypoint(0.0, 1000.0, 50.0),
            Waypoint(0.0, 1100.0, 50.0),
        ),
        leg=3,
        start_north_m=200.0,
    ),
    "plane": Plan(
        (
            Waypoint(0.0, 0.0, 60.0, command=22, param1=15.0),  # MAV_CMD_NAV_TAKEOFF, 15° pitch
            Waypoint(0.0, 900.0, 60.0),
            Waypoint(0.0, 3600.0, 60.0),
            Waypoint(0.0, 4400.0, 60.0),
        ),
        leg=3,
        start_north_m=1100.0,
    ),
}
HARNESS_PARAMS = {
    "copter": {"ADSB_TYPE": 1, "AVD_ENABLE": 0, "WPNAV_SPEED": 1000, "RTL_ALT": 5000, "AUTO_OPTIONS": 3},
    "plane": {"ADSB_TYPE": 1, "AVD_ENABLE": 0, "TKOFF_ALT": 60, "AIRSPEED_CRUISE": 22},
}
"""Written to a defaults file read at boot (ADS-B receivers are set up at boot). ``AUTO_OPTIONS 3``:
a copter may arm in AUTO and take off without raising the throttle, as a plane does."""
SIM_ADSB_FLIGHT_S = 300.0
"""Vehicle seconds a run with SITL's own traffic may take, from take-off to the leg's waypoint."""
START_ATTEMPTS = 3
DEFAULT_SERVICE_ARGS = ("--set-guided-mode", "--protection", "nmac")
"""An ArduPilot vehicle flying AUTO takes setpoints only in GUIDED: the service may switch it. The
NMAC volume, whose shipped policy's envelope holds ArduPlane's 23 m/s cruise and manned traffic
up to 90 m/s (the paper volume's policy flies 10-20 m/s among intruders up to 40 m/s)."""
SIM_ADSB_PARAMS = {"SIM_ADSB_COUNT": 10, "SIM_ADSB_RADIUS": 1000}
"""On top of ../shared/sitl/params/adsb.parm: more of SITL's own traffic, nearer; ``SIM_ADSB_ALT``
(metres above mean sea level, ± SITL's random spread) is set to the vehicle's cruise altitude."""


@dataclass
class EncounterConfig:
    vehicle: str = "copter"
    kind: str = "head-on"
    """A scripted geometry, or ``sim-adsb`` for SITL's own simulated traffic."""
    seed: int = 0
    service: bool = True
    router: str = "direct"
    """``direct`` (SITL SERIAL2 → service) or ``mavproxy`` (SERIAL2 → MAVProxy → service)."""
    speedup: float = 5.0
    sitl_dir: Path | None = None
    service_args: list[str] = field(default_factory=lambda: list(DEFAULT_SERVICE_ARGS))
    service_command: tuple[str, ...] = processes.SERVICE_COMMAND
    """How to start daa-service (default: this checkout's, by this interpreter)."""
    wall_timeout_s: float = 600.0
    after_cpa_s: float = 150.0
    """Vehicle seconds the run may go on after the planned closest approach (hand-back)."""
    home: tuple[float, float, float, float] = DEFAULT_HOME

    def check(self) -> None:
        if self.vehicle not in PLANS:
            raise SitlError(f"vehicle {self.vehicle!r} is not copter or plane")
        if self.kind not in KINDS:
            raise SitlError(f"encounter {self.kind!r} is not one of {', '.join(KINDS)}")
        if self.router not in ("direct", "mavproxy"):
            raise SitlError(f"router {self.router!r} is not direct or mavproxy")
        if not (math.isfinite(self.speedup) and 0 < self.speedup <= 20):
            raise SitlError(f"speedup {self.speedup} is not within (0, 20]")


class EncounterRun:
    """Everything one run starts (SITL, MAVProxy, tap, service) and measures; a context manager."""

    def __init__(self, config: EncounterConfig, log=lambda line: None) -> None:
        config.check()
        self.config = config
        self.log = log
        self.plan = PLANS[config.vehicle]
        self._started: list = []
        self._scratch = Path(tempfile.mkdtemp(prefix="daa-sitl-run-"))
        self.autopilot: Autopilot | None = None
        self.tap = MessageLog()
        self.relay: Relay | None = None
        self.service = None
        self.sitl = None
        self.ownship_start: dict | None = None
        self.intruders: list[Intruder] = []
        self.reports: dict[int, list[tuple]] = {}
        self._last_report_s = -math.inf

    def __enter__(self) -> EncounterRun:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def close(self) -> None:
        """Stop every process and thread started, newest first; remove the scratch directory."""
        self._stop_started()
        for path in self._scratch.glob("*"):
            path.unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            self._scratch.rmdir()

    # ---- set-up -------------------------------------------------------------------------

    def _defaults_files(self) -> list[Path]:
        params = dict(HARNESS_PARAMS[self.config.vehicle])
        files = []
        if self.config.kind == SIM_ADSB:
            files.append(processes.sitl_dir(self.config.sitl_dir) / "params" / "adsb.parm")
            cruise_msl_m = self.config.home[2] + CRUISE_HEIGHT_M[self.config.vehicle]
            params |= SIM_ADSB_PARAMS | {"SIM_ADSB_ALT": round(cruise_msl_m)}
        harness = self._scratch / "harness.parm"
        harness.write_text("".join(f"{name} {value}\n" for name, value in params.items()))
        return [*files, harness]

    def _stop_started(self) -> None:
        if self.relay is not None:
            self.relay.stop()
        if self.autopilot is not None:
            self.autopilot.close()
        for managed in reversed(self._started):
            managed.stop()
        self._started.clear()
        self.relay = self.autopilot = self.service = self.sitl = None

    def start(self) -> None:
        """Start everything. A free port can be taken by another socket before its user binds it
        (three runs side by side start SITLs whose client sockets get kernel-chosen ports): then
        everything is stopped and started again on new ports."""
        for attempt in range(1, START_ATTEMPTS + 1):
            try:
                self._start_once()
                return
            except OSError as error:
                if error.errno != errno.EADDRINUSE or attempt == START_ATTEMPTS:
                    raise
                self.log(f"a chosen port was taken ({error}); starting again on new ports")
                self._stop_started()
                self.tap = MessageLog()

    def _start_once(self) -> None:
        c = self.config
        harness_port, front_port = processes.free_udp_port(), processes.free_udp_port()
        serials = {0: harness_port}
        if c.kind != SIM_ADSB:  # else SERIAL1 is SITL's simulated ADS-B receiver
            serials[1] = processes.free_udp_port()
        serials[2] = processes.free_udp_port()  # an unused UDP client, else SITL listens on 0.0.0.0:5763
        if c.service:
            if c.router == "mavproxy":
                master = processes.free_udp_port()
                serials[2] = master
                self._started.append(processes.start_mavproxy(master, [front_port]))
            else:
                serials[2] = front_port
        directory = processes.sitl_dir(c.sitl_dir)
        self.autopilot = Autopilot(harness_port, c.vehicle, c.home)
        self.autopilot.check = self._alive
        self.sitl = processes.start_sitl(
            c.vehicle, serials, c.speedup, directory, c.home, self._defaults_files()
        )
        self._started.append(self.sitl)
        if c.service:
            service_port = processes.free_udp_port()
            self.relay = Relay(
                ("127.0.0.1", front_port),
                ("127.0.0.1", service_port),
                duration_s=c.wall_timeout_s + 60.0,
                tap=self.tap,
            ).start()
            self.service = processes.start_service(
                f"udpin:127.0.0.1:{service_port}",
                c.service_args,
                self._scratch / "decisions.jsonl",
                c.service_command,
            )
            self._started.append(self.service)

    def _alive(self) -> None:
        for managed in self._started:
            if not managed.alive():
                raise ExitedEarly(managed)

    def take_off(self) -> None:
        """Heartbeat, streams, mission, arm, and off along the mission in AUTO."""
        ap, c = self.autopilot, self.config
        try:
            ap.wait_for(lambda: ap.mode is not None, 120.0, "the autopilot's heartbeat")
        except ExitedEarly:  # its own output says why
            raise
        except SitlError as error:
            raise SitlError(f"{error}; SITL said:\n{self.sitl.tail()}") from None
        ap.request_streams()
        if c.kind == SIM_ADSB:
            ap.request_streams({"ADSB_VEHICLE": 10.0})
        ap.upload_mission(list(self.plan.items))
        ap.wait_for(lambda: ap.fix is not None and ap.fix.lat != 0, SETUP_TIMEOUT_S, "a GPS fix")
        ap.set_mode("AUTO")  # armed in AUTO: the mission starts with its NAV_TAKEOFF
        ap.arm(SETUP_TIMEOUT_S)
        self.log(f"t={ap.time_s:6.1f} s airborne in AUTO")

    # ---- the encounter ------------------------------------------------------------------

    def fly(self) -> dict:
        """Wait for the leg, place the intruder, fly until after the hand-back; the result."""
        ap, c, plan = self.autopilot, self.config, self.plan

        def on_leg() -> bool:
            return bool(
                ap.record.mission_current
                and ap.record.mission_current[-1][1] == plan.leg
                and ap.truth is not None
                and ap.truth[2] >= plan.start_north_m
                and ap.truth[3] > 0.8 * CRUISE_HEIGHT_M[c.vehicle]
            )

        if c.kind != SIM_ADSB:  # SITL's traffic is there from the take-off on: no leg to wait for
            ap.wait_for(on_leg, 2 * SETUP_TIMEOUT_S, f"the vehicle on mission leg {plan.leg}")
        t0 = ap.time_s
        if c.kind == SIM_ADSB:
            end_s = t0 + SIM_ADSB_FLIGHT_S
        else:
            t, east, north, up, v_east, v_north, v_up = ap.truth
            self.ownship_start = {
                "t_s": round(t, 2),
                "position_m": [round(east, 2), round(north, 2), round(up, 2)],
                "velocity_mps": [round(v_east, 3), round(v_north, 3), round(v_up, 3)],
            }
            intruder = place(
                c.kind,
                c.vehicle,
                c.seed,
                t,
                np.array([east, north, up]),
                math.atan2(v_east, v_north),
                math.hypot(v_east, v_north),
            )
            self.intruders.append(intruder)
            self.log(f"t={t:6.1f} s intruder {c.kind} placed: {intruder.as_dict()}")
            end_s = intruder.start_s + intruder.time_to_cpa_s + (c.after_cpa_s if c.service else 10.0)
        wall_end = time.monotonic() + c.wall_timeout_s
        while ap.time_s < end_s:
            if time.monotonic() > wall_end:
                raise SitlError(f"wall-clock timeout ({c.wall_timeout_s:.0f} s) during the encounter")
            self._alive()
            ap.pump(0.02)
            self._report_traffic()
            if self._finished():
                break
        ap.pump(0.5)
        return self.result(t0)

    def _report_traffic(self) -> None:
        ap = self.autopilot
        if ap.time_s - self._last_report_s >= ADSB_REPORT_PERIOD_S:
            self._last_report_s = ap.time_s
            for intruder in self.intruders:
                ap.send_adsb(intruder.icao, intruder.callsign, intruder.at(ap.time_s), intruder.velocity_mps)

    def _finished(self) -> bool:
        """Scripted: after the closest approach, with the service once the leg's item is reached."""
        ap = self.autopilot
        if not self.intruders:  # SITL's own traffic: until the leg's item is reached
            return any(seq == self.plan.leg for _, seq in ap.record.reached)
        intruder = self.intruders[0]
        if ap.time_s < intruder.start_s + intruder.time_to_cpa_s + 5.0:
            return False
        if not self.config.service:
            return False
        return any(seq == self.plan.leg and t > intruder.start_s for t, seq in ap.record.reached)

    # ---- measuring ----------------------------------------------------------------------

    def result(self, t0: float) -> dict:
        ap, c = self.autopilot, self.config
        truth = np.array(ap.record.truth, dtype=float)
        truth = truth[truth[:, 0] >= t0]
        separation = self._separation(truth)
        events = self._service_events()
        exchange = self._exchange()
        engaged = next((e["t_s"] for e in events if e["event"] == "engaged"), None)
        released = next((e["t_s"] for e in events if e["event"] == "released"), None)
        result = {
            "vehicle": c.vehicle,
            "encounter": c.kind,
            "seed": c.seed,
            "service": c.service,
            "router": c.router,
            "speedup": c.speedup,
            "ownship_start": self.ownship_start,
            "intruders": [i.as_dict() for i in self.intruders],
            **separation,
            "engaged_s": engaged,
            "released_s": released,
            "reaction_s": _reaction(truth, engaged),
            "handback": self._handback(released),
            "service_lag_s": service_lag_s(exchange["commands"], engaged, released),
            "modes": ap.record.modes,
            "mission_current": ap.record.mission_current,
            "reached": ap.record.reached,
            "service_messages": exchange["counts"],
            "service_received": dict(
                Counter(m.get_type() for _, way, m in self.tap.messages if way == "to_service")
            ),
            "acks": exchange["acks"],
            "service_commands": exchange["commands"][:MAX_LISTED],
            "service_events": events[:MAX_LISTED],
            "autopilot_statustext": [s for s in ap.record.statustext if s[0] >= t0][:40],
            "adsb_reports_sent": ap.record.adsb_sent,
            "vehicle_time_s": round(ap.time_s - t0, 1),
        }
        self.tracks = {"truth": truth.round(2).tolist(), "intruders": self._intruder_tracks(truth)}
        return result

    def _intruder_tracks(self, truth: np.ndarray) -> dict[str, list]:
        if self.intruders:
            return {
                i.callsign: np.column_stack([truth[:, 0], [i.at(t) for t in truth[:, 0]]]).round(2).tolist()
                for i in self.intruders
                if len(truth)
            }
        return {f"{icao:06X}": track for icao, track in self._reported_traffic().items()}

    def _reported_traffic(self) -> dict[int, list]:
        """SITL's own traffic as the service received it: (t_s, east, north, up) per ICAO address."""
        ap, tracks = self.autopilot, {}
        for t, _, message in self._stamped("to_service", "ADSB_VEHICLE"):
            east, north = ap.local(message.lat * 1e-7, message.lon * 1e-7)
            tracks.setdefault(message.ICAO_address, []).append(
                [
                    round(t, 2),
                    round(east, 1),
                    round(north, 1),
                    round(message.altitude * 1e-3 - ap.home_alt_m, 1),
                ]
            )
        return tracks

    def _separation(self, truth: np.ndarray) -> dict:
        if not len(truth):
            return {"min_range_m": None, "loss": None, "nmac": None}
        if self.intruders:
            others = {i.callsign: np.array([i.at(t) for t in truth[:, 0]]) for i in self.intruders}
        else:
            others = {}
            for name, track in self._reported_traffic().items():
                track = np.array(track)
                if len(track) > 1:
                    others[f"{name:06X}"] = np.column_stack(
                        [
                            np.interp(truth[:, 0], track[:, 0], track[:, k], left=np.nan, right=np.nan)
                            for k in (1, 2, 3)
                        ]
                    )
        best = {"min_range_m": math.inf, "loss": False, "nmac": False, "intruder": None}
        for name, position in others.items():
            delta = position - truth[:, 1:4]
            horizontal = np.hypot(delta[:, 0], delta[:, 1])
            slant = np.hypot(horizontal, delta[:, 2])
            if np.all(np.isnan(slant)):
                continue
            k = int(np.nanargmin(slant))
            nmac = bool(np.any((horizontal < NMAC_HORIZONTAL_M) & (np.abs(delta[:, 2]) < NMAC_VERTICAL_M)))
            best["nmac"] |= nmac
            if slant[k] < best["min_range_m"]:
                best |= {
                    "min_range_m": round(float(slant[k]), 2),
                    "min_horizontal_m": round(float(np.nanmin(horizontal)), 2),
                    "vertical_at_min_m": round(float(delta[k, 2]), 2),
                    "cpa_s": round(float(truth[k, 0]), 2),
                    "intruder": name,
                }
        if best["intruder"] is None:
            return {"min_range_m": None, "loss": None, "nmac": None, "traffic_seen": len(others)}
        best["loss"] = best["min_range_m"] < LOSS_M
        best["traffic_seen"] = len(others)
        return best

    def _stamped(self, direction: str, kind: str | None = None):
        """(vehicle time, wall, message) of the tap's messages; vehicle time of the latest fix, 0 before."""
        vehicle_s = 0.0
        for wall, way, message in list(self.tap.messages):
            if way == "to_service" and message.get_type() == "GLOBAL_POSITION_INT":
                vehicle_s = message.time_boot_ms * 1e-3
            if way == direction and (kind is None or message.get_type() == kind):
                yield vehicle_s, wall, message

    def _exchange(self) -> dict:
        """What the service sent the autopilot, and the autopilot's COMMAND_ACKs to it."""
        counts: Counter[str] = Counter()
        commands, acks = [], Counter()
        for t, _, message in self._stamped("to_vehicle"):
            kind = message.get_type()
            counts[kind] += 1
            if kind in ("COMMAND_LONG", "COMMAND_INT"):
                name = _cmd_name(message.command)
                commands.append(
                    [round(t, 2), name, [round(float(message.param1), 2), round(float(message.param2), 2)]]
                )
            elif kind in ("MISSION_SET_CURRENT", "SET_MODE"):
                commands.append(
                    [round(t, 2), kind, [getattr(message, "seq", getattr(message, "custom_mode", 0))]]
                )
            elif kind == "STATUSTEXT":
                commands.append([round(t, 2), "STATUSTEXT", message.text])
        for _, _, message in self._stamped("to_service", "COMMAND_ACK"):
            acks[f"{_cmd_name(message.command)}:{result_name(message.result)}"] += 1
        return {"counts": dict(counts), "commands": commands, "acks": dict(acks)}

    def _service_events(self) -> list[dict]:
        """The service's log events that matter here, in vehicle time."""
        if self.service is None:
            return []
        marks = self.autopilot.record.wall_to_vehicle
        walls = [w for w, _ in marks]
        events = []
        for line in self.service.output.read_text(errors="replace").splitlines():
            try:
                entry = json.loads(line)
            except ValueError:
                continue
            name = entry.get("event", "")
            if name in ("started", "autopilot_found") or not isinstance(entry, dict):
                continue
            t = entry.get("vehicle_time_s")
            if t is None and "timestamp" in entry and marks:
                wall = datetime.fromisoformat(entry["timestamp"].replace("Z", "+00:00")).timestamp()
                t = marks[min(bisect.bisect(walls, wall), len(marks) - 1)][1]  # the next fix heard
            keep = {k: v for k, v in entry.items() if k not in _LOG_KEYS_DROPPED}
            events.append({"t_s": None if t is None else round(float(t), 2), "event": name, **keep})
        return events

    def _handback(self, released_s: float | None) -> dict | None:
        """After release: the mode returned to, the delay to AUTO, and when the leg's item was reached."""
        if released_s is None:
            return None
        ap = self.autopilot
        after = [(t, mode) for t, mode in ap.record.modes if t >= released_s - HANDBACK_SLACK_S]
        auto = next((t for t, mode in after if mode == "AUTO"), None)
        if auto is None and ap.mode == "AUTO" and not any(m != "AUTO" for _, m in ap.record.modes[1:]):
            auto = released_s  # never left AUTO
        reached = next((t for t, seq in ap.record.reached if seq == self.plan.leg and t >= released_s), None)
        return {
            "mode_after": after[-1][1] if after else ap.mode,
            "auto_s": auto,
            "resume_delay_s": None if auto is None else round(max(auto - released_s, 0.0), 2),
            "reached_leg_item_s": reached,
        }


def service_lag_s(commands: list, engaged_s: float | None, released_s: float | None) -> float | None:
    """How far the vehicle had flown on (vehicle s) when the service's "DAA engaged" and "DAA
    released" STATUSTEXT reached the tap: the tap stamps each message with the latest fix it had
    passed on, the service's log the fix it decided on. Near 0 normally; seconds when the service
    falls behind its link (a starved CPU at SITL's speedup), and then the run's figures are the
    machine's."""
    lags = []
    for decided, text in ((engaged_s, "DAA engaged"), (released_s, "DAA released")):
        stamps = [
            stamp
            for stamp, name, params in commands
            if decided is not None and name == "STATUSTEXT" and "".join(params).startswith(text)
        ]
        if stamps:
            lags.append(max(min(stamps) - decided, 0.0))
    return round(max(lags), 2) if lags else None


def _reaction(truth: np.ndarray, engaged_s: float | None) -> float | None:
    """Vehicle seconds from ``engaged_s`` to the first measurable change of the true track."""
    if engaged_s is None or not len(truth):
        return None
    k0 = int(np.searchsorted(truth[:, 0], engaged_s))
    if k0 >= len(truth):
        return None
    v0 = truth[k0, 4:7]
    course0, speed0 = math.atan2(v0[0], v0[1]), float(np.hypot(v0[0], v0[1]))
    for row in truth[k0:]:
        course, speed = math.atan2(row[4], row[5]), float(np.hypot(row[4], row[5]))
        turned = abs(math.degrees(math.remainder(course - course0, 2 * math.pi))) > TRACK_CHANGE_DEG
        climbed = abs(row[6] - v0[2]) > TRACK_CHANGE_VERTICAL_MPS
        if (turned and speed > 1.0) or abs(speed - speed0) > TRACK_CHANGE_MPS or climbed:
            return round(float(row[0] - engaged_s), 2)
    return None


def _cmd_name(command: int) -> str:
    return enum_name("MAV_CMD", command).removeprefix("MAV_CMD_")


def run_encounter(config: EncounterConfig, log=lambda line: None) -> tuple[dict, dict]:
    """Fly one encounter from start to finish; (result, tracks). Everything is stopped afterwards.

    A service that could not bind its port (taken between its choice and the service's start,
    seen only once the service has exited) gets the whole run started again."""
    wall0, attempt = time.monotonic(), 1
    while True:
        with EncounterRun(config, log) as run:
            run.start()
            try:
                run.take_off()
            except ExitedEarly as error:
                if (error.name, error.status) != (
                    SERVICE_NAME,
                    EXIT_PORT_IN_USE,
                ) or attempt == START_ATTEMPTS:
                    raise
                log(f"the service's port was taken ({error}); starting the run again")
                attempt += 1
                continue
            result = run.fly()
            result["wall_s"] = round(time.monotonic() - wall0, 1)
            return result, run.tracks
