#!/bin/sh
# Installs the project into the virtual environment $VENV (default .venv).
# Used by the Makefile (CI, developers: EXTRAS=test) and by the Dockerfile (the runtime alone, no
# extras), so both install the same way.
# With an extra that needs torch (train, test), torch goes first, pinned to the CPU build that this
# project's machines carry; the package's own range (torch>=2.3) is then already satisfied and pip
# fetches no other build. TORCH_INDEX_URL, when set, is the package index torch comes from.
# The runtime alone (no EXTRAS) installs no torch: policies run on numpy.
set -eu
VENV=${VENV:-.venv}
EXTRAS=${EXTRAS:-}
PIP="$VENV/bin/pip"
case ",$EXTRAS," in
    *,train,* | *,test,*)
        "$PIP" install --quiet ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"} "torch==${TORCH_VERSION:-2.13.0}"
        ;;
esac
if [ -n "$EXTRAS" ]; then
    "$PIP" install --quiet -e ".[$EXTRAS]"
else
    "$PIP" install --quiet .
fi
