"""``daa-train``: train the DQN from a TOML config and flags, write the run and the policy.

Every top-level scalar field of :class:`TrainConfig` is a flag (``--learning-rate 0.0005``,
``--double-dqn``); nested tables are set with ``--set reward.collision=-100`` or in the TOML
file. Values are parsed as TOML values (numbers, booleans, ``[200, 100]``), else taken as text.
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from typing import Any, get_args

from pydantic import BaseModel
from pydantic.fields import FieldInfo

from sim.train.config import ConfigError, TrainConfig, build_config, read_toml


def _is_table(annotation: Any) -> bool:
    """Whether a field holds a model (a TOML table): set with ``--set`` or in the file."""
    if isinstance(annotation, type):
        return issubclass(annotation, BaseModel)
    return any(_is_table(arg) for arg in get_args(annotation))


FLAGS = [name for name, field in TrainConfig.model_fields.items() if not _is_table(field.annotation)]
"""Fields given as ``--flag``; the others (scenario, observation, actions, reward, ...) are tables."""


def _value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _is_bool(field: FieldInfo) -> bool:
    return field.annotation is bool


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="daa-train",
        description="Train the paper's DQN on an encounter scenario and save the policy.",
        epilog="Example: daa-train --scenario head-on --seed 1 --out runs/h2h",
    )
    p.add_argument("--config", metavar="FILE.toml", help="TOML file with TrainConfig fields.")
    p.add_argument("--scenario", help="Scenario name: head-on, head-on-crossing, random or file.")
    for name in FLAGS:
        field = TrainConfig.model_fields[name]
        flag = "--" + name.replace("_", "-")
        if _is_bool(field):
            p.add_argument(
                flag, dest=name, action=argparse.BooleanOptionalAction, default=None, help=field.description
            )
        else:
            p.add_argument(flag, dest=name, type=_value, default=None, metavar="V", help=field.description)
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="Set a (nested) field, e.g. reward.course_cost_per_rad=0.1 or scenario.max_intruders_k=2.",
    )
    p.add_argument("--no-progress", action="store_true", help="Hide the progress bar.")
    return p


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The validated config: TOML file, then flags, then ``--set`` pairs."""
    base = read_toml(args.config) if args.config else {}
    overrides: dict[str, Any] = {}
    if args.scenario is not None:
        overrides["scenario"] = args.scenario
    for name in FLAGS:
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    overrides.update(set_pairs(args.set))
    return build_config(base, **overrides)


def set_pairs(pairs: list[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` pairs as dotted-key overrides; raise :class:`ConfigError` on a bad pair."""
    overrides = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {pair!r}: expected KEY=VALUE")
        overrides[key.strip()] = _value(text.strip())
    return overrides


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        config = config_from_args(args)
    except ConfigError as error:
        print(f"daa-train: {error}", file=sys.stderr)
        return 2
    try:  # before training, not after it
        for directory in (config.output_dir, config.policy_path):
            directory.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        print(f"daa-train: cannot create {error.filename}: {error.strerror}", file=sys.stderr)
        return 2
    from sim.train.run import run  # torch and the simulator only once the config is valid

    try:
        report = run(config, progress=not args.no_progress)
    except ConfigError as error:  # found only once training starts (e.g. a mismatched init_policy)
        print(f"daa-train: {error}", file=sys.stderr)
        return 2
    print(
        json.dumps(
            {
                "out": str(config.output_dir),
                "policy": str(config.policy_path),
                **report["summary"],
                "evaluation": report["evaluation"],
            },
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
