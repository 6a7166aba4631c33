"""The trainer's configuration: one typed pydantic model, read from TOML and overridden by flags.

Defaults are the paper's protocol (Table I and §IV) where the paper states a value; the values
it leaves unstated are chosen here and say so in their description.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from daa_service.core.actions import ActionSet
from daa_service.core.observation import ObservationSpec, VolumeStateSpec
from daa_service.core.protection import ProtectedVolume, resolve_protection
from daa_service.core.validation import describe_validation_error
from daa_service.policy.network import PAPER_HIDDEN_LAYERS
from sim.scenarios import SCENARIO_NAMES, HeadOnScenario, Scenario, for_protection
from sim.simulator import RewardConfig
from sim.train.demonstrations import DemonstrationConfig
from sim.train.shaping import ShapingConfig


class ConfigError(ValueError):
    """A configuration that cannot be used; the message is meant for the user."""


class ImitationConfig(BaseModel):
    """The teacher and the supervised fit of DAgger (:mod:`sim.train.imitation`)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    teacher: Literal["oracle-replanning", "oracle-teacher"] = Field(
        default="oracle-replanning",
        description="The planner that labels every state (oracle-teacher: compiled, no beam search).",
    )
    clearance_m: float = Field(
        default=80.0,
        gt=0,
        description="Range the teacher's plans keep from every intruder, metres (the volume scaled alike).",
    )
    teacher_episodes: int = Field(
        default=1, ge=0, description="First episodes flown by the teacher; the network flies the rest."
    )
    epochs: int = Field(default=12, ge=1, description="Passes over the whole data set after each episode.")
    recovery_s: float = Field(
        default=30.0, ge=0, description="Seconds flown (and labelled) after each encounter is resolved."
    )
    workers: int = Field(default=1, ge=1, description="Processes that fly and label the encounters.")
    conflict_weight: float = Field(
        default=1.0,
        gt=0,
        description="Loss weight of the states where straight flight would not keep the clearance "
        "(the teacher must manoeuvre); every other state weighs 1.",
    )
    regret_weight: float = Field(
        default=0.0,
        ge=0,
        description="Weight of the network's expected regret beside the cross-entropy: its action "
        "probabilities times how much less separation (volumes, capped at the clearance) the best "
        "plan starting with each action keeps than the best plan (needs teacher oracle-teacher; 0: "
        "cross-entropy only).",
    )
    thin_margin_weight: float | None = Field(
        default=None,
        gt=0,
        description="Loss weight of the states where no plan of the teacher keeps the clearance, the "
        "thinnest margins, instead of conflict_weight (needs teacher oracle-teacher; unset: "
        "conflict_weight there too).",
    )
    thin_start_encounters: int = Field(
        default=0,
        ge=0,
        description="Encounters added to every episode whose first state already has no plan of the "
        "teacher keeping the clearance (drawn from the scenario by rejection): the encounters a learner "
        "most often loses, a sixth of random-3d fitted to nmac.",
    )

    @model_validator(mode="after")
    def _plan_values_need_the_compiled_teacher(self) -> ImitationConfig:
        uses = [name for name in ("regret_weight", "thin_margin_weight") if getattr(self, name)]
        if uses and self.teacher != "oracle-teacher":
            raise ValueError(f"{', '.join(uses)} needs teacher oracle-teacher (its plan values)")
        return self


