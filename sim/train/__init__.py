"""``daa-train``: the paper's DQN on the batched encounter simulator.

* :mod:`sim.train.config` — :class:`TrainConfig`, the one typed configuration (TOML + flags);
* :mod:`sim.train.dqn` — the algorithm apart from the network: ε schedule, replay memory,
  TD target (with Double DQN), target update, the learner's gradient step;
* :mod:`sim.train.loop` — :func:`train`, the episode loop over one batched simulator;
* :mod:`sim.train.report` — metrics.csv, plots, convergence, the policy's metadata;
* :mod:`sim.train.run` and :mod:`sim.train.cli` — the complete run and the command line;
* :mod:`sim.train.reproduce` — the paper's 5-seed table.
"""

from sim.train.config import ConfigError, TrainConfig, build_config
from sim.train.loop import TrainResult, train

__all__ = ["ConfigError", "TrainConfig", "TrainResult", "build_config", "train"]
