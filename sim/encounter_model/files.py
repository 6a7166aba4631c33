"""Paired encounters to and from the encounter-file format (``--encounters-out``, ``--encounters-file``).

An encounter-model sample is written as an ordinary encounter file: the ownship's start state with
its altitude ``z``; the intruder's start state and its ``trajectory`` (a position every second);
the encounter's importance ``weight`` and ``tca_s``. Any such file can be flown again by
``daa-eval --encounters-file``, so every run can be replayed. Reading resamples each trajectory to
whole seconds (straight between its points, straight on past its end).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sim.encounter_model.pairing import PairedEncounters
from sim.scenarios import AircraftState, EncounterSpec, FileScenario, ScenarioError, Trajectory


def has_trajectories(scenario: FileScenario) -> bool:
    """Whether an encounter file holds trajectories (it is then flown as paired encounters)."""
    return any(i.trajectory is not None for e in scenario.encounters for i in e.intruders)


def write_encounter_file(path: Path, encounters: PairedEncounters, collision_distance_m: float) -> Path:
    """Write ``encounters`` as an encounter file (JSON)."""
    steps = encounters.intruder_m.shape[1]
    t_s = list(range(steps))
    specs = []
    for i in range(len(encounters)):
        own, own_v, track = (
            encounters.own_position_m[i],
            encounters.own_velocity_mps[i],
            encounters.intruder_m[i],
        )
        first_v = track[1] - track[0]
        x, y, z = (track[:, c].tolist() for c in range(3))
        intruder = AircraftState(
            x=x[0], y=y[0], z=z[0], vx=first_v[0], vy=first_v[1], vz=first_v[2],
            trajectory=Trajectory(t_s=t_s, x=x, y=y, z=z),
        )  # fmt: skip
        ownship = AircraftState(x=own[0], y=own[1], z=own[2], vx=own_v[0], vy=own_v[1], vz=own_v[2])
        specs.append(
            EncounterSpec(
                name=f"encounter {i}",
                ownship=ownship,
                intruders=[intruder],
                weight=float(encounters.weight[i]),
                tca_s=float(encounters.tca_s[i]),
            )
        )
    scenario = FileScenario(
        encounters=specs,
        collision_distance_m=collision_distance_m,
        max_steps=steps - 1,
        area_m=(1e9, 1e9),
    )
    path.write_text(json.dumps(scenario.model_dump(exclude={"name"}, exclude_defaults=False)))
    return path


def _per_second(state: AircraftState, steps: int) -> np.ndarray:
    """Positions (steps, 3) at t = 0, 1, … of a trajectory, or of straight flight from the state."""
    t = np.arange(steps, dtype=np.float64)
    if state.trajectory is None:
        start = np.array([state.x, state.y, state.z])
        return start + t[:, None] * np.array([state.vx, state.vy, state.vz])
    traj = state.trajectory
    known_t = np.asarray(traj.t_s)
    points = np.column_stack([traj.x, traj.y, traj.z])
    out = np.column_stack([np.interp(t, known_t, points[:, c]) for c in range(3)])
    beyond = t > known_t[-1]
    if beyond.any():
        velocity = (points[-1] - points[-2]) / (known_t[-1] - known_t[-2])
        out[beyond] = points[-1] + (t[beyond] - known_t[-1])[:, None] * velocity
    return out


def paired_from_file(scenario: FileScenario) -> PairedEncounters:
    """The encounters of a trajectory file, one intruder each, flown for ``max_steps`` seconds."""
    if any(len(e.intruders) != 1 for e in scenario.encounters):
        raise ScenarioError("a trajectory encounter file holds exactly one intruder per encounter")
    steps = scenario.max_steps + 1
    own_position = np.array([[e.ownship.x, e.ownship.y, e.ownship.z] for e in scenario.encounters])
    own_velocity = np.array([[e.ownship.vx, e.ownship.vy, 0.0] for e in scenario.encounters])
    intruder = np.stack([_per_second(e.intruders[0], steps) for e in scenario.encounters])
    weight = np.array([e.weight for e in scenario.encounters])
    tca = np.array([np.nan if e.tca_s is None else e.tca_s for e in scenario.encounters])
    return PairedEncounters(
        own_position_m=own_position,
        own_velocity_mps=own_velocity,
        intruder_m=intruder,
        weight=weight,
        hmd_m=np.full(len(weight), np.nan),
        vmd_m=np.full(len(weight), np.nan),
        tca_s=tca,
    )
