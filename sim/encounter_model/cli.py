"""``daa-eval --encounter-model NAME``: the field's figures on encounter-model samples.

    daa-eval --encounter-model fwse --encounters 10000 --seed 0 --protection nmac \\
        --compare straight,ap-avoidance,geometric,oracle,policy --policy DIR --json
    daa-eval --encounter-model rotorcraft --encounters 100000 --workers 2 --encounters-out enc.json
    daa-eval --encounters-file enc.json --compare straight,geometric      # replay a sample

The options are added to ``daa-eval``'s parser by :func:`add_arguments`; ``daa-eval`` hands the
run here when ``--encounter-model`` is given or the ``--encounters-file`` holds trajectories.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from sim.encounter_model.distributed import RayUnavailable, run_blocks_on_ray
from sim.encounter_model.figures import SafetyFigures
from sim.encounter_model.files import paired_from_file, write_encounter_file
from sim.encounter_model.model import ModelFileError, load_model
from sim.encounter_model.run import (
    FLOWN_HERE,
    POLICY_CONTROLLERS,
    UNEQUIPPED,
    BlockFlyer,
    ModelRun,
    combine,
    run_blocks_here,
)
from sim.encounter_model.sampler import SamplingError
from sim.encounter_model.sensor import AdsbSensorModel
from sim.scenarios import FileScenario

DEFAULT_PLOT = "daa-eval-encounter-model.png"
USER_ERRORS = (ModelFileError, RayUnavailable, SamplingError)
"""Errors that are the user's input: ``daa-eval`` prints them in one line and exits 2."""
WELL_CLEAR = "f3442"
DEFAULT_PROTECTION = "nmac"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The encounter-model options of ``daa-eval``."""
    group = parser.add_argument_group("encounter model (MIT Lincoln Laboratory uncorrelated model)")
    group.add_argument(
        "--encounter-model", metavar="NAME", help="fwse, fwme, rotorcraft, or a model parameter file."
    )
    group.add_argument("--encounters-out", type=Path, help="Write the sampled encounters to this file.")
    group.add_argument(
        "--sensor", choices=("adsb", "perfect"), default="adsb", help="ADS-B errors, or the true traffic."
    )
    group.add_argument(
        "--ray", nargs="?", const="", metavar="ADDRESS", help="Shard on Ray (a cluster's address, or local)."
    )
    group.add_argument("--workers", type=int, help="Local Ray workers (implies --ray).")
    group.add_argument(
        "--driver-idle",
        action="store_true",
        help="On Ray, leave every block to the workers (by default this process flies some as Ray starts).",
    )
    group.add_argument(
        "--block-size", type=int, default=1000, help="Encounters per shard (the unit of work)."
    )
    if "--protection" not in parser._option_string_actions:
        group.add_argument(
            "--protection", default=None, help="Protected volume: paper, nmac, f3442, do365, FILE."
        )


def _volumes(name: str | None):
    from daa_service.core.protection import NMAC, PRESETS, resolve_protection

    return resolve_protection(name or DEFAULT_PROTECTION), PRESETS[WELL_CLEAR], NMAC


def _table(figures: list[SafetyFigures]) -> str:
    def pct(value: float | None) -> str:
        return "–" if value is None else f"{100 * value:.3f}%"

    def ratio(value: float | None, ci: tuple[float | None, float | None]) -> str:
        if value is None:
            return "–"
        low, high = ("–" if v is None else f"{v:.3f}" for v in ci)
        return f"{value:.3f} [{low}, {high}]"

    header = (
        "| controller | NMACs | P(NMAC) (95% CI) | risk ratio (95% CI) | P(LoWC) | LoWC ratio (95% CI) | "
        "alert rate | nuisance alerts | alert→CPA median (s) |"
    )
    lines = [header, "|" + "---|" * 9]
    for f in figures:
        lead = "–" if f.alert_to_cpa_s_median is None else f"{f.alert_to_cpa_s_median:.1f}"
        cells = [
            f.controller,
            f"{f.nmacs}",
            f"{pct(f.p_nmac)} [{pct(f.p_nmac_ci[0])}, {pct(f.p_nmac_ci[1])}]",
            ratio(f.risk_ratio, f.risk_ratio_ci),
            pct(f.p_lowc),
            ratio(f.lowc_ratio, f.lowc_ratio_ci),
            pct(f.alert_rate),
            pct(f.nuisance_alert_rate),
            lead,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def save_plot(path: Path, figures: list[SafetyFigures], title: str) -> Path:
    """Risk ratio and loss-of-well-clear ratio with their intervals, and the alert rates."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.5), dpi=100)
    risk, alerts = fig.subplots(1, 2)
    names = [f.controller for f in figures]
    x = np.arange(len(names))
    for offset, label, values, cis in (
        (-0.2, "risk ratio (NMAC)", [f.risk_ratio for f in figures], [f.risk_ratio_ci for f in figures]),
        (0.2, "LoWC ratio", [f.lowc_ratio for f in figures], [f.lowc_ratio_ci for f in figures]),
    ):
        v = np.array([np.nan if a is None else a for a in values])
        low = np.array([np.nan if c[0] is None else c[0] for c in cis])
        high = np.array([np.nan if c[1] is None else c[1] for c in cis])
        risk.bar(x + offset, v, 0.4, yerr=[v - low, high - v], capsize=4, label=label)
    risk.axhline(1.0, color="black", lw=1, ls="--")
    risk.set_xticks(x, names)
    risk.set_ylabel("ratio to unequipped (95% bootstrap interval)")
    risk.set_title(title)
    risk.legend(fontsize="small")
    alerts.bar(x - 0.2, [100 * f.alert_rate for f in figures], 0.4, label="alert rate")
    alerts.bar(x + 0.2, [100 * (f.nuisance_alert_rate or 0.0) for f in figures], 0.4, label="nuisance alerts")
    alerts.set_xticks(x, names)
    alerts.set_ylabel("% of encounters (weighted)")
    alerts.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path)
    return path


