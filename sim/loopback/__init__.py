"""``daa-sim``: the MAVLink loopback, where the simulator plays the ownship's autopilot and ADS-B receiver.

``vehicle`` flies commanded courses under a turn-rate limit; ``world`` is one encounter with the
simulator's episode rules; ``link`` is the vehicle's end of MAVLink (encoding the reports,
decoding the service's setpoints); ``runner`` is the time base and main loop; ``cli`` the command.
"""
