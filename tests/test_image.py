"""The runtime image, really built: its entrypoint flies the real-UDP head-on.

``make image`` builds ``daa-service`` with buildah (``scripts/build_image.sh``); ``.ci/run`` does
so before the tests and names the image in ``DAA_IMAGE``. Here a working container is made from
it, and the image's own entrypoint runs in it with ``buildah run --isolation chroot`` (no Docker
engine, the host's network) against the scripted vehicle of ``tests/support/head_on.py`` on
127.0.0.1. Without ``DAA_IMAGE`` (a developer who has not built the image) the test is skipped;
with it, a missing image or a failed avoidance fails.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
from pathlib import Path

import pytest

from tests.support.head_on import fly_head_on

IMAGE = os.environ.get("DAA_IMAGE")
BUILDAH = ["buildah", "--storage-driver", "vfs"]

pytestmark = pytest.mark.skipif(not IMAGE, reason="no DAA_IMAGE: build it with `make image` (.ci/run does)")


@pytest.fixture
def container():
    """A working container of the image, removed afterwards."""
    assert shutil.which("buildah"), "DAA_IMAGE is set but buildah is not installed"
    made = subprocess.run([*BUILDAH, "from", IMAGE], capture_output=True, text=True, timeout=300)
    assert made.returncode == 0, made.stderr
    name = made.stdout.strip().splitlines()[-1]
    yield name
    subprocess.run([*BUILDAH, "rm", name], capture_output=True, timeout=120)


def image_config() -> dict:
    inspected = subprocess.run(
        [*BUILDAH, "inspect", "--type", "image", IMAGE], capture_output=True, text=True, timeout=120
    )
    assert inspected.returncode == 0, inspected.stderr
    return json.loads(inspected.stdout)["OCIv1"]["config"]


def test_the_image_is_the_lean_runtime_as_a_non_root_user():
    config = image_config()
    assert config["Entrypoint"] == ["daa-service"]
    assert config["User"] == "daa"
    assert "DAA_POLICIES_DIR=/opt/daa/policies" in config["Env"]


def interrupt_the_service(port: int):
    """SIGINT to the service itself: buildah kills, rather than forwards to, the command it runs on
    SIGINT; with chroot isolation the service is a host process, found by its command line."""

    def interrupt(_buildah: subprocess.Popen) -> None:
        wanted = f"udp:127.0.0.1:{port}"
        for proc in Path("/proc").iterdir():
            try:
                arguments = (proc / "cmdline").read_bytes().split(b"\0")
            except OSError:  # not a process, or gone
                continue
            service = b"buildah" not in arguments[0] and any(a.endswith(b"daa-service") for a in arguments)
            if service and wanted.encode() in arguments:
                os.kill(int(proc.name), signal.SIGINT)

    return interrupt


@pytest.mark.timeout(600)
def test_the_image_entrypoint_flies_the_real_udp_head_on(container, tmp_path, spawn, udp_port):
    tmp_path.chmod(0o777)  # the decision log is written by the image's user
    run = [*BUILDAH, "run", "--isolation", "chroot", "--volume", f"{tmp_path}:{tmp_path}", container, "--"]
    port = udp_port()
    stderr = fly_head_on(
        [*run, *image_config()["Entrypoint"]], tmp_path, spawn, port, interrupt_the_service(port)
    )
    started = next(json.loads(line) for line in stderr.splitlines() if '"event": "started"' in line)
    assert started["policy"] == "/opt/daa/policies/general"
