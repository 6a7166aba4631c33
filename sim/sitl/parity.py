"""The loopback twin of a SITL run: the same encounter flown on ``daa-sim`` against the same service.

The twin starts where the SITL encounter started (the vehicle's true position and velocity when
the intruder appeared, the intruder's scripted state then), in the local east/north frame of the
SITL run shifted into the loopback's area, and flies it on ``daa-sim`` (its own vehicle model:
10°/s turns, 2 m/s² speed changes, ArduPilot-style ADS-B reports) against a fresh ``daa-service``
with the same arguments. Compared: the closest horizontal approach and the verdict (a loss of
separation below 50 m). The loopback is flat; the climbing intruder is flown level in it.
"""

from __future__ import annotations

import json
import tempfile
import threading
from pathlib import Path

from sim.loopback.runner import LoopbackConfig, LoopbackRun
from sim.loopback.world import select_encounter
from sim.scenarios import load_encounter_file
from sim.sitl import processes
from sim.sitl.encounter import LOSS_M

AREA_M = 20_000.0
"""The loopback's area: the twin is placed at its centre, far from its edges."""
LOOPBACK_SPEEDUP = 10.0


def twin_encounter(result: dict) -> dict:
    """The encounter-file JSON of a scripted SITL run's encounter (its first intruder)."""
    own, intruder = result["ownship_start"], result["intruders"][0]
    shift_east = AREA_M / 2 - own["position_m"][0]
    shift_north = AREA_M / 2 - own["position_m"][1]
    horizon_s = intruder["time_to_cpa_s"] + 60.0

    def state(position, velocity) -> dict:
        return {
            "x": position[0] + shift_east,
            "y": position[1] + shift_north,
            "vx": velocity[0],
            "vy": velocity[1],
        }

    return {
        "area_m": [AREA_M, AREA_M],
        "collision_distance_m": LOSS_M,
        "max_steps": int(horizon_s),
        "encounters": [
            {
                "name": f"sitl {result['vehicle']} {result['encounter']} seed {result['seed']}",
                "ownship": state(own["position_m"], own["velocity_mps"]),
                "intruders": [state(intruder["position_m"], intruder["velocity_mps"])],
            }
        ],
    }


def fly_twin(
    result: dict,
    service_args: list[str],
    service_command: tuple[str, ...] = processes.SERVICE_COMMAND,
    wall_timeout_s: float = 300.0,
) -> dict:
    """Fly the twin on daa-sim against a new daa-service; the loopback's result (plus the verdict)."""
    with tempfile.TemporaryDirectory(prefix="daa-sitl-twin-") as scratch:
        path = Path(scratch) / "encounter.json"
        path.write_text(json.dumps(twin_encounter(result)))
        scenario = load_encounter_file(path)
        port = processes.free_udp_port()
        service = processes.start_service(f"udp:127.0.0.1:{port}", service_args, command=service_command)
        try:
            config = LoopbackConfig(
                mavlink=f"udpout:127.0.0.1:{port}",
                speedup=LOOPBACK_SPEEDUP,
                vehicle=result["vehicle"],
                wait_for_service_s=60.0,
            )
            run = LoopbackRun(config, scenario, select_encounter(scenario, 0, 0))
            outcome: dict = {}
            thread = threading.Thread(target=lambda: outcome.update(run.run()), daemon=True)
            thread.start()
            thread.join(wall_timeout_s)
            if thread.is_alive() or not outcome:
                raise processes.SitlError(f"the loopback twin did not finish in {wall_timeout_s:.0f} s")
        finally:
            service.stop()
    return outcome | {"loss": outcome["min_separation_m"] < LOSS_M}


def parity(result: dict, twin: dict) -> dict:
    """SITL against its loopback twin: closest horizontal approach and verdict."""
    sitl_m = result["min_horizontal_m"]
    return {
        "sitl_min_horizontal_m": sitl_m,
        "loopback_min_separation_m": round(twin["min_separation_m"], 2),
        "difference_m": round(twin["min_separation_m"] - sitl_m, 2),
        "same_verdict": bool(twin["loss"]) == bool(result["loss"]),
    }
