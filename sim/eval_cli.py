"""``daa-eval``: fly controllers through the very same encounters and report the figures.

    daa-eval --policy policies/head-on --scenario head-on --encounters 10000 --seed 0 --json
    daa-eval --controller geometric --encounters-file encounters.json
    daa-eval --policy policies/head-on --compare straight,geometric,oracle,policy --plot compare.png
    daa-eval --scenario random-3d --protection f3442 --compare straight,geometric,oracle,policy
    daa-eval --scenario random --compare geometric,policy,policy:policies/general-imitation

Encounters are ``--encounters`` draws of ``--scenario`` with ``numpy.random.default_rng(--seed)``,
or every encounter of ``--encounters-file``; a random scenario draws its conflicts inside the
``--protection`` volume, which every flight is judged on (NMAC reported beside it). When a policy
is given, every controller flies the policy's action set (otherwise the paper's, or
``--vertical`` adds climb and descend); a ``--compare`` entry ``policy:DIR`` flies the policy in
DIR beside it, so two policies are measured on the same encounters. The policy controller without
``--policy`` flies the shipped policy for the volume, as ``daa-service`` does; a policy trained for
a smaller volume than asked is refused unless ``--allow-smaller-policy``. User errors print one
line and exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from daa_service.core.actions import ActionSet, VerticalActions
from daa_service.core.protection import (
    ProtectedVolume,
    ProtectionError,
    resolve_protection,
    smaller_volume_problem,
)
from daa_service.policy import Policy, PolicyError, load_policy
from sim.controllers import CONTROLLER_NAMES, ControllerError, PolicyController, make_controller
from sim.encounter_model import cli as encounter_model_cli
from sim.encounter_model.files import has_trajectories
from sim.evaluate import EvaluationReport, Outcomes, encounter_tracks, evaluate_outcomes, sample_encounters
from sim.scenarios import (
    SCENARIO_NAMES,
    Encounters,
    Scenario,
    ScenarioError,
    for_protection,
    load_encounter_file,
    make_scenario,
)

DEFAULT_PLOT = "daa-eval-compare.png"
USER_ERRORS = (ScenarioError, PolicyError, ControllerError, ProtectionError, *encounter_model_cli.USER_ERRORS)
"""Errors that are the user's: one line, exit status 2."""
EXIT_USAGE = 2


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


POLICY_PREFIX = "policy:"
"""A --compare entry ``policy:DIR`` flies the policy in DIR beside ``--policy``."""


def _names_a_policy(name: str) -> bool:
    return name.startswith(POLICY_PREFIX) and len(name) > len(POLICY_PREFIX)


