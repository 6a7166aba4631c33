"""The ADS-B sensor model's statistics and the tracker that projects its reports."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.encounter_model.sensor import ALTITUDE_RESOLUTION_M, AdsbSensorModel, Reports, TrafficTracker

N = 200_000


def measured(model: AdsbSensorModel, seed: int = 0) -> tuple[np.ndarray, np.ndarray, Reports]:
    position = np.tile([100.0, -50.0, 300.0], (N, 1))
    velocity = np.tile([20.0, 10.0, 1.0], (N, 1))
    return position, velocity, model.measure(np.random.default_rng(seed), position, velocity)


@pytest.mark.parametrize(("nacp", "epu_m"), [(9, 30.0), (8, 92.6), (10, 10.0)])
def test_position_error_has_the_nacp_bound_as_its_95_percent_radius(nacp, epu_m):
    position, _, reports = measured(AdsbSensorModel(nacp=nacp))
    error = np.hypot(*(reports.position_m[:, :2] - position[:, :2]).T)
    # 200 000 draws: the sample 95th percentile is within ~1 % of the true one.
    assert np.percentile(error, 95) == pytest.approx(epu_m, rel=0.02)
    assert np.abs(np.mean(reports.position_m[:, :2] - position[:, :2], axis=0)).max() < 0.01 * epu_m


@pytest.mark.parametrize(("nacv", "bound_mps"), [(1, 10.0), (2, 3.0), (3, 1.0)])
def test_velocity_error_has_the_nacv_bound_as_its_95_percent_radius(nacv, bound_mps):
    _, velocity, reports = measured(AdsbSensorModel(nacv=nacv))
    error = np.hypot(*(reports.velocity_mps[:, :2] - velocity[:, :2]).T)
    assert np.percentile(error, 95) == pytest.approx(bound_mps, rel=0.02)


def test_altitude_is_quantised_to_25_ft_and_dropouts_have_their_rate():
    position, _, reports = measured(AdsbSensorModel(dropout_probability=0.1, altitude_sd_m=0.0))
    steps = reports.position_m[:, 2] / ALTITUDE_RESOLUTION_M
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
    assert np.abs(reports.position_m[:, 2] - position[:, 2]).max() <= ALTITUDE_RESOLUTION_M / 2 + 1e-9
    # Binomial(200 000, 0.1): standard deviation 0.00067, so 0.003 is 4.5 sigma.
    assert np.mean(~reports.received) == pytest.approx(0.1, abs=0.003)


def test_tslc_is_the_latency_in_whole_seconds():
    assert AdsbSensorModel(latency_s=0.6).tslc_s == 0
    assert AdsbSensorModel(latency_s=1.0).tslc_s == 1
    assert AdsbSensorModel(latency_s=2.7).tslc_s == 2
    _, _, reports = measured(AdsbSensorModel(latency_s=1.4))
    assert np.all(reports.tslc_s == 1)


def test_same_seed_same_errors():
    a = measured(AdsbSensorModel(), seed=3)[2]
    b = measured(AdsbSensorModel(), seed=3)[2]
    np.testing.assert_array_equal(a.position_m, b.position_m)
    np.testing.assert_array_equal(a.received, b.received)


def test_tracker_back_dates_by_tslc_projects_and_goes_stale():
    tracker = TrafficTracker(n=1, k=1, stale_s=5.0)
    report = Reports(
        received=np.array([[True]]),
        position_m=np.array([[[0.0, 0.0, 100.0]]]),
        velocity_mps=np.array([[[10.0, 0.0, 0.0]]]),
        tslc_s=np.array([[1]]),
    )
    tracker.update(np.array([10.0]), report, np.array([True]))
    position, _, fresh = tracker.picture(np.array([12.0]))
    assert fresh[0, 0] and position[0, 0, 0] == pytest.approx(30.0)  # reported for t = 9, projected 3 s
    lost = Reports(report.received & False, report.position_m, report.velocity_mps, report.tslc_s)
    tracker.update(np.array([13.0]), lost, np.array([True]))  # a dropout changes nothing
    assert tracker.picture(np.array([14.0]))[2][0, 0]
    assert not tracker.picture(np.array([14.5]))[2][0, 0]  # 5.5 s after the state it holds


def test_the_loopback_sends_its_adsb_through_the_same_sensor_model(udp_port):
    """daa-sim with the sensor model: dropouts, integer tslc and position errors on the wire."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    from daa_service import mavlink_units as units
    from daa_service.geodesy import east_north_offset
    from sim.loopback.runner import ARDUPILOT_SITL_HOME, LoopbackConfig, LoopbackRun
    from sim.loopback.world import select_encounter
    from sim.scenarios import make_scenario

    port = udp_port()
    listener = mavutil.mavlink_connection(f"udp:127.0.0.1:{port}", source_system=42, source_component=196)
    sensor = AdsbSensorModel(nacp=8, latency_s=1.3, dropout_probability=0.3)
    scenario = make_scenario("head-on")
    encounter = select_encounter(scenario, 2)
    config = LoopbackConfig(
        mavlink=f"udpout:127.0.0.1:{port}", speedup=50.0, wait_for_service_s=0.0, adsb_sensor=sensor
    )
    lat0, lon0, _ = ARDUPILOT_SITL_HOME
    intruder = encounter.intruders[0, 0]
    seen, fix_t = [], None
    with ThreadPoolExecutor(1) as pool:
        run = pool.submit(LoopbackRun(config, scenario, encounter).run)
        while True:
            msg = listener.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                if run.done():
                    break
                continue
            if msg.get_type() == "GLOBAL_POSITION_INT":
                fix_t = units.ms_to_s(msg.time_boot_ms) - config.boot_time_s
            elif msg.get_type() == "ADSB_VEHICLE":
                seen.append((fix_t, msg))
        result = run.result(timeout=5)
    listener.close()
    seconds = int(result["duration_s"])
    assert seconds >= 15
    # Binomial(seconds, 0.7): at least 4 standard deviations inside.
    expected, sd = 0.7 * seconds, math.sqrt(seconds * 0.21)
    assert abs(len(seen) - expected) < 4 * sd + 1
    errors = []
    for t, msg in seen:
        assert msg.tslc == 1  # 1.3 s old, in whole seconds
        at = t + 0.1 - 1.3  # sent just before the tick's fix, the state 1.3 s old
        east, north = east_north_offset(
            lat0, lon0, units.deg_e7_to_deg(msg.lat), units.deg_e7_to_deg(msg.lon)
        )
        errors.append(math.hypot(east - (intruder[0] + intruder[1] * at), north - intruder[2]))
    # Errors of NACp 8 (95 % within 92.6 m): present, and none absurd (P(> 2 × bound) ≈ 1e-5 each).
    assert np.median(errors) > 5.0 and max(errors) < 2 * 92.6
