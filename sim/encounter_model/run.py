"""A Monte Carlo run on the encounter model: blocks of encounters, flown by every controller.

The run is cut into blocks of ``block_size`` encounters. Block ``b`` draws its encounters and its
sensor errors from ``numpy.random.SeedSequence([seed, b])`` alone, so a block is the same wherever
and in whatever order it is computed: one process, ``--workers N`` local Ray workers or a Ray
cluster give the same encounters, the same flights and the same table. Every controller flies the
same encounters with the same sensor errors (common random numbers), so their differences are not
noise. The figures are computed once, on the driver, from the blocks in order.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from daa_service.policy import Policy, load_policy
from sim.controllers import Controller, make_controller
from sim.encounter_model.figures import SafetyFigures, safety_figures
from sim.encounter_model.flight import Cylinder, FlightOutcomes, fly
from sim.encounter_model.model import load_model
from sim.encounter_model.oracle import TrajectoryOracle
from sim.encounter_model.pairing import PairedEncounters, PairingConfig, pair_encounters
from sim.encounter_model.sampler import TrackSampler
from sim.encounter_model.sensor import AdsbSensorModel

UNEQUIPPED = "straight"
POLICY_CONTROLLERS = ("policy", "service")
"""Controllers that fly the run's policy (``service`` as daa-service does: only while a threat is HIGH)."""
TRUTH_CONTROLLERS = ("oracle",)
"""Controllers that see the true traffic instead of the sensor's."""


class ModelRun(BaseModel):
    """Everything that defines a run's encounters and flights (what a worker needs)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    model: str = Field(
        description="Encounter model (fwse, fwme, rotorcraft, a parameter file) or a file's name."
    )
    encounters: int = Field(ge=1)
    seed: int = 0
    block_size: int = Field(default=1000, ge=1)
    controllers: tuple[str, ...] = (UNEQUIPPED,)
    policy: str | None = Field(default=None, description="Policy directory of the policy controller.")
    pairing: PairingConfig = PairingConfig()
    sensor: AdsbSensorModel | None = AdsbSensorModel()

    @property
    def blocks(self) -> int:
        return -(-self.encounters // self.block_size)

    def block_length(self, block: int) -> int:
        return min(self.block_size, self.encounters - block * self.block_size)


@dataclass
class BlockResult:
    """One block: its encounters' weights and closest-approach times, every controller's outcomes
    and flying time, and the encounters themselves when the run keeps them (``--encounters-out``:
    a block's intruder trajectories are about 3 kB per encounter, too much to gather by default)."""

    block: int
    weight: np.ndarray
    tca_s: np.ndarray
    outcomes: dict[str, FlightOutcomes]
    seconds: dict[str, float]
    flown_by: str = ""  # host:pid of the process that flew it
    encounters: PairedEncounters | None = None


@cache
def _sampler(model: str) -> TrackSampler:
    return TrackSampler(load_model(model))


def sample_block(run: ModelRun, block: int) -> PairedEncounters:
    """The encounters of ``block``."""
    rng = np.random.default_rng(np.random.SeedSequence([run.seed, block, 0]))
    return pair_encounters(_sampler(run.model), run.pairing, run.block_length(block), rng)


_POLICIES: dict[str, Policy] = {}


def load_run_policy(path: str) -> Policy:
    """The policy in ``path``, loaded once per process (or as given by :func:`provide_policy`)."""
    if path not in _POLICIES:
        _POLICIES[path] = load_policy(Path(path))
    return _POLICIES[path]


def provide_policy(path: str, policy: Policy) -> None:
    """Fly ``policy`` wherever the run names ``path`` (a Ray worker given the driver's copy)."""
    _POLICIES.setdefault(path, policy)


def make_run_controller(name: str, policy: str | None) -> Controller:
    """A controller by name, its policy loaded once per process; ``oracle`` knows the trajectories."""
    if name == "oracle":
        return TrajectoryOracle()
    if name in POLICY_CONTROLLERS and policy is not None:
        return make_controller(name, load_run_policy(policy))
    return make_controller(name)


@dataclass(frozen=True)
class BlockFlyer:
    """Flies one block of a run (picklable, so Ray workers can run it): the volumes it judges by.

    ``given`` replaces the model's encounters (a trajectory encounter file, cut into blocks);
    ``keep_encounters`` returns them with the outcomes.
    """

    volume: Cylinder
    well_clear: Cylinder
    nmac: Cylinder
    given: PairedEncounters | None = None
    keep_encounters: bool = False

    def __call__(self, run: ModelRun, block: int) -> BlockResult:
        if self.given is None:
            encounters = sample_block(run, block)
        else:
            first = block * run.block_size
            encounters = self.given.take(slice(first, first + run.block_length(block)))
        outcomes, seconds = {}, {}
        for name in dict.fromkeys((UNEQUIPPED, *run.controllers)):
            controller = make_run_controller(name, run.policy)
            began = time.perf_counter()
            outcomes[name] = fly(
                controller,
                encounters,
                self.volume,
                self.well_clear,
                self.nmac,
                run.sensor,
                seed=np.random.SeedSequence([run.seed, block, 1]),
                truth=name in TRUTH_CONTROLLERS,
            )
            seconds[name] = time.perf_counter() - began
        kept = encounters if self.keep_encounters else None
        return BlockResult(block, encounters.weight, encounters.tca_s, outcomes, seconds, _process(), kept)


def _process() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


FLOWN_HERE = _process()
"""``BlockResult.flown_by`` of blocks flown by this process."""


def combine(
    run: ModelRun, results: Iterable[BlockResult]
) -> tuple[PairedEncounters | None, list[SafetyFigures]]:
    """The encounters in block order (None unless every block kept them) and every requested
    controller's figures."""
    ordered = sorted(results, key=lambda r: r.block)
    if [r.block for r in ordered] != list(range(run.blocks)):
        raise RuntimeError("a block of the run is missing or repeated")
    kept = [r.encounters for r in ordered]
    encounters = None if any(e is None for e in kept) else PairedEncounters.concatenate(kept)
    # Weights are normalised per block; renormalise over the run (same value whatever the sharding).
    weight = np.concatenate([r.weight for r in ordered])
    weight = weight / weight.mean()
    tca_s = np.concatenate([r.tca_s for r in ordered])
    unequipped = FlightOutcomes.concatenate([r.outcomes[UNEQUIPPED] for r in ordered])
    figures = []
    for name in run.controllers:
        outcome = FlightOutcomes.concatenate([r.outcomes[name] for r in ordered])
        seconds = sum(r.seconds[name] for r in ordered)
        figures.append(safety_figures(name, outcome, unequipped, weight, tca_s, run.seed, seconds))
    return encounters, figures


def run_blocks_here(run: ModelRun, fly_one: BlockFlyer) -> list[BlockResult]:
    """Every block in this process, in order."""
    return [fly_one(run, block) for block in range(run.blocks)]
