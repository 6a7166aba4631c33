"""Detect-and-avoid runtime: MAVLink in, heading setpoints out.

``daa_service.core`` holds what the runtime and the simulator must compute identically
(geometry, actions, the observation); ``daa_service.policy`` loads trained policies.
"""

__version__ = "0.1.0"
