"""Bridges to the heating homes already have: Home Assistant (``heatmpc ha``) and MQTT.

A bridge runs beside the home's own system. Each slot it reads the house's
sensors there, sends the readings (and the weather forecast) to the service
over REST, takes the slot's signed command back and applies it to the device
under the rules every gateway holds (:mod:`service.bus.commands`): refused
outside the device's limits, never a stale slot, the last valid command held
for one slot, then the device's own setting restored until commands return.

- :mod:`.config`: the bridge's file (TOML), refused whole at start when wrong.
- :mod:`.devices`: what a command becomes on a ``climate``, ``number`` or
  ``switch`` device (pure).
- :mod:`.link`: the service's side, over HTTP; samples kept until acknowledged.
- :mod:`.loop`: one slot after another, whatever the house side.
- :mod:`.ha`: the Home Assistant side; :mod:`.ha_client` its WebSocket and REST client,
  :mod:`.ha_instance` a Home Assistant of our own to run (the tests', the demo's).
"""
