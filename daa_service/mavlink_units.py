"""MAVLink wire units ↔ SI: the only place that knows degE7, mm, cm/s and centidegrees.

The service's decoding layer uses the ``*_to_si`` direction; the loopback simulator, which plays
the vehicle, uses the ``si_to_*`` direction. Invalid-value sentinels are defined here too.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

INT32_MAX = 2**31 - 1
UINT16_MAX = 2**16 - 1


def deg_e7_to_deg(value: int) -> float:
    return value * 1e-7


def deg_to_deg_e7(value_deg: float) -> int:
    return round(value_deg * 1e7)


def mm_to_m(value: int) -> float:
    return value * 1e-3


def m_to_mm(value_m: float) -> int:
    return round(value_m * 1e3)


def cm_to_m(value: int) -> float:
    """cm or cm/s to m or m/s."""
    return value * 1e-2


def m_to_cm(value_m: float) -> int:
    """m or m/s to cm or cm/s."""
    return round(value_m * 1e2)


def cdeg_to_rad(value: int) -> float:
    return math.radians(value * 1e-2)


def rad_to_cdeg(value_rad: float) -> int:
    """A heading in [0, 2π) as centidegrees in [0, 36000)."""
    return round(math.degrees(value_rad % (2.0 * math.pi)) * 100.0) % 36000


STANDARD_PRESSURE_HPA = 1013.25


def hpa_to_pressure_altitude_m(pressure_hpa: float) -> float:
    """Pressure altitude (m) of a static pressure (hPa): the ICAO standard atmosphere's troposphere,
    referenced to 1013.25 hPa, as ADS-B barometric altitude is."""
    return 44330.77 * (1.0 - (pressure_hpa / STANDARD_PRESSURE_HPA) ** 0.190263)


def ms_to_s(value: int) -> float:
    return value * 1e-3


def s_to_ms(value_s: float) -> int:
    return round(value_s * 1e3)


def encode_adsb_vehicle(
    mav: mavlink2.MAVLink,
    icao: int,
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    v_east_mps: float,
    v_north_mps: float,
    callsign: bytes,
    emitter_type: int,
    tslc_s: int,
    flags: int,
    v_up_mps: float = 0.0,
) -> mavlink2.MAVLink_adsb_vehicle_message:
    """ADSB_VEHICLE as ArduPilot's simulated receiver reports it: QNH altitude, squawk 1200; course
    and ground speed from the east/north velocity; the vertical speed (0 from ArduPilot's simulated
    receiver, which reports none) up positive."""
    return mav.adsb_vehicle_encode(
        icao,
        deg_to_deg_e7(lat_deg),
        deg_to_deg_e7(lon_deg),
        mavlink2.ADSB_ALTITUDE_TYPE_PRESSURE_QNH,
        m_to_mm(alt_m),
        rad_to_cdeg(math.atan2(v_east_mps, v_north_mps)),
        m_to_cm(math.hypot(v_east_mps, v_north_mps)),
        m_to_cm(v_up_mps),
        callsign,
        emitter_type,
        tslc_s,
        flags,
        1200,
    )
