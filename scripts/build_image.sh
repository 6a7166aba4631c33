#!/bin/sh
# Builds the runtime image with Debian's buildah (no Docker engine needed) from a local Debian base
# made by debootstrap: `make image`. IMAGE (default daa-service), BASE (default localhost/daa-base).
# BASE_IMAGE=python:3.11-slim (or any pullable image) skips the local base when a registry is reachable.
set -eu
IMAGE=${IMAGE:-daa-service}
BUILDAH="buildah --storage-driver vfs"
if [ -z "${BASE_IMAGE:-}" ]; then
    BASE_IMAGE=localhost/daa-base
    if ! $BUILDAH images --quiet "$BASE_IMAGE" >/dev/null 2>&1; then
        ROOTFS=$(mktemp -d)
        trap 'rm -rf "$ROOTFS"' EXIT
        debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
            bookworm "$ROOTFS" >/dev/null
        chmod 755 "$ROOTFS"  # mktemp made it 0700: the image's / must be searchable by its user
        tar -C "$ROOTFS" -c . | podman --storage-driver vfs import - "$BASE_IMAGE" >/dev/null
    fi
fi
# pip in the build trusts the host's CA bundle (this network re-signs TLS with its own CA).
HOST_CA=/etc/ssl/certs/ca-certificates.crt
CA_ARGS=""
if [ -f "$HOST_CA" ]; then
    CA_ARGS="--volume $HOST_CA:/etc/ssl/host-ca.crt:ro --build-arg PIP_CERT=/etc/ssl/host-ca.crt"
fi
# shellcheck disable=SC2086
$BUILDAH bud --isolation chroot $CA_ARGS --build-arg BASE_IMAGE="$BASE_IMAGE" -t "$IMAGE" .
$BUILDAH images "$IMAGE"
