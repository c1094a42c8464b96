# heatmpc for a real home: the router and the service on the wall clock (a
# step at every 15-minute boundary, on the slot's sample or after the grace).
# There is no simulated house: the house's own sensors publish on
# heatmpc/<house>/measurements, and its gateway (heatmpc gateway, or your own
# with a real radiator driver) runs in the house, connected to the router on
# port 7447 with the house's login and its command key
# (heatmpc gateway-key --house ID, from the service's HEATMPC_COMMAND_SECRET).
#
#   cp docker/example.env docker/.env    # then fill in the secrets
#   docker compose -f docker/compose.home.yaml up -d
#
# Add each house to docker/zenoh/credentials.txt and router.json5 (see there)
# and change every password before exposing port 7447.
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
      - --clock=wall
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
    depends_on:
      - router
    restart: unless-stopped

volumes:
  heatmpc-data:
