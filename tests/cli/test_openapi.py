import json
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_the_committed_openapi_document_is_what_the_service_serves(heatmpc):
    done = heatmpc("openapi")
    assert done.returncode == 0, done.stderr
    committed = json.loads((REPO / "openapi" / "openapi.json").read_text())
    assert json.loads(done.stdout) == committed, "run: heatmpc openapi > openapi/openapi.json"


def test_operations_have_stable_ids_and_documented_errors():
    spec = json.loads((REPO / "openapi" / "openapi.json").read_text())
    ids = [op["operationId"] for path in spec["paths"].values() for op in path.values()]
    assert len(ids) == len(set(ids))
    assert "post_samples" in ids and "create_house" in ids
    post_samples = spec["paths"]["/api/v1/houses/{house_id}/samples"]["post"]
    assert {"404", "422"} <= set(post_samples["responses"])


def test_a_reader_that_stops_early_ends_no_command_in_a_traceback(tmp_path):
    import subprocess

    from tests.support.cli import heatmpc_executable

    done = subprocess.run(
        f"'{heatmpc_executable()}' openapi | head -n 1",
        shell=True,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.stdout == "{\n"
    assert done.stderr == ""
