"""A digest of every decision the service makes in the benchmark geometries, to compare two versions.

Runs the geometries of ``bench/service_latency.py`` (every shipped policy and the paper-sized
untrained ones, seeded, 1, 10 and 100 tracks all threats, 100 tracks of which 3 are threats) and of
``bench/flood.py`` (500 intruders at 10 Hz into a table of 50, and 50 at 1 Hz) with the decision
log on, and prints, per run, the SHA-256 of every byte the service sent (setpoints, COLLISION,
STATUSTEXT; time stamps come from the injected clock) and of its decision log (observation,
network outputs, action, tracks, setpoint of every decision) and of the exact float32
observations and network outputs. Two versions of the code make the
same decisions when their digests are equal. Usage: ``python scripts/decision_digest.py
[--decisions N]``; run it in each checkout and compare the output.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import flood, service_latency
from daa_service.cli import configure_logging
from daa_service.core.observation import RelativePositionSpec, RelativeStateSpec
from daa_service.policy import load_policy
from daa_service.service import Service
from daa_service.settings import ServiceSettings


class _Recorded(Service):
    """The service with its decision log in ``log_dir``; the last one made is ``_Recorded.last``."""

    log_dir: Path
    last: _Recorded | None = None
    made = itertools.count()  # one log file per service (an id() may be reused once one is freed)

    def __init__(self, settings, policy, link, clock) -> None:
        path = self.log_dir / f"decisions-{next(self.made)}.jsonl"
        super().__init__(settings.model_copy(update={"decision_log": path}), policy, link, clock)
        self.log_path = path
        self.policy_io = hashlib.sha256()  # the exact observation and network outputs
        if self.decider is not None:
            decide = self.decider.decide

            def recorded(encounter):
                decision = decide(encounter)
                self.policy_io.update(decision.observation.tobytes() + decision.scores.tobytes())
                return decision

            self.decider.decide = recorded
        _Recorded.last = self

    def digest(self) -> dict[str, object]:
        self.decision_log.close()
        sent = hashlib.sha256(b"".join(self.link.sent_bytes)).hexdigest()
        log = self.log_path.read_bytes()
        return {
            "messages_sent": len(self.link.sent_bytes),
            "sent_sha256": sent,
            "decisions_logged": log.count(b'"event":"decision"'),
            "decision_log_sha256": hashlib.sha256(log).hexdigest(),
            "observations_and_outputs_sha256": self.policy_io.hexdigest(),
        }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--decisions", type=int, default=200)
    parser.add_argument("--flood-seconds", type=float, default=30.0)
    args = parser.parse_args()
    configure_logging(ServiceSettings(log_level="error"))
    service_latency.Service = flood.Service = _Recorded
    policies = {
        name: load_policy(service_latency.POLICIES / name)
        for name in service_latency.SHIPPED
        if (service_latency.POLICIES / name / "policy.json").is_file()
    }
    torch.manual_seed(0)  # the untrained networks' weights
    policies["paper-sized relative_state"] = service_latency.paper_sized_policy(RelativeStateSpec())
    policies["paper-sized relative_position"] = service_latency.paper_sized_policy(RelativePositionSpec())
    digests: dict[str, object] = {}
    with tempfile.TemporaryDirectory() as log_dir:
        _Recorded.log_dir = Path(log_dir)
        for name, policy in policies.items():
            for tracks, threats in ((1, None), (10, None), (100, None), (100, 3)):
                service_latency.measure(policy, tracks, args.decisions, 0, threats=threats)
                digests[f"{name}, {tracks} tracks, {threats or tracks} threats"] = _Recorded.last.digest()
        general = load_policy(flood.POLICY)
        for intruders, every in ((500, 1), (50, 10)):
            flood.run(general, intruders, every, args.flood_seconds, 0)
            digests[f"flood {intruders} intruders"] = _Recorded.last.digest()
    print(json.dumps(digests, indent=2))


if __name__ == "__main__":
    main()
