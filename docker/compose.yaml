# The demo as an integrator deploys it: a Zenoh router, the service, the
# radiator gateway and the simulated house, each in its own container. The
# service runs the simulated clock (a slot as soon as the house has sent it);
# compose.home.yaml is the same for a real home, on the wall clock.
#
#   cp docker/example.env docker/.env    # then fill in the secrets
#   docker compose -f docker/compose.yaml up
#
# The REST API is on http://localhost:8000 (token: HEATMPC_API_TOKEN from
# docker/.env; compose refuses to start without it). A real installation drops
# the "house" service and runs the gateway in the house with a real radiator
# driver, connected to the router.
#
# Zenoh access control (docker/zenoh/router.json5): every client logs in
# (docker/zenoh/credentials.txt); the service may use heatmpc/**, house
# "demo" only its own keys. Change the passwords before exposing port 7447.
services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./zenoh:/etc/zenoh:ro
    ports:
      - "7447:7447"
    restart: unless-stopped

  service:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: service
    image: heatmpc:latest
    command:
      - serve
      - --host=0.0.0.0
      - --port=8000
      - --clock=sim
      - --db=sqlite:////data/heatmpc.db
      - --zenoh-mode=client
      - --zenoh-connect=tcp/router:7447
      - --zenoh-config=/etc/heatmpc/zenoh/service.json5
    environment:
      HEATMPC_API_TOKEN: ${HEATMPC_API_TOKEN:?set HEATMPC_API_TOKEN in docker/.env (see docker/example.env)}
      HEATMPC_COMMAND_SECRET: ${HEATMPC_COMMAND_SECRET:?set HEATMPC_COMMAND_SECRET in docker/.env (see docker/example.env)}
      HEATMPC_ZENOH_USER: heatmpc-service
      HEATMPC_ZENOH_PASSWORD: ${HEATMPC_ZENOH_SERVICE_PASSWORD:?set HEATMPC_ZENOH_SERVICE_PASSWORD in docker/.env (see docker/example.env)}
    volumes:
      - heatmpc-data:/data
      - ./zenoh:/etc/heatmpc/zenoh:ro
    ports:
      - "8000:8000"
    # The service serves REST before the router listens and connects when it does.
    depends_on:
      - router
    restart: unless-stopped

  gateway:
    image: heatmpc:latest
    command:
      - gateway
      - --house=demo
      - --zenoh-mode=client
      - --connect=tcp/router:7447
      - --zenoh-config=/etc/heatmpc/zenoh/house-demo.json5
    environment:
      HEATMPC_GATEWAY_KEY: ${HEATMPC_GATEWAY_KEY:?set HEATMPC_GATEWAY_KEY in docker/.env (see docker/example.env)}
      HEATMPC_ZENOH_USER: house-demo
      HEATMPC_ZENOH_PASSWORD: ${HEATMPC_ZENOH_HOUSE_PASSWORD:?set HEATMPC_ZENOH_HOUSE_PASSWORD in docker/.env (see docker/example.env)}
    volumes:
      - ./zenoh:/etc/heatmpc/zenoh:ro
    healthcheck:
      disable: true
    depends_on:
      service:
        condition: service_healthy
    restart: unless-stopped

  house:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: emulator
    image: heatmpc-emulator:latest
    command:
      - emulate
      - --mode=external
      - --house=demo
      - --start=2025-01-15
      - --days=7
      - --zenoh-mode=client
      - --connect=tcp/router:7447
      - --zenoh-config=/etc/heatmpc/zenoh/house-demo.json5
      - --register=http://service:8000
      - --stats=/data/house_stats.json
    environment:
      HEATMPC_API_TOKEN: ${HEATMPC_API_TOKEN:?set HEATMPC_API_TOKEN in docker/.env (see docker/example.env)}
      HEATMPC_ZENOH_USER: house-demo
      HEATMPC_ZENOH_PASSWORD: ${HEATMPC_ZENOH_HOUSE_PASSWORD:?set HEATMPC_ZENOH_HOUSE_PASSWORD in docker/.env (see docker/example.env)}
    volumes:
      - heatmpc-data:/data
      - ./zenoh:/etc/heatmpc/zenoh:ro
    depends_on:
      service:
        condition: service_healthy
      gateway:
        condition: service_started

volumes:
  heatmpc-data:
