import pytest

TOKEN = "s3cret-token"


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
    assert client.post("/api/v1/houses", json={"id": "h1", "mode": "mpc"}).status_code == 201
    return "h1"


def sample_rows(series, *, with_gains=True):
    """A series as the REST body's sample rows (without the gains column if asked)."""
    from service.demo import sample_rows as rows_of

    rows = rows_of(series)
    if not with_gains:
        for row in rows:
            del row["q_int_w"]
    return rows
