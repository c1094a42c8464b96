"""The committed OpenAPI document, and its paths made concrete."""

import json

from tests.support.paths import REPO

SPEC = json.loads((REPO / "openapi" / "openapi.json").read_text())
WRITES = [
    (method.upper(), path)
    for path, operations in SPEC["paths"].items()
    for method in operations
    if method in ("post", "put", "patch", "delete")
]


def concrete(path: str) -> str:
    return path.replace("{house_id}", "h1").replace("{version}", "1").replace("{job_id}", "1")
