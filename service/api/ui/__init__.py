"""The dashboard: server-rendered pages of the fleet and of each house, and the API's docs.

Pages: ``GET /ui/`` (the fleet), ``GET /ui/houses/{id}`` (a house's last
days and plan), ``GET /ui/static/{name}`` (the vendored uPlot and the
page's own script), ``/docs`` and ``/redoc`` (Swagger UI and ReDoc from the
``fastapi-offline`` package). Nothing is loaded from the internet.
"""
