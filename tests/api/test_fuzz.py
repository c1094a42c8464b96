"""Schemathesis against ``openapi/openapi.json`` and ``heatmpc serve`` running as a process.

Every operation of the spec, with generated valid and invalid requests: no
5xx, and every response (status, content type, headers, body) as the spec
says. Then each generated body again with what JSON Schema cannot generate
and a careless client sends: a number made NaN, ±Infinity or 1e400, and a
field nested hundreds and a hundred thousand levels deep; each is refused
with a 4xx. ``HEATMPC_FUZZ_EXAMPLES`` sets the examples per operation (CI:
20; docs/reliability.md: 300).
"""

import json
import os
from pathlib import Path

import httpx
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


@pytest.fixture(scope="module")
def http(served):
    headers = {"Authorization": f"Bearer {served.token}", "Content-Type": "application/json"}
    base = f"http://127.0.0.1:{served.port}"
    with httpx.Client(base_url=base, headers=headers, timeout=60) as client:
        yield client


NON_FINITE = ("NaN", "Infinity", "-Infinity", "1e400")
MARK = "__heatmpc_fuzz__"


def _numbers(value, path=()):
    """The paths of the numbers in a JSON document."""
    if isinstance(value, bool):
        return
    if isinstance(value, int | float):
        yield path
    elif isinstance(value, dict):
        for key, item in value.items():
            yield from _numbers(item, (*path, key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from _numbers(item, (*path, index))


def _replaced(document, path, new):
    """``document`` with ``new`` at ``path`` (a key that is not there is added)."""
    copy = dict(document) if isinstance(document, dict) else list(document)
    copy[path[0]] = new if len(path) == 1 else _replaced(document[path[0]], path[1:], new)
    return copy


def mutations(body):
    """The body with a non-finite number (each kind, at its first and last number) and nested."""
    numbers = list(_numbers(body)) or [(MARK,)]
    for path in {numbers[0], numbers[-1]}:
        for number in NON_FINITE:
            text = json.dumps(_replaced(body, path, MARK))
            yield text.replace(json.dumps(MARK), number)
    field = next(iter(body), MARK)
    for levels in (300, 100_000):
        text = json.dumps(_replaced(body, (field,), MARK))
        yield text.replace(json.dumps(MARK), "[" * levels + "1" + "]" * levels)


@schema.parametrize()
@settings(
    max_examples=max(EXAMPLES // 4, 5),
    deadline=None,
    suppress_health_check=list(HealthCheck),
    derandomize=True,
)
def test_non_finite_numbers_and_deep_nesting_are_refused_never_5xx(case, http):
    if not isinstance(case.body, dict):
        return  # no JSON object to spoil
    url = case.formatted_path
    for text in mutations(case.body):
        response = http.request(case.method, url, params=case.query, content=text)
        assert 400 <= response.status_code < 500, (case.method, url, text[:200], response.text)
        response.json()  # and the answer itself is JSON
