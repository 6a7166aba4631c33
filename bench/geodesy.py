"""pyproj's geodesic offsets against the flat shortcut the service uses for short distances.

Side by side in one run, interleaved over rounds (medians): CPU microseconds per call of
``daa_service.geodesy.east_north_offset`` (pyproj, Karney) and ``nearby_offset`` (tangent plane
with the WGS-84 radii) for 1 and 50 points, as the plausibility check calls them once per fix, and
the largest difference between the two at 1 km and 3 km. Usage: ``python bench/geodesy.py``.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._machine import machine_info
from daa_service.geodesy import east_north_offset, nearby_offset, offset_to_lat_lon

REF_LAT, REF_LON = 47.3977, 8.5456
ROUNDS, CALLS = 7, 500


def points(n: int, distance_m: float) -> tuple[np.ndarray, np.ndarray]:
    bearing = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return offset_to_lat_lon(REF_LAT, REF_LON, distance_m * np.sin(bearing), distance_m * np.cos(bearing))


def microseconds_per_call(function, lat: np.ndarray, lon: np.ndarray) -> float:
    timer = timeit.Timer(lambda: function(REF_LAT, REF_LON, lat, lon), timer=time.thread_time)
    return timer.timeit(number=CALLS) / CALLS * 1e6


def main() -> None:
    cost: dict[str, dict[str, float]] = {}
    for n in (1, 50):
        lat, lon = points(n, 2000.0)
        rounds = {"pyproj": [], "flat": []}
        for _ in range(ROUNDS):
            rounds["pyproj"].append(microseconds_per_call(east_north_offset, lat, lon))
            rounds["flat"].append(microseconds_per_call(nearby_offset, lat, lon))
        pyproj_us, flat_us = (statistics.median(rounds[k]) for k in ("pyproj", "flat"))
        cost[f"{n}_points"] = {"pyproj_us": round(pyproj_us, 1), "flat_us": round(flat_us, 1),
                               "ratio": round(pyproj_us / flat_us, 2)}  # fmt: skip
    error = {}
    for distance_m in (1000.0, 3000.0):
        lat, lon = points(72, distance_m)
        east, north = east_north_offset(REF_LAT, REF_LON, lat, lon)
        flat_east, flat_north = nearby_offset(REF_LAT, REF_LON, lat, lon)
        error[f"{distance_m:.0f}_m"] = round(float(np.hypot(flat_east - east, flat_north - north).max()), 3)
    print(json.dumps({
        "benchmark": "geodesy",
        "what": "CPU microseconds per call: pyproj geodesic vs the flat shortcut (medians of rounds)",
        "cost": cost,
        "flat_error_m_at_47_deg": error,
        "machine": machine_info(),
    }, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
