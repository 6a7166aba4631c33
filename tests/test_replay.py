"""``daa-replay`` on a recorded decision log: the files, and the HTML report in headless Chromium
(offline, no script errors, map and time line drawn, a screenshot kept in the test's output)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from daa_service.replay import main
from tests.support.harness import HEAD_ON, Harness
from tests.support.policies import fixed_action_policy

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@pytest.fixture(scope="module")
def recorded_log(tmp_path_factory):
    """A head-on flown by the service (memory link) with one decision forced to the fallback."""
    work = tmp_path_factory.mktemp("replay")
    log = work / "decisions.jsonl"
    h = Harness(fixed_action_policy(work / "straight", action=2), HEAD_ON, decision_log=log)
    h.run(40.0)
    h.service.shutdown()
    return log


def test_replay_writes_the_report_and_pngs(recorded_log, tmp_path, capsys):
    assert main([str(recorded_log), "--out", str(tmp_path / "out")]) == 0
    written = capsys.readouterr().out.split()
    assert sorted(p.rsplit("/", 1)[1] for p in written) == ["map.png", "report.html", "timeline.png"]
    page = (tmp_path / "out" / "report.html").read_text()
    assert '<svg id="map"' in page and '<svg id="timeline"' in page
    assert "http://" not in page.replace('xmlns="http://www.w3.org/2000/svg"', "") and "https://" not in page
    assert "policy heading unsafe" in page  # the fallback event is on the time line and in the table
    for png in ("map.png", "timeline.png"):
        assert (tmp_path / "out" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_logs_are_one_line_and_exit_2(tmp_path):
    empty = tmp_path / "empty.jsonl"
    empty.write_text(json.dumps({"event": "command_ack", "vehicle_time_s": 1.0}) + "\n")
    broken = tmp_path / "broken.jsonl"
    broken.write_text("{not json\n")
    for path, message in (
        (empty, "holds no decision"),
        (broken, "line 1: not JSON"),
        (tmp_path / "no", "cannot be read"),
    ):
        result = subprocess.run(
            [sys.executable, "-m", "daa_service.replay", str(path), "--out", str(tmp_path / "o")],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert result.returncode == 2 and result.stderr.count("\n") == 1 and message in result.stderr, result


@pytest.mark.timeout(180)
def test_the_report_opens_in_headless_chromium_offline_with_no_script_errors(recorded_log, tmp_path):
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("Debian's chromium is not installed (.ci/run installs it)")
    out = tmp_path / "out"
    assert main([str(recorded_log), "--out", str(out)]) == 0
    url = (out / "report.html").as_uri()
    profile = tmp_path / "profile"
    dom = subprocess.run(
        [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--dump-dom", url],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert '<span id="status">drawn</span>' in dom.stdout, dom.stdout[:2000]  # the script ran, no error
    assert dom.stdout.count("<polyline") >= 3  # ownship, intruder, course, command
    screenshot = out / "report.png"
    shot = subprocess.run(
        [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--window-size=1000,1100",
         f"--screenshot={screenshot}", url],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert shot.returncode == 0 and screenshot.read_bytes()[:4] == b"\x89PNG", shot.stderr[-2000:]
    print(f"screenshot: {screenshot}")
