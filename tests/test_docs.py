"""The documentation's invariants: a short README, links that resolve, benchmark figures as measured."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
LINK = re.compile(r"\]\(([^)#\s]+)(#[^)\s]*)?\)")

README_MAX_LINES = 200  # the README is a user guide; everything else lives under docs/


def test_readme_is_a_short_user_guide() -> None:
    text = README.read_text()
    assert len(text.splitlines()) <= README_MAX_LINES
    for words in ("make demo", "make test", "daa-service", "daa-eval", "daa-train", "not certified"):
        assert words in text


@pytest.mark.parametrize("page", [README, *DOCS], ids=lambda p: p.name)
def test_relative_links_resolve(page: Path) -> None:
    missing = [
        target
        for target, _ in LINK.findall(page.read_text())
        if "://" not in target and not (page.parent / target).exists()
    ]
    assert not missing, f"{page.name} links to missing files: {missing}"


def test_readme_links_every_topic_page() -> None:
    linked = {Path(target).name for target, _ in LINK.findall(README.read_text())}
    assert {page.name for page in DOCS} <= linked


def test_benchmarks_page_is_generated_from_the_results() -> None:
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "bench_docs.py"), "--check"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr


COMMAND = re.compile(
    r"^\s*(daa-(?:eval|train)) ((?:[^\n\\`]|\\\n)+)|^`(daa-(?:eval|train)) ([^`]+)`\s*$", re.MULTILINE
)
"""A command line of a code block (continuation lines included), or a line that is one quoted command."""


def documented_commands() -> list[tuple[str, str, list[str]]]:
    """(page, command, arguments) of every daa-eval and daa-train command the pages show (no placeholders)."""
    found = []
    for page in [README, *DOCS]:
        for match in COMMAND.finditer(page.read_text()):
            command, rest = (match[1], match[2]) if match[1] else (match[3], match[4])
            args = rest.replace("\\\n", " ").split("#")[0]
            if "<" not in args:
                found.append((page.name, command, shlex.split(args)))
    return found


@pytest.mark.parametrize(("page", "command", "args"), documented_commands(), ids=lambda v: str(v)[:40])
def test_every_documented_command_is_one_the_program_takes(page, command, args):
    """Flags only (nothing runs): the pages cannot name options the programs do not have."""
    from sim.eval_cli import build_parser as eval_parser
    from sim.train.cli import parser as train_parser

    program = {"daa-eval": eval_parser, "daa-train": train_parser}[command]()
    try:
        program.parse_args(args)
    except SystemExit:
        pytest.fail(f"{page}: `{command} {shlex.join(args)}` is not a valid command line")


def test_the_benchmark_page_shows_a_failed_run_and_any_new_benchmark_whole():
    from scripts.bench_docs import render

    page = render({
        "broken": {"error": "exit 1: boom", "ran": "2026-01-01T00:00:00Z"},
        "new_one": {"what": "a new benchmark", "target": "t", "target_met": False, "speed_per_s": 1234.5,
                    "runs": [{"seed": 0, "ok": True}, {"seed": 1, "ok": False}]},
    })  # fmt: skip
    assert "## broken" in page and "Failed: exit 1: boom" in page
    assert "| [`new_one`](#new-one) |  | t | **no** |" in page  # in the summary, with its verdict
    assert "| speed_per_s | 1,234 |" in page and "| seed | ok |" in page and "| 1 | no |" in page
