"""Altitude references: ADS-B pressure altitude against the ownship's pressure altitude when the
autopilot sends SCALED_PRESSURE, geometric altitude against GNSS; the choice in the decision log."""

import json

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from daa_service import mavlink_units as units
from tests.support.harness import ALT, Harness
from tests.support.policies import fixed_action_policy
from tests.support.vehicle import ADSB_ALL_VALID

QNH_OFFSET_M = 250.0  # the ownship's pressure altitude reads 250 m above its GNSS altitude (low pressure)
INTRUDER = ((500.0, 0.0), (-13.0, 0.0))


def test_pressure_altitude_of_the_standard_atmosphere():
    assert units.hpa_to_pressure_altitude_m(1013.25) == pytest.approx(0.0, abs=1e-6)
    assert units.hpa_to_pressure_altitude_m(898.75) == pytest.approx(1000.0, abs=2.0)  # ICAO table


class Flight(Harness):
    """The harness, with the intruder's ADS-B altitude of a given type and an optional baro."""

    def __init__(self, policy, altitude_type, intruder_alt_m, baro, **settings):
        super().__init__(policy, [], **settings)
        self.altitude_type, self.intruder_alt_m, self.baro = altitude_type, intruder_alt_m, baro
        self.intruder = INTRUDER

    def step(self, feed=True):
        whole = abs(self.time_s - round(self.time_s)) < 1e-6
        if whole:
            if self.baro:
                hpa = 1013.25 * (1 - (ALT + QNH_OFFSET_M) / 44330.77) ** (1 / 0.190263)
                message = self.vehicle.autopilot.scaled_pressure_encode(0, hpa, 0.0, 2000)
                self.send(message.pack(self.vehicle.autopilot))
            self.start()
            (east, north), velocity = self.intruder
            t = self.time_s - 100.0
            then = (east + velocity[0] * (t - 1.1), north + velocity[1] * (t - 1.1))
            lat, lon = self.lat_lon(then)
            receiver = self.vehicle.receiver
            frame = receiver.adsb_vehicle_encode(
                0xA1, units.deg_to_deg_e7(lat), units.deg_to_deg_e7(lon), self.altitude_type,
                units.m_to_mm(self.intruder_alt_m), 27000, 1300, 0, b"T1", 14, 1, ADSB_ALL_VALID, 1200,
            )  # fmt: skip
            self.send(frame.pack(receiver))
        super().step(feed)


def engaged_and_reference(tmp_path, altitude_type, intruder_alt_m, baro, **settings):
    log = tmp_path / "d.jsonl"
    policy = fixed_action_policy(tmp_path / "p")
    f = Flight(
        policy, altitude_type, intruder_alt_m, baro, decision_log=log, vertical_threshold_m=100.0, **settings
    )
    f.run(8.0)
    records = [r for r in map(json.loads, log.read_text().splitlines()) if r.get("event") == "decision"] if (
        log.exists()) else []  # fmt: skip
    return f.service.counters["engagements"] > 0, {r["altitude_reference"] for r in records}


PRESSURE, GEOMETRIC = mavlink2.ADSB_ALTITUDE_TYPE_PRESSURE_QNH, mavlink2.ADSB_ALTITUDE_TYPE_GEOMETRIC


def test_pressure_report_at_the_ownship_pressure_level_is_a_threat_with_the_baro(tmp_path):
    """Intruder at the ownship's own pressure altitude: co-altitude, though 250 m above its GNSS altitude."""
    assert engaged_and_reference(tmp_path, PRESSURE, ALT + QNH_OFFSET_M, baro=True) == (True, {"pressure"})


def test_without_the_baro_the_pressure_report_is_compared_with_gnss(tmp_path):
    engaged, references = engaged_and_reference(tmp_path, PRESSURE, ALT + QNH_OFFSET_M, baro=False)
    assert not engaged and references == set()  # 250 m apart by GNSS: beyond the 100 m filter


def test_a_geometric_report_is_compared_with_gnss_even_with_the_baro(tmp_path):
    assert engaged_and_reference(tmp_path, GEOMETRIC, ALT, baro=True)[0]
    assert not engaged_and_reference(tmp_path / "b", GEOMETRIC, ALT + QNH_OFFSET_M, baro=True)[0]


def test_the_gnss_setting_ignores_the_baro(tmp_path):
    engaged, _ = engaged_and_reference(
        tmp_path, PRESSURE, ALT + QNH_OFFSET_M, baro=True, altitude_reference="gnss"
    )
    assert not engaged
