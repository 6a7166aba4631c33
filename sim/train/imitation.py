"""Learning to avoid by imitating a planner: DAgger (Ross, Gordon and Bagnell, 2011).

The teacher is :class:`~sim.controllers.ReplanningOracle` (or, with ``teacher =
"oracle-teacher"``, its compiled decision without the beam search,
:class:`~sim.controllers.TeacherOracle`): it knows that the intruders fly straight, plans the
smallest deviation that keeps ``clearance_m`` from all of them and the earliest turn back to the
intended course, and replans from whatever state it is shown. Each episode:

1. fly ``simulations_per_episode`` fresh encounters, plus ``recovery_s`` after each is resolved
   (as ``daa-eval`` does, so the turn back is learnt too); the first ``teacher_episodes`` are
   flown by the teacher, later ones by the network being trained;
2. label every state visited with the teacher's action and add it to the data set, which keeps
   every episode's states (the aggregation: the network learns what to do in the states *its own*
   mistakes lead to, not only in the teacher's);
3. train the network afresh on the whole data set: ``epochs`` passes of cross-entropy between its
   outputs (the action scores the policy flies greedily) and the teacher's action, Adam at
   ``learning_rate`` with a cosine decay, minibatches of ``batch_size``. With ``conflict_weight``
   the states where straight flight from now would not keep the teacher's clearance (where it
   must manoeuvre, a fifth of the states of ``random-3d``, and where the learner's mistakes cost
   separation) weigh that much more than the others. With ``regret_weight`` the loss adds that
   many times the network's expected regret: its action probabilities times how much less
   separation (in units of the volume, capped at the clearance) the best plan starting with each
   action keeps than the best plan (the compiled teacher's plan values), so where the margin is
   thin a near-best action costs little and a much worse one a lot; ``thin_margin_weight`` weighs
   the states where no plan keeps the clearance (a twentieth of the states of ``random-3d``
   fitted to ``nmac``) that much.

With ``thin_start_encounters`` every episode also flies that many encounters whose first state
already has no plan keeping the clearance (drawn from the scenario by rejection): where the margin
is thin from the start, one poor first action loses the volume, and such encounters are a sixth of
``random-3d`` fitted to ``nmac`` (4 % start below 1.3 volumes), so they are rare in the
data otherwise.

With ``init_policy`` every refit starts from that policy's weights instead of random ones (and,
with ``teacher_episodes = 0``, its network flies the first episode): more DAgger episodes on a
trained policy's own states.
With ``checkpoint_every_episodes`` the best network of the episodes (on fixed encounters) is kept,
as DAgger's guarantee is for the best of its iterates. The episode rewards in metrics.csv are the
scenario's rewards of the flights flown in step 1 (until each encounter ended), so they compare
with a DQN run's; its ``teacher_share`` column says who flew. ``workers`` processes fly and label
the encounters (split in contiguous chunks, so the data do not depend on the number of workers).
"""

from __future__ import annotations

import itertools
import math
import multiprocessing
from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F
from tqdm import tqdm

from daa_service.core.actions import ActionSet
from daa_service.core.observation import ObservationSpec
from daa_service.core.protection import ProtectedVolume
from daa_service.policy.network import NetworkSpec, QNetwork
from sim.controllers import (
    ReplanningOracle,
    Situation,
    TeacherOracle,
    best_hold_separation,
    straight_separation,
)
from sim.evaluate import Outcomes, rollout
from sim.scenarios import Encounters, Scenario
from sim.simulator import EncounterSimulator, RewardConfig, default_protection
from sim.train.config import ImitationConfig, TrainConfig
from sim.train.loop import initial_weights
from sim.train.report import EpisodeMetrics, RunRecord, TrainResult, start_run, track_positions


@dataclass
class _Flights:
    """What flying one chunk of encounters produced."""

    observations: np.ndarray  # (M, size) every state visited
    labels: np.ndarray  # (M,) the teacher's action in each
    weights: np.ndarray  # (M,) each state's loss weight
    regrets: np.ndarray  # (M, actions) each action's regret in volumes ((M, 0) without regret_weight)
    outcomes: Outcomes  # per encounter, as daa-eval measures them (returns under the config's reward)
    tracks: np.ndarray  # (T + 1, n, 1 + K, 2)
    present: np.ndarray  # (n, K)


@dataclass(frozen=True)
class _Job:
    """Everything a worker needs to fly one chunk (plain data, so it pickles)."""

    scenario: Scenario
    actions: ActionSet
    reward: RewardConfig
    observation: ObservationSpec
    imitation: ImitationConfig
    encounters: Encounters
    network: NetworkSpec | None  # None: the teacher flies
    weights: dict | None
    protection: ProtectedVolume | None = None  # None: the scenario's collision distance


