"""Sampling aircraft tracks from an uncorrelated encounter model, many tracks at once.

The semantics are those of the model's published reference code, written here for numpy arrays:

1. the **initial state** is drawn from the initial network, each variable in topological order from
   the counts of its bins given its parents' bins;
2. each second the **transition network** draws the next second's bins of the dynamic variables
   (acceleration ``\\dot v``, vertical rate ``\\dot h``, turn rate ``\\dot \\psi``) given the
   current bins of their parents (the fixed ones: geographic domain, airspace, altitude layer,
   speed; and the dynamic ones' current bins). A parent configuration the data never saw (no
   counts) keeps the current bin;
3. bins become numbers **uniformly inside their boundaries**; a bin that straddles zero (level
   flight, no turn, no acceleration) is exactly zero. A bin that changes gets a new value; an
   unchanged bin is re-drawn inside itself with the model's per-second resample rate;
4. the track integrates those controls once per second (speed += v̇, altitude += ḣ, heading += ψ̇,
   position from the horizontal part of the speed and the heading of the second that starts);
5. **dynamic limits**, as the reference track generator applies them by rejection: the altitude
   stays inside the model's layers (50–5000 ft), the speed inside the 1st–99th percentile bins of
   the model's speed distribution for the track's geographic domain, airspace and altitude layers
   (fixed-wing no slower than 30 ft/s, rotorcraft no faster than 304 ft/s), the vertical rate
   within the 1st–99th percentile bins of the model's vertical rates there; a rejected track is
   drawn again from scratch, as is an initial state whose vertical rate exceeds its speed.

Model units (ft, kt, ft/min, deg/s) are converted once here; tracks are SI: metres east/north/up,
m/s, radians (heading clockwise from north).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from sim.encounter_model.model import BayesNet, EncounterModel

FT_M = 0.3048
KT_MPS = 1852.0 / 3600.0
FPM_MPS = FT_M / 60.0
_LABEL_ALTITUDE, _LABEL_SPEED = "L", "v"
_LABEL_ACCELERATION, _LABEL_VERTICAL_RATE, _LABEL_TURN_RATE = "\\dot v", "\\dot h", "\\dot \\psi"
_LIMIT_PERCENTILES = (1.0, 99.0)
_FIXED_WING_MIN_SPEED_MPS = 30.0 * FT_M
_ROTORCRAFT_MAX_SPEED_MPS = 304.0 * FT_M
_MAX_ATTEMPTS = 200


class SamplingError(RuntimeError):
    """Tracks that could not be drawn within the dynamic limits."""


@dataclass(frozen=True)
class Tracks:
    """``n`` tracks of ``T + 1`` states one second apart (SI; heading clockwise from north)."""

    east_m: np.ndarray  # (n, T + 1)
    north_m: np.ndarray
    altitude_m: np.ndarray
    speed_mps: np.ndarray
    heading_rad: np.ndarray
    vertical_rate_mps: np.ndarray  # (n, T + 1): the rate of the second that starts
    initial_bins: np.ndarray  # (n, n_initial) the discrete initial state

    def __len__(self) -> int:
        return len(self.east_m)

    @property
    def duration_s(self) -> int:
        return self.east_m.shape[1] - 1


def _cumulative(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row-normalised cumulative distributions and whether each row has data."""
    totals = counts.sum(axis=1, keepdims=True)
    has_data = totals[:, 0] > 0
    cdf = np.cumsum(counts, axis=1) / np.where(totals > 0, totals, 1.0)
    cdf[:, -1] = 1.0
    return cdf, has_data


