#!/bin/sh
# Installs the project into the virtual environment $VENV (default .venv).
# Used by the Makefile (CI, developers) and by the Dockerfile, so both install the same way.
# torch goes first, pinned to the CPU build that this project's machines carry; the package's
# own range (torch>=2.3) is then already satisfied and pip fetches no other build.
# TORCH_INDEX_URL, when set, is the package index torch comes from (the Docker image sets it to
# the CPU-only wheel index, so that a clean machine does not pull a CUDA build).
set -eu
VENV=${VENV:-.venv}
EXTRAS=${EXTRAS:-}
PIP="$VENV/bin/pip"
"$PIP" install --quiet ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"} "torch==${TORCH_VERSION:-2.13.0}"
if [ -n "$EXTRAS" ]; then
    "$PIP" install --quiet -e ".[$EXTRAS]"
else
    "$PIP" install --quiet .
fi
