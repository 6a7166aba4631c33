"""Flying paired encounters: intruders on their model trajectories, seen through the sensor model.

The flight runs on the batched simulator for the whole trajectory (no episode rule ends it early:
the unmitigated closest approach is mid-way), with three additions made between its steps, so the
simulator's compiled kernel stays what it is:

* **trajectory following**: before each step every intruder's velocity is set to the displacement
  of its trajectory over the coming second, so the kernel's constant-velocity step lands it exactly
  on its next trajectory point (past the trajectory's end it flies on at its last velocity);
* **altitude**: the ownship flies level at its mission altitude unless its controller commands a
  vertical rate: through the action set's vertical speeds (the simulator flies them, within the
  set's floor and ceiling), or directly (``vertical_rate_mps(view)``, as the AP_Avoidance baseline
  does), held between ``floor_m`` and ``ceiling_m``; the intruders' heights follow their
  trajectories in the simulator's vertical state too;
* **what the controllers see**: a view of the simulator whose traffic picture is the ADS-B
  tracker's (:mod:`sim.encounter_model.sensor`), or the truth without a sensor model, limited to
  intruders within ``vertical_filter_m`` (the service's 300 m altitude filter); the oracle always
  sees the truth. The view's scenario carries the protected volume's radius as its collision
  distance, which sets the geometric controller's and the oracle's clearances.

Judged on every one-second segment with straight motion inside it (so a fast crossing between two
samples is not missed): NMAC (152.4 m / 30.5 m), loss of well clear (``well_clear``, F3442 by
default) and a violation of the chosen volume; the closest horizontal approach and the vertical
separation then. An **alert** is the first step at which a controller takes the vehicle off its
mission: it engages (a controller with an ``engaged`` state: the service at its first HIGH,
AP_Avoidance at its HIGH) or departs from flying its intended course level (turns or climbs);
``alert_time_s`` is when.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Protocol

import numba
import numpy as np

from daa_service.core.observation import TrafficPicture
from sim.controllers import Controller
from sim.encounter_model.pairing import PairedEncounters
from sim.encounter_model.sensor import AdsbSensorModel, TrafficTracker
from sim.scenarios import Encounters, make_scenario
from sim.separation import float_maximum, float_minimum
from sim.simulator import EncounterSimulator

VERTICAL_FILTER_M = 300.0
"""Intruders farther apart vertically are not shown to horizontal controllers (the service's default)."""
_NEVER_M = 1e-6


class Cylinder(Protocol):
    """A protected volume as far as this module needs it."""

    name: str
    horizontal_m: float

    @property
    def half_height_m(self) -> float: ...


@dataclass
class FlightOutcomes:
    """Per-encounter results of flying paired encounters, arrays (n,)."""

    nmac: np.ndarray
    lowc: np.ndarray
    violation: np.ndarray
    alerted: np.ndarray
    alert_time_s: np.ndarray  # nan without an alert
    min_horizontal_m: np.ndarray
    vertical_at_min_m: np.ndarray
    steps: np.ndarray

    def __len__(self) -> int:
        return len(self.nmac)

    @classmethod
    def concatenate(cls, parts: list[FlightOutcomes]) -> FlightOutcomes:
        return cls(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)})


@numba.vectorize(["b1(f8, f8, f8, f8, f8, f8, f8, f8)"], cache=True)
def _segment_inside(start_x, start_y, end_x, end_y, start_z, end_z, radius, half):
    dx, dy = end_x - start_x, end_y - start_y
    a = dx * dx + dy * dy
    b = 2.0 * (start_x * dx + start_y * dy)
    c = (start_x * start_x + start_y * start_y) - radius * radius
    disc = b * b - 4.0 * a * c
    root = np.sqrt(float_maximum(disc, 0.0))
    if a > 1e-12:  # the horizontal range is below the radius between two fractions
        h_low = np.inf if disc <= 0 else (-b - root) / (2.0 * a)
        h_high = (-b + root) / (2.0 * a)
    else:
        h_low, h_high = (-np.inf, np.inf) if c < 0 else (np.inf, -np.inf)
    dz = end_z - start_z
    if abs(dz) > 1e-12:  # the vertical separation is below the half-height between two fractions
        v1, v2 = (-half - start_z) / dz, (half - start_z) / dz
        v_low, v_high = float_minimum(v1, v2), float_maximum(v1, v2)
    else:
        v_low, v_high = (-np.inf, np.inf) if abs(start_z) < half else (np.inf, -np.inf)
    low = float_maximum(float_maximum(h_low, v_low), 0.0)
    high = float_minimum(float_minimum(h_high, v_high), 1.0)
    return low < high


