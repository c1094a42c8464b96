"""The service's messages, by what they describe: one module each.

- :mod:`.common`: what every message shares: the strict base, times, house ids;
- :mod:`.rest`: the REST API's bodies (samples, forecasts, prices, comfort,
  models, jobs, steps, plans, status, health);
- :mod:`.house`: a house's settings, defined once (:class:`~.house.HouseSettings`),
  the PATCH body and the stored row's view derived from them;
- :mod:`.bus`: the Zenoh payloads, the REST bodies of one house each, and the command.

Physically possible readings (anything else is refused with the field):
indoor −30…60 °C, outdoor −60…60 °C, global horizontal irradiance 0…1500
W/m², heating 0…100 kW, internal gains 0…50 kW. Times are RFC 3339 with
their offset (converted to UTC), on the 15-min grid for samples.
"""
