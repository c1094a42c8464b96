"""A house's settings: one definition, and the PATCH body and the stored row held to it."""

import pytest
from pydantic import ValidationError

from service.schemas.house import (
    NULLABLE_SETTINGS,
    HouseCreate,
    HouseSettings,
    HouseUpdate,
    settings_of,
)
from service.store.models import House

SETTINGS = list(HouseSettings.model_fields)


def test_every_setting_is_a_column_of_the_houses_table_nullable_where_null_is_a_value():
    columns = House.__table__.columns
    for name in SETTINGS:
        assert name in columns, f"houses has no column {name!r}: add it and its migration"
        assert columns[name].nullable == (name in NULLABLE_SETTINGS), name


def test_the_settings_whose_null_is_off():
    assert frozenset({"backoff_quantile", "peak_weight_per_kw"}) == NULLABLE_SETTINGS


def test_the_patch_body_has_every_setting_optional_with_its_range_and_description():
    assert list(HouseUpdate.model_fields) == SETTINGS
    assert HouseUpdate().model_dump(exclude_unset=True) == {}
    assert HouseUpdate(**dict.fromkeys(SETTINGS)).model_dump() == dict.fromkeys(SETTINGS)
    for name, field in HouseSettings.model_fields.items():
        assert HouseUpdate.model_fields[name].description == field.description, name
    for bad in ({"q_max_w": 0.0}, {"error_window": 97}, {"time_zone": "Europe"}, {"mode": "on"}):
        with pytest.raises(ValidationError):
            HouseUpdate(**bad)
        with pytest.raises(ValidationError):
            HouseCreate(id="h", **bad)
    assert HouseUpdate(q_max_w=5000.0).model_dump(exclude_unset=True) == {"q_max_w": 5000.0}


def test_a_stored_house_reads_back_as_its_settings():
    settings = HouseSettings(q_max_w=4000.0, backoff_quantile=None).model_dump()
    assert settings_of(House(id="h", **settings)) == settings
