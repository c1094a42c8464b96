import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.demo import free_port
from service.settings import Settings
from tests.support.rest import create_house
from tests.support.services import COMMAND_SECRET
from tests.support.zenoh_sessions import peer, wait_for_queryable, wait_for_subscribers


@pytest.fixture
def service(tmp_path):
    """The service in process (sim clock) with house h1, and a peer session connected to it.

    Yields ``(client, session, app)`` once the peer knows the service's subscribers and its
    status queryable: a put from the session reaches the service.
    """
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = Settings(
        db_url=f"sqlite:///{tmp_path / 'h.db'}",
        clock="sim",
        zenoh_listen=[endpoint],
        command_secret=COMMAND_SECRET,
    )
    app = create_app(settings)
    with TestClient(app) as client:
        create_house(client, "h1")
        session = peer(endpoint)
        try:
            inputs = ("measurements", "forecast", "prices")
            wait_for_subscribers(session, *(f"heatmpc/h1/{kind}" for kind in inputs))
            wait_for_queryable(session, "heatmpc/h1/status")
            yield client, session, app
        finally:
            session.close()
