"""The protected volume: the one definition of "too close", shared by simulator, trainer, evaluator, runtime.

A volume is a cylinder around the ownship: a horizontal radius and a vertical half-height (none:
the cylinder is infinitely tall, the paper's plane). Optionally a time threshold makes it DO-365's
well clear: horizontally, an intruder is inside when its range is within the radius (DMOD) or when
it closes with a *modified tau* ``(r² - DMOD²) / (-r·ṙ)`` within ``tau_mod_s`` and a horizontal
miss distance at the closest approach within ``hmd_m``; vertically, when the altitude difference is
within the half-height. A violation needs both.

Presets (``PRESETS``, the names of ``--protection``):

``paper``   50 m, no vertical limit: the paper's collision distance.
``nmac``    near mid-air collision, 500 ft / 100 ft (152.4 m / 30.5 m).
``f3442``   ASTM F3442 small-UAS well clear, 2000 ft / 250 ft (609.6 m / 76.2 m).
``do365``   RTCA DO-365 Phase I well clear: DMOD 4000 ft (1219.2 m), h* 450 ft (137.16 m),
            modified tau 35 s, HMD* 4000 ft.

NMAC (``NMAC``) is always reported beside the chosen volume. A custom volume is a JSON or TOML
file with the fields of :class:`ProtectedVolume`.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from daa_service.core.validation import describe_validation_error

FT_M = 0.3048


class ProtectionError(ValueError):
    """A protected volume that cannot be used; the message is meant for the user."""


class ProtectedVolume(BaseModel):
    """A cylinder (radius, half-height), optionally with DO-365's modified-tau test (SI units)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field(default="custom", min_length=1, description="Name shown in reports.")
    horizontal_m: float = Field(gt=0, allow_inf_nan=False, description="Horizontal radius (DMOD), m.")
    vertical_m: float | None = Field(
        default=None, gt=0, allow_inf_nan=False, description="Vertical half-height, m; none: unlimited."
    )
    tau_mod_s: float | None = Field(
        default=None, gt=0, allow_inf_nan=False, description="Modified-tau threshold, s; none: no time test."
    )
    hmd_m: float | None = Field(
        default=None, gt=0, allow_inf_nan=False, description="HMD* of the tau test, m; default the radius."
    )

    @property
    def half_height_m(self) -> float:
        """The vertical half-height, infinite when unlimited."""
        return math.inf if self.vertical_m is None else self.vertical_m

    @property
    def tau_s(self) -> float:
        """The modified-tau threshold, 0 when there is no time test."""
        return 0.0 if self.tau_mod_s is None else self.tau_mod_s

    @property
    def miss_m(self) -> float:
        """HMD* of the time test (the radius unless given)."""
        return self.horizontal_m if self.hmd_m is None else self.hmd_m

    def covers(self, other: ProtectedVolume) -> bool:
        """Whether keeping out of this volume also keeps out of ``other`` (each limit at least as large)."""
        return (
            self.horizontal_m >= other.horizontal_m - 1e-9
            and self.half_height_m >= other.half_height_m - 1e-9
            and self.tau_s >= other.tau_s - 1e-9
            and (other.tau_mod_s is None or self.miss_m >= other.miss_m - 1e-9)
        )

    def horizontally_inside(self, relative_position: np.ndarray, relative_velocity: np.ndarray) -> np.ndarray:
        """Horizontal part of the test for arrays (..., 2), intruder minus ownship."""
        p = np.asarray(relative_position, dtype=np.float64)
        v = np.asarray(relative_velocity, dtype=np.float64)
        range_sq = np.sum(p * p, axis=-1)
        inside = range_sq < self.horizontal_m**2
        if self.tau_mod_s is None:
            return inside
        closure = np.sum(p * v, axis=-1)  # r·ṙ, negative when closing
        speed_sq = np.sum(v * v, axis=-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            tau = np.where(closure < 0, (range_sq - self.horizontal_m**2) / -closure, np.inf)
            t_cpa = np.where(speed_sq > 1e-12, np.maximum(-closure / speed_sq, 0.0), 0.0)
        miss = p + v * t_cpa[..., None]
        hmd = np.hypot(miss[..., 0], miss[..., 1])
        return inside | ((closure < 0) & (tau <= self.tau_mod_s) & (hmd <= self.miss_m))

    def inside(
        self, relative_position: np.ndarray, relative_velocity: np.ndarray, altitude_difference_m: np.ndarray
    ) -> np.ndarray:
        """Whether intruders are inside the volume: horizontal (..., 2) and vertical (...) parts."""
        vertical = np.abs(np.asarray(altitude_difference_m, dtype=np.float64)) < self.half_height_m
        return vertical & self.horizontally_inside(relative_position, relative_velocity)

    def describe(self) -> str:
        vertical = "no vertical limit" if self.vertical_m is None else f"±{self.vertical_m:g} m"
        tau = "" if self.tau_mod_s is None else f", modified tau {self.tau_mod_s:g} s"
        return f"{self.name}: {self.horizontal_m:g} m, {vertical}{tau}"


PRESETS: dict[str, ProtectedVolume] = {
    "paper": ProtectedVolume(name="paper", horizontal_m=50.0),
    "nmac": ProtectedVolume(name="nmac", horizontal_m=500 * FT_M, vertical_m=100 * FT_M),
    "f3442": ProtectedVolume(name="f3442", horizontal_m=2000 * FT_M, vertical_m=250 * FT_M),
    "do365": ProtectedVolume(
        name="do365", horizontal_m=4000 * FT_M, vertical_m=450 * FT_M, tau_mod_s=35.0, hmd_m=4000 * FT_M
    ),
}
NMAC = PRESETS["nmac"]
"""Near mid-air collision, reported whatever volume is chosen."""
PAPER = PRESETS["paper"]


def resolve_protection(name_or_file: str | Path) -> ProtectedVolume:
    """A preset by name, or a custom volume from a JSON or TOML file; :class:`ProtectionError` otherwise."""
    text = str(name_or_file)
    if text in PRESETS:
        return PRESETS[text]
    path = Path(text)
    if not path.is_file():
        raise ProtectionError(
            f"protection {text!r}: neither a preset ({', '.join(PRESETS)}) nor a JSON/TOML file"
        )
    try:
        content = path.read_text()
        raw = tomllib.loads(content) if path.suffix.lower() == ".toml" else json.loads(content)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, tomllib.TOMLDecodeError) as error:
        raise ProtectionError(f"protection file {path}: cannot be read ({error})") from None
    if not isinstance(raw, dict):
        raise ProtectionError(f"protection file {path}: must hold an object of volume fields")
    try:
        return ProtectedVolume.model_validate({"name": path.stem, **raw})
    except ValidationError as error:
        raise ProtectionError(f"protection file {path}: {describe_validation_error(error)}") from None