class _LabellingController:
    """Flies the network (or, without one, the teacher) and records every live state with the
    teacher's action for it."""

    name = "dagger"

    def __init__(self, job: _Job) -> None:
        self.job = job
        volume = job.protection or default_protection(job.scenario)
        teacher = TeacherOracle if job.imitation.teacher == "oracle-teacher" else ReplanningOracle
        self.clearance = job.imitation.clearance_m / volume.horizontal_m
        self.teacher = teacher(self.clearance)
        self.network = None
        if job.network is not None:
            self.network = QNetwork(job.network)
            self.network.load_state_dict(job.weights)
            self.network.eval()
        self.observations: list[np.ndarray] = []
        self.labels: list[np.ndarray] = []
        self.weights: list[np.ndarray] = []
        self.regrets: list[np.ndarray] = []

    def reset(self, sim: EncounterSimulator) -> None:
        pass

    def act(self, sim: EncounterSimulator) -> np.ndarray:
        live = np.nonzero(~sim.done)[0]
        situation = Situation.of(sim, live)
        observation = self.job.observation.build(situation.picture)
        imitation = self.job.imitation
        conflict = straight_separation(situation) < self.clearance
        weight = np.where(conflict, imitation.conflict_weight, 1.0)
        if isinstance(self.teacher, TeacherOracle):
            label, by_action = self.teacher.decide(situation)
            kept = np.clip(by_action, 0.0, self.clearance)
            best = kept.max(axis=1, keepdims=True)
            if imitation.thin_margin_weight is not None:
                weight = np.where(best[:, 0] < self.clearance, imitation.thin_margin_weight, weight)
            regret = best - kept if imitation.regret_weight else kept[:, :0]
        else:
            label = self.teacher.actions_for(situation)
            regret = np.zeros((len(live), 0))
        self.observations.append(observation)
        self.labels.append(label)
        self.weights.append(weight.astype(np.float32))
        self.regrets.append(regret.astype(np.float32))
        action = np.full(sim.num_encounters, sim.actions.no_turn_index, dtype=np.int64)
        if self.network is None:
            action[live] = label
        else:
            with torch.no_grad():
                action[live] = self.network(torch.from_numpy(observation)).argmax(dim=1).numpy()
        return action


def fly_and_label(job: _Job) -> _Flights:
    """Fly ``job.encounters`` as ``daa-eval`` does (recovery included), labelling every state."""
    torch.set_num_threads(1)
    controller = _LabellingController(job)
    tracks: list[np.ndarray] = []
    present: list[np.ndarray] = []

    def record(sim: EncounterSimulator) -> None:
        tracks.append(track_positions(sim))
        present[:] = [sim.present.copy()]

    outcomes = rollout(
        controller, job.scenario, job.encounters, job.actions, job.imitation.recovery_s,
        on_step=record, reward=job.reward, protection=job.protection,
    )  # fmt: skip
    return _Flights(
        np.concatenate(controller.observations),
        np.concatenate(controller.labels),
        np.concatenate(controller.weights),
        np.concatenate(controller.regrets),
        outcomes,
        np.stack(tracks),
        present[0],
    )


def fit(
    network: QNetwork,
    observations: np.ndarray,
    labels: np.ndarray,
    weights: np.ndarray,
    regrets: np.ndarray,
    regret_weight: float,
    epochs: int,
    batch_size: int,
    learning_rate: float,
    generator: torch.Generator,
) -> tuple[float, int]:
    """Cross-entropy of the network's scores against ``labels``, plus ``regret_weight`` times the
    expected regret under their softmax where ``regrets`` has columns, each state weighted by
    ``weights`` (a minibatch's loss is its weighted mean); (last epoch's weighted mean loss, updates)."""
    x, y, w = torch.from_numpy(observations), torch.from_numpy(labels), torch.from_numpy(weights)
    r = torch.from_numpy(regrets)
    optimiser = torch.optim.Adam(network.parameters(), lr=learning_rate)
    per_epoch = math.ceil(len(x) / batch_size)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=epochs * per_epoch)
    network.train()
    for _ in range(epochs):
        order = torch.randperm(len(x), generator=generator)
        total = 0.0
        for first in range(0, len(x), batch_size):
            rows = order[first : first + batch_size]
            scores = network(x[rows])
            per_state = F.cross_entropy(scores, y[rows], reduction="none")
            if r.shape[1]:
                per_state = per_state + regret_weight * (F.softmax(scores, dim=1) * r[rows]).sum(dim=1)
            loss = (per_state * w[rows]).sum() / w[rows].sum()
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            schedule.step()
            total += loss.item() * float(w[rows].sum())
    network.eval()
    return total / float(w.sum()), epochs * per_epoch


def train_by_imitation(
    config: TrainConfig, progress: bool = False, track_episodes: tuple[int, ...] | None = None
) -> TrainResult:
    """DAgger as ``config.imitation`` says; keep the tracks of ``track_episodes`` (default: first, last)."""
    imitation = config.imitation
    if imitation is None:
        raise ValueError("train_by_imitation needs config.imitation")
    # Workers are forked before torch computes anything in this process.
    pool = multiprocessing.get_context("fork").Pool(imitation.workers) if imitation.workers > 1 else None
    try:
        return _train(config, imitation, pool, progress, track_episodes)
    finally:
        if pool is not None:
            pool.terminate()


