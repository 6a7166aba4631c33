"""The tracks of SITL runs: a map (east, north) and the range to the intruder over vehicle time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sim.sitl.encounter import LOSS_M

RUN_STYLES = {True: ("tab:blue", "with daa-service"), False: ("tab:grey", "without")}


def save_tracks(path: str | Path, runs: list[tuple[dict, dict]], title: str = "") -> Path:
    """One PNG of one or more runs of the same encounter (``(result, tracks)`` of ``run_encounter``)."""
    figure = Figure(figsize=(11, 5), layout="constrained")
    FigureCanvasAgg(figure)
    world, ranges = figure.subplots(1, 2, width_ratios=(1.3, 1))
    for result, tracks in runs:
        colour, label = RUN_STYLES[bool(result["service"])]
        truth = np.array(tracks["truth"], dtype=float).reshape(-1, 7)
        if not len(truth):
            continue
        minimum = result.get("min_range_m")
        text = f"{label}: min {minimum:.0f} m" if minimum is not None else label
        world.plot(truth[:, 1], truth[:, 2], color=colour, label=f"{result['vehicle']} {text}")
        for name, track in tracks["intruders"].items():
            track = np.array(track, dtype=float).reshape(-1, 4)
            world.plot(track[:, 1], track[:, 2], color="tab:red", lw=1, alpha=0.6)
            world.plot(*track[0, 1:3], "s", color="tab:red", ms=4)
            if len(track) == len(truth) and np.array_equal(track[:, 0], truth[:, 0]):
                distance = np.linalg.norm(track[:, 1:4] - truth[:, 1:4], axis=1)
                ranges.plot(truth[:, 0] - truth[0, 0], distance, color=colour, label=f"{label} · {name}")
        for key, marker in (("engaged_s", "^"), ("released_s", "v")):
            if result.get(key) is not None:
                k = min(int(np.searchsorted(truth[:, 0], result[key])), len(truth) - 1)
                world.plot(*truth[k, 1:3], marker, color="black", ms=7, label=key.removesuffix("_s"))
    ranges.axhline(LOSS_M, color="tab:red", ls="--", lw=1, label=f"loss of separation ({LOSS_M:.0f} m)")
    world.set_aspect("equal", adjustable="datalim")
    world.set_xlabel("east of home (m)")
    world.set_ylabel("north of home (m)")
    world.legend(fontsize=7, loc="best")
    world.set_title(title or "ArduPilot SITL: true tracks")
    ranges.set_xlabel("vehicle time since the intruder appeared (s)")
    ranges.set_ylabel("slant range to the intruder (m)")
    ranges.set_yscale("log")
    ranges.legend(fontsize=7, loc="best")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    return path
