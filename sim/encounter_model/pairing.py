"""Pairing: a small UAS on its mission and an intruder from the encounter model, with importance weights.

Each encounter, as the field's uncorrelated pairing builds it:

1. the **ownship** flies a straight leg of its mission: speed uniform in ``ownship_speed_mps``
   (5–30 m/s), altitude uniform in ``ownship_altitude_m`` (50–400 ft above ground), level, on a
   uniform random course;
2. the **intruder** is a track of the encounter model, its initial altitude layer restricted to the
   layers within ``max_vmd_m`` of the ownship's band (so its behaviour is that of low traffic);
3. at the time of closest approach ``tca_s`` the intruder's heading relative to the ownship is drawn
   with density proportional to the relative speed (faster-closing geometries meet more often);
   the intruder's track is rotated to that heading and translated so that, unmitigated, it passes
   at the horizontal miss distance (HMD, signed: which side) across the relative velocity and at
   the vertical miss distance (VMD) above the ownship at ``tca_s``;
4. tracks that would fly below ``floor_m`` above ground after the vertical shift are drawn again.

**Importance sampling.** The nominal ("actual") distribution of an encounter is HMD uniform on
``[-max_hmd_m, max_hmd_m]`` and VMD uniform on ``[-max_vmd_m, max_vmd_m]`` (traffic locally uniform
around the ownship), and the encounter rate proportional to the mean relative speed of the two
aircraft. HMD and VMD are drawn from piecewise-uniform *proposals* that put most encounters close
(``hmd_proposal``, ``vmd_proposal``), and each encounter gets the weight
``w = p(HMD) p(VMD) / (q(HMD) q(VMD)) × mean relative speed``, the last factor normalised to mean 1
over the run. Every figure is a weighted mean, ``Σ w x / Σ w``, which is the nominal expectation
(unbiased for the risk ratio, whose normalisations cancel; consistent for rates).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from sim.encounter_model.model import EncounterModel
from sim.encounter_model.sampler import FT_M, Tracks, TrackSampler, draw_accepted, horizontal_speed

_HEADINGS_FOR_MEAN_SPEED = 72


class PiecewiseUniform(BaseModel):
    """A density on ``|x|``, uniform inside each bin (``edges``, ``weights``); the sign ± with equal odds."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    edges: tuple[float, ...] = Field(min_length=2)
    weights: tuple[float, ...] = Field(min_length=1)

    @model_validator(mode="after")
    def _consistent(self) -> PiecewiseUniform:
        if len(self.edges) != len(self.weights) + 1:
            raise ValueError("a piecewise-uniform density needs one more edge than weights")
        if self.edges[0] != 0 or any(b <= a for a, b in zip(self.edges, self.edges[1:], strict=False)):
            raise ValueError("edges must start at 0 and increase")
        if any(w < 0 for w in self.weights) or sum(self.weights) <= 0:
            raise ValueError("weights must be non-negative and not all zero")
        return self

    @classmethod
    def uniform(cls, bound: float) -> PiecewiseUniform:
        return cls(edges=(0.0, bound), weights=(1.0,))

    @property
    def bound(self) -> float:
        return self.edges[-1]

    def _probabilities(self) -> np.ndarray:
        w = np.asarray(self.weights, dtype=np.float64)
        return w / w.sum()

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` signed draws."""
        edges = np.asarray(self.edges)
        bins = rng.choice(len(self.weights), size=n, p=self._probabilities())
        magnitude = edges[bins] + (edges[bins + 1] - edges[bins]) * rng.random(n)
        return np.where(rng.random(n) < 0.5, -magnitude, magnitude)

    def density(self, x: np.ndarray) -> np.ndarray:
        """Density of signed values (0 outside the bound)."""
        edges = np.asarray(self.edges)
        magnitude = np.abs(np.asarray(x, dtype=np.float64))
        bins = np.clip(np.searchsorted(edges, magnitude, side="right") - 1, 0, len(self.weights) - 1)
        per_bin = self._probabilities() / np.diff(edges)
        return np.where(magnitude <= self.bound, 0.5 * per_bin[bins], 0.0)


class PairingConfig(BaseModel):
    """How encounters are paired and importance-sampled (SI units)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    ownship_speed_mps: tuple[float, float] = (5.0, 30.0)
    ownship_altitude_m: tuple[float, float] = (50 * FT_M, 400 * FT_M)
    tca_s: int = Field(default=60, ge=5, description="Time of the unmitigated closest approach.")
    after_tca_s: int = Field(default=30, ge=1, description="Seconds of track after the closest approach.")
    max_hmd_m: float = Field(default=1500.0, gt=0)
    max_vmd_m: float = Field(default=500 * FT_M, gt=0)
    hmd_proposal: PiecewiseUniform = PiecewiseUniform(edges=(0.0, 200.0, 700.0, 1500.0), weights=(5, 3, 2))
    vmd_proposal: PiecewiseUniform = PiecewiseUniform(edges=(0.0, 40.0, 100.0, 500 * FT_M), weights=(5, 3, 2))
    floor_m: float = Field(default=0.0, description="Lowest altitude above ground an intruder may fly.")

    @model_validator(mode="after")
    def _covers(self) -> PairingConfig:
        if self.hmd_proposal.bound < self.max_hmd_m or self.vmd_proposal.bound < self.max_vmd_m:
            raise ValueError("the proposals must cover the nominal HMD and VMD ranges")
        return self

    @property
    def duration_s(self) -> int:
        return self.tca_s + self.after_tca_s


@dataclass(frozen=True)
class PairedEncounters:
    """``n`` encounters: the ownship's start and one intruder trajectory each, with their weights.

    Positions are metres east, north and up (above ground); the intruder's trajectory holds its
    position every second from 0 to ``duration_s``.
    """

    own_position_m: np.ndarray  # (n, 3) at t = 0
    own_velocity_mps: np.ndarray  # (n, 3)
    intruder_m: np.ndarray  # (n, T + 1, 3)
    weight: np.ndarray  # (n,)
    hmd_m: np.ndarray  # (n,) signed, as placed
    vmd_m: np.ndarray  # (n,) intruder above ownship at the closest approach, as placed
    tca_s: np.ndarray  # (n,) time of the unmitigated closest approach

    def __len__(self) -> int:
        return len(self.weight)

    def take(self, index: np.ndarray | slice) -> PairedEncounters:
        return PairedEncounters(*(getattr(self, f)[index] for f in PairedEncounters.__dataclass_fields__))

    @classmethod
    def concatenate(cls, parts: list[PairedEncounters]) -> PairedEncounters:
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in cls.__dataclass_fields__))


def mean_relative_speed(own_speed: np.ndarray, own_climb: np.ndarray, speed: np.ndarray, climb: np.ndarray):
    """Mean over relative headings of the 3-D relative speed (the encounter rate's factor), (n,)."""
    psi = (np.arange(_HEADINGS_FOR_MEAN_SPEED) + 0.5) * (2 * math.pi / _HEADINGS_FOR_MEAN_SPEED)
    east = speed[:, None] * np.sin(psi)
    north = speed[:, None] * np.cos(psi) - own_speed[:, None]
    up = (climb - own_climb)[:, None]
    return np.sqrt(east**2 + north**2 + up**2).mean(axis=1)


def miss_distance_weight(config: PairingConfig, hmd_m: np.ndarray, vmd_m: np.ndarray) -> np.ndarray:
    """Likelihood ratio nominal / proposal of the drawn miss distances."""
    nominal_h = PiecewiseUniform.uniform(config.max_hmd_m)
    nominal_v = PiecewiseUniform.uniform(config.max_vmd_m)
    return (
        nominal_h.density(hmd_m) / config.hmd_proposal.density(hmd_m)
        * nominal_v.density(vmd_m) / config.vmd_proposal.density(vmd_m)
    )  # fmt: skip


def _relative_headings(rng, own_speed, speed, climb_difference) -> np.ndarray:
    """Intruder heading relative to the ownship's, density ∝ relative speed (rejection), (n,)."""
    n = len(own_speed)
    out = np.empty(n)
    todo = np.arange(n)
    while len(todo):
        psi = rng.uniform(-math.pi, math.pi, len(todo))
        v_o, v_i, dz = own_speed[todo], speed[todo], climb_difference[todo]
        relative = np.sqrt((v_i * np.cos(psi) - v_o) ** 2 + (v_i * np.sin(psi)) ** 2 + dz**2)
        largest = np.sqrt((v_i + v_o) ** 2 + dz**2)
        keep = rng.random(len(todo)) * largest <= relative
        out[todo[keep]] = psi[keep]
        todo = todo[~keep]
    return out


def _layers_near(model: EncounterModel, config: PairingConfig, altitude: int) -> np.ndarray:
    edges = model.boundaries[altitude]
    assert edges is not None
    edges_m = edges * FT_M
    low = config.ownship_altitude_m[0] - config.max_vmd_m
    high = config.ownship_altitude_m[1] + config.max_vmd_m
    return np.flatnonzero((edges_m[1:] > low) & (edges_m[:-1] < high))


def pair_encounters(
    sampler: TrackSampler, config: PairingConfig, n: int, rng: np.random.Generator
) -> PairedEncounters:
    """``n`` paired encounters with their importance weights (up to a common factor: normalise over a run)."""
    layers = _layers_near(sampler.model, config, sampler.altitude)
    return draw_accepted(
        n,
        lambda m: _pair(sampler, config, m, rng, layers),
        PairedEncounters.take,
        PairedEncounters.concatenate,
        "paired encounters above the floor",
    )


def _pair(
    sampler: TrackSampler, config: PairingConfig, n: int, rng, layers
) -> tuple[PairedEncounters, np.ndarray]:
    tca = config.tca_s
    tracks: Tracks = sampler.sample(n, config.duration_s, rng, layers)
    own_speed = rng.uniform(*config.ownship_speed_mps, n)
    own_altitude = rng.uniform(*config.ownship_altitude_m, n)
    own_course = rng.uniform(0.0, 2 * math.pi, n)
    speed = tracks.speed_mps[:, tca]
    climb = tracks.vertical_rate_mps[:, tca]
    ground_speed = horizontal_speed(speed, climb)
    relative_heading = _relative_headings(rng, own_speed, ground_speed, climb)
    hmd = config.hmd_proposal.sample(rng, n)
    vmd = config.vmd_proposal.sample(rng, n)

    # Rotate the intruder's track so its heading at the closest approach is course + relative heading.
    rotation = own_course + relative_heading - tracks.heading_rad[:, tca]
    east = tracks.east_m - tracks.east_m[:, tca : tca + 1]
    north = tracks.north_m - tracks.north_m[:, tca : tca + 1]
    cos, sin = np.cos(rotation)[:, None], np.sin(rotation)[:, None]
    east, north = east * cos + north * sin, north * cos - east * sin  # clockwise by `rotation`
    # Ownship at the origin at the closest approach; the intruder HMD across the relative velocity.
    own_velocity = np.stack([own_speed * np.sin(own_course), own_speed * np.cos(own_course)], axis=1)
    heading = own_course + relative_heading
    intruder_velocity = ground_speed[:, None] * np.stack([np.sin(heading), np.cos(heading)], axis=1)
    relative = intruder_velocity - own_velocity
    across = (
        np.stack([relative[:, 1], -relative[:, 0]], axis=1)
        / np.maximum(np.linalg.norm(relative, axis=1), 1e-9)[:, None]
    )
    east += hmd[:, None] * across[:, :1]
    north += hmd[:, None] * across[:, 1:]
    up = tracks.altitude_m - tracks.altitude_m[:, tca : tca + 1] + (own_altitude + vmd)[:, None]
    start = -own_velocity * tca
    own_position = np.column_stack([start, own_altitude])
    intruder = np.stack([east, north, up], axis=-1)

    weight = miss_distance_weight(config, hmd, vmd)
    weight *= mean_relative_speed(own_speed, np.zeros(n), ground_speed, climb)
    keep = (up.min(axis=1) >= config.floor_m) & (np.abs(hmd) <= config.max_hmd_m)
    keep &= np.abs(vmd) <= config.max_vmd_m
    paired = PairedEncounters(
        own_position_m=own_position,
        own_velocity_mps=np.column_stack([own_velocity, np.zeros(n)]),
        intruder_m=intruder,
        weight=weight,
        hmd_m=hmd,
        vmd_m=vmd,
        tca_s=np.full(n, float(tca)),
    )
    return paired, keep
