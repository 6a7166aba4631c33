"""One benchmark on this checkout and on an earlier revision, alternately, in one session.

The revision is checked out into a temporary git worktree, and this checkout's ``bench/``
(the measurement code) is copied over its own, so that both versions of the runtime are measured
by the same script. The two run one after the other, ``--repeats`` times each (alternating, so
that both see the same load); each run prints its JSON, and the figures named by ``--figure``
(dotted paths into it, list items by index) are collected. Printed: per version, each figure's
values and median, and the load average beside each run. Usage::

    python scripts/bench_versus.py REV BENCH [--repeats 3] [--figure PATH ...] [-- BENCH ARGS]

e.g. ``python scripts/bench_versus.py 8047973 flood --figure decision_p99_ms_under_flood``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def figure(result: object, path: str) -> object:
    for part in path.split("."):
        result = result[int(part)] if isinstance(result, list) else result[part]
    return result


def run(root: Path, bench: str, args: list[str]) -> dict:
    done = subprocess.run(
        [sys.executable, str(root / "bench" / f"{bench}.py"), *args],
        capture_output=True, text=True, check=True, cwd=root,
    )  # fmt: skip
    return json.loads(done.stdout)


def main() -> None:
    argv = sys.argv[1:]
    bench_args = argv[argv.index("--") + 1 :] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("revision")
    parser.add_argument("bench", help="a script of bench/, without .py")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--figure", action="append", required=True, help="dotted path into its JSON")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as scratch:
        other = Path(scratch) / "checkout"
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(other), args.revision],
            check=True, capture_output=True,
        )  # fmt: skip
        try:
            shutil.rmtree(other / "bench")
            shutil.copytree(ROOT / "bench", other / "bench", ignore=shutil.ignore_patterns("__pycache__"))
            versions = {args.revision: other, "this checkout": ROOT}
            runs: dict[str, list[dict]] = {name: [] for name in versions}
            for _ in range(args.repeats):
                for name, root in versions.items():
                    result = run(root, args.bench, bench_args)
                    runs[name].append(
                        {path: figure(result, path) for path in args.figure}
                        | {"load_average_1min": round(os.getloadavg()[0], 2)}
                    )
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(other)], check=False)
    summary = {
        name: {
            path: {"values": [r[path] for r in rows], "median": statistics.median(r[path] for r in rows)}
            for path in args.figure
        }
        | {"load_average_1min": [r["load_average_1min"] for r in rows]}
        for name, rows in runs.items()
    }
    print(json.dumps({"benchmark": args.bench, "arguments": bench_args, "versions": summary}, indent=2))


if __name__ == "__main__":
    main()
