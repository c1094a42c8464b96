"""Schemathesis against ``openapi/openapi.json`` and ``heatmpc serve`` running as a process.

Every operation of the spec, with generated valid and invalid requests: no
5xx, and every response (status, content type, headers, body) as the spec
says. ``HEATMPC_FUZZ_EXAMPLES`` sets the examples per operation (CI: 20;
docs/reliability.md: 300).
"""

import os
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

from service.demo import Chain

SPEC = Path(__file__).parents[2] / "openapi" / "openapi.json"
EXAMPLES = int(os.environ.get("HEATMPC_FUZZ_EXAMPLES", "20"))

schema = schemathesis.openapi.from_path(SPEC)
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    chain = Chain(tmp_path_factory.mktemp("fuzz"))
    try:
        client = chain.start_service("--no-zenoh")
        client.post("/api/v1/houses", json={"id": "h1"}).raise_for_status()
        yield chain
    finally:
        chain.stop()
    assert " ERROR " not in chain.log("service").read_text()  # and nothing failed inside


@schema.parametrize()
@settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=list(HealthCheck),
    derandomize=True,
)
def test_every_operation_answers_as_the_spec_says_and_never_5xx(case, served):
    case.call_and_validate(
        base_url=f"http://127.0.0.1:{served.port}",
        headers={"Authorization": f"Bearer {served.token}"},
        # A schema-valid body may still be refused with 422, as documented: the
        # spec cannot say that times must increase or that a zone must exist.
        excluded_checks=[positive_data_acceptance],
    )
