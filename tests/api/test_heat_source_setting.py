"""A house's heat source over REST: the prior by its size, a datasheet, bad ones by field."""

from service.sim.rc_plant import example_series
from tests.support.rest import START, create_house, sample_rows


def test_a_heat_pump_house_plans_on_electricity(client):
    house = create_house(client, "pump", heat_source={"kind": "heat_pump", "nominal_kw": 3.22})
    got = client.get(f"/api/v1/houses/{house}").json()["heat_source"]
    assert got["kind"] == "heat_pump" and got["nominal_kw"] == 3.22 and got["t_out_c"] == []
    history = example_series(2.0, seed=3, start_s=START)
    rows = sample_rows(history, with_gains=False)
    assert client.post(f"/api/v1/houses/{house}/samples", json={"samples": rows}).status_code == 200
    plan = client.get(f"/api/v1/houses/{house}/plan").json()
    assert plan["status"] == "optimal"
    assert 0 < plan["electricity_kwh"] < plan["energy_kwh"] / 2  # a COP above 2 at 2 °C
    assert len(plan["p_elec_w"]) == 96
    assert max(plan["q_heat_w"]) <= 0.9 * 3220.0 + 1e-6  # the pump's limit near 2 °C
    # back to resistance: its plans have no electricity of their own
    sheet = {"kind": "resistance"}
    r = client.patch(f"/api/v1/houses/{house}", json={"heat_source": sheet})
    assert r.status_code == 200 and r.json()["heat_source"]["kind"] == "resistance"


def test_a_datasheet_is_stored_as_given(client):
    sheet = {"kind": "heat_pump", "t_out_c": [-7, 7], "cop": [2.5, 4.2], "q_max_kw": [6, 8]}
    house = create_house(client, "sheet", heat_source={**sheet, "supply_c": 45})
    got = client.get(f"/api/v1/houses/{house}").json()["heat_source"]
    assert got["t_out_c"] == [-7, 7] and got["cop"] == [2.5, 4.2] and got["supply_c"] == 45


def test_bad_heat_sources_name_the_field(client):
    bad = [
        ({"kind": "boiler"}, "kind"),
        ({"kind": "heat_pump"}, "t_out_c"),  # neither points nor nominal_kw
        ({"kind": "heat_pump", "t_out_c": [7, -7], "cop": [4, 2], "q_max_kw": [8, 6]}, "t_out_c"),
        ({"kind": "heat_pump", "t_out_c": [-7, 7], "cop": [2], "q_max_kw": [6, 8]}, "cop"),
        ({"kind": "heat_pump", "nominal_kw": 3, "cop_scale": 3}, "cop_scale"),
        ({"kind": "heat_pump", "nominal_kw": 3, "colour": "red"}, "colour"),
    ]
    for n, (source, field) in enumerate(bad):
        r = client.post("/api/v1/houses", json={"id": f"bad{n}", "heat_source": source})
        assert r.status_code == 422, source
        detail = r.json()["detail"][0]
        assert detail["loc"][:2] == ["body", "heat_source"], detail
        assert field in detail["loc"] or field in detail["msg"], detail
    assert client.get("/api/v1/houses").json() == []
