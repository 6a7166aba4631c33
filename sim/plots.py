"""Pictures: encounter geometry and tracks (the paper's Fig. 2-4 style) with matplotlib."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sim.scenarios import Scenario

INTRUDER_COLOURS = ("tab:red", "tab:orange", "tab:purple", "tab:brown", "tab:pink")


def draw_tracks(ax, scenario: Scenario, ownship: np.ndarray, intruders: np.ndarray, title: str = "") -> None:
    """Draw the ownship track (T, 2), intruder tracks (T, K, 2) and the area on ``ax``.

    An area far larger than the tracks (the random scenario's) is left out, so the view fits them.
    """
    width, height = scenario.area_m
    points = np.concatenate([ownship.reshape(-1, 2), intruders.reshape(-1, 2)])
    extent = float(np.ptp(points, axis=0).max()) if len(points) else 0.0
    if max(width, height) <= 4.0 * extent:
        ax.add_patch(plt.Rectangle((0, 0), width, height, fill=False, ls=":", color="grey"))
    ax.plot(ownship[:, 0], ownship[:, 1], color="tab:blue", label="ownship")
    ax.plot(*ownship[-1], "o", color="tab:blue")
    ax.add_patch(
        plt.Circle(tuple(ownship[-1]), scenario.collision_distance_m, fill=False, color="tab:blue", ls="--")
    )
    for j in range(intruders.shape[1]):
        colour = INTRUDER_COLOURS[j % len(INTRUDER_COLOURS)]
        ax.plot(intruders[:, j, 0], intruders[:, j, 1], color=colour, label=f"intruder {j + 1}")
        ax.plot(*intruders[-1, j], "s", color=colour)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.legend(loc="upper left", fontsize="small")
    if title:
        ax.set_title(title)


def render_encounter(scenario: Scenario, ownship: np.ndarray, intruders: np.ndarray) -> np.ndarray:
    """An RGB image (H, W, 3) of the encounter so far."""
    fig = Figure(figsize=(5, 5), dpi=80)
    canvas = FigureCanvasAgg(fig)
    draw_tracks(fig.add_subplot(), scenario, ownship, intruders)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def save_tracks_figure(path: str | Path, panels: list[tuple[str, Scenario, np.ndarray, np.ndarray]]) -> Path:
    """Save side-by-side panels ``(title, scenario, ownship (T,2), intruders (T,K,2))`` as a PNG."""
    fig = Figure(figsize=(5 * len(panels), 5), dpi=100)
    for i, (title, scenario, ownship, intruders) in enumerate(panels):
        draw_tracks(fig.add_subplot(1, len(panels), i + 1), scenario, ownship, intruders, title)
    fig.tight_layout()
    fig.savefig(path)
    return Path(path)
