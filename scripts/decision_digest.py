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

Where two versions differ by rounding (another projection, another order of the same sums),
``--keep-logs DIR`` keeps each run's decision log (``DIR/<run>.jsonl``) and ``--against DIR``
compares this version's logs with those kept: per run, the decisions whose action, setpoint or
threat levels differ, and the largest differences of observation elements, network outputs,
setpoint headings and track positions.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import re
import shutil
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
    parser.add_argument("--keep-logs", type=Path, help="keep each run's decision log here")
    parser.add_argument("--against", type=Path, help="compare the logs with those kept here")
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
                _keep(args.keep_logs, name, tracks, threats)
        general = load_policy(flood.POLICY)
        for intruders, every in ((500, 1), (50, 10)):
            flood.run(general, intruders, every, args.flood_seconds, 0)
            digests[f"flood {intruders} intruders"] = _Recorded.last.digest()
            _keep(args.keep_logs, "flood", intruders, None)
        if args.against is not None:
            kept = sorted(args.against.glob("*.jsonl"))
            digests["against"] = {path.stem: compare(path, Path(log_dir) / path.name) for path in kept}
    print(json.dumps(digests, indent=2))


def _keep(directory: Path | None, name: str, tracks: int, threats: int | None) -> None:
    """Keep the last run's decision log as ``directory/<run>.jsonl``; and beside the others, for
    ``--against``."""
    stem = re.sub(r"[^a-z0-9]+", "-", f"{name} {tracks} {threats or tracks}".lower()).strip("-")
    log = _Recorded.last.log_path
    shutil.copy(log, log.with_name(f"{stem}.jsonl"))
    if directory is not None:
        directory.mkdir(parents=True, exist_ok=True)
        shutil.copy(log, directory / f"{stem}.jsonl")


def compare(kept: Path, made: Path) -> dict[str, object]:
    """The decisions of two logs of one run, side by side (see the module docstring)."""
    if not made.is_file():
        return {"missing": True}
    pairs = list(zip(_decisions(kept), _decisions(made), strict=False))
    largest = dict.fromkeys(("observation", "outputs", "heading_deg", "track_position_m"), 0.0)
    differ = dict.fromkeys(("action", "setpoint", "levels", "tracks"), 0)
    for old, new in pairs:
        differ["action"] += old.get("action") != new.get("action")
        differ["levels"] += [t["level"] for t in old["tracks"]] != [t["level"] for t in new["tracks"]]
        differ["tracks"] += [t["id"] for t in old["tracks"]] != [t["id"] for t in new["tracks"]]
        old_set, new_set = old["setpoint"], new["setpoint"]
        differ["setpoint"] += {k: v for k, v in old_set.items() if "heading" not in k} != {
            k: v for k, v in new_set.items() if "heading" not in k
        }
        for key in old_set.keys() & new_set.keys():
            if "heading" in key and isinstance(old_set[key], float):
                turn = (new_set[key] - old_set[key] + 180.0) % 360.0 - 180.0
                largest["heading_deg"] = max(largest["heading_deg"], abs(turn))
        for key, field in (("observation", "observation"), ("outputs", "q_values"), ("outputs", "logits")):
            if field in old and field in new:
                gap = max((abs(a - b) for a, b in zip(old[field], new[field], strict=True)), default=0.0)
                largest[key] = max(largest[key], gap)
        if [t["id"] for t in old["tracks"]] == [t["id"] for t in new["tracks"]]:
            for a, b in zip(old["tracks"], new["tracks"], strict=True):
                gap = max(abs(a["east_m"] - b["east_m"]), abs(a["north_m"] - b["north_m"]))
                largest["track_position_m"] = max(largest["track_position_m"], gap)
    counts = {"decisions": [len(_decisions(kept)), len(_decisions(made))]}
    return (
        counts
        | {f"differing_{k}": v for k, v in differ.items()}
        | {f"largest_{k}": v for k, v in largest.items()}
    )


def _decisions(log: Path) -> list[dict]:
    records = (json.loads(line) for line in log.read_text().splitlines())
    return [record for record in records if record.get("event") == "decision"]


if __name__ == "__main__":
    main()