def smaller_volume_problem(trained: ProtectedVolume, asked: ProtectedVolume) -> str | None:
    """Why a policy trained for ``trained`` must not fly ``asked`` (None when it may)."""
    if trained.covers(asked):
        return None
    return (
        f"the policy was trained for {trained.describe()}, smaller than the volume asked "
        f"({asked.describe()}); choose a policy made for it or allow a smaller policy explicitly"
    )


@dataclass(frozen=True)
class AlertDefaults:
    """The alerting thresholds a volume gets unless the user sets them."""

    high_time_s: float
    high_distance_m: float
    high_vertical_m: float
    high_range_m: float
    high_keep_vertical_m: float
    low_time_s: float
    low_distance_m: float
    vertical_m: float

    def high_keep_vertical_for(self, high_vertical_m: float | None) -> float:
        """Where a HIGH threat stays HIGH vertically when the user sets ``high_vertical_m`` (None:
        not set): a vertical limit set alone is its own keep limit, else the volume's."""
        return self.high_keep_vertical_m if high_vertical_m is None else high_vertical_m


@dataclass(frozen=True)
class HighAlertScale:
    """Where a volume's HIGH alert begins: a closest approach within ``time_s`` and ``radii`` radii,
    and vertically within ``half_heights``; a HIGH threat stays within ``keep_half_heights``."""

    time_s: float
    radii: float
    half_heights: float = 2.0
    keep_half_heights: float | None = None  # default half_heights


HIGH_ALERT_SCALE = HighAlertScale(time_s=30.0, radii=3.0)
"""HIGH for a volume without its own scale: within 30 s and 3 radii (the paper volume's 150 m)."""

PRESET_HIGH_ALERT_SCALES: dict[ProtectedVolume, HighAlertScale] = {
    NMAC: HighAlertScale(time_s=25.0, radii=2.0, half_heights=1.5, keep_half_heights=2.0),
    PRESETS["f3442"]: HighAlertScale(time_s=30.0, radii=1.0, half_heights=1.0, keep_half_heights=2.0),
}
"""Presets whose HIGH alert is measured apart. NMAC: DAIDALUS's DO-365 warning time, 25 s, and
2 radii (304.8 m: more than the 1.8 volumes its policy keeps, so the policy is not cut off before
it has its margin); raised within 1.5 half-heights at the closest approach (45.7 m, the NMAC's
30.5 m and a margin for the altitude and vertical-rate errors) and kept within 2 (61 m), so that
the policy is not cut off while its manoeuvre separates. F3442: a loss of well clear predicted
within 30 s (a closest approach inside 609.6 m and 76.2 m), kept within 2 half-heights (152.4 m):
wider thresholds alert in most encounters for little more well clear kept.
docs/encounter-model.md measures both."""


def alert_defaults(volume: ProtectedVolume) -> AlertDefaults:
    """The thresholds of ``volume``'s alerting; each level is reached within its time of the closest
    approach, or with the intruder already within its distance (DO-365's distance modifier).

    LOW within 60 s and 6 radii; traffic is vertically relevant within 4 half-heights (300 m
    without a vertical limit). HIGH, where the service acts: a closest approach within the
    volume's :class:`HighAlertScale` (vertically within 2 half-heights unless it says otherwise),
    or the intruder already within 3 radii (for ``nmac``, 457.2 m: a slowly overtaking intruder).
    """
    vertical = 300.0 if volume.vertical_m is None else 4.0 * volume.vertical_m
    high = PRESET_HIGH_ALERT_SCALES.get(volume, HIGH_ALERT_SCALE)
    keep = high.half_heights if high.keep_half_heights is None else high.keep_half_heights
    half = volume.half_height_m
    radius = volume.horizontal_m
    return AlertDefaults(
        high.time_s, high.radii * radius, high.half_heights * half, 3.0 * radius, keep * half, 60.0,
        6.0 * radius, vertical,
    )  # fmt: skip
