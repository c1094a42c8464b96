"""0010: a house stored before heat sources were a setting is heated by resistance."""

from sqlalchemy import text

from service.schemas.house import heat_source_of
from service.store.db import make_engine, upgrade


def test_a_house_stored_before_0010_is_heated_by_resistance(db_url):
    upgrade(db_url, "0009")
    engine = make_engine(db_url)
    with engine.begin() as connection:
        connection.execute(
            text(
                "insert into houses (id, time_zone, latitude_deg, longitude_deg, floor_area_m2, "
                "q_max_w, mode, manual_setpoint_c, strategy, error_mode, error_window, "
                "error_threshold_k, horizon_slots, training_days, comfort, window_start_s, "
                "created_s) values ('h1', 'Europe/Oslo', 59.9, 10.7, 160, 3220, 'mpc', 21, "
                "'lti', 'one_step', 12, 5, 96, 7, '{}', 0, 0)"
            )
        )
    upgrade(db_url)
    with engine.connect() as connection:
        stored = connection.execute(text("select heat_source from houses")).scalar_one()
    engine.dispose()
    stored = stored if isinstance(stored, dict) else __import__("json").loads(stored)
    assert stored == {"kind": "resistance"}
    assert not heat_source_of(stored).is_heat_pump
