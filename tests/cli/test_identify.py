import json

import pytest

from service.core.model import PHYSICAL
from service.io.params_json import read_params


@pytest.fixture(scope="module")
def example_csv(tmp_path_factory):
    import subprocess

    from tests.support.cli import heatmpc_executable

    folder = tmp_path_factory.mktemp("example")
    subprocess.run(
        [
            heatmpc_executable(),
            "example-data",
            "--out",
            str(folder / "data.csv"),
            "--days",
            "7",
            "--truth",
            str(folder / "truth.json"),
        ],
        check=True,
        capture_output=True,
    )
    return folder / "data.csv"


def test_identify_writes_a_parameter_set_with_its_fit_record(heatmpc, example_csv, tmp_path):
    out = tmp_path / "p.json"
    done = heatmpc("identify", str(example_csv), "--out", str(out), "--seed", "3")
    assert done.returncode == 0, done.stderr
    assert "RMSE one step" in done.stdout
    doc = json.loads(out.read_text())
    assert set(PHYSICAL) <= set(doc)
    assert len(doc["K"]) == 2
    assert doc["fit"]["objective"] == "one_step"
    assert doc["fit"]["seed"] == 3
    assert doc["training"]["rows"] == 672
    assert doc["training"]["start"] == "2025-11-23T00:00:00+00:00"
    params, _ = read_params(out)
    truth, _ = read_params(example_csv.parent / "truth.json")
    assert params.UAie == pytest.approx(truth.UAie, rel=0.3)


def test_identify_only_ai_from_a_starting_set(heatmpc_here, example_csv, tmp_path):
    start = tmp_path / "start.json"
    doc = json.loads((example_csv.parent / "truth.json").read_text())
    doc["Ai"] = 8.0
    start.write_text(json.dumps(doc))
    out = tmp_path / "ai.json"
    done = heatmpc_here(
        "identify", str(example_csv), "--out", str(out), "--only", "Ai", "--init", str(start)
    )
    assert done.returncode == 0, done.stderr
    fitted = json.loads(out.read_text())
    assert fitted["Ai"] == pytest.approx(3.0, rel=0.2)
    assert fitted["Ce"] == doc["Ce"]
    assert fitted["fit"]["estimated"] == ["Ai", "Te0"]


def test_a_malformed_csv_exits_2_naming_line_and_column_and_writes_nothing(
    heatmpc_here, example_csv, tmp_path
):
    lines = example_csv.read_text().splitlines()
    fields = lines[5].split(",")
    fields[2] = "warm"
    lines[5] = ",".join(fields)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    out = tmp_path / "p.json"
    done = heatmpc_here("identify", str(bad), "--out", str(out))
    assert done.returncode == 2
    assert "line 6, column 't_out_c': 'warm' is not a number" in done.stderr
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [bad]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--only", "Ai"], "needs a starting set"),
        (["--objective", "two_step"], "invalid choice"),
        (["--init", "missing.json"], "missing.json"),
    ],
)
def test_bad_options_exit_2(heatmpc_here, example_csv, tmp_path, args, message):
    done = heatmpc_here(
        "identify", str(example_csv), "--out", str(tmp_path / "p.json"), *args, cwd=tmp_path
    )
    assert done.returncode == 2
    assert message in done.stderr
    assert not (tmp_path / "p.json").exists()


def test_a_missing_column_and_nan_exit_2(heatmpc_here, tmp_path):
    data = tmp_path / "d.csv"
    data.write_text("time,t_in_c,q_heat_w\n2025-11-23T00:00:00Z,20,0\n")
    done = heatmpc_here("identify", str(data), "--out", str(tmp_path / "p.json"))
    assert done.returncode == 2
    assert "line 1: missing required column(s) t_out_c" in done.stderr
    data.write_text("time,t_in_c,t_out_c,q_heat_w\n2025-11-23T00:00:00Z,20,NaN,0\n")
    done = heatmpc_here("identify", str(data), "--out", str(tmp_path / "p.json"))
    assert done.returncode == 2
    assert "line 2, column 't_out_c': 'NaN' is not a finite number" in done.stderr