def _controller_list(text: str) -> list[str]:
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in CONTROLLER_NAMES and not _names_a_policy(name)]
    if unknown or not names:
        raise argparse.ArgumentTypeError(
            f"unknown controller {', '.join(unknown) or '(none)'} (choose from {', '.join(CONTROLLER_NAMES)})"
        )
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError("a controller is listed twice")
    return names


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="daa-eval",
        description="Evaluate detect-and-avoid controllers on the same encounters.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--controller", choices=CONTROLLER_NAMES, default="policy", help="What flies.")
    parser.add_argument(
        "--policy", type=Path, help="Policy directory (default: the shipped policy for --protection)."
    )
    parser.add_argument(
        "--protection",
        help="Protected volume: paper, nmac, f3442, do365 or a JSON/TOML file "
        "(default: nmac for random-3d, else paper).",
    )
    parser.add_argument(
        "--allow-smaller-policy", action="store_true", help="Fly a policy trained for a smaller volume."
    )
    parser.add_argument(
        "--vertical",
        type=_non_negative,
        metavar="RATE_MPS",
        help="Without a policy: add climb and descend at this rate (floor 10 m, ceiling 120 m).",
    )
    source = parser.add_mutually_exclusive_group()
    source.add_argument(
        "--scenario", choices=SCENARIO_NAMES[:-1], help="Scenario to sample (default head-on)."
    )
    source.add_argument("--encounters-file", type=Path, help="Evaluate every encounter of this JSON file.")
    parser.add_argument("--encounters", type=_positive_int, help="Encounters to sample (default 10000).")
    parser.add_argument("--seed", type=int, help="Seed of the encounter sample (default 0).")
    parser.add_argument(
        "--compare", type=_controller_list, help="Comma-separated controllers to run on the same encounters."
    )
    parser.add_argument("--plot", type=Path, help=f"PNG of a --compare run (default {DEFAULT_PLOT}).")
    parser.add_argument(
        "--tracks", type=Path, help="PNG of the tracks every controller flies in one encounter."
    )
    parser.add_argument(
        "--track-encounter", type=int, default=0, help="Index of the encounter --tracks draws."
    )
    parser.add_argument("--json", action="store_true", help="Print one JSON object instead of a table.")
    parser.add_argument(
        "--recovery-s", type=_non_negative, default=30.0, help="Seconds flown on after the conflict resolves."
    )
    parser.add_argument(
        "--course-tolerance-deg", type=_non_negative, default=5.0, help="Heading error counted as on course."
    )
    parser.add_argument("--batch-size", type=_positive_int, default=10_000, help="Encounters per simulator.")
    encounter_model_cli.add_arguments(parser)
    return parser


def _encounters(
    args: argparse.Namespace, parser: argparse.ArgumentParser, volume: ProtectedVolume
) -> tuple[Scenario, Encounters]:
    if args.encounters_file is not None:
        if args.encounters is not None or args.seed is not None:
            parser.error(
                "--encounters and --seed sample a --scenario; an --encounters-file is evaluated whole"
            )
        scenario = load_encounter_file(args.encounters_file)
        return scenario, scenario.all_encounters()
    scenario = for_protection(make_scenario(args.scenario or "head-on"), volume)
    return scenario, sample_encounters(scenario, args.encounters or 10_000, args.seed or 0)


def _protection(args: argparse.Namespace) -> ProtectedVolume:
    default = "nmac" if args.scenario == "random-3d" else "paper"
    return resolve_protection(args.protection or default)


_COLUMNS = (
    ("collisions", lambda r: f"{r.collisions}"),
    ("collision rate (95% CI)", lambda r: _rate(r)),
    ("NMAC", lambda r: f"{100 * r.nmac_rate:.2f}%"),
    ("violation", lambda r: f"{100 * r.violation_rate:.2f}%"),
    ("min sep p1 / p50 (m)", lambda r: f"{r.min_separation_m.p1:.1f} / {r.min_separation_m.p50:.1f}"),
    ("path stretch", lambda r: f"{r.mean_path_stretch:.4f}"),
    ("heading dev (deg)", lambda r: f"{r.mean_heading_deviation_deg:.2f}"),
    ("manoeuvres", lambda r: f"{r.mean_manoeuvres:.2f}"),
    ("success", lambda r: f"{100 * r.success_rate:.2f}%"),
    ("back on course", lambda r: f"{100 * r.back_on_course_rate:.2f}%"),
    ("cross-track (m)", lambda r: f"{r.mean_final_cross_track_m:.1f}"),
    ("seconds", lambda r: f"{r.seconds:.2f}"),
)


def _rate(report: EvaluationReport) -> str:
    low, high = report.collision_rate_ci95
    return f"{100 * report.collision_rate:.2f}% [{100 * low:.2f}, {100 * high:.2f}]"


def markdown_table(reports: list[EvaluationReport]) -> str:
    """One Markdown row per controller."""
    header = ["controller", *(name for name, _ in _COLUMNS)]
    rows = [[r.controller, *(cell(r) for _, cell in _COLUMNS)] for r in reports]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join([*lines, *("| " + " | ".join(row) + " |" for row in rows)])


