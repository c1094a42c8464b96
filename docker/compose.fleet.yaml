# heatmpc for a fleet: PostgreSQL, a Zenoh router and two service replicas on
# the wall clock, sharing the houses through the database (docs/replicas.md).
# Houses connect to the router as in compose.home.yaml; REST and Zenoh
# ingestion work on either replica (ports 8001 and 8002: put a load balancer in
# front). More replicas: copy "replica-2" under another name and port.
#
#   cp docker/example.env docker/.env    # then fill in the secrets
#   docker compose -f docker/compose.fleet.yaml up -d
#
# The replicas migrate the database at start-up, one at a time (an advisory
# lock), once PostgreSQL answers its health check. The password reaches the
# replicas as libpq's PGPASSWORD, never in a URL or a command line.
x-replica: &replica
  build:
    context: ..
    dockerfile: docker/Dockerfile
    target: service
  image: heatmpc:latest
  environment:
    HEATMPC_API_TOKEN: ${HEATMPC_API_TOKEN:?set HEATMPC_API_TOKEN in docker/.env (see docker/example.env)}
    HEATMPC_COMMAND_SECRET: ${HEATMPC_COMMAND_SECRET:?set HEATMPC_COMMAND_SECRET in docker/.env (see docker/example.env)}
    HEATMPC_ZENOH_USER: heatmpc-service
    HEATMPC_ZENOH_PASSWORD: ${HEATMPC_ZENOH_SERVICE_PASSWORD:?set HEATMPC_ZENOH_SERVICE_PASSWORD in docker/.env (see docker/example.env)}
    HEATMPC_JOB_WORKERS: "2"
    PGPASSWORD: ${HEATMPC_PG_PASSWORD:?set HEATMPC_PG_PASSWORD in docker/.env (see docker/example.env)}
  volumes:
    - ./zenoh:/etc/heatmpc/zenoh:ro
  depends_on:
    postgres:
      condition: service_healthy
    router:
      condition: service_started
  restart: unless-stopped

services:
  postgres:
    image: postgres:16.6-bookworm
    environment:
      POSTGRES_USER: heatmpc
      POSTGRES_DB: heatmpc
      POSTGRES_PASSWORD: ${HEATMPC_PG_PASSWORD:?set HEATMPC_PG_PASSWORD in docker/.env (see docker/example.env)}
    volumes:
      - heatmpc-pg:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "--username=heatmpc", "--dbname=heatmpc"]
      interval: 5s
      timeout: 5s
      retries: 12
    restart: unless-stopped

  router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./zenoh:/etc/zenoh:ro
    ports:
      - "7447:7447"
    restart: unless-stopped

  replica-1:
    <<: *replica
    command: &serve
      - serve
      - --host=0.0.0.0
      - --port=8000
      - --clock=wall
      - --db=postgresql://heatmpc@postgres:5432/heatmpc
      - --zenoh-mode=client
      - --zenoh-connect=tcp/router:7447
      - --zenoh-config=/etc/heatmpc/zenoh/service.json5
    ports:
      - "8001:8000"

  replica-2:
    <<: *replica
    command: *serve
    ports:
      - "8002:8000"

volumes:
  heatmpc-pg:
