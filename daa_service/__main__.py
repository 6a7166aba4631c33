"""``python -m daa_service``: the ``daa-service`` command."""

from daa_service.cli import run

run()