def _train(config, imitation, pool, progress, track_episodes) -> TrainResult:
    begun = start_run(config)
    rng, scenario, observation, network = begun.rng, begun.scenario, begun.observation, begun.network.eval()
    spec = network.spec
    generator = torch.Generator().manual_seed(config.seed)
    record = RunRecord(begun, config, (0, config.episodes - 1) if track_episodes is None else track_episodes)
    data_x: list[np.ndarray] = []
    data_y: list[np.ndarray] = []
    data_w: list[np.ndarray] = []
    data_r: list[np.ndarray] = []
    start = None if config.init_policy is None else initial_weights(config, observation, network)
    if start is not None:
        network.load_state_dict(start)
    env_steps = updates = 0
    bar = tqdm(range(config.episodes), desc="daa-train (DAgger)", unit="ep", disable=not progress)
    for episode in bar:
        by_teacher = episode < imitation.teacher_episodes
        encounters = scenario.sample(rng, config.simulations_per_episode)
        if imitation.thin_start_encounters:
            clearance = imitation.clearance_m / config.volume.horizontal_m
            count = imitation.thin_start_encounters
            more = thin_starts(scenario, config.actions, config.volume, clearance, count, rng)
            encounters = Encounters.concatenate([encounters, more])
        jobs = [
            _Job(
                scenario,
                config.actions,
                config.reward,
                observation,
                imitation,
                encounters.take(chunk),
                None if by_teacher else spec,
                None if by_teacher else network.state_dict(),
                config.volume,
            )
            for chunk in _chunks(len(encounters), imitation.workers)
        ]
        flights = pool.map(fly_and_label, jobs) if pool is not None else [fly_and_label(job) for job in jobs]
        data_x += [f.observations for f in flights]
        data_y += [f.labels for f in flights]
        data_w += [f.weights for f in flights]
        data_r += [f.regrets for f in flights]
        env_steps += sum(len(f.labels) for f in flights)

        torch.manual_seed(config.seed + episode)
        network = QNetwork(spec)
        if start is not None:
            network.load_state_dict(start)
        x, y, w = np.concatenate(data_x), np.concatenate(data_y), np.concatenate(data_w)
        loss, steps = fit(
            network, x, y, w, np.concatenate(data_r), imitation.regret_weight, imitation.epochs,
            config.batch_size, config.learning_rate, generator,
        )  # fmt: skip
        updates += steps
        visited = sum(len(f.labels) for f in flights)
        with torch.no_grad():
            mean_score = float(network(torch.from_numpy(x[-visited:])).max(dim=1).values.mean())
        outcomes = Outcomes.concatenate([f.outcomes for f in flights])
        row = EpisodeMetrics(
            episode=episode,
            avg_reward=float(outcomes.returns.mean()),
            avg_q=mean_score,
            epsilon=0.0,
            success_rate=float((outcomes.resolved & ~outcomes.collision).mean()),
            collision_rate=float(outcomes.collision.mean()),
            loss=loss,
            steps=int(outcomes.steps.max()),
            teacher_share=1.0 if by_teacher else 0.0,
        )
        if config.checkpoint_every_episodes and (episode + 1) % config.checkpoint_every_episodes == 0:
            record.checkpoint(row, network)
        record.add(row, (flights[0].tracks, flights[0].present))
        bar.set_postfix(data=len(x), loss=f"{loss:.3f}", success=f"{row.success_rate:.3f}")
    return record.finish(network, env_steps, updates)


def thin_starts(
    scenario: Scenario,
    actions: ActionSet,
    protection: ProtectedVolume,
    clearance: float,
    count: int,
    rng: np.random.Generator,
    attempts: int = 50,
) -> Encounters:
    """The first ``count`` encounters drawn from ``scenario`` with ``rng`` whose first state has no
    plan "hold an action, then fly straight" keeping ``clearance`` (in volumes); refuses a scenario
    that yields too few in ``attempts`` draws of ``8 * count``."""
    found: list[Encounters] = []
    missing = count
    for _ in range(attempts):
        candidates = scenario.sample(rng, 8 * count)
        sim = EncounterSimulator(scenario, len(candidates), actions, protection=protection)
        sim.load(candidates)
        thin = np.nonzero(best_hold_separation(Situation.of(sim)) < clearance)[0][:missing]
        found.append(candidates.take(thin))
        missing -= len(thin)
        if not missing:
            return Encounters.concatenate(found)
    raise ValueError(
        f"thin_start_encounters: {count - missing} of {count} encounters found in {attempts * 8 * count} "
        f"draws start without a plan keeping {clearance:g} volumes"
    )


def _chunks(n: int, parts: int) -> list[slice]:
    """``parts`` contiguous slices covering range(n) (empty ones dropped)."""
    bounds = np.linspace(0, n, parts + 1).round().astype(int)
    return [slice(a, b) for a, b in itertools.pairwise(bounds) if b > a]
