"""``daa-service``: settings, signing key, policy and link checked in that order, then the service loop.

Exit codes: 0 after SIGINT / SIGTERM (any override released first), 2 when the settings, the
signing key, policy or the connection cannot be used (one message on stderr, before any link is
opened for settings, key and policy problems).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
from pathlib import Path

import structlog

from daa_service.core.protection import smaller_volume_problem
from daa_service.settings import ServiceSettings, SettingsError, load_settings

POLICY_PREFERENCE = ("general", "head-on")
"""Shipped policies, best first: the default when no ``--policy`` is given (for the paper volume)."""
POLICY_FOR_PROTECTION = {"nmac": ("general-nmac",), "f3442": ("general-f3442",)}
"""Shipped policies made for the other preset volumes, best first."""
POLICIES_ENV = "DAA_POLICIES_DIR"


EXIT_UNUSABLE = 2
"""Exit status when the settings, the policy or the link cannot be used."""
EXIT_PORT_IN_USE = 3
"""Exit status when the MAVLink port is bound by another process (a caller may retry elsewhere)."""


class StartupError(Exception):
    """The service cannot start; the message is meant for the user, ``status`` is the exit status."""

    def __init__(self, message: str, status: int = EXIT_UNUSABLE) -> None:
        super().__init__(message)
        self.status = status


def shipped_policies_dirs(policies_dir: Path | None = None) -> list[Path]:
    """Where shipped policies may be: the setting, the repository checkout, the installed share dir."""
    candidates = [policies_dir] if policies_dir else []
    candidates.append(Path(__file__).resolve().parent.parent / "policies")
    candidates.append(Path(sys.prefix) / "share" / "daa-service" / "policies")
    return candidates


def default_policy(settings: ServiceSettings) -> Path:
    """The best shipped policy found for the chosen protected volume."""
    return shipped_policy(settings.protection, settings.policies_dir)


def shipped_policy(protection: str, policies_dir: Path | None = None) -> Path:
    """The best shipped policy for the protected volume ``protection`` (daa-service's and daa-eval's)."""
    searched = shipped_policies_dirs(policies_dir)
    names = POLICY_FOR_PROTECTION.get(protection, POLICY_PREFERENCE)
    for directory in searched:
        for name in names:
            if (directory / name / "policy.json").is_file():
                return directory / name
    where = ", ".join(str(d) for d in searched)
    raise StartupError(
        f"no shipped policy for protection {protection} found in {where}; "
        f"give --policy PATH or set {POLICIES_ENV}"
    )


class _StderrLogger:
    """Writes each log line to ``sys.stderr`` as it is at that moment; a closed or broken stderr
    loses the line rather than the service."""

    def msg(self, message: str) -> None:
        with contextlib.suppress(OSError, ValueError):
            print(message, file=sys.stderr, flush=True)

    debug = info = warning = warn = error = critical = exception = fatal = msg


def configure_logging(settings: ServiceSettings) -> None:
    renderer = (
        structlog.processors.JSONRenderer()
        if settings.log_format == "json"
        else structlog.processors.KeyValueRenderer(key_order=["timestamp", "level", "event"])
    )
    structlog.configure(
        processors=[
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(getattr(logging, settings.log_level.upper())),
        logger_factory=lambda *_: _StderrLogger(),
        cache_logger_on_first_use=True,
    )


def main(argv: list[str] | None = None) -> int:
    try:
        settings = load_settings(argv)
    except SettingsError as error:
        print(f"daa-service: {error}", file=sys.stderr)
        return EXIT_UNUSABLE
    configure_logging(settings)
    try:
        return _serve(settings)
    except StartupError as error:
        print(f"daa-service: {error}", file=sys.stderr)
        return error.status
    except KeyboardInterrupt:  # interrupted while starting: nothing to release yet
        return 0


def _serve(settings: ServiceSettings) -> int:
    from daa_service.link import LinkError, MavlinkLink
    from daa_service.policy import PolicyError, load_policy
    from daa_service.service import Service
    from daa_service.signing import SigningError, load_signing_key

    log = structlog.get_logger("daa_service")
    key = None
    if settings.signing_key_file is not None:
        try:
            key = load_signing_key(settings.signing_key_file)
        except SigningError as error:
            raise StartupError(str(error)) from None
    path = settings.policy or default_policy(settings)
    try:
        policy = load_policy(path)
    except PolicyError as error:
        if settings.policy_failure == "exit":
            raise StartupError(str(error)) from None
        policy = None  # the fallback resolver decides; the service says so at every engagement
        log.error("policy_unusable", error=str(error), decisions="fallback resolver")
    problem = None if policy is None else smaller_volume_problem(policy.metadata.protection, settings.volume)
    if problem is not None and not settings.allow_smaller_policy:
        raise StartupError(f"policy {path}: {problem} (--allow-smaller-policy)")
    try:
        link = MavlinkLink(
            settings.mavlink,
            settings.system_id,
            settings.component_id,
            settings.receive_buffer_bytes,
            signing_key=key,
        )
    except LinkError as error:
        raise StartupError(str(error), EXIT_PORT_IN_USE if error.port_in_use else EXIT_UNUSABLE) from None

    stop = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda number, _frame: stop.append(number))
    service = Service(settings, policy, link, log=log)
    log.info(
        "started",
        mavlink=settings.mavlink,
        policy=str(path),
        observation=policy.observation.kind if policy is not None else None,
        dt_s=service.dt_s,
        system_id=settings.system_id,
        component_id=settings.component_id,
        signed=key is not None,
        pid=os.getpid(),
    )
    try:
        service.run(lambda: bool(stop))
    finally:
        service.shutdown()
        link.close()
    return 0


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())
