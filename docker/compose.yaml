# The demo as an integrator deploys it: a Zenoh router, the service, the
# radiator gateway and the simulated house, each in its own container.
#
#   docker compose -f docker/compose.yaml up
#
# The REST API is on http://localhost:8000 (token: HEATMPC_API_TOKEN, default
# "demo-token"). A real installation drops the "house" service and runs the
# gateway in the house with a real radiator driver, connected to the router.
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
      HEATMPC_API_TOKEN: ${HEATMPC_API_TOKEN:-demo-token}
    volumes:
      - heatmpc-data:/data
      - ./zenoh:/etc/heatmpc/zenoh:ro
    ports:
      - "8000:8000"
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
    volumes:
      - ./zenoh:/etc/heatmpc/zenoh:ro
    depends_on:
      - router
      - service
    restart: unless-stopped

  house:
    image: heatmpc:latest
    command:
      - emulate
      - --mode=external
      - --house=demo
      - --start=2025-11-01
      - --days=7
      - --zenoh-mode=client
      - --connect=tcp/router:7447
      - --zenoh-config=/etc/heatmpc/zenoh/house-demo.json5
      - --register=http://service:8000
      - --stats=/data/house_stats.json
    environment:
      HEATMPC_API_TOKEN: ${HEATMPC_API_TOKEN:-demo-token}
    volumes:
      - heatmpc-data:/data
      - ./zenoh:/etc/heatmpc/zenoh:ro
    depends_on:
      - service
      - gateway

volumes:
  heatmpc-data:
