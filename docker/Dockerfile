# amr-console on the robot PC: the onboard server, its drivers and the console.
# Build from the repository root:  docker build -f docker/Dockerfile -t amr-console .
# BASE: a Python 3.11 Debian bookworm image with `python` on PATH. Where Docker Hub is out
# of reach, scripts/container-image builds one from Debian packages (debootstrap).
ARG BASE=python:3.11-slim-bookworm
FROM ${BASE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/tmp/numba-cache

# The serial devices belong to group dialout on the host; the user joins it so the
# mapped /dev/hokuyo, /dev/compass and /dev/plc open without root.
RUN groupadd --system --gid 10001 amr \
    && useradd --system --uid 10001 --gid amr --groups dialout,video --create-home --home-dir /home/amr amr \
    && mkdir -p /data /config \
    && chown 10001:10001 /data /config

WORKDIR /opt/amr-console
COPY pyproject.toml README.md ./
COPY server ./server
COPY drivers ./drivers
COPY mapping ./mapping
COPY sim ./sim
COPY web ./web

# The same install step as docs/deployment.md ("Install without Docker").
RUN python -m pip install --no-cache-dir .

USER 10001
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=40s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4).status == 200 else 1)"]

# Binds all interfaces inside the container; compose publishes the port. Device URLs,
# allowed origins and the rest come from /config/amr-console.toml (docs/deployment.md).
ENTRYPOINT ["amr-console"]
CMD ["serve", "--config", "/config/amr-console.toml", "--host", "0.0.0.0", "--port", "8000", "--state-dir", "/data"]
