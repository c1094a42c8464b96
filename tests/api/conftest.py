import pytest

from tests.support.auth import TOKEN
from tests.support.rest import create_house


@pytest.fixture
def client(serve, migrated_db_url):
    """The service (no bus, sim clock) on each engine: SQLite, then PostgreSQL.

    The database is a copy of one migrated once (tests/conftest.py): the tests here are about
    the API, and a migration from scratch at each start cost a second a test.
    """
    test_client = serve(db_url=migrated_db_url, api_token=TOKEN)
    test_client.headers["Authorization"] = f"Bearer {TOKEN}"
    return test_client


@pytest.fixture
def house(client):
    return create_house(client, "h1")
