"""The envelope monitor and the deterministic fallback resolver beside the policy.

The policy decides only inside the envelope its file declares (:class:`Envelope`): ownship and
HIGH-threat intruder speeds within the trained ranges (with ``SPEED_MARGIN``), no more vertically
close intruders than it was trained with. Outside it, when there is no usable policy, when the
policy raises, or when its choice is unsafe — the commanded heading, flown straight at the
intended speed, reaches a predicted closest approach inside the protected radius within
``late_s`` while another heading keeps clear — the heading comes from :class:`HeadingBandsResolver`.

The resolver draws heading bands as DAIDALUS does: every ``step_deg`` around the circle, the
smallest predicted separation to every intruder over the look-ahead; of the headings that keep
every intruder beyond the protected radius it takes the one nearest the intended course on the
side the avoidance already turns to (the commanded heading's, else the policy's proposal's; the
other side only when this one has no clear heading), so that it never reverses a turn under way
or turns against the policy it overrules (ties: the smaller turn from the current course, then the
right turn); when none is clear, the one of the largest separation.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from daa_service.core.geometry import (
    MANY_INTRUDERS,
    beyond_reach,
    closest_approach_of,
    closest_approach_xy,
    heading_to_unit,
    nearest_approach_xy,
    wrap_angle_rad,
)
from daa_service.policy import Envelope

SPEED_MARGIN = 0.1
"""Speeds up to 10 % outside the trained range are still inside the envelope."""
FEW_INTRUDERS = 4
"""Up to this many intruders the monitor predicts the policy's heading in Python floats."""


class FallbackReason(StrEnum):
    NO_POLICY = "no policy"
    POLICY_ERROR = "policy error"
    OWNSHIP_SPEED = "ownship speed outside envelope"
    INTRUDER_SPEED = "intruder speed outside envelope"
    INTRUDERS = "more intruders than the envelope"
    UNSAFE = "policy heading unsafe"


@dataclass(frozen=True)
class Bands:
    """Candidate headings (rad) and each one's smallest predicted separation (m) and its time (s)."""

    heading_rad: np.ndarray
    separation_m: np.ndarray
    time_s: np.ndarray


class HeadingBandsResolver:
    """Deterministic resolution: the clear heading nearest the intended course."""

    def __init__(self, horizon_s: float, protected_radius_m: float, step_deg: float = 5.0) -> None:
        self.horizon_s = horizon_s
        self.protected_radius_m = protected_radius_m
        self.headings = np.radians(np.arange(0.0, 360.0, step_deg))
        self._units = heading_to_unit(self.headings)  # (H, 2)

    def bands(
        self, speed_mps: float, relative_position: np.ndarray, intruder_velocity: np.ndarray,
        range_m: np.ndarray | None = None, intruder_speed_mps: np.ndarray | None = None,
    ) -> Bands:  # fmt: skip
        """Separation per candidate heading against intruders (relative positions, velocities (K, 2);
        their ranges and speeds, the ``hypot`` of those, when already known)."""
        if not len(relative_position):
            zeros = np.zeros(len(self.headings))
            return Bands(self.headings, np.full(len(self.headings), np.inf), zeros)
        if len(relative_position) >= MANY_INTRUDERS:  # leave out those that cannot be the nearest
            if range_m is None:
                range_m = np.hypot(relative_position[:, 0], relative_position[:, 1])
                intruder_speed_mps = np.hypot(intruder_velocity[:, 0], intruder_velocity[:, 1])
            near = ~beyond_reach(range_m, intruder_speed_mps, speed_mps, self.horizon_s, range_m.min())
            relative_position, intruder_velocity = relative_position[near], intruder_velocity[near]
        own = speed_mps * self._units  # (H, 2)
        time, miss = nearest_approach_xy(
            relative_position[:, 0],
            relative_position[:, 1],
            intruder_velocity[:, 0] - own[:, 0:1],
            intruder_velocity[:, 1] - own[:, 1:2],
            self.horizon_s,
        )
        return Bands(self.headings, miss, time)

    def resolve(
        self, bands: Bands, intended_course_rad: float, course_rad: float, side: float = 0.0
    ) -> tuple[float, bool]:
        """The heading to fly and whether it is clear; ``side`` > 0 (right of the intended course) or
        < 0 (left) is the side the avoidance already turns to, kept while a clear heading is there."""
        clear = bands.separation_m > self.protected_radius_m
        if not clear.any():
            return float(bands.heading_rad[int(np.argmax(bands.separation_m))]), False
        headings = bands.heading_rad[clear]
        deviation = wrap_angle_rad(headings - intended_course_rad).round(9)
        other_side = deviation * np.sign(side) < 0
        turn = wrap_angle_rad(headings - course_rad).round(9)
        # of the clear headings: the side kept, then nearest the intended course, then the smaller
        # turn, then the right turn (lexsort: last key first)
        order = np.lexsort((turn < 0, np.abs(turn), np.abs(deviation), other_side))
        return float(headings[order[0]]), True


