# daa-service runtime image: the runtime alone (numpy inference, no torch), the shipped policies,
# a non-root user. BASE_IMAGE: any Python 3.11 image with pip and venv (default python:3.11-slim;
# a local one, e.g. made with debootstrap and imported, works the same).
#   docker build -t daa-service .
#   buildah bud --isolation chroot --storage-driver vfs --build-arg BASE_IMAGE=localhost/base -t daa-service .
#   docker run --rm -p 14550:14550/udp daa-service            # listens on UDP 14550
#   docker run --rm -p 14550:14550/udp daa-service --mavlink udp:0.0.0.0:14550 --policy /opt/daa/policies/head-on
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH

# The same install script CI runs through `make setup`, with no extras: the runtime, no torch.
# PIP_CERT (build argument): a CA bundle for pip where the network re-signs TLS (scripts/build_image.sh).
ARG PIP_CERT
WORKDIR /src
COPY pyproject.toml README.md ./
COPY scripts/install.sh scripts/install.sh
COPY daa_service daa_service
COPY sim sim
COPY policies policies
RUN chmod 755 / \
 && python3 -m venv "$VENV" \
 && sh scripts/install.sh \
 && chmod -R a+rX "$VENV" \
 && rm -rf /src

COPY policies /opt/daa/policies
RUN useradd --system --uid 10001 --home-dir /opt/daa --shell /usr/sbin/nologin daa
USER daa
WORKDIR /opt/daa
ENV DAA_POLICIES_DIR=/opt/daa/policies \
    DAA_HEALTH_PORT=14550 \
    OMP_NUM_THREADS=1

EXPOSE 14550/udp
# Healthy once the service has loaded its policy and bound its MAVLink port (DAA_HEALTH_PORT, UDP):
# a socket on that port in this container's network namespace. It sends nothing to the service.
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import os, sys; port = ':%04X' % int(os.environ.get('DAA_HEALTH_PORT', '14550')); rows = [line.split() for name in ('/proc/net/udp', '/proc/net/udp6') if os.path.exists(name) for line in open(name).readlines()[1:]]; sys.exit(0 if any(row[1].endswith(port) for row in rows) else 1)"]
ENTRYPOINT ["daa-service"]
CMD ["--mavlink", "udp:0.0.0.0:14550"]
