"""The service with a memory link and an injected clock, and a scripted vehicle that flies its commands."""

from __future__ import annotations

import math

import numpy as np

from daa_service.geodesy import offset_to_lat_lon
from daa_service.link import MemoryLink
from daa_service.service import Service
from daa_service.settings import ServiceSettings
from tests.support.vehicle import COPTER_GUIDED, PLANE_GUIDED, ScriptedVehicle

LAT0, LON0, ALT = 47.0, 8.0, 100.0
ICAO = 0xABC123
START_S = 100.0  # vehicle time of the first tick


class Harness:
    """A scripted vehicle flying the service's velocity setpoints at once; time in 0.1 s ticks.

    With ``answer`` it accepts every COMMAND_LONG (mode changes, stream requests) as an autopilot
    would, and takes the mode it is set to."""

    def __init__(
        self, policy, intruders, own_velocity=(12.0, 0.0), wall_per_tick=0.1, answer=True, **settings
    ):
        self.wall = 0.0
        self.wall_per_tick = wall_per_tick
        self.answer = answer
        config = ServiceSettings(**settings)
        self.link = MemoryLink(config.system_id, config.component_id)
        self.service = Service(config, policy, self.link, clock=lambda: self.wall)
        self.vehicle = ScriptedVehicle()
        self.time_s = 0.0
        self.own = np.zeros(2)
        self.own_velocity = np.asarray(own_velocity, float)
        self.intruders = [(np.asarray(p, float), np.asarray(v, float)) for p, v in intruders]
        self.cursor = self.applied = 0
        self.min_range = math.inf
        self.vehicle_mode = PLANE_GUIDED if settings.get("setpoint_mode") == "plane" else COPTER_GUIDED
        self.send(self.vehicle.heartbeat(self.vehicle_mode))
        self.time_s = START_S

    def start(self):
        """As the loopback does: one fix a tick early, so that the first ADS-B reports can be stamped."""
        if self.service.vehicle_time_s is None:
            earlier = self.own - self.own_velocity * 0.1
            self.send(
                self.vehicle.position(self.time_s - 0.1, *self.lat_lon(earlier), ALT, *self.own_velocity)
            )

    def send(self, frame):
        self.link.inject(frame)
        for message in self.link.recv(0.0):
            self.service.handle(message)

    def lat_lon(self, east_north):
        lat, lon = offset_to_lat_lon(LAT0, LON0, east_north[0], east_north[1])
        return float(lat), float(lon)

    def step(self, feed=True):
        """One tick: on whole seconds ADS-B (where the intruder was ``tslc`` = 1 s before the last
        fix sent, the time the service stamps it with), then the ownship fix."""
        self.start()
        whole = abs(self.time_s - round(self.time_s)) < 1e-6
        if feed and whole:
            for index, (position, velocity) in enumerate(self.intruders):
                then = position - velocity * 1.1
                self.send(self.vehicle.adsb(ICAO + index, *self.lat_lon(then), ALT, *velocity))
        if feed:
            self.send(self.vehicle.position(self.time_s, *self.lat_lon(self.own), ALT, *self.own_velocity))
        self.service.tick()
        for message in self.link.sent_messages[self.applied :]:
            if message.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                self.own_velocity = np.array([message.vy, message.vx])
            if message.get_type() == "COMMAND_INT" and message.command == 43002 and message.param1 == 0:
                course = math.radians(message.param2)  # a plane on a course command, turning at once
                speed = np.hypot(*self.own_velocity)
                self.own_velocity = speed * np.array([math.sin(course), math.cos(course)])
            if self.answer and message.get_type() == "COMMAND_LONG":
                if message.command == 176:  # DO_SET_MODE
                    self.vehicle_mode = (self.vehicle_mode[0], int(message.param2))
                self.send(self.vehicle.ack(message.command, 0))
        self.applied = len(self.link.sent_messages)
        if whole:
            self.send(self.vehicle.heartbeat(self.vehicle_mode))
        self.own = self.own + self.own_velocity * 0.1
        self.intruders = [(p + v * 0.1, v) for p, v in self.intruders]
        self.min_range = min(
            [self.min_range] + [float(np.linalg.norm(p - self.own)) for p, _ in self.intruders]
        )
        self.time_s = round(self.time_s + 0.1, 6)
        self.wall += self.wall_per_tick

    def run(self, seconds, feed=True):
        for _ in range(round(seconds * 10)):
            self.step(feed)

    def new_messages(self):
        messages = self.link.sent_messages[self.cursor :]
        self.cursor = len(self.link.sent_messages)
        return messages

    def sent(self, kind):
        return [m for m in self.link.sent_messages if m.get_type() == kind]


HEAD_ON = [((500.0, 0.0), (-13.0, 0.0))]


def heading_deg(setpoint):
    return math.degrees(math.atan2(setpoint.vy, setpoint.vx)) % 360.0