def run(
    args: argparse.Namespace, parser: argparse.ArgumentParser, scenario: FileScenario | None = None
) -> int:
    """An encounter-model run (or a trajectory file's replay) from ``daa-eval``'s arguments."""
    names = list(dict.fromkeys(args.compare or [args.controller]))
    if set(POLICY_CONTROLLERS) & set(names) and args.policy is None:
        parser.error("the policy and service controllers need --policy DIR")
    if args.block_size < 1:
        parser.error("--block-size must be at least 1")
    if args.workers is not None and args.workers < 1:
        parser.error("--workers must be at least 1")
    volume, well_clear, nmac = _volumes(args.protection)
    sensor = None if args.sensor == "perfect" else AdsbSensorModel()
    given = None
    if scenario is None:
        load_model(args.encounter_model)  # a bad model name or file fails here, in one line
        model, count = args.encounter_model, args.encounters or 10_000
    else:
        given = paired_from_file(scenario)
        model, count = "encounters-file", len(given)
    model_run = ModelRun(
        model=model,
        encounters=count,
        seed=args.seed or 0,
        block_size=args.block_size,
        controllers=tuple(names),
        policy=None if args.policy is None else str(args.policy),
        sensor=sensor,
    )
    flyer = BlockFlyer(volume, well_clear, nmac, given, keep_encounters=args.encounters_out is not None)
    if args.ray is not None or args.workers is not None:
        address, driver_flies = args.ray or None, not args.driver_idle
        results = run_blocks_on_ray(model_run, flyer, address, args.workers, driver_flies)
    else:
        results = run_blocks_here(model_run, flyer)
    encounters, figures = combine(model_run, results)
    if encounters is not None:
        write_encounter_file(args.encounters_out, encounters, volume.horizontal_m)
        print(f"daa-eval: encounters written to {args.encounters_out}", file=sys.stderr)
    title = f"{model}: {count} encounters, seed {model_run.seed}, {volume.name}"
    if args.compare is not None:
        plot = args.plot or Path(DEFAULT_PLOT)
        save_plot(plot, figures, title)
        print(f"daa-eval: plot written to {plot}", file=sys.stderr)
    if args.json:
        shared = {
            "scenario": f"encounter-model {model}",
            "encounters": count,
            "seed": model_run.seed,
            "protection": volume.name,
            "unequipped": UNEQUIPPED,
            "blocks_flown_here": sum(r.flown_by == FLOWN_HERE for r in results),
        }
        by_name = {f.controller: json.loads(f.model_dump_json()) for f in figures}
        print(json.dumps({**shared, "controllers": by_name}))
    else:
        print(title)
        print(_table(figures))
    return 0
