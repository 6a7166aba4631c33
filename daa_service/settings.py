"""The service's settings: one pydantic model from a TOML file, ``DAA_*`` environment variables and flags.

Precedence: flags over environment over TOML over defaults. Every field has a flag
(``--max-tracks 20``) and an environment variable (``DAA_MAX_TRACKS=20``); the TOML file
(``--config daa.toml`` or ``DAA_CONFIG``) uses the field names as keys (``max_tracks = 20``).
"""

from __future__ import annotations

import argparse
import os
import tomllib
from contextvars import ContextVar
from pathlib import Path
from typing import Annotated, Any, Literal, get_args, get_origin

from pydantic import BeforeValidator, Field, ValidationError, model_validator
from pydantic_settings import BaseSettings, InitSettingsSource, SettingsConfigDict

from daa_service.core.protection import ProtectedVolume, alert_defaults, resolve_protection
from daa_service.core.validation import describe_validation_error

_TOML_VALUES: ContextVar[dict[str, Any] | None] = ContextVar("toml_values", default=None)


class SettingsError(Exception):
    """Settings that cannot be used; the message is meant for the user."""


def _int_any_base(value: Any) -> Any:
    """Accept ``0xABCDEF`` style strings for addresses."""
    return int(value, 0) if isinstance(value, str) else value


