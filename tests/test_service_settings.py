"""Settings precedence (flags > environment > TOML > defaults), bad settings and bad policies exit 2."""

import subprocess
import sys

import pytest
import torch

from daa_service.cli import default_policy
from daa_service.core.observation import RelativePositionSpec
from daa_service.policy import PolicyMetadata, save_policy
from daa_service.policy.network import NetworkSpec, QNetwork
from daa_service.settings import ServiceSettings, SettingsError, load_settings

torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def clean_env(monkeypatch):
    for name in [n for n in __import__("os").environ if n.startswith("DAA_")]:
        monkeypatch.delenv(name)


def test_defaults():
    settings = load_settings([])
    assert settings.mavlink == "udp:127.0.0.1:14550"
    assert (settings.system_id, settings.component_id) == (1, 196)
    assert settings.setpoint_mode == "auto" and settings.release == "resume" and not settings.set_guided_mode
    assert (settings.ownship_stale_s, settings.track_stale_s, settings.max_tracks) == (1.0, 5.0, 50)


def test_the_nmac_high_threat_is_raised_within_1_5_half_heights_and_kept_within_2():
    """The band comes with the volume's defaults; a vertical limit set alone is also the keep limit."""
    nmac = load_settings(["--protection", "nmac"])
    assert (nmac.high_vertical_m, nmac.high_keep_vertical_m) == pytest.approx((45.72, 60.96))
    assert load_settings(["--protection", "nmac", "--high-vertical-m", "50"]).high_keep_vertical_m == 50
    f3442 = load_settings(["--protection", "f3442"])  # a predicted loss of well clear, kept within 2 H
    assert (f3442.high_distance_m, f3442.high_vertical_m, f3442.high_keep_vertical_m) == pytest.approx(
        (609.6, 76.2, 152.4)
    )


def test_flags_over_env_over_toml(tmp_path, monkeypatch):
    config = tmp_path / "daa.toml"
    config.write_text('max_tracks = 10\nhold_s = 4.0\nsetpoint_mode = "plane"\nown_icao = "0xABC123"\n')
    monkeypatch.setenv("DAA_MAX_TRACKS", "20")
    monkeypatch.setenv("DAA_HOLD_S", "3.0")
    settings = load_settings(["--config", str(config), "--max-tracks", "30", "--no-cooperative-traffic"])
    assert settings.max_tracks == 30  # flag
    assert settings.hold_s == 3.0  # environment over TOML
    assert settings.setpoint_mode == "plane"  # TOML over default
    assert settings.own_icao == 0xABC123
    assert settings.cooperative_traffic is False
    monkeypatch.setenv("DAA_CONFIG", str(config))
    monkeypatch.delenv("DAA_MAX_TRACKS")
    assert load_settings([]).max_tracks == 10  # the TOML file named by DAA_CONFIG


@pytest.mark.parametrize(
    ("argv", "toml", "env", "words"),
    [
        (["--max-tracks", "0"], None, {}, "max_tracks"),
        (["--setpoint-mode", "sideways"], None, {}, "setpoint_mode"),
        ([], "max_trakcs = 3\n", {}, "max_trakcs"),
        ([], "hold_s = 'long'\n", {}, "hold_s"),
        ([], "hold_s = \n", {}, "not valid TOML"),
        ([], None, {"DAA_OWNSHIP_STALE_S": "-1"}, "ownship_stale_s"),
        (["--high-distance-m", "900"], None, {}, "HIGH thresholds"),
        (["--protection", "nmac", "--high-keep-vertical-m", "40"], None, {}, "high_keep_vertical_m"),
    ],
)
def test_invalid_settings_raise_one_clear_message(tmp_path, monkeypatch, argv, toml, env, words):
    if toml is not None:
        (tmp_path / "c.toml").write_text(toml)
        argv = [*argv, "--config", str(tmp_path / "c.toml")]
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    with pytest.raises(SettingsError) as error:
        load_settings(argv)
    assert words in str(error.value) and "\n" not in str(error.value)


def test_missing_config_file(tmp_path):
    with pytest.raises(SettingsError, match="does not exist"):
        load_settings(["--config", str(tmp_path / "nope.toml")])


def test_default_policy_prefers_general_then_head_on(tmp_path):
    spec = RelativePositionSpec()
    network = QNetwork(NetworkSpec(input_size=spec.size, output_size=5, hidden_layers=(4,)))
    metadata = PolicyMetadata(observation=spec, dt_s=1.0, network=network.spec)
    save_policy(tmp_path / "head-on", network, metadata)
    settings = ServiceSettings(policies_dir=tmp_path)
    assert default_policy(settings) == tmp_path / "head-on"
    save_policy(tmp_path / "general", network, metadata)
    assert default_policy(settings) == tmp_path / "general"


def run_cli(*args, env=None, timeout=60):
    return subprocess.run(
        [sys.executable, "-m", "daa_service", *args], capture_output=True, text=True, timeout=timeout, env=env
    )


def test_cli_bad_settings_exit_2_without_traceback():
    result = run_cli("--max-tracks", "many")
    assert result.returncode == 2
    assert "invalid settings: max_tracks" in result.stderr and "Traceback" not in result.stderr


def test_cli_bad_policy_exit_2_before_opening_the_link(tmp_path):
    import socket

    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "policy.json").write_text("{not json")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))  # the link would fail on this port; the policy is checked first
        port = busy.getsockname()[1]
        result = run_cli("--mavlink", f"udpin:127.0.0.1:{port}", "--policy", str(corrupt))
        missing = run_cli("--mavlink", f"udpin:127.0.0.1:{port}", "--policy", str(tmp_path / "absent"))
    assert result.returncode == 2 and "policy.json: not valid JSON" in result.stderr
    assert missing.returncode == 2 and "not a directory" in missing.stderr
    assert "Traceback" not in result.stderr + missing.stderr


def test_cli_mismatched_observation_code_exit_2(tmp_path):
    import json

    spec = RelativePositionSpec()
    network = QNetwork(NetworkSpec(input_size=spec.size, output_size=5, hidden_layers=(4,)))
    save_policy(tmp_path / "p", network, PolicyMetadata(observation=spec, dt_s=1.0, network=network.spec))
    meta = json.loads((tmp_path / "p" / "policy.json").read_text())
    meta["observation"]["code_version"] = 999
    (tmp_path / "p" / "policy.json").write_text(json.dumps(meta))
    result = run_cli("--policy", str(tmp_path / "p"))
    assert result.returncode == 2 and "observation code version 999" in result.stderr
