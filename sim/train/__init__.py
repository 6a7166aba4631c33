"""``daa-train``: policies trained on the batched encounter simulator, by DQN or by DAgger imitation.

* :mod:`sim.train.config` — :class:`TrainConfig`, the one typed configuration (TOML + flags);
* :mod:`sim.train.run` — :func:`train` (the algorithm the configuration names) and the complete run;
* :mod:`sim.train.report` — the shared plumbing: :class:`TrainResult`, per-episode metrics,
  checkpoints, metrics.csv, plots, convergence, the policy directory;
* :mod:`sim.train.dqn` and :mod:`sim.train.loop` — the DQN: its parts (ε schedule, replay memory,
  TD target, learner) and its episode loop; :mod:`sim.train.nstep`, :mod:`sim.train.shaping` and
  :mod:`sim.train.demonstrations` are its options;
* :mod:`sim.train.imitation` — DAgger, imitating the replanning oracle;
* :mod:`sim.train.cli` and :mod:`sim.train.reproduce` — the command line; the paper's 5-seed table.
"""

from sim.train.config import ConfigError, TrainConfig, build_config
from sim.train.report import TrainResult
from sim.train.run import train

__all__ = ["ConfigError", "TrainConfig", "TrainResult", "build_config", "train"]