IcaoAddress = Annotated[int, BeforeValidator(_int_any_base), Field(ge=0, le=0xFFFFFFFF)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class ServiceSettings(BaseSettings):
    """Everything ``daa-service`` can be told."""

    model_config = SettingsConfigDict(env_prefix="DAA_", extra="forbid", validate_default=True)

    mavlink: str = Field(
        default="udp:127.0.0.1:14550", min_length=1, description="pymavlink connection string."
    )
    policy: Path | None = Field(default=None, description="Policy directory; default: the best shipped one.")
    policies_dir: Path | None = Field(
        default=None, description="Where the shipped policies are; default: the repository's policies/."
    )
    system_id: int = Field(default=1, ge=1, le=255, description="Our MAVLink system id.")
    component_id: int = Field(default=196, ge=1, le=255, description="Our MAVLink component id.")
    autopilot_system_id: int | None = Field(
        default=None,
        ge=1,
        le=255,
        description="The autopilot's system id; default: learned from its heartbeat.",
    )
    own_icao: IcaoAddress | None = Field(
        default=None, description="Our ADS-B address; its reports are ignored."
    )
    signing_key_file: Path | None = Field(
        default=None,
        description="MAVLink 2 signing key file (32 raw bytes or 64 hex characters, owner-only "
        "permissions): sign what is sent, refuse what is not signed with it.",
    )
    untrusted_tracks: Literal["ignore", "use"] = Field(
        default="ignore",
        description="Tracks whose reports jump more than their velocity explains: ignore them, or use them.",
    )
    jump_tolerance_m: Positive = Field(
        default=150.0, description="A report this far (plus timing slack) from its prediction is a jump."
    )
    distrust_s: Positive = Field(default=10.0, description="A track is untrusted this long after a jump.")
    ownship_echo_distance_m: float = Field(
        default=50.0, ge=0, description="Traffic this close horizontally to the ownship …"
    )
    ownship_echo_vertical_m: float = Field(default=100.0, ge=0, description="… and vertically …")
    ownship_echo_speed_mps: float = Field(
        default=3.0, ge=0, description="… and this close in velocity is the ownship itself: dropped."
    )
    cooperative_traffic: bool = Field(
        default=True, description="Take GLOBAL_POSITION_INT of other systems as traffic."
    )
    setpoint_mode: Literal["auto", "velocity", "plane", "yaw"] = Field(
        default="auto", description="How headings are commanded; auto: plane for fixed wing, else velocity."
    )
    release: Literal["resume", "cancel"] = Field(
        default="resume",
        description="After avoidance: resume the heading held before, or cancel the override.",
    )
    set_guided_mode: bool = Field(
        default=False,
        description="Switch the autopilot to GUIDED (PX4: OFFBOARD) on engaging; the mode held before "
        "is restored on release.",
    )
    min_avoidance_speed_mps: float | None = Field(
        default=None,
        ge=0,
        description="Velocity setpoints (copters) fly the avoidance at least this fast (a hovering copter "
        "is moved); default: the lowest ownship speed of the policy's envelope.",
    )
    engage_during_takeoff: bool = Field(
        default=False,
        description="Engage while the autopilot reports the vehicle on the ground or taking off "
        "(EXTENDED_SYS_STATE, or a take-off mode); by default it only alerts then.",
    )
    handback_fallback_mode: Literal["loiter", "rtl", "none"] = Field(
        default="loiter",
        description="After release, when the vehicle was already in GUIDED and its override cannot be "
        "cancelled: the mode it is put in (none: left in GUIDED).",
    )
    request_streams: bool = Field(
        default=True,
        description="Ask the autopilot (SET_MESSAGE_INTERVAL) for the messages the service reads.",
    )
    monitor_late_s: Positive = Field(
        default=10.0,
        description="The policy's heading is unsafe when, flown straight, it reaches the protected radius "
        "within this time while another heading keeps clear: the fallback resolver decides.",
    )
    policy_failure: Literal["exit", "fallback"] = Field(
        default="exit",
        description="A policy that cannot be loaded: exit (code 2), or run with the fallback resolver alone.",
    )
    altitude_reference: Literal["auto", "gnss"] = Field(
        default="auto",
        description="auto: ADS-B pressure altitudes are compared with the ownship's pressure altitude "
        "(SCALED_PRESSURE) when the autopilot sends it, geometric ones with its GNSS altitude; gnss: "
        "every ADS-B altitude with the GNSS altitude.",
    )
    max_heading_lead_deg: float = Field(
        default=30.0,
        gt=0,
        lt=180,
        description="The commanded heading never leads the observed course by more than this.",
    )
    ownship_stale_s: Positive = Field(default=1.0, description="Wall time without ownship state → stale.")
    track_stale_s: Positive = Field(default=5.0, description="Vehicle time after which a track is dropped.")
    max_tracks: int = Field(default=50, ge=1, le=10_000, description="Size of the track table.")
    horizon_s: Positive = Field(default=60.0, description="Look-ahead of the closest-approach test.")
    protection: str = Field(
        default="paper",
        min_length=1,
        description="Protected volume: paper, nmac, f3442, do365 or a JSON/TOML file; picks the shipped "
        "policy and the alert distances left unset.",
    )
    allow_smaller_policy: bool = Field(
        default=False, description="Fly a policy trained for a smaller protected volume than the one chosen."
    )
    vertical_threshold_m: Positive | None = Field(
        default=None,
        description="Intruders farther apart vertically are not threats; default from the volume.",
    )
    high_time_s: Positive | None = Field(
        default=None,
        description="HIGH: closest approach within this time (default 30 s; 25 s for nmac) …",
    )
    high_distance_m: Positive | None = Field(
        default=None, description="… and within this distance (default 3 volume radii; 2 for nmac) …"
    )
    high_vertical_m: Positive | None = Field(
        default=None,
        description="… and this altitude difference at it (default 2 half-heights, 1.5 for nmac; none "
        "for paper).",
    )
    high_keep_vertical_m: Positive | None = Field(
        default=None,
        description="A HIGH threat stays HIGH within this altitude difference at the closest approach "
        "(default high_vertical_m; 2 half-heights for nmac).",
    )
    high_range_m: Positive | None = Field(
        default=None,
        description="HIGH whatever the time once the range is within this (default 3 volume radii).",
    )
    low_time_s: Positive | None = Field(
        default=None,
        description="LOW: closest approach within this time (default 60 s) …",
    )
    low_distance_m: Positive | None = Field(
        default=None, description="… and within this distance (default 6 volume radii)."
    )
    hold_s: Positive = Field(
        default=2.0, description="A threat level falls, and the service releases, only after this long."
    )
    hold_limit_s: Positive = Field(
        default=120.0,
        description="Holding (no threat HIGH, the way back not clear: the service steers towards it) ends "
        "after this long (vehicle time): the service hands back anyway and says so.",
    )
    setpoint_period_s: Positive = Field(
        default=0.5, le=0.5, description="Repeat period of velocity setpoints (vehicle time)."
    )
    collision_period_s: Positive = Field(default=1.0, description="COLLISION period per threat.")
    collision_linger_s: float = Field(
        default=5.0, ge=0, description="Keep reporting this long after a threat clears."
    )
    yaw_rate_deg_s: Positive = Field(default=10.0, description="Yaw rate of CONDITION_YAW (deg/s).")
    plane_turn_accel_mps2: float | None = Field(
        default=None,
        gt=0,
        description="Lateral acceleration limit of GUIDED_CHANGE_HEADING (m/s²); default: g·tan of the "
        "autopilot's roll limit (ROLL_LIMIT_DEG / LIM_ROLL_CD) when it reports it, else g·tan(35°).",
    )
    receive_buffer_bytes: int = Field(
        default=4 * 1024 * 1024, ge=65536, description="Socket receive buffer of UDP links (bytes)."
    )
    decision_log: Path | None = Field(default=None, description="JSON-lines decision log file.")
    log_format: Literal["keyvalue", "json"] = Field(default="keyvalue", description="Log lines on stderr.")
    log_level: Literal["debug", "info", "warning", "error"] = Field(default="info", description="Log level.")

    @model_validator(mode="after")
    def _thresholds_nest(self) -> ServiceSettings:
        defaults = alert_defaults(self.volume)
        self.high_keep_vertical_m = self.high_keep_vertical_m or defaults.high_keep_vertical_for(
            self.high_vertical_m
        )
        self.high_time_s = self.high_time_s or defaults.high_time_s
        self.high_distance_m = self.high_distance_m or defaults.high_distance_m
        self.high_vertical_m = self.high_vertical_m or defaults.high_vertical_m
        self.high_range_m = self.high_range_m or defaults.high_range_m
        self.low_time_s = self.low_time_s or defaults.low_time_s
        self.low_distance_m = self.low_distance_m or defaults.low_distance_m
        self.vertical_threshold_m = self.vertical_threshold_m or defaults.vertical_m
        if self.high_time_s > self.low_time_s or self.high_distance_m > self.low_distance_m:
            raise ValueError("HIGH thresholds must lie within the LOW ones (high_* <= low_*)")
        if self.high_keep_vertical_m < self.high_vertical_m:
            raise ValueError("high_keep_vertical_m must not be below high_vertical_m")
        return self

    @property
    def volume(self) -> ProtectedVolume:
        """The protected volume named (or read from the file) by ``protection``."""
        return resolve_protection(self.protection)

    @classmethod
    def settings_customise_sources(cls, settings_cls, init_settings, env_settings, **_unused):
        toml = InitSettingsSource(settings_cls, init_kwargs=_TOML_VALUES.get() or {})
        return (init_settings, env_settings, toml)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="daa-service",
        description="Detect and avoid over MAVLink: ADS-B and ownship state in, heading setpoints out.",
        epilog="Every flag is also an environment variable DAA_<NAME> and a key of the TOML file.",
    )
    parser.add_argument("--config", type=Path, help="TOML settings file (or DAA_CONFIG).")
    for name, field in ServiceSettings.model_fields.items():
        flag = "--" + name.replace("_", "-")
        choices = get_args(field.annotation) if get_origin(field.annotation) is Literal else ()
        shown = f" One of: {', '.join(choices)}." if choices else ""
        text = f"{field.description}{shown} Default: {field.default}. Env: DAA_{name.upper()}."
        if field.annotation is bool:
            parser.add_argument(flag, dest=name, action=argparse.BooleanOptionalAction, help=text)
        else:
            parser.add_argument(flag, dest=name, metavar=name.upper(), help=text)
    return parser


def load_settings(argv: list[str] | None = None) -> ServiceSettings:
    """Settings from flags, environment and the TOML file; :class:`SettingsError` when invalid."""
    args = vars(build_parser().parse_args(argv))
    config = args.pop("config") or os.environ.get("DAA_CONFIG")
    flags = {name: value for name, value in args.items() if value is not None}
    token = _TOML_VALUES.set(read_toml(Path(config)) if config else {})
    try:
        return ServiceSettings(**flags)
    except ValidationError as error:
        raise SettingsError(f"invalid settings: {describe_validation_error(error)}") from None
    finally:
        _TOML_VALUES.reset(token)


def read_toml(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SettingsError(f"settings file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as error:
        raise SettingsError(f"settings file {path} cannot be read: {error}") from None
    except tomllib.TOMLDecodeError as error:
        raise SettingsError(f"settings file {path} is not valid TOML: {error}") from None
