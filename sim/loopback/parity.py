"""What a loopback run is compared with: the same encounter and policy flown in process.

The in-process rollout is ``sim.evaluate.rollout`` with the policy controller: every ``dt_s``
the ownship turns at once by the policy's heading change, then flies straight for ``dt_s``. Over
MAVLink the service decides at the same vehicle times, but the vehicle turns at its rate limit
(10°/s: a 10° change takes a whole step), the world moves in 0.1 s ticks, and positions, speeds
and headings pass through MAVLink's integer units. Measured on 40 seeds of ``head-on`` with the
shipped policy, the two minimum separations differed by at most ~10 m (README, ``## daa-sim``);
:data:`PARITY_TOLERANCE_M` is the agreed bound, and the collision verdicts must be equal.
"""

from __future__ import annotations

from daa_service.policy import Policy
from sim.controllers import PolicyController
from sim.evaluate import rollout
from sim.loopback.world import select_encounter
from sim.scenarios import Scenario

PARITY_TOLERANCE_M = 15.0
"""Largest allowed difference of the minimum separation, loopback against in-process."""


def in_process_outcome(policy: Policy, scenario: Scenario, seed: int, index: int | None = None) -> dict:
    """Collision verdict and minimum separation of ``policy`` on the encounter daa-sim flies for ``seed``."""
    outcomes = rollout(
        PolicyController(policy), scenario, select_encounter(scenario, seed, index), recovery_s=0.0
    )
    return {"collision": bool(outcomes.collision[0]), "min_separation_m": float(outcomes.min_separation_m[0])}