def segment_inside(
    start_xy: np.ndarray,
    end_xy: np.ndarray,
    start_z: np.ndarray,
    end_z: np.ndarray,
    radius: float | np.ndarray,
    half: float | np.ndarray,
) -> np.ndarray:
    """Whether straight relative motion from start to end enters the cylinder (radius, half-height;
    arrays of them broadcast against the motion's shape: several cylinders at once).

    ``start_xy``/``end_xy`` (..., 2) and ``start_z``/``end_z`` (...) are the intruder minus the
    ownship at the segment's two ends; the segment is inside when some fraction s ∈ [0, 1] has
    both the horizontal range below ``radius`` and the vertical separation below ``half``
    (compiled, one segment and cylinder at a time).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        return _segment_inside(
            start_xy[..., 0], start_xy[..., 1], end_xy[..., 0], end_xy[..., 1], start_z, end_z, radius, half
        )


class _View:
    """What a controller sees of the simulator: the sensed (or true) picture and the volume's radius."""

    def __init__(self, sim: EncounterSimulator, flight: _Flight, truth: bool) -> None:
        self._sim = sim
        self._flight = flight
        self._truth = truth
        self.scenario = sim.scenario.model_copy(update={"collision_distance_m": flight.volume.horizontal_m})

    def __getattr__(self, name: str):
        return getattr(self._sim, name)

    @property
    def own_altitude_m(self) -> np.ndarray:
        return self._flight.own_z

    @property
    def protection(self):
        """The chosen volume, which the 3-D baselines (geometric, oracle) judge separation on."""
        return self._flight.volume

    @property
    def own_vertical(self) -> np.ndarray:
        return np.stack([self._flight.own_z, self._flight.own_vz], axis=-1)

    @property
    def intended_z(self) -> np.ndarray:
        return self._flight.mission_z

    @property
    def intruder_vertical(self) -> np.ndarray:
        position, velocity, _ = self.traffic()
        return np.stack([position[..., 2], velocity[..., 2]], axis=-1)

    @property
    def level_off_z(self) -> np.ndarray:
        return np.full(self._sim.present.shape, np.nan)  # the trajectory's next second is its velocity

    @property
    def volume(self) -> Cylinder:
        return self._flight.volume

    def future_traffic(self) -> np.ndarray:
        """The true intruder positions (n, T + 1 - now, 3) from now to the trajectory's end (oracles only)."""
        if not self._truth:
            raise RuntimeError("only a controller shown the truth may see the future")
        return self._flight.encounters.intruder_m[:, self._flight.step :]

    def traffic(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Intruder positions (n, k, 3), velocities (n, k, 3) and presence as this controller sees them."""
        flight = self._flight
        if self._truth or flight.tracker is None:
            return flight.true_position(), flight.true_velocity(), self._sim.present
        position, velocity, fresh = flight.tracker.picture(flight.now_s())
        return position, velocity, fresh & self._sim.present

    @property
    def present(self) -> np.ndarray:
        return self.picture().present

    def picture(self) -> TrafficPicture:
        position, velocity, present = self.traffic()
        if not self._truth:
            present = present & (np.abs(position[..., 2] - self._flight.own_z[:, None]) <= VERTICAL_FILTER_M)
        true = self._sim.picture()
        return TrafficPicture(
            own_position=true.own_position,
            own_velocity=true.own_velocity,
            intended_course_rad=true.intended_course_rad,
            intruder_position=position[..., :2],
            intruder_velocity=velocity[..., :2],
            present=present,
            own_vertical=self.own_vertical,
            intruder_vertical=np.stack([position[..., 2], velocity[..., 2]], axis=-1),
            intended_z=self._flight.mission_z,
        )


class _Flight:
    """The state a paired flight keeps beside the simulator."""

    def __init__(
        self,
        encounters: PairedEncounters,
        volume: Cylinder,
        well_clear: Cylinder,
        nmac: Cylinder,
        sensor: AdsbSensorModel | None,
        rng: np.random.Generator,
        floor_m: float,
        ceiling_m: float,
    ) -> None:
        n = len(encounters)
        self.encounters = encounters
        self._track_velocity = np.diff(encounters.intruder_m, axis=1)
        self.volume, self.well_clear, self.nmac_volume = volume, well_clear, nmac
        self.sensor = sensor
        self.rng = rng
        self.floor_m, self.ceiling_m = floor_m, ceiling_m
        self.mission_z = encounters.own_position_m[:, 2].copy()
        self.own_z = self.mission_z.copy()
        self.own_vz = np.zeros(n)
        self.tracker = TrafficTracker(n, 1) if sensor is not None else None
        self.sim: EncounterSimulator | None = None
        self.last_rel_xy = np.zeros((n, 1, 2))
        self.last_rel_z = np.zeros((n, 1))
        self.nmac = np.zeros(n, dtype=bool)
        self.lowc = np.zeros(n, dtype=bool)
        self.violation = np.zeros(n, dtype=bool)
        self.min_horizontal_m = np.full(n, np.inf)
        self.vertical_at_min_m = np.full(n, np.inf)
        self.alert_time_s = np.full(n, np.nan)

    def now_s(self) -> np.ndarray:
        return self.sim.steps * self.sim.scenario.dt_s

    def _trajectory_at(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """Intruder positions and velocities (n, 3) at whole second ``step``, extrapolated past the end."""
        track, velocity = self.encounters.intruder_m, self._track_velocity
        last = track.shape[1] - 1
        if step <= last:
            return track[:, step], velocity[:, min(step, last - 1)]
        return track[:, last] + velocity[:, -1] * (step - last), velocity[:, -1]

    @property
    def step(self) -> int:
        """Seconds flown (every slot flies in step: no episode ends early)."""
        return int(self.sim.steps[0])

    def true_position(self) -> np.ndarray:
        return self._trajectory_at(self.step)[0][:, None, :]

    def true_velocity(self) -> np.ndarray:
        return self._trajectory_at(self.step)[1][:, None, :]

    def relative(self) -> tuple[np.ndarray, np.ndarray]:
        picture = self.sim.picture()
        rel_xy = picture.intruder_position - picture.own_position[:, None, :]
        rel_z = self.true_position()[..., 2] - self.own_z[:, None]
        return rel_xy, rel_z

    def start(self, sim: EncounterSimulator) -> None:
        """Take the simulator just loaded."""
        self.sim = sim
        self._next_second()
        self._record(*self.relative())

    def after_step(self) -> None:
        """Judge the second just flown, then set the intruders' velocities for the next one."""
        sim = self.sim
        if sim.actions.vertical is not None:  # the simulator flew the action set's vertical speeds
            self.own_z, self.own_vz = sim.own_vertical[:, 0].copy(), sim.own_vertical[:, 1].copy()
        else:
            self.own_z = np.clip(self.own_z + self.own_vz * sim.scenario.dt_s, self.floor_m, self.ceiling_m)
            sim.own_vertical[:, 0], sim.own_vertical[:, 1] = self.own_z, self.own_vz
        rel_xy, rel_z = self.relative()
        volumes = (self.nmac_volume, self.well_clear, self.volume)
        radius = np.array([v.horizontal_m for v in volumes])[:, None, None]
        half = np.array([v.half_height_m for v in volumes])[:, None, None]
        inside = segment_inside(self.last_rel_xy, rel_xy, self.last_rel_z, rel_z, radius, half)  # all three
        for flag, entered in zip((self.nmac, self.lowc, self.violation), inside, strict=True):
            flag |= entered.any(axis=1)
        self._record(rel_xy, rel_z)
        self._next_second()

    def _next_second(self) -> None:
        sim = self.sim
        position, velocity = self._trajectory_at(self.step)
        sim.intruders[:, 0, 0], sim.intruders[:, 0, 2] = position[:, 0], position[:, 1]
        sim.intruders[:, 0, 1], sim.intruders[:, 0, 3] = velocity[:, 0], velocity[:, 1]
        sim.intruder_vertical[:, 0, 0], sim.intruder_vertical[:, 0, 1] = position[:, 2], velocity[:, 2]
        self.last_rel_xy, self.last_rel_z = self.relative()
        if self.tracker is not None and self.sensor is not None:
            reported = position - velocity * self.sensor.latency_s
            reports = self.sensor.measure(self.rng, reported[:, None, :], velocity[:, None, :])
            self.tracker.update(self.now_s(), reports, np.ones(len(position), dtype=bool))

    def _record(self, rel_xy: np.ndarray, rel_z: np.ndarray) -> None:
        horizontal = np.hypot(rel_xy[..., 0], rel_xy[..., 1])[:, 0]
        closer = horizontal < self.min_horizontal_m
        self.min_horizontal_m[closer] = horizontal[closer]
        self.vertical_at_min_m[closer] = np.abs(rel_z[closer, 0])


class _Wrapped:
    """A controller flying through the view, its alerts recorded."""

    def __init__(self, controller: Controller, flight: _Flight, truth: bool) -> None:
        self.inner = controller
        self.name = controller.name
        self.flight = flight
        self.truth = truth
        self.view: _View | None = None

    def reset(self, sim: EncounterSimulator) -> None:
        self.view = _View(sim, self.flight, self.truth)
        self.inner.reset(self.view)

    def act(self, sim: EncounterSimulator) -> np.ndarray:
        assert self.view is not None
        action = self.inner.act(self.view)
        flight = self.flight
        vertical = getattr(self.inner, "vertical_rate_mps", None)
        if vertical is not None:
            flight.own_vz = vertical(self.view)
        alert = (action != sim.actions.no_turn_index) | (np.abs(flight.own_vz) > 1e-9)
        engaged = getattr(self.inner, "engaged", None)  # off its mission, even holding its course
        if engaged is not None:
            alert |= engaged
        first = alert & np.isnan(flight.alert_time_s)
        flight.alert_time_s[first] = flight.now_s()[first]
        return action


def fly(
    controller: Controller,
    encounters: PairedEncounters,
    volume: Cylinder,
    well_clear: Cylinder,
    nmac: Cylinder,
    sensor: AdsbSensorModel | None = None,
    seed: int | np.random.SeedSequence = 0,
    truth: bool = False,
    floor_m: float = 10.0,
    ceiling_m: float = 152.4,
) -> FlightOutcomes:
    """Fly ``controller`` through ``encounters`` (one simulator); per-encounter outcomes.

    ``seed`` drives the sensor's errors; ``truth`` shows the controller the true traffic (the oracle).
    No sensor is simulated for a controller that never reads traffic (the straight one).
    """
    if not getattr(controller, "reads_traffic", True):
        sensor = None
    n = len(encounters)
    duration = encounters.intruder_m.shape[1] - 1
    scenario = make_scenario(
        "random",
        area_m=(1e9, 1e9),
        collision_distance_m=_NEVER_M,
        max_steps=duration + 1,
        max_intruders_k=1,
    )
    track = encounters.intruder_m
    ownship = np.column_stack(
        [
            encounters.own_position_m[:, 0],
            encounters.own_velocity_mps[:, 0],
            encounters.own_position_m[:, 1],
            encounters.own_velocity_mps[:, 1],
        ]
    )
    first_velocity = track[:, 1] - track[:, 0]
    intruders = np.stack(
        [track[:, 0, 0], first_velocity[:, 0], track[:, 0, 1], first_velocity[:, 1]], axis=-1
    )[:, None, :]
    own_vertical = np.column_stack([encounters.own_position_m[:, 2], np.zeros(n)])
    intruder_vertical = np.stack([track[:, 0, 2], first_velocity[:, 2]], axis=-1)[:, None, :]
    loaded = Encounters(ownship, intruders, np.ones((n, 1), dtype=bool), own_vertical, intruder_vertical)
    flight = _Flight(
        encounters, volume, well_clear, nmac, sensor, np.random.default_rng(seed), floor_m, ceiling_m
    )
    sim = EncounterSimulator(scenario, n, getattr(controller, "actions", None))
    sim.load(loaded)
    wrapped = _Wrapped(controller, flight, truth)
    flight.start(sim)
    wrapped.reset(sim)
    for _ in range(duration):
        sim.step(wrapped.act(sim))
        sim.done[:] = False  # no episode rule ends a paired flight: it lasts the trajectory
        flight.after_step()
    return FlightOutcomes(
        nmac=flight.nmac,
        lowc=flight.lowc,
        violation=flight.violation,
        alerted=~np.isnan(flight.alert_time_s),
        alert_time_s=flight.alert_time_s,
        min_horizontal_m=flight.min_horizontal_m,
        vertical_at_min_m=flight.vertical_at_min_m,
        steps=sim.steps.copy(),
    )
