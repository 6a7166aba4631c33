"""ADS-B In as a small UAS receives it: one model for ``daa-eval`` and the ``daa-sim`` loopback.

Each intruder's ADS-B Out state reaches the receiver once per second (``report_period_s``); the
receiver hands it on (an ArduPilot ADSB_VEHICLE) with

* **latency**: the state described is ``latency_s`` old when reported; the receiver's ``tslc``
  (time since last contact) is that age in whole seconds, rounded down, as ArduPilot's receiver
  counts it, so a consumer that back-dates by ``tslc`` keeps the fractional part as an error;
* **position error** from the navigation accuracy category NACp: the category's 95 % bound on the
  horizontal position error (EPU, DO-260B: NACp 11 < 3 m, 10 < 10 m, 9 < 30 m, 8 < 92.6 m,
  7 < 185.2 m, 6 < 555.6 m, 5 < 926 m) is the 95 % radius of a circular Gaussian error;
* **velocity error** from NACv (1 < 10 m/s, 2 < 3 m/s, 3 < 1 m/s, 4 < 0.3 m/s, 95 %), also a
  circular Gaussian, plus ``vertical_rate_sd_mps`` on the vertical rate;
* **altitude**: a Gaussian error of ``altitude_sd_m``, then the 25 ft resolution of the
  pressure-altitude field;
* **dropouts**: each report is lost with probability ``dropout_probability``, independently.

:class:`TrafficTracker` is what the evaluator's controllers see: the newest report of each intruder
projected to the current time with its own velocity (back-dated by ``tslc`` as the service does),
dropped once older than ``stale_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

NACP_EPU_M = {11: 3.0, 10: 10.0, 9: 30.0, 8: 92.6, 7: 185.2, 6: 555.6, 5: 926.0}
"""95 % horizontal position bound (m) of each NACp."""
NACV_BOUND_MPS = {1: 10.0, 2: 3.0, 3: 1.0, 4: 0.3}
"""95 % horizontal velocity bound (m/s) of each NACv."""
RADIUS_95_PER_SIGMA = math.sqrt(-2.0 * math.log(0.05))
"""A circular Gaussian holds 95 % of its mass within this many standard deviations (2.4477)."""
ALTITUDE_RESOLUTION_M = 25 * 0.3048


class AdsbSensorModel(BaseModel):
    """The errors of ADS-B In; the defaults are a typical general-aviation transponder."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    nacp: int = Field(default=9, ge=5, le=11, description="Navigation accuracy category, position.")
    nacv: int = Field(default=2, ge=1, le=4, description="Navigation accuracy category, velocity.")
    latency_s: float = Field(default=0.6, ge=0, le=10, description="Age of the reported state.")
    dropout_probability: float = Field(default=0.05, ge=0, lt=1, description="Chance a report is lost.")
    altitude_sd_m: float = Field(default=5.0, ge=0, description="Altitude error before quantisation.")
    vertical_rate_sd_mps: float = Field(default=0.5, ge=0)
    report_period_s: float = Field(default=1.0, gt=0)

    @property
    def position_sd_m(self) -> float:
        """Per-axis standard deviation of the horizontal position error."""
        return NACP_EPU_M[self.nacp] / RADIUS_95_PER_SIGMA

    @property
    def velocity_sd_mps(self) -> float:
        """Per-axis standard deviation of the horizontal velocity error."""
        return NACV_BOUND_MPS[self.nacv] / RADIUS_95_PER_SIGMA

    @property
    def tslc_s(self) -> int:
        """The ``tslc`` field of every report: its age in whole seconds."""
        return math.floor(self.latency_s + 1e-9)

    def measure(self, rng: np.random.Generator, position_m: np.ndarray, velocity_mps: np.ndarray) -> Reports:
        """Reports of true states (..., 3) east/north/up, each already ``latency_s`` old."""
        shape = position_m.shape[:-1]
        position = np.array(position_m, dtype=np.float64, copy=True)
        velocity = np.array(velocity_mps, dtype=np.float64, copy=True)
        position[..., :2] += rng.normal(0.0, self.position_sd_m, (*shape, 2))
        altitude = position[..., 2] + rng.normal(0.0, self.altitude_sd_m, shape)
        position[..., 2] = np.round(altitude / ALTITUDE_RESOLUTION_M) * ALTITUDE_RESOLUTION_M
        velocity[..., :2] += rng.normal(0.0, self.velocity_sd_mps, (*shape, 2))
        velocity[..., 2] += rng.normal(0.0, self.vertical_rate_sd_mps, shape)
        received = rng.random(shape) >= self.dropout_probability
        return Reports(received, position, velocity, np.full(shape, self.tslc_s, dtype=np.int64))


@dataclass(frozen=True)
class Reports:
    """One second's ADS-B reports: which arrived, their position, velocity and ``tslc``."""

    received: np.ndarray  # (...,) bool
    position_m: np.ndarray  # (..., 3)
    velocity_mps: np.ndarray  # (..., 3)
    tslc_s: np.ndarray  # (...,) int


class TrafficTracker:
    """The newest report per intruder, projected to the present; shape (n, k)."""

    def __init__(self, n: int, k: int, stale_s: float = 5.0) -> None:
        self.stale_s = stale_s
        self.position_m = np.zeros((n, k, 3))
        self.velocity_mps = np.zeros((n, k, 3))
        self.report_time_s = np.full((n, k), -np.inf)

    def update(self, now_s: np.ndarray, reports: Reports, live: np.ndarray) -> None:
        """Take the reports that arrived in slots ``live`` (n,) at times ``now_s`` (n,)."""
        take = reports.received & live[:, None]
        np.copyto(self.position_m, reports.position_m, where=take[..., None])
        np.copyto(self.velocity_mps, reports.velocity_mps, where=take[..., None])
        np.copyto(self.report_time_s, now_s[:, None] - reports.tslc_s, where=take)

    def picture(self, now_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Projected positions (n, k, 3), velocities (n, k, 3) and which tracks are fresh (n, k)."""
        age = now_s[:, None] - self.report_time_s
        fresh = age <= self.stale_s
        projected = self.position_m + self.velocity_mps * np.where(fresh, age, 0.0)[..., None]
        return projected, self.velocity_mps, fresh
