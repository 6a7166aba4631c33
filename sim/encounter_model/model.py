"""The parameter files of the MIT Lincoln Laboratory Bayesian-network encounter models.

A file (ASCII) holds two discrete Bayesian networks and how to turn their bins into numbers:

``labels_initial`` / ``G_initial`` / ``r_initial`` / ``N_initial``
    the network of the initial state: variable names, the DAG as an adjacency matrix (row = parent,
    column = child), the number of bins of each variable, and the counts of each variable's bins
    for every configuration of its parents, all variables' tables one after the other;
``labels_transition`` / ``G_transition`` / ``r_transition`` / ``N_transition``
    the dynamic network of one second: the initial variables followed by the next second's copy of
    the dynamic ones (``\\dot v(t+1)`` …); only those copies have counts;
``boundaries``
    per initial variable the bin edges (``*``: a categorical variable, no numbers);
``resample_rates``
    per initial variable the probability per second of drawing a new value inside an unchanged bin.

Counts tables are stored child-bin fastest, then parent configurations with the first parent
(lowest variable index) fastest, as the published reading code lays them out. Here each table is
an array ``(parent configurations, bins)``; bins are numbered from 0.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path

import numpy as np

MODEL_FILES = {
    "fwse": "uncor_1200only_fwse_v1p2.txt",
    "fwme": "uncor_1200only_fwme_v1p2.txt",
    "rotorcraft": "uncor_1200only_rotorcraft_v1p2.txt",
}
"""The shipped models (``sim/encounter_model/data``), by the name ``--encounter-model`` takes."""

_SECTIONS = (
    "labels_initial", "G_initial", "r_initial", "N_initial",
    "labels_transition", "G_transition", "r_transition", "N_transition",
    "boundaries", "resample_rates",
)  # fmt: skip


class ModelFileError(ValueError):
    """A parameter file that cannot be read; the message names the file and the problem."""


@dataclass(frozen=True)
class BayesNet:
    """A discrete Bayesian network: ``counts[i]`` is (parent configurations, bins) or None (not modelled)."""

    labels: tuple[str, ...]
    graph: np.ndarray  # (n, n) bool, graph[parent, child]
    arity: np.ndarray  # (n,) bins per variable
    counts: tuple[np.ndarray | None, ...]

    @property
    def size(self) -> int:
        return len(self.labels)

    def parents(self, child: int) -> np.ndarray:
        """Indices of ``child``'s parents, ascending (the order of the configuration index)."""
        return np.flatnonzero(self.graph[:, child])

    def order(self) -> list[int]:
        """A topological order of the variables (parents before children), lowest index first."""
        remaining = set(range(self.size))
        order: list[int] = []
        while remaining:
            ready = [i for i in sorted(remaining) if not (set(self.parents(i)) & remaining)]
            if not ready:
                raise ModelFileError(f"the network {self.labels} has a cycle")
            order.append(ready[0])
            remaining.remove(ready[0])
        return order

    def configuration(self, child: int, bins: np.ndarray) -> np.ndarray:
        """Parent-configuration index of ``child`` for bin assignments (..., n), first parent fastest."""
        index = np.zeros(bins.shape[:-1], dtype=np.int64)
        stride = 1
        for parent in self.parents(child):
            index += bins[..., parent] * stride
            stride *= int(self.arity[parent])
        return index


@dataclass(frozen=True)
class EncounterModel:
    """One parameter file: the initial network, the transition network, bin edges, resample rates."""

    name: str
    initial: BayesNet
    transition: BayesNet
    boundaries: tuple[np.ndarray | None, ...]  # per initial variable; None: categorical
    resample_rates: np.ndarray  # (n_initial,) per second
    temporal_map: tuple[tuple[int, int], ...]  # (variable at t, its copy at t+1), transition indices

    def index(self, label: str) -> int:
        """Index of an initial variable by its label (``"L"``, ``"\\dot h"`` …)."""
        return self.initial.labels.index(label)

    def marginal_counts(self, variable: int) -> np.ndarray:
        """Counts of each bin of an initial variable, summed over its parents' configurations."""
        counts = self.initial.counts[variable]
        assert counts is not None
        return counts.sum(axis=0)


def _numbers(line: str, where: str) -> np.ndarray:
    try:
        return np.array([float(token) for token in line.split()], dtype=np.float64)
    except ValueError:
        raise ModelFileError(f"{where}: not a list of numbers") from None


def _labels(line: str) -> tuple[str, ...]:
    return tuple(token.strip().strip('"') for token in line.split(","))


