"""The ``service`` controller: the policy flown under daa-service's own alerting and engagement rules."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from daa_service.alerting import Alerter, CpaDetector, ThreatLevel, Threshold
from daa_service.core.protection import NMAC, alert_defaults
from daa_service.engagement import Engagement
from daa_service.guidance import course_is_clear
from daa_service.policy import load_policy
from daa_service.settings import ServiceSettings
from daa_service.tracks import Projection
from sim.controllers import ServiceController, make_controller
from sim.encounter_model.flight import fly
from sim.encounter_model.run import ModelRun, sample_block
from tests.test_encounter_flight import F3442, combined, straight_encounter

POLICY = Path(__file__).resolve().parent.parent / "policies" / "general-nmac"


class _Recorder(ServiceController):
    """Records, at every step, the picture it saw, whether it was engaged and which rows it decided."""

    def reset(self, sim):
        super().reset(sim)
        self.steps = []

    def act(self, sim):
        picture = sim.picture()
        picture = dataclasses.replace(
            picture, **{f.name: np.copy(getattr(picture, f.name)) for f in dataclasses.fields(picture)}
        )
        action = super().act(sim)
        self.steps.append((float(sim.steps[0] * sim.scenario.dt_s), picture, self.engaged.copy(), action))
        return action


def _service_reference(steps, row: int, volume) -> tuple[list[bool], list[bool]]:
    """The service's own Alerter and Engagement on one encounter's pictures: engaged, and deciding."""
    s = ServiceSettings.model_fields
    alerting = alert_defaults(volume)
    alerter = Alerter(
        CpaDetector(s["horizon_s"].default, alerting.vertical_m),
        low=Threshold(alerting.low_time_s, alerting.low_distance_m),
        high=Threshold(
            alerting.high_time_s,
            alerting.high_distance_m,
            alerting.high_vertical_m,
            alerting.high_range_m,
            alerting.high_keep_vertical_m,
        ),
        hold_s=s["hold_s"].default,
    )
    engagement = Engagement(s["hold_s"].default)
    engaged, deciding = [], []
    for now, picture, _, _ in steps:
        own_xy, own_v = picture.own_position[row], picture.own_velocity[row]
        present = picture.present[row]
        projection = Projection(
            keys=[(0, i) for i in np.flatnonzero(present)],
            position=picture.intruder_position[row, present] - own_xy,
            velocity=picture.intruder_velocity[row, present],
            relative_velocity=picture.intruder_velocity[row, present] - own_v,
            altitude_delta_m=picture.intruder_vertical[row, present, 0] - picture.own_vertical[row, 0],
            vertical_rate_delta_mps=picture.intruder_vertical[row, present, 1] - picture.own_vertical[row, 1],
            age_s=np.zeros(int(present.sum())),
        )
        alerts = alerter.update(now, projection)
        close = alerts.vertically_close
        speed = float(np.hypot(*own_v))
        resume_clear = course_is_clear(
            float(picture.intended_course_rad[row]), speed, projection.position[close],
            projection.velocity[close], s["horizon_s"].default, alerting.high_distance_m,
        )  # fmt: skip
        engagement.update(now, alerts.worst, lambda clear=resume_clear: clear)
        engaged.append(engagement.engaged)
        deciding.append(engagement.engaged and alerts.worst is ThreatLevel.HIGH)
    return engaged, deciding


def test_engagement_is_the_services_on_model_encounters():
    """Row by row, the batched alerting and engagement equal daa-service's Alerter (with its LOW level)
    and Engagement state machine fed the same pictures; the policy flies exactly the deciding steps."""
    run = ModelRun(model="fwse", encounters=60, seed=4, block_size=60)
    encounters = sample_block(run, 0)
    controller = _Recorder(load_policy(POLICY))
    fly(controller, encounters, NMAC, F3442, NMAC, run.sensor, seed=5)
    engaged_rows = 0
    for row in range(len(encounters)):
        engaged, deciding = _service_reference(controller.steps, row, NMAC)
        assert [bool(step[2][row]) for step in controller.steps] == engaged, row
        hold = controller.hold_action
        for (_, _, _, action), decides, was in zip(controller.steps, deciding, engaged, strict=True):
            if was and not decides:
                assert action[row] == hold  # engaged without a HIGH threat: heading and height held
        engaged_rows += any(engaged)
    assert 5 <= engaged_rows < len(encounters)  # both kinds of encounter are in the sample


def test_service_avoids_a_head_on_and_ignores_traffic_far_abeam():
    """A level head-on is avoided; an intruder passing 1 km abeam never raises HIGH, so the service flies
    its mission untouched (no alert), and after the head-on it is back on its course."""
    policy = load_policy(POLICY)
    encounters = combined(straight_encounter(0.0, 0.0), straight_encounter(1000.0, 0.0))
    out = fly(make_controller("service", policy), encounters, NMAC, F3442, NMAC)
    assert not out.nmac[0] and out.alerted[0]
    assert not out.alerted[1] and out.min_horizontal_m[1] > 990.0
    assert fly(make_controller("straight"), encounters, NMAC, F3442, NMAC).nmac[0]


def test_service_figures_on_f3442_use_that_volumes_thresholds():
    """The HIGH distance comes from the chosen volume: F3442's radius (609.6 m) engages for a 500 m
    pass, which NMAC's 2 radii (304.8 m) leave alone, and not for a 1 km pass."""
    policy = load_policy(POLICY)
    for miss_m, volume, engages in ((500.0, F3442, True), (500.0, NMAC, False), (1000.0, F3442, False)):
        controller = _Recorder(policy)
        fly(controller, straight_encounter(miss_m, 0.0), volume, F3442, NMAC)
        assert any(step[2][0] for step in controller.steps) is engages, (miss_m, volume)