def _draw(cdf_rows: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One bin per row of cumulative distributions (m, r)."""
    u = rng.random(len(cdf_rows))
    return np.minimum((u[:, None] >= cdf_rows).sum(axis=1), cdf_rows.shape[1] - 1)


class TrackSampler:
    """Draws tracks from one :class:`EncounterModel` (prepared tables, reused across draws)."""

    def __init__(self, model: EncounterModel, rotorcraft: bool | None = None) -> None:
        self.model = model
        self.rotorcraft = "rotorcraft" in model.name if rotorcraft is None else rotorcraft
        initial, transition = model.initial, model.transition
        self._initial_order = initial.order()
        self._initial_cdf = {i: _cumulative(c) for i, c in enumerate(initial.counts) if c is not None}
        self._transition_cdf = {i: _cumulative(c) for i, c in enumerate(transition.counts) if c is not None}
        self._next_of = dict(model.temporal_map)  # transition index at t → at t+1
        self.altitude = model.index(_LABEL_ALTITUDE)
        self.speed = model.index(_LABEL_SPEED)
        self.controls = tuple(
            model.index(label) for label in (_LABEL_ACCELERATION, _LABEL_VERTICAL_RATE, _LABEL_TURN_RATE)
        )
        for variable in self.controls:
            if variable not in self._next_of:
                raise ValueError(f"{model.name}: {model.initial.labels[variable]!r} has no transition")
        self._limits = _DynamicLimits(model, self.rotorcraft)
        self._tables = self._transition_tables()

    def _transition_tables(self) -> tuple[np.ndarray, ...]:
        """The transition network of the three controls as padded arrays for the compiled loop."""
        net = self.model.transition
        targets = [self._next_of[v] for v in self.controls]
        parents = [net.parents(t) for t in targets]
        max_parents = max(len(p) for p in parents)
        max_rows = max(self._transition_cdf[t][0].shape[0] for t in targets)
        max_bins = max(int(net.arity[t]) for t in targets)
        parent = np.full((3, max_parents), -1, dtype=np.int64)
        stride = np.zeros((3, max_parents), dtype=np.int64)
        cdf = np.ones((3, max_rows, max_bins))
        has_data = np.zeros((3, max_rows), dtype=np.bool_)
        edges = np.zeros((3, max_bins + 1))
        for c, (target, ps) in enumerate(zip(targets, parents, strict=True)):
            parent[c, : len(ps)] = ps
            stride[c, : len(ps)] = np.cumprod([1, *net.arity[ps][:-1]])
            table, data = self._transition_cdf[target]
            cdf[c, : table.shape[0], : table.shape[1]] = table
            has_data[c, : table.shape[0]] = data
            variable_edges = self.model.boundaries[self.controls[c]]
            assert variable_edges is not None
            edges[c, : len(variable_edges)] = variable_edges
        arity = np.array([net.arity[t] for t in targets], dtype=np.int64)
        rates = self.model.resample_rates[list(self.controls)].astype(np.float64)
        return np.array(self.controls, dtype=np.int64), parent, stride, cdf, has_data, arity, edges, rates

    def initial_bins(self, n: int, rng: np.random.Generator, layers: np.ndarray | None = None) -> np.ndarray:
        """Initial discrete states (n, n_initial); ``layers`` (bins of L) restricts the altitude layer."""

        def draw(m: int) -> tuple[np.ndarray, np.ndarray]:
            bins = self._sample_network(self.model.initial, self._initial_cdf, self._initial_order, m, rng)
            good = np.ones(m, dtype=bool) if layers is None else np.isin(bins[:, self.altitude], layers)
            return bins, good

        return draw_accepted(n, draw, lambda b, i: b[i], np.concatenate, f"{self.model.name} initial states")

    @staticmethod
    def _sample_network(
        net: BayesNet, cdfs: dict[int, tuple[np.ndarray, np.ndarray]], order: list[int], n: int, rng
    ) -> np.ndarray:
        bins = np.zeros((n, net.size), dtype=np.int64)
        for variable in order:
            cdf, _ = cdfs[variable]
            bins[:, variable] = _draw(cdf[net.configuration(variable, bins)], rng)
        return bins

    def _dediscretise(self, variable: int, bins: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        edges = self.model.boundaries[variable]
        assert edges is not None
        low, high = edges[bins], edges[bins + 1]
        value = low + (high - low) * rng.random(len(bins))
        return np.where((low < 0) & (high > 0), 0.0, value)

    def controls_per_second(
        self, initial: np.ndarray, duration_s: int, rng: np.random.Generator
    ) -> np.ndarray:
        """Model-unit controls (n, T, 3) of each second: v̇ kt/s, ḣ ft/min, ψ̇ deg/s."""
        n = len(initial)
        state = np.zeros((n, self.model.transition.size), dtype=np.int64)
        state[:, : self.model.initial.size] = initial
        values = np.stack([self._dediscretise(v, initial[:, v], rng) for v in self.controls], axis=1)
        uniforms = rng.random((3, n, max(duration_s - 1, 0), 3))
        controls = np.empty((n, duration_s, 3))
        _run_transitions(state, values, *self._tables, *uniforms, controls)
        return controls

    def _integrate(self, initial: np.ndarray, controls: np.ndarray, rng: np.random.Generator) -> Tracks:
        n = len(controls)
        altitude0 = self._dediscretise(self.altitude, initial[:, self.altitude], rng) * FT_M
        speed0 = self._dediscretise(self.speed, initial[:, self.speed], rng) * KT_MPS
        acceleration = controls[..., 0] * KT_MPS
        vertical_rate = controls[..., 1] * FPM_MPS
        turn_rate = np.radians(controls[..., 2])
        zero = np.zeros((n, 1))
        speed = np.concatenate([speed0[:, None], speed0[:, None] + np.cumsum(acceleration, axis=1)], axis=1)
        heading = np.concatenate([zero, np.cumsum(turn_rate, axis=1)], axis=1)
        altitude = np.concatenate(
            [altitude0[:, None], altitude0[:, None] + np.cumsum(vertical_rate, axis=1)], axis=1
        )
        rate = np.concatenate([vertical_rate, vertical_rate[:, -1:]], axis=1)
        ground_speed = horizontal_speed(speed, rate)[:, :-1]
        east = np.concatenate([zero, np.cumsum(ground_speed * np.sin(heading[:, :-1]), axis=1)], axis=1)
        north = np.concatenate([zero, np.cumsum(ground_speed * np.cos(heading[:, :-1]), axis=1)], axis=1)
        return Tracks(east, north, altitude, speed, heading, rate, initial)

    def sample(
        self, n: int, duration_s: int, rng: np.random.Generator, layers: np.ndarray | None = None
    ) -> Tracks:
        """``n`` tracks of ``duration_s`` seconds inside the dynamic limits (rejected ones redrawn)."""
        if duration_s < 1:
            raise ValueError("a track lasts at least one second")

        def draw(m: int) -> tuple[Tracks, np.ndarray]:
            initial = self.initial_bins(m, rng, layers)
            tracks = self._integrate(initial, self.controls_per_second(initial, duration_s, rng), rng)
            return tracks, self._limits.respected(tracks, self.model)

        return draw_accepted(
            n, draw, _take, _concatenate, f"{self.model.name} tracks within the dynamic limits"
        )

    def limits(self, tracks: Tracks) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per track the dynamic limits it was judged by: min speed, max speed, max |ḣ| (SI)."""
        return self._limits.of(tracks, self.model)


@numba.njit(cache=True)
def _run_transitions(
    state,
    values,
    control,
    parent,
    stride,
    cdf,
    has_data,
    arity,
    edges,
    rates,
    u_bin,
    u_resample,
    u_value,
    out,
):
    """Each second: draw the controls' next bins from the transition network, re-draw values.

    ``state`` (n, n_transition) holds the current bins (the controls at their ``control`` indices);
    ``values`` (n, 3) their numbers; ``u_*`` (n, T - 1, 3) uniforms; ``out`` (n, T, 3) the values.
    """
    n, duration = out.shape[0], out.shape[1]
    nxt = np.empty(3, dtype=np.int64)
    for i in range(n):
        for t in range(duration):
            for c in range(3):
                out[i, t, c] = values[i, c]
            if t == duration - 1:
                break
            for c in range(3):
                row = 0
                for k in range(parent.shape[1]):
                    if parent[c, k] >= 0:
                        row += state[i, parent[c, k]] * stride[c, k]
                current = state[i, control[c]]
                if has_data[c, row]:
                    b = 0
                    while b < arity[c] - 1 and u_bin[i, t, c] >= cdf[c, row, b]:
                        b += 1
                    nxt[c] = b
                else:
                    nxt[c] = current
            for c in range(3):
                b = nxt[c]
                if b != state[i, control[c]] or u_resample[i, t, c] < rates[c]:
                    low, high = edges[c, b], edges[c, b + 1]
                    values[i, c] = (
                        0.0 if (low < 0.0 and high > 0.0) else low + (high - low) * u_value[i, t, c]
                    )
                state[i, control[c]] = b


def draw_accepted(n: int, draw, take, concatenate, what: str):
    """``n`` accepted items by rejection: ``draw(m)`` gives m items and which are accepted.

    Each round draws the missing count divided by the acceptance rate seen so far (plus a margin),
    so rare acceptance costs a few large draws instead of many small ones; the first accepted items
    are kept, in order, so a seed gives the same items.
    """
    parts, needed, rate = [], n, 1.0
    for _ in range(_MAX_ATTEMPTS):
        m = int(np.ceil(needed / max(rate, 0.01) * 1.2)) + 4
        items, good = draw(m)
        rate = max(float(good.mean()), 1e-3)
        chosen = np.flatnonzero(good)[:needed]
        parts.append(take(items, chosen))
        needed -= len(chosen)
        if needed == 0:
            return concatenate(parts)
    raise SamplingError(f"too few {what} accepted: the restrictions are too rare to sample")


def horizontal_speed(speed_mps: np.ndarray, vertical_rate_mps: np.ndarray) -> np.ndarray:
    """The horizontal part of an airspeed along a climbing or descending path."""
    return np.sqrt(np.maximum(speed_mps**2 - vertical_rate_mps**2, 0.0))


def _take(tracks: Tracks, index: np.ndarray) -> Tracks:
    return Tracks(*(getattr(tracks, f)[index] for f in Tracks.__dataclass_fields__))


def _concatenate(parts: list[Tracks]) -> Tracks:
    return Tracks(*(np.concatenate([getattr(p, f) for p in parts]) for f in Tracks.__dataclass_fields__))


class _DynamicLimits:
    """Speed and vertical-rate limits from the model's own distributions, per track."""

    def __init__(self, model: EncounterModel, rotorcraft: bool) -> None:
        self.rotorcraft = rotorcraft
        g, a = model.index("G"), model.index("A")
        alt, speed, rate = (
            model.index(_LABEL_ALTITUDE),
            model.index(_LABEL_SPEED),
            model.index(_LABEL_VERTICAL_RATE),
        )
        net = model.initial
        if list(net.parents(speed)) != [g, a, alt] or list(net.parents(rate)[:4]) != [g, a, alt, speed]:
            raise ValueError(f"{model.name}: dynamic limits need v | G, A, L and ḣ | G, A, L, v, …")
        r = net.arity
        v_counts = net.counts[speed].reshape(r[alt], r[a], r[g], r[speed]).transpose(2, 1, 0, 3)  # G, A, L, v
        h_counts = net.counts[rate]
        extra = int(np.prod(r[net.parents(rate)[4:]]))
        h_counts = h_counts.reshape(extra, r[speed], r[alt], r[a], r[g], r[rate]).sum(axis=0)
        h_counts = h_counts.transpose(3, 2, 1, 0, 4)  # G, A, L, v, ḣ
        self.alt_edges_m = model.boundaries[alt] * FT_M
        self.speed_edges_mps = model.boundaries[speed] * KT_MPS
        rate_edges = model.boundaries[rate] * FPM_MPS
        n_l, n_v = r[alt], r[speed]
        self.min_speed = np.full((r[g], r[a], n_l, n_l), np.nan)
        self.max_speed = np.full_like(self.min_speed, np.nan)
        self.max_rate = np.full((r[g], r[a], n_l, n_l, n_v, n_v), np.nan)
        for lo in range(n_l):
            for hi in range(lo, n_l):
                v = v_counts[:, :, lo : hi + 1].sum(axis=2)  # G, A, v
                k_low, k_high = _percentile_bins(v)
                self.min_speed[:, :, lo, hi] = self.speed_edges_mps[k_low + 1]
                self.max_speed[:, :, lo, hi] = self.speed_edges_mps[k_high + 1]
                self.min_speed[:, :, lo, hi][v.sum(axis=-1) == 0] = np.nan
                h_l = h_counts[:, :, lo : hi + 1].sum(axis=2)  # G, A, v, ḣ
                for vlo in range(n_v):
                    for vhi in range(vlo, n_v):
                        h = h_l[:, :, vlo : vhi + 1].sum(axis=2)
                        k_low, k_high = _percentile_bins(h)
                        limit = np.maximum(np.abs(rate_edges[k_low + 1]), np.abs(rate_edges[k_high + 1]))
                        self.max_rate[:, :, lo, hi, vlo, vhi] = np.where(h.sum(axis=-1) > 0, limit, np.nan)
        if rotorcraft:
            self.max_speed = np.minimum(self.max_speed, _ROTORCRAFT_MAX_SPEED_MPS)
        else:
            self.min_speed = np.maximum(self.min_speed, _FIXED_WING_MIN_SPEED_MPS)
        self.g, self.a = g, a

    def _bins(self, values: np.ndarray, edges: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(edges, values, side="right") - 1, 0, len(edges) - 2)

    def of(self, tracks: Tracks, model: EncounterModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        g, a = tracks.initial_bins[:, self.g], tracks.initial_bins[:, self.a]
        l_lo = self._bins(tracks.altitude_m.min(axis=1), self.alt_edges_m)
        l_hi = self._bins(tracks.altitude_m.max(axis=1), self.alt_edges_m)
        v_lo = self._bins(tracks.speed_mps.min(axis=1), self.speed_edges_mps)
        v_hi = self._bins(tracks.speed_mps.max(axis=1), self.speed_edges_mps)
        return (
            self.min_speed[g, a, l_lo, l_hi],
            self.max_speed[g, a, l_lo, l_hi],
            self.max_rate[g, a, l_lo, l_hi, v_lo, v_hi],
        )

    def respected(self, tracks: Tracks, model: EncounterModel) -> np.ndarray:
        low, high, rate = self.of(tracks, model)
        altitude_ok = (tracks.altitude_m >= self.alt_edges_m[0]) & (tracks.altitude_m <= self.alt_edges_m[-1])
        speed_ok = (tracks.speed_mps >= low[:, None]) & (tracks.speed_mps <= high[:, None])
        rate_ok = np.abs(tracks.vertical_rate_mps) <= rate[:, None] + 1e-9
        climb_ok = np.abs(tracks.vertical_rate_mps[:, 0]) < tracks.speed_mps[:, 0]
        valid = np.isfinite(low) & np.isfinite(high) & np.isfinite(rate)
        return valid & climb_ok & altitude_ok.all(axis=1) & speed_ok.all(axis=1) & rate_ok.all(axis=1)


def _percentile_bins(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the first bins reaching the 1st and 99th percentiles along the last axis (any shape).

    Rows without counts give bin 0; the caller marks them as having no limits.
    """
    totals = counts.sum(axis=-1, keepdims=True)
    cumulative = 100.0 * np.cumsum(counts, axis=-1) / np.where(totals > 0, totals, 1.0)
    low = np.argmax(cumulative >= _LIMIT_PERCENTILES[0], axis=-1)
    high = np.argmax(cumulative >= _LIMIT_PERCENTILES[1] - 1e-9, axis=-1)
    return low, high