def _network(sections: dict[str, list[str]], suffix: str, modelled: range, where: str) -> BayesNet:
    labels = _labels(sections[f"labels_{suffix}"][0])
    n = len(labels)
    rows = sections[f"G_{suffix}"]
    if len(rows) < n:
        raise ModelFileError(f"{where}: G_{suffix} has {len(rows)} rows for {n} variables")
    graph = np.array([_numbers(row, f"{where}: G_{suffix}") for row in rows[:n]])
    if graph.shape != (n, n) or not np.isin(graph, (0, 1)).all():
        raise ModelFileError(f"{where}: G_{suffix} is not a {n}×{n} matrix of 0 and 1")
    arity = _numbers(sections[f"r_{suffix}"][0], f"{where}: r_{suffix}").astype(np.int64)
    if arity.shape != (n,) or (arity < 1).any():
        raise ModelFileError(f"{where}: r_{suffix} needs {n} positive bin counts")
    graph = graph.astype(bool)
    flat = _numbers(sections[f"N_{suffix}"][0], f"{where}: N_{suffix}")
    counts: list[np.ndarray | None] = []
    used = 0
    for child in range(n):
        if child not in modelled:
            counts.append(None)
            continue
        configurations = int(np.prod(arity[graph[:, child]]))
        size = configurations * int(arity[child])
        if used + size > len(flat):
            raise ModelFileError(f"{where}: N_{suffix} ends inside the table of {labels[child]!r}")
        counts.append(flat[used : used + size].reshape(configurations, int(arity[child])))
        used += size
    if used != len(flat):
        raise ModelFileError(f"{where}: N_{suffix} has {len(flat) - used} counts too many")
    if (flat < 0).any():
        raise ModelFileError(f"{where}: N_{suffix} has negative counts")
    return BayesNet(labels, graph, arity, tuple(counts))


def parse_model(text: str, name: str = "model") -> EncounterModel:
    """Parse the text of a parameter file; :class:`ModelFileError` names what is wrong."""
    sections: dict[str, list[str]] = {}
    current: list[str] | None = None
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("#"):
            key = line[1:].strip()
            if key not in _SECTIONS:
                raise ModelFileError(f"{name}: unknown section {key!r}")
            current = sections.setdefault(key, [])
        elif line and current is not None:
            current.append(line)
    missing = [key for key in _SECTIONS if not sections.get(key)]
    if missing:
        raise ModelFileError(f"{name}: missing section {', '.join(missing)}")
    initial = _network(sections, "initial", range(len(_labels(sections["labels_initial"][0]))), name)
    n_initial = initial.size
    n_transition = len(_labels(sections["labels_transition"][0]))
    transition = _network(sections, "transition", range(n_initial, n_transition), name)
    if not all(t.startswith(i) for t, i in zip(transition.labels, initial.labels, strict=False)):
        raise ModelFileError(f"{name}: the transition network does not start with the initial variables")
    boundary_lines = sections["boundaries"]
    if len(boundary_lines) < n_initial:
        raise ModelFileError(f"{name}: boundaries has {len(boundary_lines)} lines for {n_initial} variables")
    boundaries: list[np.ndarray | None] = []
    for i, line in enumerate(boundary_lines[:n_initial]):
        if line == "*":
            boundaries.append(None)
            continue
        edges = _numbers(line, f"{name}: boundaries of {initial.labels[i]!r}")
        if len(edges) != initial.arity[i] + 1 or (np.diff(edges) <= 0).any():
            raise ModelFileError(
                f"{name}: boundaries of {initial.labels[i]!r} need {initial.arity[i] + 1} increasing edges"
            )
        boundaries.append(edges)
    rates = _numbers(sections["resample_rates"][0], f"{name}: resample_rates")
    if rates.shape != (n_initial,) or (rates < 0).any() or (rates > 1).any():
        raise ModelFileError(f"{name}: resample_rates needs {n_initial} probabilities")
    temporal = []
    for i, label in enumerate(transition.labels):
        match = re.fullmatch(r"(.*)\(t\)", label)
        if match:
            temporal.append((i, transition.labels.index(f"{match.group(1)}(t+1)")))
    return EncounterModel(name, initial, transition, tuple(boundaries), rates, tuple(temporal))


def model_path(name: str) -> Path:
    """The shipped file of a model name, or a path given as is."""
    if name in MODEL_FILES:
        return Path(str(resources.files(__package__).joinpath("data", MODEL_FILES[name])))
    path = Path(name)
    if not path.is_file():
        raise ModelFileError(
            f"encounter model {name!r}: neither a shipped model ({', '.join(MODEL_FILES)}) nor a file"
        )
    return path


@cache
def load_model(name: str) -> EncounterModel:
    """A shipped model by name (``fwse``, ``fwme``, ``rotorcraft``) or a parameter file by path."""
    path = model_path(name)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ModelFileError(f"encounter model {path}: cannot be read ({error})") from None
    return parse_model(text, name)
