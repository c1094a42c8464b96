"""The README's promises, run as written."""

import json
import os
import re
import subprocess

from service.bench import registry
from tests.support.paths import REPO
from tests.support.services import SERVE_TOKEN, Service


def section(title):
    text = (REPO / "README.md").read_text(encoding="utf-8")
    match = re.search(rf"^#+ {re.escape(title)}\s*$(.*?)(?=^#+ )", text, re.M | re.S)
    assert match, f"README.md has no section {title!r}"
    return match.group(1)


def documents(text):
    """The JSON documents printed one after another (curl adds no newline)."""
    decoder, found, at = json.JSONDecoder(), [], 0
    while at < len(text.rstrip()):
        document, at = decoder.raw_decode(text, at)
        found.append(document)
        while at < len(text) and text[at].isspace():
            at += 1
    return found


def test_the_rest_api_in_five_curl_calls_runs_as_written(tmp_path):
    (script,) = re.findall(r"```bash\n(.*?)```", section("The REST API in five curl calls"), re.S)
    assert script.count("curl ") == 5
    service = Service(tmp_path, f"sqlite:///{tmp_path / 'heatmpc.db'}")
    service.start()
    try:
        done = subprocess.run(
            ["bash", "-euo", "pipefail", "-c", script],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
            env={**os.environ, "HEATMPC_URL": service.url, "HEATMPC_API_TOKEN": SERVE_TOKEN},
        )
    finally:
        service.stop()
    assert done.returncode == 0, done.stderr
    house, forecast, samples, plan, status = documents(done.stdout)
    assert house["id"] == "house-1"
    assert forecast["stored"] == 2 and samples["stored"] == 1
    assert len(plan["q_heat_w"]) == 96 and plan["status"] == "optimal"
    assert plan["fallbacks"] == []  # the forecast covers the horizon
    assert status["last_slot"].startswith("2026-01-15T05:00:00")
    assert status["alarms"] == []


def test_the_bench_groups_the_readme_names_are_those_heatmpc_bench_takes():
    text = section("Benchmarks")
    listed = re.search(r"runs the groups (.*?) \(all by default", text, re.S).group(1)
    assert re.findall(r"`([a-z_]+)`", listed) == list(registry())
