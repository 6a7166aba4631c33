"""Scripted intruders, placed from the vehicle's real position and velocity when they appear.

Each geometry puts an intruder on a straight, constant-velocity line that meets the point the
vehicle will reach after ``time_to_cpa_s`` if it keeps its course and speed, with a small
lateral miss: unmitigated, the closest approach is a loss of separation. Positions are east,
north, up (m) from home; the seed draws the time to closest approach, the intruder's speed, the
miss and the angle, so twenty seeds give twenty different encounters of one geometry.

``head-on``     opposite course.
``crossing``    from the left or the right, 70–110° off the vehicle's course.
``overtaking``  from behind on the same course, faster than the vehicle.
``climbing``    crossing at 45–75° while climbing 3–5 m/s from below to the vehicle's altitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GEOMETRIES = ("head-on", "crossing", "overtaking", "climbing")
INTRUDER_SPEED_MPS = {"copter": (15.0, 25.0), "plane": (25.0, 35.0)}
"""Speed range of head-on, crossing and climbing intruders, per ownship vehicle."""
OVERTAKE_EXCESS_MPS = {"copter": (10.0, 15.0), "plane": (12.0, 18.0)}
TIME_TO_CPA_S = (40.0, 50.0)
MAX_MISS_M = 10.0
CLIMB_RATE_MPS = (3.0, 5.0)
ICAO = 0xC0FFEE


@dataclass(frozen=True)
class Intruder:
    """A straight-flying intruder: ``position_m`` (east, north, up) at vehicle time ``start_s``."""

    icao: int
    callsign: str
    start_s: float
    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    time_to_cpa_s: float
    miss_m: float

    def at(self, time_s: float) -> np.ndarray:
        """Position (east, north, up) at vehicle time ``time_s``."""
        return np.asarray(self.position_m) + np.asarray(self.velocity_mps) * (time_s - self.start_s)

    def as_dict(self) -> dict:
        return {
            "icao": f"{self.icao:06X}",
            "start_s": round(self.start_s, 2),
            "position_m": [round(v, 1) for v in self.position_m],
            "velocity_mps": [round(v, 2) for v in self.velocity_mps],
            "speed_mps": round(math.hypot(*self.velocity_mps[:2]), 2),
            "time_to_cpa_s": round(self.time_to_cpa_s, 2),
            "miss_m": round(self.miss_m, 2),
        }


def place(
    geometry: str,
    vehicle: str,
    seed: int,
    now_s: float,
    position_m: np.ndarray,
    course_rad: float,
    speed_mps: float,
) -> Intruder:
    """The intruder of ``geometry`` and ``seed`` for a vehicle at ``position_m`` flying ``course_rad``."""
    if geometry not in GEOMETRIES:
        raise ValueError(f"geometry {geometry!r} is not one of {', '.join(GEOMETRIES)}")
    rng = np.random.default_rng([seed, GEOMETRIES.index(geometry), 1 if vehicle == "plane" else 0])
    time_to_cpa = float(rng.uniform(*TIME_TO_CPA_S))
    miss = float(rng.uniform(-MAX_MISS_M, MAX_MISS_M))
    side = 1.0 if rng.random() < 0.5 else -1.0
    speed = float(rng.uniform(*INTRUDER_SPEED_MPS[vehicle]))
    climb = 0.0
    if geometry == "head-on":
        course = course_rad + math.pi
    elif geometry == "crossing":
        course = course_rad + side * math.radians(rng.uniform(70.0, 110.0))
    elif geometry == "overtaking":
        course = course_rad + math.radians(rng.uniform(-5.0, 5.0))
        speed = speed_mps + float(rng.uniform(*OVERTAKE_EXCESS_MPS[vehicle]))
    else:
        course = course_rad + side * math.radians(rng.uniform(45.0, 75.0))
        climb = float(rng.uniform(*CLIMB_RATE_MPS))
    own_unit = np.array([math.sin(course_rad), math.cos(course_rad)])
    right = np.array([own_unit[1], -own_unit[0]])
    meet = np.asarray(position_m[:2]) + own_unit * speed_mps * time_to_cpa + right * miss
    velocity = np.array([speed * math.sin(course), speed * math.cos(course), climb])
    start = np.append(meet - velocity[:2] * time_to_cpa, position_m[2] - climb * time_to_cpa)
    return Intruder(
        ICAO + seed % 0x1000,
        f"DAA{seed % 10000:04d}",
        now_s,
        tuple(float(v) for v in start),
        tuple(float(v) for v in velocity),
        time_to_cpa,
        miss,
    )
