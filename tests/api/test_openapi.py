"""The OpenAPI document: the bearer scheme for Swagger's Authorize button, units on every field."""

from importlib.metadata import version

from service.api.app import create_app
from service.settings import Settings

UNITS = ("°C", "W/m²", "W", "RFC 3339")


def document():
    return create_app(Settings(zenoh_enabled=False), start_services=False).openapi()


def test_the_documents_version_is_the_installed_packages():
    assert document()["info"]["version"] == version("heatmpc")


def test_the_bearer_scheme_is_declared_and_asked_by_the_api():
    doc = document()
    assert doc["components"]["securitySchemes"]["HTTPBearer"] == {
        "type": "http",
        "scheme": "bearer",
        "description": "the API token, or the read token for reads",
    }
    create = doc["paths"]["/api/v1/houses"]["post"]
    assert create["security"] == [{"HTTPBearer": []}]  # a write: the token is required
    reads = doc["paths"]["/api/v1/houses"]["get"]
    assert reads["security"] == [{}, {"HTTPBearer": []}]  # only with a read token set
    assert all(p["name"].lower() != "authorization" for p in create.get("parameters", []))


def test_every_sample_and_forecast_field_says_what_it_is_and_its_unit():
    schemas = document()["components"]["schemas"]
    for name in ("SampleIn", "ForecastPointIn"):
        for field, schema in schemas[name]["properties"].items():
            described = schema.get("description", "")
            assert any(unit in described for unit in UNITS), (name, field, described)
