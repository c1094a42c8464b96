# syntax=docker/dockerfile:1
# The heatmpc images, one file, two targets:
#
#   service   (the default, the last stage): heatmpc serve, heatmpc gateway and
#             heatmpc router, with the PostgreSQL driver; no EnergyPlus.
#   emulator  the simulated EnergyPlus house (heatmpc emulate) and the paper's
#             experiment: the service's image plus about 200 MB of engine.
#
#   docker build -f docker/Dockerfile -t heatmpc:latest .
#   docker build -f docker/Dockerfile --target emulator -t heatmpc-emulator:latest .
#
# The base is pinned to a Python patch release on a Debian release, so a rebuild
# next month installs the same interpreter; pin its digest as well
# (python:3.11.11-slim-bookworm@sha256:…) where builds must be reproducible.
ARG PYTHON_IMAGE=python:3.11.11-slim-bookworm

FROM ${PYTHON_IMAGE} AS base
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
# Every process runs as this user, never as root; /data is the only place it writes.
RUN groupadd --system --gid 10001 heatmpc \
    && useradd --system --uid 10001 --gid heatmpc --home-dir /data --no-create-home heatmpc \
    && mkdir /data && chown heatmpc:heatmpc /data
WORKDIR /app
COPY pyproject.toml README.md ./
COPY service ./service
COPY migrations ./migrations

FROM base AS emulator
RUN pip install '.[emulator]'
USER heatmpc
WORKDIR /data
VOLUME /data
# The house serves nothing to probe: its container is healthy while it runs.
HEALTHCHECK NONE
ENTRYPOINT ["heatmpc"]
CMD ["emulate", "--help"]

FROM base AS service
RUN pip install '.[postgres]'
ENV HEATMPC_DB_URL=sqlite:////data/heatmpc.db \
    HEATMPC_HOST=0.0.0.0 \
    HEATMPC_PORT=8000
USER heatmpc
WORKDIR /data
VOLUME /data
EXPOSE 8000
# Healthy: /health answers and says the database does (a house's alarm is the
# house's, not the container's). A gateway or router container started from this
# image turns the check off in its compose file.
HEALTHCHECK --interval=15s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import json, os, sys, urllib.request; url = 'http://127.0.0.1:%s/health' % os.environ.get('HEATMPC_PORT', '8000'); sys.exit(0 if json.load(urllib.request.urlopen(url, timeout=4))['database'] else 1)"]
ENTRYPOINT ["heatmpc"]
CMD ["serve"]
