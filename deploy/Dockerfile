# One image for every mrmap process (router, center, sim-robot driver, agent); the command
# picks the role. Build from the repository root:
#   docker build -f deploy/Dockerfile -t mrmap:latest .
# (deploy/docker-compose.yml does this for you with `docker compose up --build`.)
FROM python:3.11-slim

# numba compiles on first use; keep its cache in the image's writable layer, not $HOME
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    NUMBA_CACHE_DIR=/tmp/numba-cache

WORKDIR /opt/mrmap
COPY pyproject.toml README.md ./
COPY protocol ./protocol
COPY mapping ./mapping
COPY sim2d ./sim2d
COPY center ./center
COPY robot_agent ./robot_agent
COPY deploy ./deploy
RUN pip install --no-cache-dir . && mrmap --help > /dev/null

# the center writes its map (PGM + YAML + PNG, tiles) here; compose mounts a volume on it
VOLUME ["/data"]
WORKDIR /data
# Zenoh routers listen here
EXPOSE 7447
CMD ["mrmap", "--help"]
