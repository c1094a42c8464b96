import json

import pytest

from service.io.params_json import ParamsFileError, read_params, write_params
from service.sim.rc_plant import EXAMPLE_HOUSE


def test_round_trip_keeps_parameters_and_metadata(tmp_path):
    path = tmp_path / "p.json"
    write_params(path, EXAMPLE_HOUSE, {"fit": {"rmse_one_step_c": 0.12}})
    doc = json.loads(path.read_text())
    assert doc["Ci"] == EXAMPLE_HOUSE.Ci and doc["K"] == list(EXAMPLE_HOUSE.K)
    assert doc["units"]["UAie"] == "kW/K"
    params, meta = read_params(path)
    assert params == EXAMPLE_HOUSE
    assert meta["fit"] == {"rmse_one_step_c": 0.12}


def test_a_hand_written_set_without_gain_gets_one(tmp_path):
    path = tmp_path / "audit.json"
    path.write_text(
        json.dumps({"Ci": 2, "Ce": 20, "UAie": 0.4, "UAea": 0.06, "UAinf": 0.03, "Ai": 4, "Ae": 1})
    )
    params, meta = read_params(path)
    assert params.K is not None
    assert "derived" in meta["K_source"]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"Ci": None}, "Ci: expected a finite number"),
        ({"K": [0.1]}, "K: expected a list of two numbers"),
        ({"UAea": 0}, "UAea: must be positive"),
    ],
)
def test_bad_documents_name_the_key(tmp_path, change, message):
    doc = {**EXAMPLE_HOUSE.as_dict(), **change}
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ParamsFileError, match=message):
        read_params(path)


def test_missing_parameters_are_listed(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"Ci": 1.0}))
    with pytest.raises(ParamsFileError, match="missing parameter.*Ce, UAie"):
        read_params(path)
