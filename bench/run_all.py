"""Run every benchmark under bench/ and collect their JSON into bench/results.json.

Each benchmark is a script that prints one JSON object. They run one after another (never side
by side, so they do not disturb each other); a failing benchmark is recorded with its error and
the others still run. Usage: ``python bench/run_all.py [NAME ...] [-- ARGS]`` (default: all);
naming some replaces only their entries, the others' stay; ARGS go to each named benchmark and
are recorded in its entry (``arguments``). Each entry records when and on which machine it
ran. Then
docs/benchmarks.md is regenerated from the file (``scripts/bench_docs.py``).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._machine import machine_info
from scripts import bench_docs

BENCH_DIR = Path(__file__).resolve().parent
TIMEOUT_S = 1800


def benchmarks(names: list[str]) -> list[Path]:
    found = sorted(p for p in BENCH_DIR.glob("*.py") if not p.name.startswith("_") and p.name != "run_all.py")
    if names:
        found = [p for p in found if p.stem in names]
    return found


def run(script: Path, args: tuple[str, ...] | list[str] = ()) -> dict[str, object]:
    start = time.perf_counter()
    try:
        done = subprocess.run(
            [sys.executable, str(script), *args],
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
            check=False,
        )
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {TIMEOUT_S} s"}
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        return {"error": f"exit {done.returncode}: {done.stderr.strip()[-2000:]}", "seconds": seconds}
    try:
        result = json.loads(done.stdout)
    except json.JSONDecodeError:
        return {"error": "did not print one JSON object", "stdout": done.stdout[-2000:], "seconds": seconds}
    result.setdefault("machine", machine_info())  # entries are rerun one at a time, maybe elsewhere
    result["wall_seconds"] = seconds
    if args:
        result["arguments"] = list(args)
    return result


def main() -> None:
    out = BENCH_DIR / "results.json"
    names, args = sys.argv[1:], []
    if "--" in names:
        names, args = names[: names.index("--")], names[names.index("--") + 1 :]
    results: dict[str, object] = json.loads(out.read_text()) if names and out.exists() else {}
    for script in benchmarks(names):
        print(f"running {script.name} ...", file=sys.stderr, flush=True)
        results[script.stem] = run(script, args) | {"ran": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    print(f"wrote {out}", file=sys.stderr)
    bench_docs.main([])


if __name__ == "__main__":
    main()
