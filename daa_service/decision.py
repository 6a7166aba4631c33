"""Deciding: the live tracks as an :class:`Encounter`, the policy's observation and action.

The observation is built by the policy's own spec (``daa_service.core.observation``), the same
code the simulator trains with, so the spec chooses and orders the intruders. The ownship sits
at the origin of the picture; its intended course is the course it held when avoidance began.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from daa_service.core.geometry import wrap_angle_rad
from daa_service.core.observation import Encounter, VolumeStateSpec
from daa_service.policy import Policy
from daa_service.tracks import OwnshipState


@dataclass(frozen=True)
class Decision:
    observation: np.ndarray  # (size,) float32
    scores: np.ndarray  # (actions,) the network's outputs
    outputs: str  # what they are (the policy's ``outputs``: "q_values" or "logits")
    action: int
    heading_change_rad: float
    climb_mps: float = 0.0  # commanded vertical speed, up positive (0 for a heading-only policy)


def encounter(
    ownship: OwnshipState,
    intruder_position: np.ndarray,
    intruder_velocity: np.ndarray,
    intended_course_rad: float,
    altitude_delta_m: np.ndarray | None = None,
    vertical_rate_delta_mps: np.ndarray | None = None,
    intended_height_m: float | None = None,
    *,
    cpa_distance_m: np.ndarray | None = None,
    cpa_horizon_s: float | None = None,
    range_m: np.ndarray | None = None,
    intruder_speed_mps: np.ndarray | None = None,
) -> Encounter:
    """The ownship at the origin, intruders at their relative east/north positions (float64 (K, 2)).

    With the intruders' altitude above the ownship and vertical rate relative to it, the encounter
    is 3-D: the ownship at its height above home (above ground) and vertical speed, an intruder of
    unknown altitude at the ownship's height and vertical speed (unknown counts as close), the
    intended height ``intended_height_m`` (default: the current one). ``cpa_distance_m``: the
    intruders' closest approach within ``cpa_horizon_s``, ``range_m`` and ``intruder_speed_mps``
    their range and ground speed, when already known.
    """
    known = {
        "cpa_distance_m": cpa_distance_m,
        "cpa_horizon_s": cpa_horizon_s,
        "range_m": range_m,
        "intruder_speed_mps": intruder_speed_mps,
    }
    if altitude_delta_m is None:
        return Encounter(ownship.velocity, intended_course_rad, intruder_position, intruder_velocity, **known)
    height = 0.0 if ownship.height_m is None else ownship.height_m
    delta = np.nan_to_num(np.asarray(altitude_delta_m, dtype=np.float64), nan=0.0)
    rate = np.nan_to_num(np.asarray(vertical_rate_delta_mps, dtype=np.float64), nan=0.0)
    return Encounter(
        ownship.velocity,
        intended_course_rad,
        intruder_position,
        intruder_velocity,
        own_vertical=np.array([height, ownship.v_up_mps]),
        intruder_vertical=np.stack([height + delta, ownship.v_up_mps + rate], axis=-1),
        intended_z=height if intended_height_m is None else intended_height_m,
        **known,
    )


class Decider:
    """Runs the policy (its numpy network) on a traffic picture."""

    def __init__(self, policy: Policy) -> None:
        self.policy = policy
        self.spec = policy.observation
        self.vertical = isinstance(self.spec, VolumeStateSpec)
        """Does the observation read heights and vertical speeds (else the picture is left flat)?"""
        self.dt_s = policy.metadata.dt_s
        actions = policy.actions
        self._heading_change_rad = actions.heading_change_rad(np.arange(actions.size)).tolist()
        self._climb_mps = np.nan_to_num(actions.climbs_mps).tolist()

    def decide(self, encounter: Encounter) -> Decision:
        observation = self.spec.build_encounter(encounter)
        scores = self.policy.scores_one(observation)
        action = int(scores.argmax())
        return Decision(
            observation,
            scores,
            self.policy.metadata.outputs,
            action,
            self._heading_change_rad[action],
            self._climb_mps[action],
        )


def turned(heading_rad: float, change_rad: float) -> float:
    """A heading in [0, 2π) after a clockwise change."""
    return float(wrap_angle_rad(heading_rad + change_rad) % (2.0 * np.pi))
