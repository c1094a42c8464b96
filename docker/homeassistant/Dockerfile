# syntax=docker/dockerfile:1
# heatmpc's Home Assistant add-on: the service's image (docker/Dockerfile), started as the
# bridge on the add-on's options. The Supervisor builds it with BUILD_FROM set; by hand:
#
#   docker build -f docker/Dockerfile -t heatmpc:latest .
#   docker build -f docker/homeassistant/Dockerfile -t heatmpc-ha:latest docker/homeassistant
ARG BUILD_FROM=heatmpc:latest
FROM ${BUILD_FROM}
# The Supervisor writes the options to /data/options.json; the device's own setting is kept
# beside them while heatmpc holds it, and the house's command key lives in the add-on's
# config folder (/config).
USER root
LABEL io.hass.type="addon" io.hass.version="0.1.0"
# The bridge serves nothing to probe: the container is healthy while it runs.
HEALTHCHECK NONE
ENTRYPOINT ["heatmpc"]
CMD ["ha", "--config", "/data/options.json"]
