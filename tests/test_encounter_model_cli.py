"""``daa-eval --encounter-model``: the table and JSON, replay from ``--encounters-out``, Ray agreeing."""

from __future__ import annotations

import dataclasses
import importlib.util
import json

import numpy as np
import pytest

from daa_service.core.protection import NMAC, PRESETS
from sim.encounter_model.run import FLOWN_HERE, BlockFlyer, ModelRun, run_blocks_here
from sim.eval_cli import main

KEYS = {"risk_ratio", "risk_ratio_ci", "lowc_ratio", "alert_rate", "nuisance_alert_rate", "nmac_rate"}


def run_json(capsys, *args: str) -> dict:
    assert main([*args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def without_timing(result: dict) -> dict:
    for figures in result["controllers"].values():
        figures.pop("seconds")
    return result


def test_compare_reports_the_fields_figures(capsys, tmp_path):
    out = tmp_path / "enc.json"
    result = run_json(
        capsys,
        "--encounter-model", "fwse", "--encounters", "40", "--block-size", "25", "--seed", "3",
        "--protection", "nmac", "--compare", "straight,ap-avoidance,geometric,policy",
        "--policy", "policies/general", "--allow-smaller-policy",
        "--plot", str(tmp_path / "plot.png"), "--encounters-out", str(out),
    )  # fmt: skip
    assert result["encounters"] == 40 and result["protection"] == "nmac"
    controllers = result["controllers"]
    assert list(controllers) == ["straight", "ap-avoidance", "geometric", "policy"]
    for figures in controllers.values():
        assert set(figures) >= KEYS
    straight = controllers["straight"]
    if straight["nmacs"]:
        assert straight["risk_ratio"] == 1.0 and straight["alert_rate"] == 0.0
    assert (tmp_path / "plot.png").stat().st_size > 0

    # The written encounters replay to the same figures (same seed and blocks: same sensor errors).
    replay = run_json(
        capsys,
        "--encounters-file", str(out), "--seed", "3", "--block-size", "25", "--protection", "nmac",
        "--compare", "straight,ap-avoidance,geometric", "--plot", str(tmp_path / "replay.png"),
    )  # fmt: skip
    original, replayed = without_timing(result)["controllers"], without_timing(replay)["controllers"]
    for name, figures in replayed.items():
        assert figures == original[name]


def test_a_policy_made_for_a_smaller_volume_is_refused(capsys):
    args = [
        "--encounter-model",
        "fwse",
        "--encounters",
        "5",
        "--protection",
        "nmac",
        "--policy",
        "policies/general",
    ]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--allow-smaller-policy" in err[0]


def test_a_bad_model_is_one_line_and_exit_2(capsys, tmp_path):
    assert main(["--encounter-model", str(tmp_path / "nope.txt"), "--controller", "straight"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "neither a shipped model" in err[0]


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="Ray is the optional [ray] extra")
def test_ray_with_two_workers_gives_the_single_process_table(capsys, tmp_path):
    """The same table on two Ray workers as in one process; and blocks shared between the driver (it
    flies blocks until Ray returns one) and Ray are the single process's, whoever flies them."""
    from sim.encounter_model.distributed import ray_session, run_blocks_on_ray

    common = (
        "--encounter-model", "rotorcraft", "--encounters", "40", "--block-size", "10", "--seed", "1",
        "--protection", "f3442", "--compare", "straight,ap-avoidance,geometric",
    )  # fmt: skip
    single = run_json(capsys, *common, "--plot", str(tmp_path / "a.png"))
    run = ModelRun(model="fwse", encounters=48, seed=2, block_size=2, controllers=("ap-avoidance",))
    flyer = BlockFlyer(NMAC, PRESETS["f3442"], NMAC)
    with ray_session(workers=2):  # one Ray start for both
        plot = str(tmp_path / "b.png")
        on_ray = run_json(capsys, *common, "--workers", "2", "--driver-idle", "--plot", plot)
        shared = run_blocks_on_ray(run, flyer, workers=2)
    assert on_ray.pop("blocks_flown_here") == 0 and single.pop("blocks_flown_here") == 4
    assert without_timing(single) == without_timing(on_ray)
    assert all(r.encounters is None for r in shared)  # trajectories stay with the workers unless asked for
    flown_by = {r.flown_by for r in shared}
    assert FLOWN_HERE in flown_by and flown_by - {FLOWN_HERE}  # the driver flew some, Ray the others
    for here, there in zip(run_blocks_here(run, flyer), shared, strict=True):
        for name, outcome in here.outcomes.items():
            for field in dataclasses.fields(outcome):
                mine, theirs = getattr(outcome, field.name), getattr(there.outcomes[name], field.name)
                assert np.array_equal(mine, theirs, equal_nan=True), (name, field.name)