class TrainConfig(BaseModel):
    """Everything that determines a training run; the same config and seed give the same run."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    # What is learnt
    scenario: Scenario = Field(
        default_factory=HeadOnScenario,
        description="Training scenario: a name, or a table with `name` and scenario parameters.",
    )
    observation: ObservationSpec | None = Field(
        default=None,
        description="Observation spec; unset means the scenario's default (the paper's relative "
        "positions for head-on / head-on-crossing, relative_state otherwise).",
    )
    actions: ActionSet = Field(default_factory=ActionSet, description="Heading changes (deg).")
    reward: RewardConfig = Field(
        default_factory=RewardConfig, description="Episode rewards (paper: -200 / +1 / 0, no costs)."
    )
    seed: int = Field(default=0, ge=0, description="Seeds numpy and torch; same seed, same run.")
    protection: str = Field(
        default="paper",
        min_length=1,
        description="Protected volume (paper, nmac, f3442, do365 or a JSON/TOML file): the episode rules, "
        "the random scenario's conflicts and the policy's recorded volume.",
    )

    # Protocol (paper)
    episodes: int = Field(default=200, ge=1, description="Training episodes (paper: 200).")
    simulations_per_episode: int = Field(
        default=20, ge=1, description="Encounters flown together per episode (paper: 20)."
    )
    learning_rate: float = Field(default=1e-3, gt=0, description="Adam learning rate (paper: 0.001).")
    replay_capacity: int = Field(default=2500, ge=1, description="Replay memory, transitions (paper: 2500).")
    epsilon_start: float = Field(default=1.0, ge=0, le=1, description="Initial ε (paper: 1).")
    epsilon_end: float = Field(default=0.01, ge=0, le=1, description="Final ε (paper: 0.01).")
    epsilon_step_episodes: int = Field(
        default=5, ge=1, description="ε changes every this many episodes (paper: 5)."
    )
    epsilon_decay_episodes: int = Field(
        default=50,
        ge=0,
        description="Episode from which ε stays at epsilon_end (unstated; chosen 50, a quarter of the "
        "run: the paper's head-on leaves pure exploration near episode 12 and converges near 30).",
    )

    # Unstated by the paper: chosen here
    gamma: float = Field(default=0.99, ge=0, le=1, description="Discount factor (unstated; chosen 0.99).")
    batch_size: int = Field(default=64, ge=1, description="Minibatch size (unstated; chosen 64).")
    learning_starts: int = Field(
        default=256, ge=1, description="Transitions stored before the first update (unstated; chosen 256)."
    )
    train_frequency: int = Field(
        default=1,
        ge=1,
        description="Simulator steps (each adds up to simulations_per_episode transitions) between "
        "gradient updates (unstated; chosen 1).",
    )
    updates_per_train: int = Field(
        default=1, ge=1, description="Gradient updates each time training happens (unstated; chosen 1)."
    )
    target_update_period: int = Field(
        default=100, ge=1, description="Gradient updates between target-network updates (unstated; 100)."
    )
    tau: float = Field(
        default=1.0, gt=0, le=1, description="Target update weight: 1 copies, <1 is Polyak (unstated; 1)."
    )
    loss: Literal["mse", "huber"] = Field(
        default="mse", description="TD loss: squared error (the paper's eq. 9) or Huber."
    )
    double_dqn: bool = Field(default=False, description="Double DQN targets (beyond the paper).")
    collision_replay_weight: float = Field(
        default=1.0,
        ge=1,
        description="Replay the transitions of an encounter that lost separation this many times as "
        "often as the others (sim.train.dqn.ReplayBuffer; 1: uniform replay).",
    )
    replay_importance_exponent: float = Field(
        default=1.0,
        ge=0,
        le=1,
        description="Importance weights (N·P)^-exponent of the oversampled replay in the TD loss: 1 "
        "undoes the oversampling's bias, 0 keeps it (collisions priced higher).",
    )
    max_grad_norm: float | None = Field(
        default=None, gt=0, description="Clip the gradient norm to this (unset: no clipping)."
    )
    hidden_layers: tuple[int, ...] = Field(
        default=PAPER_HIDDEN_LAYERS,
        min_length=1,
        description="Hidden layer widths (paper: 200-400-400-100-10).",
    )
    activation: Literal["relu", "tanh"] = Field(default="relu", description="Activation (unstated; ReLU).")
    dueling: bool = Field(default=False, description="Dueling head (beyond the paper).")
    n_step: int = Field(
        default=1, ge=1, description="n-step returns (sim.train.nstep; 1: the one-step TD target)."
    )
    shaping: ShapingConfig | None = Field(
        default=None, description="Threat-potential reward shaping (sim.train.shaping; unset: none)."
    )
    demonstrations: DemonstrationConfig | None = Field(
        default=None, description="Learning from demonstrations (sim.train.demonstrations; unset: none)."
    )
    imitation: ImitationConfig | None = Field(
        default=None,
        description="Learn by imitating the replanning oracle (DAgger, sim.train.imitation) instead of "
        "DQN; then episodes, simulations_per_episode, learning_rate and batch_size are DAgger's and "
        "the DQN-only options do not apply (unset: DQN).",
    )
    init_policy: Path | None = Field(
        default=None,
        description="Start from this policy's weights (same network and observation; unset: random).",
    )
    init_policy_sha256: str | None = Field(
        default=None,
        pattern=r"^[0-9a-f]{64}$",
        description="Refuse an init_policy whose weights have another SHA-256 (the start a run was "
        "built from; unset: any).",
    )
    start_margin_weight: float = Field(
        default=0.0,
        ge=0,
        description="DQN with init_policy: weight of the large-margin loss (sim.train.demonstrations) "
        "towards the starting network's greedy action on every state of every minibatch, beside the "
        "TD loss, which holds the start's decisions where the TD loss does not overrule them by more "
        "than start_margin (0: none).",
    )
    start_margin: float = Field(
        default=1.0, gt=0, description="The large margin of start_margin_weight, in Q-value units."
    )
    start_margin_where_lost: bool = Field(
        default=True,
        description="Apply start_margin_weight on the transitions of encounters that lost separation too "
        "(false: there the TD loss alone decides).",
    )

    # Beyond the paper: keep the best network seen
    checkpoint_every_episodes: int = Field(
        default=0,
        ge=0,
        description="Every this many episodes once ε has reached epsilon_end (and after the last), "
        "evaluate the greedy network with sim.evaluate on checkpoint_encounters fixed encounters "
        "(seed eval_seed + 1) and save the best "
        "one (fewest collisions, then highest success rate, then largest 1st-percentile separation) "
        "instead of the last; 0: off, the last network is saved.",
    )
    checkpoint_encounters: int = Field(
        default=500, ge=1, description="Encounters of each checkpoint evaluation."
    )

    # Outputs
    out: Path | None = Field(
        default=None, description="Output directory (unset: runs/<scenario>-seed<seed>)."
    )
    policy_dir: Path | None = Field(
        default=None, description="Where to save the policy (unset: <out>/policy)."
    )
    eval_encounters: int = Field(
        default=1000, ge=0, description="Greedy evaluation encounters after training (0: none)."
    )
    eval_seed: int = Field(default=12345, ge=0, description="Seed of the evaluation encounters.")
    torch_threads: int = Field(default=1, ge=1, description="torch intra-op threads.")
    flush_denormal: bool = Field(
        default=False,
        description="Treat subnormal floats as zero in torch's CPU arithmetic (torch.set_flush_denormal): "
        "faster CPU arithmetic where values underflow (docs/training.md), slightly different numbers.",
    )

    @field_validator("scenario", mode="before")
    @classmethod
    def _scenario_by_name(cls, value: Any) -> Any:
        if isinstance(value, str):
            if value not in SCENARIO_NAMES:
                raise ValueError(f"unknown scenario {value!r} (choose from {', '.join(SCENARIO_NAMES)})")
            return {"name": value}
        if isinstance(value, dict) and "name" not in value:  # parameters alone: of the default scenario
            return {"name": HeadOnScenario().name, **value}
        return value

    @model_validator(mode="after")
    def _consistent(self) -> TrainConfig:
        # The random scenario draws its conflicts inside the volume (the config is frozen).
        object.__setattr__(self, "scenario", for_protection(self.scenario, self.volume))
        if isinstance(self.observation, VolumeStateSpec):  # in units of this volume, in this band
            object.__setattr__(self, "observation", self.observation.fitted(self.volume, self.actions))
        if self.epsilon_end > self.epsilon_start:
            raise ValueError("epsilon_end must not exceed epsilon_start")
        if self.start_margin_weight and self.init_policy is None:
            raise ValueError("start_margin_weight holds the decisions of init_policy: set init_policy")
        if self.imitation is not None:
            dqn_only = [
                name for name in ("shaping", "demonstrations", "start_margin_weight") if getattr(self, name)
            ]
            if dqn_only:
                raise ValueError(
                    f"imitation learns from its teacher; {', '.join(dqn_only)} apply to DQN only"
                )
        return self

    @property
    def algorithm(self) -> Literal["dqn", "dagger"]:
        """The algorithm the configuration names: DAgger with an ``[imitation]`` table, else the DQN."""
        return "dqn" if self.imitation is None else "dagger"

    @property
    def outputs(self) -> Literal["q_values", "logits"]:
        """What the trained network outputs: Q-values (DQN) or action logits (DAgger)."""
        return "q_values" if self.imitation is None else "logits"

    @property
    def encounters(self) -> int:
        """Training encounters the run flies (the DQN's demonstrations before the first episode included)."""
        demonstrated = self.demonstrations.pretrain_encounters if self.demonstrations else 0
        thin_starts = self.imitation.thin_start_encounters if self.imitation else 0
        return self.episodes * (self.simulations_per_episode + thin_starts) + demonstrated

    @property
    def volume(self) -> ProtectedVolume:
        """The protected volume ``protection`` names."""
        return resolve_protection(self.protection)

    @property
    def output_dir(self) -> Path:
        return self.out or Path("runs") / f"{self.scenario.name}-seed{self.seed}"

    @property
    def policy_path(self) -> Path:
        return self.policy_dir or self.output_dir / "policy"


def build_config(base: dict[str, Any] | None = None, **overrides: Any) -> TrainConfig:
    """Validate ``base`` (e.g. a TOML table) updated by ``overrides``; raise :class:`ConfigError`.

    Overrides use dotted keys for nested tables (``reward.collision``). A scenario name override
    keeps the base's scenario parameters only when it names the same scenario.
    """
    data: dict[str, Any] = _deep_copy(base or {})
    for key, value in overrides.items():
        if key == "scenario" and isinstance(value, str):
            current = data.get("scenario")
            name = current if isinstance(current, str) else (current or {}).get("name")
            if name != value:
                data["scenario"] = value
            continue
        _set_dotted(data, key, value)
    try:
        return TrainConfig.model_validate(data)
    except ValidationError as error:
        raise ConfigError(f"invalid configuration: {describe_validation_error(error)}") from None


def read_toml(path: str | Path) -> dict[str, Any]:
    """The table of a TOML config file; raise :class:`ConfigError` naming what is wrong."""
    path = Path(path)
    try:
        with path.open("rb") as file:
            return tomllib.load(file)
    except FileNotFoundError:
        raise ConfigError(f"config file {path}: no such file") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
        raise ConfigError(f"config file {path}: not valid TOML ({error})") from None


def _set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    *parents, leaf = key.split(".")
    for part in parents:
        child = data.get(part)
        if isinstance(child, str):  # a scenario given by name becomes a table
            child = {"name": child}
        if not isinstance(child, dict):
            child = {}
        data[part] = child
        data = child
    data[leaf] = value


def _deep_copy(data: dict[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, dict) else v for k, v in data.items()}
