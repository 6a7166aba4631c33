"""``daa-sitl``: ArduCopter / ArduPlane SITL (the real autopilot) in the loop with the avoidance service.

``processes`` starts and always stops SITL, MAVProxy and ``daa-service`` (temporary working
directories, loopback ports, process groups); ``vehicle`` is the harness's own MAVLink link to
the autopilot (parameters, mission, arming, modes, truth); ``geometry`` places the scripted
intruders from the vehicle's real position; ``encounter`` flies one encounter and measures it;
``plot`` draws the tracks; ``cli`` is the command.
"""