class EnvelopeMonitor:
    """Checks the traffic against the policy's envelope and the policy's heading against the bands."""

    def __init__(self, envelope: Envelope | None, resolver: HeadingBandsResolver, late_s: float) -> None:
        self.envelope = envelope
        self.resolver = resolver
        self.late_s = late_s

    def outside(self, ownship_speed_mps: float, intruder_speeds_mps: np.ndarray) -> FallbackReason | None:
        """Why the traffic (vertically close HIGH threats' speeds) is outside the envelope, or None."""
        envelope = self.envelope
        if envelope is None:
            return None
        if not _within(ownship_speed_mps, envelope.ownship_speed_mps):
            return FallbackReason.OWNSHIP_SPEED
        if len(intruder_speeds_mps) > envelope.max_intruders:
            return FallbackReason.INTRUDERS
        low, high = envelope.intruder_speed_mps
        if len(intruder_speeds_mps) and (
            intruder_speeds_mps.min() < low * (1 - SPEED_MARGIN)
            or intruder_speeds_mps.max() > high * (1 + SPEED_MARGIN)
        ):
            return FallbackReason.INTRUDER_SPEED
        return None

    def late(self, heading_rad: float, speed_mps: float, relative_position: np.ndarray,
             intruder_velocity: np.ndarray, range_m: np.ndarray | None = None,
             intruder_speed_mps: np.ndarray | None = None) -> bool:  # fmt: skip
        """Does ``heading_rad``, flown straight, reach the protected radius within ``late_s``? With the
        intruders' ranges and speeds, only those that any heading could bring that near that soon
        (:func:`beyond_reach`) are predicted."""
        if range_m is not None:
            radius_m = self.resolver.protected_radius_m
            near = ~beyond_reach(range_m, intruder_speed_mps, speed_mps, self.late_s, radius_m)
            if not near.all():
                relative_position, intruder_velocity = relative_position[near], intruder_velocity[near]
        if not len(relative_position):
            return False
        # Python floats: numpy scalars would make every operation of the loop below a numpy call
        own_east, own_north = speed_mps * float(np.sin(heading_rad)), speed_mps * float(np.cos(heading_rad))
        radius_m, horizon_s = self.resolver.protected_radius_m, self.resolver.horizon_s
        if len(relative_position) <= FEW_INTRUDERS:  # in floats: numpy's per-call cost exceeds the arithmetic
            for (east, north), (v_east, v_north) in zip(
                relative_position.tolist(), intruder_velocity.tolist(), strict=True
            ):
                time, miss = closest_approach_of(
                    east, north, v_east - own_east, v_north - own_north, horizon_s
                )
                if miss <= radius_m and time <= self.late_s:
                    return True
            return False
        time, miss = closest_approach_xy(
            relative_position[:, 0], relative_position[:, 1],
            intruder_velocity[:, 0] - own_east, intruder_velocity[:, 1] - own_north, horizon_s,
        )  # fmt: skip
        return bool(((miss <= radius_m) & (time <= self.late_s)).any())

    def unsafe(self, bands: Bands) -> bool:
        """Given a late heading: is there another that keeps clear (then the policy's choice is unsafe)?"""
        return bool((bands.separation_m > self.resolver.protected_radius_m).any())


def _within(value: float, bounds: tuple[float, float]) -> bool:
    low, high = bounds
    return low * (1 - SPEED_MARGIN) <= value <= high * (1 + SPEED_MARGIN)