def test_the_compiled_mission_action_is_the_numpy_definitions():
    """Back to course and height (every action allowed), on states at, beyond and between the floor
    and ceiling, on course (ties between turns) and off it, with the preference order of the service."""
    from daa_service.core.actions import ActionSet, VerticalActions
    from sim.controllers import _first_preferred, _mission_actions, _nearest_course, _preference_order
    from sim.evaluate import sample_encounters
    from sim.scenarios import make_scenario
    from sim.simulator import EncounterSimulator

    rng = np.random.default_rng(3)
    actions = ActionSet(vertical=VerticalActions(floor_m=10.0, ceiling_m=120.0))
    scenario = make_scenario("random-3d")
    n = 5000
    sim = EncounterSimulator(scenario, n, actions)
    sim.load(sample_encounters(scenario, n, seed=5))
    course = sim.intended_course_rad + rng.choice([0.0, 0.0, np.pi, -1e-12, 0.3, -2.0, np.deg2rad(30)], n)
    speed = rng.uniform(5, 30, n)
    sim.ownship[:, 1], sim.ownship[:, 3] = speed * np.sin(course), speed * np.cos(course)
    sim.own_vertical[:, 0] = rng.choice([0.0, 10.0, 11.0, 60.0, 119.0, 120.0, 200.0], n)
    sim.intended_z[:] = sim.own_vertical[:, 0] + rng.choice([0.0, 2.5, -2.5, 40.0, -1e-4, 1.25 + 1e-4], n)
    climb = np.broadcast_to(np.nan_to_num(actions.climbs_mps), (n, actions.size))
    preference = _preference_order(actions)
    rows = np.flatnonzero(rng.random(n) < 0.8)
    velocity = np.ascontiguousarray(sim.ownship[:, 1:4:2])
    nearest = _nearest_course(sim, velocity, climb, np.ones(climb.shape, dtype=bool))
    expected = _first_preferred(nearest[rows], preference)
    got = _mission_actions(
        velocity, sim.intended_course_rad, sim.own_vertical[:, 0], sim.intended_z,
        np.deg2rad(actions.turns_deg), climb[0], scenario.dt_s, *actions.altitude_limits_m, preference, rows,
    )  # fmt: skip
    np.testing.assert_array_equal(got, expected)
    assert len(set(expected)) > 5  # turns and climbs both chosen
