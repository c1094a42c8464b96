# heatmpc's bridge as a Home Assistant add-on: it runs beside Home Assistant, reaches its
# API through the Supervisor (homeassistant_api), and drives one house's heating device from
# a heatmpc service (which may run as a container anywhere on the network).
#
# The options below are the bridge's configuration itself (README, "With Home Assistant"):
# the add-on starts `heatmpc ha --config /data/options.json`.
name: heatmpc
version: "0.1.0"
slug: heatmpc
description: Model predictive control of the heating, through Home Assistant's own devices
url: https://github.com/heatmpc/heatmpc
arch:
  - amd64
  - aarch64
startup: application
boot: auto
init: false
homeassistant_api: true
map:
  - addon_config:rw
options:
  service:
    url: http://heatmpc:8000
    house: home
    token: ""
    key_file: /config/home.key
  home_assistant:
    url: http://supervisor/core
    token_env: SUPERVISOR_TOKEN
  sensors:
    indoor:
      - sensor.living_room_temperature
    outdoor: sensor.outdoor_temperature
    weather: weather.home
  device:
    kind: climate
    entity: climate.living_room
    q_max_w: 3000
  state_file: /data/own-setting.json
schema:
  service:
    url: url
    house: match(^[A-Za-z0-9_-]{1,64}$)
    token: password?
    key_file: str
    wait_s: float(1,600)?
  home_assistant:
    url: url
    token_env: str
  sensors:
    indoor:
      - str
    outdoor: str?
    weather: str?
    power: str?
  device:
    kind: list(climate|number|switch)
    entity: str
    q_max_w: float(1,100000)
    setpoint_min_c: float(5,28)?
    setpoint_max_c: float(5,28)?
    min_on_s: float(0,900)?
    min_off_s: float(0,900)?
    fail_safe: list(restore|thermostat)?
    fail_safe_setpoint_c: float(5,28)?
  state_file: str
