"""The figures the field reports, importance-weighted, with confidence intervals.

On one set of paired encounters with weights ``w`` (nominal / proposal), for each controller:

``p_nmac``               Σ w·NMAC / Σ w, and its 95 % Wilson interval on the Kish effective sample
                         size ``(Σ w)² / Σ w²``; the same for ``p_lowc`` (loss of well clear) and
                         ``violation_rate`` (the chosen volume);
``risk_ratio``           p_nmac(controller) / p_nmac(unequipped) on the same encounters, its 95 %
                         interval from a paired Poisson bootstrap (``BOOTSTRAP_SAMPLES`` replicates,
                         seeded); ``lowc_ratio`` the same for loss of well clear;
``alert_rate``           weighted fraction of encounters with an alert (the first departure from the
                         intended course or level flight);
``nuisance_alert_rate``  weighted fraction, among the encounters whose unequipped flight stays out
                         of the chosen volume, of those with an alert;
``alert_to_cpa_s``       weighted median (and 10th percentile) over alerted encounters of the time
                         from the first alert to the unmitigated closest approach;
``min_separation_m``     p1 and p50 over encounters of the closest horizontal approach (unweighted).
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from sim.encounter_model.flight import FlightOutcomes

Z95 = 1.959963984540054
BOOTSTRAP_SAMPLES = 400


def weighted_rate(weight: np.ndarray, event: np.ndarray) -> tuple[float, tuple[float, float]]:
    """Weighted proportion and its 95 % Wilson interval on the effective sample size."""
    total = float(weight.sum())
    p = float((weight * event).sum() / total)
    n_eff = total**2 / float((weight**2).sum())
    denominator = 1.0 + Z95**2 / n_eff
    centre = (p + Z95**2 / (2 * n_eff)) / denominator
    half = Z95 * math.sqrt(p * (1 - p) / n_eff + Z95**2 / (4 * n_eff**2)) / denominator
    return p, (max(0.0, centre - half), min(1.0, centre + half))


def ratio_with_interval(
    weight: np.ndarray, equipped: np.ndarray, unequipped: np.ndarray, seed: int
) -> tuple[float | None, tuple[float | None, float | None]]:
    """Σ w·equipped / Σ w·unequipped and its paired-bootstrap 95 % interval (None when undefined).

    Each replicate gives every encounter a Poisson(1) multiplicity. Only the k encounters with an
    event in either flight move a replicate, so only theirs are drawn, as a Poisson(k) number of
    uniform picks among them (how often each is picked is an independent Poisson(1) draw).
    """
    base = float((weight * unequipped).sum())
    if base == 0:
        return None, (None, None)
    ratio = float((weight * equipped).sum()) / base
    involved = np.flatnonzero(equipped | unequipped)
    a, b = (weight * equipped)[involved], (weight * unequipped)[involved]
    rng = np.random.default_rng(seed)
    replicates = np.empty(BOOTSTRAP_SAMPLES)
    for r in range(BOOTSTRAP_SAMPLES):
        picks = rng.integers(0, len(involved), rng.poisson(len(involved)))
        denominator = float(b[picks].sum())
        replicates[r] = float(a[picks].sum()) / denominator if denominator > 0 else np.nan
    low, high = np.nanpercentile(replicates, [2.5, 97.5])
    return ratio, (float(low), float(high))


def weighted_quantile(values: np.ndarray, weight: np.ndarray, q: float) -> float | None:
    """The weighted ``q`` quantile (None for no values)."""
    if len(values) == 0:
        return None
    order = np.argsort(values)
    cumulative = np.cumsum(weight[order])
    return float(values[order][np.searchsorted(cumulative, q * cumulative[-1])])


class SafetyFigures(BaseModel):
    """One controller's figures on a set of paired encounters (the ``--json`` object)."""

    model_config = ConfigDict(extra="forbid")

    controller: str
    encounters: int
    nmacs: int = Field(description="Encounters with an NMAC, unweighted.")
    p_nmac: float
    p_nmac_ci: tuple[float, float]
    nmac_rate: float = Field(description="The same as p_nmac (the name other reports use).")
    p_lowc: float
    p_lowc_ci: tuple[float, float]
    violation_rate: float
    violation_rate_ci: tuple[float, float]
    risk_ratio: float | None
    risk_ratio_ci: tuple[float | None, float | None]
    lowc_ratio: float | None
    lowc_ratio_ci: tuple[float | None, float | None]
    alert_rate: float
    nuisance_alert_rate: float | None
    alert_to_cpa_s_median: float | None
    alert_to_cpa_s_p10: float | None
    min_separation_m: dict[str, float] = Field(
        description="p1 and p50 over encounters of the closest horizontal approach flown, unweighted."
    )
    seconds: float


def safety_figures(
    name: str,
    outcome: FlightOutcomes,
    unequipped: FlightOutcomes,
    weight: np.ndarray,
    tca_s: np.ndarray,
    seed: int,
    seconds: float,
) -> SafetyFigures:
    """The figures of ``outcome`` against the ``unequipped`` flights of the same encounters."""
    p_nmac, p_nmac_ci = weighted_rate(weight, outcome.nmac)
    p_lowc, p_lowc_ci = weighted_rate(weight, outcome.lowc)
    violation, violation_ci = weighted_rate(weight, outcome.violation)
    risk, risk_ci = ratio_with_interval(weight, outcome.nmac, unequipped.nmac, seed)
    lowc, lowc_ci = ratio_with_interval(weight, outcome.lowc, unequipped.lowc, seed + 1)
    alert_rate, _ = weighted_rate(weight, outcome.alerted)
    clear = ~unequipped.violation
    nuisance = (
        float((weight * (outcome.alerted & clear)).sum() / (weight * clear).sum()) if clear.any() else None
    )
    alerted = outcome.alerted & np.isfinite(tca_s)
    lead = tca_s[alerted] - outcome.alert_time_s[alerted]
    p1, p50 = np.percentile(outcome.min_horizontal_m, [1, 50])
    return SafetyFigures(
        controller=name,
        encounters=len(outcome),
        nmacs=int(outcome.nmac.sum()),
        p_nmac=p_nmac,
        p_nmac_ci=p_nmac_ci,
        nmac_rate=p_nmac,
        p_lowc=p_lowc,
        p_lowc_ci=p_lowc_ci,
        violation_rate=violation,
        violation_rate_ci=violation_ci,
        risk_ratio=risk,
        risk_ratio_ci=risk_ci,
        lowc_ratio=lowc,
        lowc_ratio_ci=lowc_ci,
        alert_rate=alert_rate,
        nuisance_alert_rate=nuisance,
        alert_to_cpa_s_median=weighted_quantile(lead, weight[alerted], 0.5),
        alert_to_cpa_s_p10=weighted_quantile(lead, weight[alerted], 0.1),
        min_separation_m={"p1": float(p1), "p50": float(p50)},
        seconds=seconds,
    )
