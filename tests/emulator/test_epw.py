from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

import service
from service.emulator.epw import (
    GENERATED,
    OSLO_TMYX_EPW,
    WeatherFileError,
    bundled_epw,
    read_epw,
    weather_file,
)


def test_the_oslo_typical_year_ships_inside_the_package():
    path = bundled_epw()
    assert path.name == OSLO_TMYX_EPW
    assert path.parent == Path(service.__file__).parent / "data" / "weather"
    assert (path.parent / "NOTICE.md").read_text().count("climate.onebuilding.org") >= 1
    epw = read_epw(path)
    assert (epw.latitude_deg, epw.longitude_deg, epw.utc_offset_h) == (59.9422, 10.72, 1.0)
    assert epw.t_out_c.shape == (8760,)
    november_december = epw.t_out_c[(epw.month >= 11)]
    # Oslo Blindern's normals: about +1 °C in November and −3 °C in December.
    assert -6.0 < november_december.mean() < 3.0
    assert november_december.min() < -5.0


def test_the_default_weather_is_the_bundled_file_and_generated_the_synthetic_year(tmp_path):
    assert weather_file(None, tmp_path) == bundled_epw()
    assert not list(tmp_path.iterdir())
    generated = weather_file(GENERATED, tmp_path / "new")
    assert generated == tmp_path / "new" / "generated_oslo.epw"
    times = np.array([int(datetime(2025, 12, d, 12, tzinfo=UTC).timestamp()) for d in range(1, 8)])
    real, synthetic = read_epw(bundled_epw()).at(times), read_epw(generated).at(times)
    assert not np.allclose(real[0], synthetic[0], atol=0.5)


def test_a_weather_file_that_is_missing_or_bad_is_refused_with_its_name(tmp_path):
    with pytest.raises(WeatherFileError, match="absent.epw"):
        weather_file(str(tmp_path / "absent.epw"), tmp_path)
    bad = tmp_path / "bad.epw"
    bad.write_text("\n")
    with pytest.raises(WeatherFileError, match="bad.epw: line 1"):
        weather_file(str(bad), tmp_path)
    given = tmp_path / "copy.epw"
    given.write_bytes(bundled_epw().read_bytes())
    assert weather_file(str(given), tmp_path) == given