def readable_table(report: EvaluationReport) -> str:
    """One figure per line, for a single controller."""
    lines = [
        ("controller", report.controller),
        ("scenario", report.scenario),
        ("protection", report.protection),
        ("encounters", f"{report.encounters}" + ("" if report.seed is None else f" (seed {report.seed})")),
        *((name, cell(report)) for name, cell in _COLUMNS),
        (
            "after resolution",
            f"{report.recovery_s:g} s flown on, on course = within {report.course_tolerance_deg:g} deg",
        ),
    ]
    width = max(len(name) for name, _ in lines)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in lines)


def save_comparison_plot(
    path: Path, results: list[tuple[EvaluationReport, Outcomes]], collision_distance_m: float
) -> Path:
    """Bars of collision rate (with the Wilson interval) and the distribution of minimum separation."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.5), dpi=100)
    bars, spread = fig.subplots(1, 2)
    names = [report.controller for report, _ in results]
    rates = np.array([100 * report.collision_rate for report, _ in results])
    ci = np.array([[100 * v for v in report.collision_rate_ci95] for report, _ in results])
    drawn = bars.bar(names, rates, yerr=[rates - ci[:, 0], ci[:, 1] - rates], capsize=4, color="tab:red")
    bars.bar_label(drawn, labels=[f"{report.collisions}" for report, _ in results], padding=3)
    bars.set_ylim(0, max(1.0, 1.15 * ci[:, 1].max()))
    bars.set_ylabel("collision rate (%), 95% Wilson interval; label: collisions")
    bars.set_title(f"{results[0][0].scenario}: {results[0][0].encounters} encounters")
    for report, outcomes in results:
        values = np.sort(outcomes.min_separation_m)
        spread.step(
            values, np.arange(1, len(values) + 1) / len(values), where="post", label=report.controller
        )
    spread.axvline(collision_distance_m, color="black", ls="--", lw=1, label="collision distance")
    spread.set_xscale("log")
    spread.set_xlabel("minimum separation (m)")
    spread.set_ylabel("fraction of encounters ≤ x")
    spread.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path)
    return path


def _controller(name: str, policy: Policy | None, args: argparse.Namespace, volume):
    """The controller a --compare entry names; ``policy:DIR`` is the policy in DIR, checked as --policy is."""
    if not name.startswith(POLICY_PREFIX):
        return make_controller(name, policy)
    directory = Path(name[len(POLICY_PREFIX) :])
    other = load_checked_policy(args, volume, directory)
    if policy is not None and other.actions != policy.actions:
        raise PolicyError(f"policy {directory}: its actions differ from --policy's ({policy.actions})")
    controller = PolicyController(other, label=f"policy {directory}")
    controller.name = name
    return controller


def _default_policy(args: argparse.Namespace, names: list[str], volume) -> None:
    """Without ``--policy``, the policy controller flies the shipped policy for the volume."""
    if {"policy", "service"} & set(names) and args.policy is None:
        from daa_service.cli import StartupError, shipped_policy

        try:
            args.policy = shipped_policy(args.protection or volume.name)
        except StartupError as error:
            raise PolicyError(f"{error} (or choose --controller straight|geometric|oracle)") from None


def load_checked_policy(args: argparse.Namespace, volume, path: Path | None = None) -> Policy:
    """``--policy`` (or ``path``), refused if it was made for a smaller volume (unless
    ``--allow-smaller-policy``)."""
    path = path or args.policy
    policy = load_policy(path)
    problem = smaller_volume_problem(policy.metadata.protection, volume)
    if problem is not None and not args.allow_smaller_policy:
        raise PolicyError(f"policy {path}: {problem} (--allow-smaller-policy)")
    return policy


def _encounter_model_run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int | None:
    """Hand ``--encounter-model`` runs and trajectory files to :mod:`sim.encounter_model.cli`."""
    scenario = None
    if args.encounter_model is not None:
        if args.scenario is not None or args.encounters_file is not None:
            parser.error("--encounter-model samples its own encounters; drop --scenario/--encounters-file")
    elif args.encounters_file is not None:
        scenario = load_encounter_file(args.encounters_file)
        if not has_trajectories(scenario):
            return None
    else:
        return None
    volume = resolve_protection(args.protection or encounter_model_cli.DEFAULT_PROTECTION)
    names = args.compare or [args.controller]
    _default_policy(args, names, volume)
    if args.policy is not None and {"policy", "service"} & set(names):
        load_checked_policy(args, volume)
    return encounter_model_cli.run(args, parser, scenario)


def run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    handled = _encounter_model_run(args, parser)
    if handled is not None:
        return handled
    names = args.compare or [args.controller]
    volume = _protection(args)
    _default_policy(args, names, volume)
    if args.policy is not None and args.vertical is not None:
        parser.error("--vertical sets the action set of a run without a policy; a policy brings its own")
    if args.plot is not None and args.compare is None:
        parser.error("--plot draws a --compare run")
    plot = args.plot or Path(DEFAULT_PLOT)
    for flag, path in (("--plot", plot if args.compare else None), ("--tracks", args.tracks)):
        if path is not None and not path.parent.is_dir():
            parser.error(f"{flag} {path}: the directory {path.parent} does not exist")
    scenario, encounters = _encounters(args, parser, volume)
    if args.tracks is not None and not 0 <= args.track_encounter < len(encounters):
        parser.error(f"--track-encounter {args.track_encounter}: there are {len(encounters)} encounters")
    policy: Policy | None = None
    actions = ActionSet()
    if args.vertical:
        actions = ActionSet(vertical=VerticalActions(speeds_mps=(-args.vertical, 0.0, args.vertical)))
    if args.policy is not None:
        policy = load_checked_policy(args, volume)
        actions = policy.actions
    results = []
    for name in names:
        controller = _controller(name, policy, args, volume)
        results.append(
            evaluate_outcomes(
                controller,
                scenario,
                encounters=encounters,
                actions=actions,
                batch_size=args.batch_size,
                recovery_s=args.recovery_s,
                course_tolerance_deg=args.course_tolerance_deg,
                progress=True,
                protection=volume,
            )
        )
    if args.tracks is not None:
        chosen = encounters.take(slice(args.track_encounter, args.track_encounter + 1))
        panels = [
            (
                f"{name}: encounter {args.track_encounter}",
                scenario,
                *encounter_tracks(
                    _controller(name, policy, args, volume),
                    scenario,
                    chosen,
                    actions,
                    args.recovery_s,
                    volume,
                ),
            )
            for name in names
        ]
        from sim.plots import save_tracks_figure  # matplotlib only when a picture is asked for

        save_tracks_figure(args.tracks, panels)
        print(f"daa-eval: tracks written to {args.tracks}", file=sys.stderr)
    seed = None if args.encounters_file else (args.seed or 0)
    reports = [report.model_copy(update={"seed": seed}) for report, _ in results]
    if args.compare is not None:
        save_comparison_plot(plot, results, volume.horizontal_m)
        print(f"daa-eval: plot written to {plot}", file=sys.stderr)
    if args.json:
        if args.compare is None:
            print(reports[0].model_dump_json())
        else:
            by_name = {r.controller: json.loads(r.model_dump_json()) for r in reports}
            shared = {
                "scenario": scenario.name,
                "protection": volume.name,
                "encounters": len(encounters),
                "seed": seed,
            }
            print(json.dumps({**shared, "controllers": by_name}))
    else:
        print(markdown_table(reports) if args.compare is not None else readable_table(reports[0]))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return run(args, parser)
    except (
        ScenarioError,
        PolicyError,
        ControllerError,
        ProtectionError,
        *encounter_model_cli.USER_ERRORS,
    ) as error:
        print(f"daa-eval: error: {error}", file=sys.stderr)
    except OSError as error:
        print(f"daa-eval: error: {error.filename or ''}: {error.strerror or error}", file=sys.stderr)
    return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
