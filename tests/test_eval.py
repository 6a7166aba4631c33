"""Evaluation figures and the daa-eval command line."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from daa_service.core.observation import RelativePositionSpec
from daa_service.policy import PolicyMetadata, save_policy
from daa_service.policy.network import NetworkSpec, QNetwork
from sim.controllers import GeometricController, StraightController
from sim.eval_cli import main
from sim.evaluate import (
    encounter_tracks,
    evaluate,
    evaluate_outcomes,
    rollout,
    sample_encounters,
    wilson_interval,
)
from sim.scenarios import Encounters, make_scenario
from sim.simulator import EncounterSimulator
from tests.support.policies import shipped_policy

torch.set_num_threads(1)
HEAD_ON = make_scenario("head-on")
ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("successes", "trials", "expected"),
    [
        (0, 10, (0.0, 0.2775)),
        (5, 10, (0.2366, 0.7634)),
        (10, 10, (0.7225, 1.0)),
        (1, 100, (0.0018, 0.0545)),
        (0, 10_000, (0.0, 0.000384)),
    ],
)
def test_wilson_interval_known_values(successes, trials, expected):
    low, high = wilson_interval(successes, trials)
    assert low == pytest.approx(expected[0], abs=5e-5)
    assert high == pytest.approx(expected[1], abs=5e-5 if trials < 10_000 else 1e-6)


class _AlwaysRight:
    """Turns right by the largest action every step."""

    name = "always-right"

    def reset(self, sim):
        pass

    def act(self, sim):
        return np.full(sim.num_encounters, int(np.argmax(sim.actions.heading_changes_deg)))


def test_figures_of_a_known_flight():
    """The intruder is behind and opening, so the conflict resolves on step 1; 3 s of recovery follow."""
    ownship = np.array([[500.0, 10.0, 500.0, 0.0]])
    intruder = np.array([[[0.0, -10.0, 500.0, 0.0]]])
    encounters = Encounters(ownship, intruder, np.ones((1, 1), dtype=bool))
    report, outcomes = evaluate_outcomes(_AlwaysRight(), HEAD_ON, encounters=encounters, recovery_s=3.0)
    headings = np.radians([10.0, 20.0, 30.0, 40.0])  # four steps flown
    assert report.encounters == 1 and report.collisions == 0 and report.success_rate == 1.0
    assert report.mean_manoeuvres == 4
    assert report.mean_heading_deviation_deg == pytest.approx(25.0)
    assert report.mean_path_stretch == pytest.approx(4 / np.cos(headings).sum() - 1)
    assert report.back_on_course_rate == 0.0 and math.isnan(outcomes.time_to_course_s[0])
    assert report.mean_final_cross_track_m == pytest.approx(10.0 * np.sin(headings).sum())


def test_a_flight_that_ends_behind_its_start_made_no_progress():
    """Eighteen right turns of 10°: the ownship ends flying back, 10 m behind where it started."""
    ownship = np.array([[500.0, 10.0, 500.0, 0.0]])
    encounters = Encounters(ownship, np.array([[[0.0, -10.0, 500.0, 0.0]]]), np.ones((1, 1), dtype=bool))
    report, outcomes = evaluate_outcomes(_AlwaysRight(), HEAD_ON, encounters=encounters, recovery_s=17.0)
    assert outcomes.along_course_m[0] == pytest.approx(-10.0)
    assert report.mean_path_stretch == math.inf
    assert json.loads(report.model_dump_json())["mean_path_stretch"] is None


def test_a_collision_in_the_recovery_flight_counts():
    """A parked intruder behind the ownship resolves at once; circling then flies into it."""
    circling, one = _AlwaysRight(), np.ones((1, 1), dtype=bool)
    ownship = np.array([[500.0, 10.0, 500.0, 0.0]])
    sim = EncounterSimulator(HEAD_ON, 1)
    sim.load(Encounters(ownship, np.array([[[5000.0, 0.0, 5000.0, 0.0]]]), one))
    for _ in range(27):  # three quarters of the circle: its west point
        sim.done[:] = False  # the far intruder resolves at once; keep circling
        sim.step(circling.act(sim))
    x, y = sim.picture().own_position[0]
    parked = Encounters(ownship, np.array([[[x, 0.0, y, 0.0]]]), one)
    report, outcomes = evaluate_outcomes(circling, HEAD_ON, encounters=parked, recovery_s=60.0)
    assert outcomes.resolved[0] and report.collisions == report.collisions_after_resolution == 1
    assert report.success_rate == 0.0 and report.back_on_course_rate == 0.0


def test_straight_in_head_on_collides_every_time():
    report = evaluate(StraightController(), HEAD_ON, 500, seed=0)
    assert report.collisions == 500 and report.collision_rate == 1.0 and report.success_rate == 0.0
    assert report.min_separation_m.p50 < 50.0
    assert report.mean_path_stretch == pytest.approx(0.0, abs=1e-9)


def test_recovery_is_measured_after_resolution():
    with_recovery = evaluate(GeometricController(), HEAD_ON, 300, seed=1, recovery_s=30.0)
    without = evaluate(GeometricController(), HEAD_ON, 300, seed=1, recovery_s=0.0)
    assert with_recovery.back_on_course_rate == 1.0  # it turns back within 30 s
    assert without.back_on_course_rate < 0.5  # at the moment of resolution it is still off course
    assert with_recovery.mean_heading_deviation_deg < without.mean_heading_deviation_deg


def test_batches_give_the_same_figures_as_one_simulator():
    whole = evaluate(GeometricController(), HEAD_ON, 250, seed=2)
    batched = evaluate(GeometricController(), HEAD_ON, 250, seed=2, batch_size=60)
    ignore = {"seconds"}
    assert whole.model_dump(exclude=ignore) == batched.model_dump(exclude=ignore)


JSON_FIELDS = {
    "encounters",
    "collisions",
    "collision_rate",
    "collision_rate_ci95",
    "min_separation_m",
    "mean_path_stretch",
    "mean_heading_deviation_deg",
    "mean_manoeuvres",
    "success_rate",
    "back_on_course_rate",
    "seconds",
}


def test_json_output(capsys):
    assert main(["--controller", "straight", "--scenario", "head-on", "--encounters", "80", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report.keys() >= JSON_FIELDS
    assert report["encounters"] == 80 and report["collisions"] == 80 and report["seed"] == 0
    assert set(report["min_separation_m"]) == {"p1", "p50"}
    low, high = report["collision_rate_ci95"]
    assert low < 1.0 == high


def test_readable_table(capsys):
    assert main(["--controller", "geometric", "--encounters", "50", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "collision rate (95% CI)" in out and "50 (seed 3)" in out


def test_compare_prints_one_markdown_table_and_writes_a_plot(tmp_path, capsys):
    plot = tmp_path / "compare.png"
    args = ["--compare", "straight,geometric,oracle", "--scenario", "head-on-crossing", "--encounters", "60"]
    assert main([*args, "--plot", str(plot)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("| controller | collisions |") and lines[1].startswith("|---|")
    rows = {line.split("|")[1].strip(): line.split("|")[2].strip() for line in lines[2:]}
    assert rows == {"straight": "60", "geometric": "0", "oracle": "0"}
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_tracks_follow_the_evaluation_flight(tmp_path, capsys):
    encounters = sample_encounters(HEAD_ON, 1, seed=4)
    own, intruders = encounter_tracks(GeometricController(), HEAD_ON, encounters)
    outcomes = rollout(GeometricController(), HEAD_ON, encounters)
    assert own.shape == (outcomes.steps[0] + 1, 2) and intruders.shape == (outcomes.steps[0] + 1, 1, 2)
    np.testing.assert_allclose(own[0], encounters.ownship[0, [0, 2]])
    ranges = np.hypot(*(intruders[:, 0] - own).T)
    assert ranges.min() == pytest.approx(outcomes.min_separation_m[0])
    tracks = tmp_path / "tracks.png"
    args = ["--compare", "straight,oracle", "--encounters", "5", "--plot", str(tmp_path / "p.png")]
    assert main([*args, "--tracks", str(tracks), "--track-encounter", "4"]) == 0
    assert tracks.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_compare_json_has_every_controller_on_the_same_encounters(tmp_path, capsys):
    args = ["--compare", "straight,oracle", "--encounters", "40", "--json", "--plot", str(tmp_path / "p.png")]
    assert main(args) == 0
    output = json.loads(capsys.readouterr().out)
    assert (output["scenario"], output["encounters"], output["seed"]) == ("head-on", 40, 0)
    reports = output["controllers"]
    assert set(reports) == {"straight", "oracle"}
    assert reports["straight"]["encounters"] == reports["oracle"]["encounters"] == 40


def test_compare_flies_a_second_policy_on_the_same_encounters(tmp_path, capsys):
    first, second = _write_policy(tmp_path / "a"), _write_policy(tmp_path / "b", seed=1)
    args = ["--policy", str(first), "--compare", f"policy,policy:{second},policy:{first}", "--json"]
    assert main([*args, "--encounters", "30", "--plot", str(tmp_path / "p.png")]) == 0
    reports = json.loads(capsys.readouterr().out)["controllers"]
    assert set(reports) == {"policy", f"policy:{second}", f"policy:{first}"}
    same = ("collisions", "min_separation_m", "mean_path_stretch")
    assert all(reports["policy"][key] == reports[f"policy:{first}"][key] for key in same)
    assert any(reports["policy"][key] != reports[f"policy:{second}"][key] for key in same)


def _write_policy(directory, dt_s=1.0, seed=0):
    spec = RelativePositionSpec(max_intruders=1)
    network_spec = NetworkSpec(input_size=spec.size, output_size=5)
    torch.manual_seed(seed)
    metadata = PolicyMetadata(observation=spec, dt_s=dt_s, network=network_spec)
    return save_policy(directory, QNetwork(network_spec), metadata)


def _encounter_file(path, dt_s=1.0):
    path.write_text(
        json.dumps(
            {
                "dt_s": dt_s,
                "encounters": [
                    {
                        "ownship": {"x": 300, "y": 500, "vx": 12, "vy": 0},
                        "intruders": [{"x": 800, "y": 500, "vx": -13, "vy": 0}],
                    },
                    {
                        "ownship": {"x": 300, "y": 500, "vx": 12, "vy": 0},
                        "intruders": [{"x": 800, "y": 900, "vx": -13, "vy": 0}],
                    },
                ],
            }
        )
    )
    return path


def test_policy_on_an_encounter_file(tmp_path, capsys):
    policy = _write_policy(tmp_path / "policy")
    file = _encounter_file(tmp_path / "encounters.json")
    assert main(["--policy", str(policy), "--encounters-file", str(file), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["controller"] == "policy" and report["encounters"] == 2 and report["seed"] is None


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "sim.eval_cli", *args]
    return subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)


def _exit_code(args: list[str]) -> int:
    try:
        return main(args)
    except SystemExit as leaving:  # argparse's usage errors
        return leaving.code


def test_bad_input_gives_one_message_and_exit_2(tmp_path, capsys):
    policy = _write_policy(tmp_path / "policy")
    tampered = _write_policy(tmp_path / "tampered")
    weights = tampered / "weights.safetensors"
    weights.write_bytes(weights.read_bytes()[:-7])
    (tmp_path / "broken.json").write_text("{not json")
    cases = {
        "unknown scenario": (["--controller", "straight", "--scenario", "nowhere"], "invalid choice"),
        "missing file": (
            ["--controller", "straight", "--encounters-file", str(tmp_path / "no.json")],
            "no such file",
        ),
        "bad file": (
            ["--controller", "straight", "--encounters-file", str(tmp_path / "broken.json")],
            "not valid JSON",
        ),
        "policy for a smaller volume": (
            ["--protection", "nmac", "--policy", str(policy)],
            "smaller than the volume asked",
        ),
        "unknown protection": (["--protection", "wide", "--encounters", "5"], "neither a preset"),
        "no policy directory": (["--policy", str(tmp_path / "none"), "--encounters", "5"], "not a directory"),
        "tampered policy": (["--policy", str(tampered), "--encounters", "5"], "SHA-256"),
        "time step": (
            ["--policy", str(policy), "--encounters-file", str(_encounter_file(tmp_path / "f.json", 0.5))],
            "every 1 s but the scenario steps every 0.5 s",
        ),
        "zero encounters": (["--controller", "straight", "--encounters", "0"], "at least 1"),
        "negative recovery": (["--controller", "straight", "--recovery-s", "-1"], ">= 0"),
        "unknown compare": (["--compare", "straight,magic"], "unknown controller magic"),
        "compare an empty policy": (["--compare", "straight,policy:"], "unknown controller policy:"),
        "compare a missing policy": (
            ["--compare", f"straight,policy:{tmp_path / 'none'}", "--encounters", "5"],
            "not a directory",
        ),
        "plot directory": (
            ["--compare", "straight", "--plot", str(tmp_path / "no" / "x.png")],
            "does not exist",
        ),
        "track index": (
            [
                "--controller",
                "straight",
                "--encounters",
                "3",
                "--tracks",
                str(tmp_path / "t.png"),
                "--track-encounter",
                "3",
            ],
            "there are 3 encounters",
        ),
        "plot without compare": (
            ["--controller", "straight", "--plot", str(tmp_path / "x.png")],
            "--compare",
        ),
        "seed with file": (
            ["--controller", "straight", "--encounters-file", str(tmp_path / "f.json"), "--seed", "1"],
            "evaluated whole",
        ),
    }
    for name, (args, message) in cases.items():
        assert _exit_code(args) == 2, name
        captured = capsys.readouterr()
        assert message in captured.err, (name, captured.err)
        assert captured.err.strip().splitlines()[-1].startswith("daa-eval: error:"), name
        assert captured.out == "", name


def test_bad_input_in_a_real_process_has_no_traceback(tmp_path):
    tampered = _write_policy(tmp_path / "tampered")
    (tampered / "policy.json").write_text("[]")
    result = _run_cli("--policy", str(tampered), "--encounters", "5")
    assert result.returncode == 2
    [line] = result.stderr.strip().splitlines()  # one line, no traceback
    assert line.startswith(f"daa-eval: error: policy {tampered}") and "must hold a JSON object" in line


@pytest.mark.parametrize("name", ["head-on", "head-on-crossing"])
def test_shipped_policy_avoids_its_scenario(name, capsys):
    shipped = shipped_policy(name)
    args = ["--policy", str(shipped), "--scenario", name, "--encounters", "300", "--seed", "11", "--json"]
    assert main(args) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["collisions"] == 0 and report["success_rate"] == 1.0
