"""The MIT LL encounter-model files, the track sampler and the pairing with importance weights."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.encounter_model.model import MODEL_FILES, ModelFileError, load_model, model_path, parse_model
from sim.encounter_model.pairing import PairingConfig, PiecewiseUniform, miss_distance_weight, pair_encounters
from sim.encounter_model.sampler import FT_M, KT_MPS, TrackSampler

# A chi-square statistic is compared with the 99.9 % quantile of its distribution: a correct sampler
# fails one such check in a thousand seeds; the seeds are fixed, so the tests are deterministic.
CHI2_QUANTILE = 0.999


def chi2_quantile(dof: int, p: float = CHI2_QUANTILE) -> float:
    """Wilson–Hilferty approximation of the chi-square quantile (good to ~1 % for dof ≥ 3)."""
    z = {0.999: 3.090232306}[p]
    return dof * (1 - 2 / (9 * dof) + z * math.sqrt(2 / (9 * dof))) ** 3


def chi_square(observed: np.ndarray, expected_probability: np.ndarray) -> tuple[float, int]:
    """Statistic and degrees of freedom over bins expected to hold at least 5 draws (others pooled)."""
    n = observed.sum()
    expected = expected_probability * n
    big = expected >= 5
    obs = np.append(observed[big], observed[~big].sum())
    exp = np.append(expected[big], expected[~big].sum())
    keep = exp > 0
    statistic = float(((obs[keep] - exp[keep]) ** 2 / exp[keep]).sum())
    return statistic, int(keep.sum()) - 1


@pytest.fixture(scope="module")
def fwse():
    return load_model("fwse")


@pytest.fixture(scope="module")
def fwse_sampler(fwse):
    return TrackSampler(fwse)


def test_every_shipped_model_parses_with_the_published_structure():
    for name in MODEL_FILES:
        model = load_model(name)
        assert model.initial.labels == ("G", "A", "L", "v", "\\dot v", "\\dot h", "\\dot \\psi")
        assert model.transition.labels[4:] == (
            "\\dot v(t)", "\\dot h(t)", "\\dot \\psi(t)", "\\dot v(t+1)", "\\dot h(t+1)", "\\dot \\psi(t+1)",
        )  # fmt: skip
        assert model.temporal_map == ((4, 7), (5, 8), (6, 9))
        assert list(model.initial.arity) == [5, 4, 4, 8, 5, 7, 7]
        assert list(model.transition.arity) == [5, 4, 4, 8, 5, 7, 7, 5, 7, 7]
        # The initial network is fully connected in label order (each variable's parents: all before it).
        for child in range(7):
            assert list(model.initial.parents(child)) == list(range(child))
        # The published transition graph: nothing depends on G; the rates at t+1 on L, v, and the rates at t.
        assert list(model.transition.parents(7)) == [2, 3, 4, 5, 6]  # v̇(t+1) | L, v, v̇, ḣ, ψ̇
        assert list(model.transition.parents(8)) == [1, 2, 4, 5, 6]  # ḣ(t+1) | A, L, v̇, ḣ, ψ̇
        assert list(model.transition.parents(9)) == [2, 3, 4, 6]  # ψ̇(t+1) | L, v, v̇, ψ̇
        # Each variable's table counts the same observations.
        totals = {float(c.sum()) for c in model.initial.counts}
        assert len(totals) == 1 and totals.pop() > 1e6
        for variable, counts in enumerate(model.initial.counts):
            assert counts.shape == (
                int(np.prod(model.initial.arity[:variable])),
                model.initial.arity[variable],
            )
        assert model.transition.counts[:7] == (None,) * 7
        assert list(model.boundaries[2]) == [50, 500, 1200, 3000, 5000]  # L, ft AGL
        assert model.boundaries[0] is None and model.boundaries[1] is None  # G, A categorical


def test_counts_are_read_child_bin_fastest(fwse):
    # The first numbers of N_initial are G's five bins (no parents), then A's bins given G = 1.
    text = model_path("fwse").read_text()
    first = [float(x) for x in text.split("# N_initial")[1].split()[:9]]
    assert list(fwse.initial.counts[0][0]) == first[:5]
    assert list(fwse.initial.counts[1][0]) == first[5:9]


def test_a_broken_file_is_named_in_one_line(tmp_path):
    text = model_path("fwse").read_text()
    with pytest.raises(ModelFileError, match="missing section N_initial"):
        parse_model(text.replace("# N_initial", "# N_nope").replace("# N_nope", ""), "cut")
    truncated = text.replace("# N_initial\n", "# N_initial\n1 2 3 ", 1)
    with pytest.raises(ModelFileError, match="too many"):
        parse_model(truncated, "long")
    with pytest.raises(ModelFileError, match="neither a shipped model"):
        load_model(str(tmp_path / "absent.txt"))


def test_initial_marginals_match_the_counts(fwse, fwse_sampler):
    rng = np.random.default_rng(1)
    bins = fwse_sampler.initial_bins(40_000, rng)
    for variable in range(fwse.initial.size):
        counts = fwse.marginal_counts(variable)
        observed = np.bincount(bins[:, variable], minlength=len(counts))
        statistic, dof = chi_square(observed, counts / counts.sum())
        assert statistic < chi2_quantile(max(dof, 3)), fwse.initial.labels[variable]


def test_conditional_table_matches_the_counts(fwse, fwse_sampler):
    # ḣ given its parents' configuration: fix the parents to the most frequent configuration.
    rng = np.random.default_rng(2)
    bins = fwse_sampler.initial_bins(60_000, rng)
    rate = fwse.index("\\dot h")
    rows = fwse.initial.configuration(rate, bins)
    common = np.bincount(rows).argmax()
    observed = np.bincount(bins[rows == common, rate], minlength=7)
    expected = fwse.initial.counts[rate][common]
    statistic, dof = chi_square(observed, expected / expected.sum())
    assert observed.sum() > 2000
    assert statistic < chi2_quantile(max(dof, 3))


def test_transitions_match_the_transition_counts(fwse, fwse_sampler):
    # From one fixed state, the turn-rate bin after one second follows its row of N_transition.
    rng = np.random.default_rng(3)
    n = 30_000
    initial = np.tile(fwse_sampler.initial_bins(1, np.random.default_rng(4)), (n, 1))
    controls = fwse_sampler.controls_per_second(initial, 2, rng)
    turn = fwse.index("\\dot \\psi")
    edges = fwse.boundaries[turn]
    next_bins = np.clip(np.searchsorted(edges, controls[:, 1, 2], side="right") - 1, 0, 6)
    zero_bin = 3  # (-1.5, 1.5) deg/s is exactly 0
    next_bins[controls[:, 1, 2] == 0] = zero_bin
    state = np.zeros((1, fwse.transition.size), dtype=np.int64)
    state[0, :7] = initial[0]
    row = fwse.transition.configuration(9, state)[0]
    expected = fwse.transition.counts[9][row]
    if expected.sum() == 0:
        pytest.skip("the drawn state has no transition data")
    statistic, dof = chi_square(np.bincount(next_bins, minlength=7), expected / expected.sum())
    assert statistic < chi2_quantile(max(dof, 3))


def test_values_lie_inside_their_bins_and_zero_bins_are_zero(fwse, fwse_sampler):
    tracks = fwse_sampler.sample(2000, 30, np.random.default_rng(5))
    speed_edges = fwse.boundaries[fwse.index("v")] * KT_MPS
    speed_bin = tracks.initial_bins[:, fwse.index("v")]
    assert np.all(tracks.speed_mps[:, 0] >= speed_edges[speed_bin] - 1e-9)
    assert np.all(tracks.speed_mps[:, 0] <= speed_edges[speed_bin + 1] + 1e-9)
    level = tracks.initial_bins[:, fwse.index("\\dot h")] == 3  # (-250, 250) ft/min
    assert level.any() and np.all(tracks.vertical_rate_mps[level, 0] == 0.0)


def test_tracks_respect_the_dynamic_limits(fwse_sampler):
    tracks = fwse_sampler.sample(3000, 90, np.random.default_rng(6))
    low, high, rate = fwse_sampler.limits(tracks)
    assert np.all(tracks.speed_mps >= low[:, None]) and np.all(tracks.speed_mps <= high[:, None])
    assert np.all(low >= 30 * FT_M - 1e-9)  # fixed wing: no slower than 30 ft/s
    assert np.all(np.abs(tracks.vertical_rate_mps) <= rate[:, None] + 1e-9)
    assert np.all(rate <= 2000 * FT_M / 60 + 1e-9)
    assert tracks.altitude_m.min() >= 50 * FT_M and tracks.altitude_m.max() <= 5000 * FT_M
    # Integration: one second of flight moves by the horizontal speed on the heading.
    step = np.hypot(np.diff(tracks.east_m, axis=1), np.diff(tracks.north_m, axis=1))
    horizontal = np.sqrt(np.maximum(tracks.speed_mps[:, :-1] ** 2 - tracks.vertical_rate_mps[:, :-1] ** 2, 0))
    np.testing.assert_allclose(step, horizontal, atol=1e-9)
    np.testing.assert_allclose(
        np.diff(tracks.altitude_m, axis=1), tracks.vertical_rate_mps[:, :-1], atol=1e-9
    )


def test_rotorcraft_limits_cap_the_speed():
    sampler = TrackSampler(load_model("rotorcraft"))
    tracks = sampler.sample(1000, 60, np.random.default_rng(7))
    _, high, _ = sampler.limits(tracks)
    assert np.all(high <= 304 * FT_M + 1e-9) and tracks.speed_mps.max() <= 304 * FT_M + 1e-9


def test_the_same_seed_gives_the_same_tracks(fwse_sampler):
    a = fwse_sampler.sample(200, 40, np.random.default_rng(8))
    b = fwse_sampler.sample(200, 40, np.random.default_rng(8))
    c = fwse_sampler.sample(200, 40, np.random.default_rng(9))
    np.testing.assert_array_equal(a.east_m, b.east_m)
    np.testing.assert_array_equal(a.altitude_m, b.altitude_m)
    assert not np.array_equal(a.east_m, c.east_m)


def test_the_layer_restriction_holds(fwse, fwse_sampler):
    bins = fwse_sampler.initial_bins(500, np.random.default_rng(10), layers=np.array([0]))
    assert np.all(bins[:, fwse.index("L")] == 0)


def test_piecewise_uniform_density_integrates_to_one_and_matches_draws():
    proposal = PiecewiseUniform(edges=(0.0, 10.0, 50.0), weights=(3.0, 1.0))
    x = np.linspace(-60, 60, 120_001)
    assert np.trapezoid(proposal.density(x), x) == pytest.approx(1.0, abs=1e-3)
    draws = proposal.sample(np.random.default_rng(11), 100_000)
    assert np.mean(np.abs(draws) < 10) == pytest.approx(0.75, abs=0.01)
    assert np.mean(draws < 0) == pytest.approx(0.5, abs=0.01)


def test_pairing_places_the_closest_approach_where_it_was_drawn(fwse_sampler):
    config = PairingConfig()
    paired = pair_encounters(fwse_sampler, config, 500, np.random.default_rng(12))
    tca = config.tca_s
    own_at_tca = paired.own_position_m + paired.own_velocity_mps * tca
    relative = paired.intruder_m[:, tca] - own_at_tca
    np.testing.assert_allclose(np.hypot(relative[:, 0], relative[:, 1]), np.abs(paired.hmd_m), atol=1e-6)
    np.testing.assert_allclose(relative[:, 2], paired.vmd_m, atol=1e-6)
    # The miss vector is across the relative velocity at the closest approach.
    intruder_velocity = paired.intruder_m[:, tca + 1, :2] - paired.intruder_m[:, tca, :2]
    rel_velocity = intruder_velocity - paired.own_velocity_mps[:, :2]
    cosine = np.sum(relative[:, :2] * rel_velocity, axis=1) / (
        np.linalg.norm(relative[:, :2], axis=1) * np.linalg.norm(rel_velocity, axis=1)
    )
    assert np.median(np.abs(cosine)) < 1e-6
    assert np.all(paired.weight > 0)
    assert np.all(paired.intruder_m[..., 2] >= config.floor_m)
    speed = np.linalg.norm(paired.own_velocity_mps, axis=1)
    assert speed.min() >= 5.0 and speed.max() <= 30.0
    assert paired.own_position_m[:, 2].min() >= 50 * FT_M and paired.own_position_m[:, 2].max() <= 400 * FT_M


def test_importance_weights_give_the_known_nmac_probability():
    """Toy case: level straight flight, so NMAC ⇔ |HMD| < 152.4 m and |VMD| < 30.5 m.

    Under the nominal distribution (HMD uniform on ±1500 m, VMD uniform on ±152.4 m) the answer is
    (152.4 / 1500) × (30.48 / 152.4) = 0.02032; the proposals put ~15 % of draws there.
    """
    config = PairingConfig()
    rng = np.random.default_rng(13)
    n = 200_000
    hmd = config.hmd_proposal.sample(rng, n)
    vmd = config.vmd_proposal.sample(rng, n)
    weight = miss_distance_weight(config, hmd, vmd)
    nmac = (np.abs(hmd) < 500 * FT_M) & (np.abs(vmd) < 100 * FT_M)
    truth = (500 * FT_M / config.max_hmd_m) * (100 * FT_M / config.max_vmd_m)
    estimate = np.sum(weight * nmac) / n
    standard_error = np.std(weight * nmac) / math.sqrt(n)
    assert nmac.mean() > 5 * truth  # close encounters are sampled often …
    assert abs(estimate - truth) < 4 * standard_error  # … and the weighted estimate is unbiased
    assert np.mean(weight) == pytest.approx(1.0, abs=0.02)
