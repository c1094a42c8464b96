"""Weather files in the EnergyPlus format (EPW), read for the controller's forecasts.

An EPW holds one year of hourly rows in local standard time; row ``h`` of a
day (1–24) is the hour that ends at ``h:00``. Temperatures are values at the
end of the hour, irradiances totals over it. EnergyPlus interpolates between
them at each of its time steps, and applies the horizontal irradiance
``diffuse + direct normal × cos(zenith)`` rather than the file's global
column; the forecasts here do the same, so that a "perfect" forecast is
what the engine actually applies.

The commands run on the Oslo Blindern typical year shipped in
``service/data/weather`` unless told otherwise (:func:`weather_file`).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib.resources import files
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from service.sim.weather import solar_cos_zenith

FloatArray = NDArray[np.float64]

OSLO_TMYX_EPW = "NOR_OS_Oslo.Blindern.014920_TMYx.epw"
GENERATED = "generated"  # the ``--epw`` choice of the synthetic Oslo-like year


class WeatherFileError(ValueError):
    """An EPW file that cannot be read; the line is named."""


@dataclass(frozen=True, slots=True)
class Epw:
    latitude_deg: float
    longitude_deg: float
    utc_offset_h: float
    month: NDArray[np.int64]
    day: NDArray[np.int64]
    hour: NDArray[np.int64]
    t_out_c: FloatArray
    dni_wm2: FloatArray
    dhi_wm2: FloatArray

    def _index(self, local_s: NDArray[np.int64]) -> NDArray[np.int64]:
        """Row of the hour each local instant falls in (rows run Jan 1 00:00 to Dec 31 24:00).

        The file's own year does not matter (a typical year mixes years); in
        a leap year the 29th of February reads the 28th.
        """
        years = np.array([datetime.fromtimestamp(int(t), tz=UTC).year for t in local_s[[0, -1]]])
        rows = np.empty(local_s.shape[0], dtype=np.int64)
        for year in range(int(years.min()), int(years.max()) + 1):
            jan1 = int(datetime(year, 1, 1, tzinfo=UTC).timestamp())
            inside = (local_s >= jan1) & (
                local_s < int(datetime(year + 1, 1, 1, tzinfo=UTC).timestamp())
            )
            hours = (local_s[inside] - jan1) // 3600
            if year % 4 == 0 and (year % 100 != 0 or year % 400 == 0):
                march1 = (31 + 29) * 24
                hours = np.where(hours >= march1, hours - 24, np.minimum(hours, march1 - 25))
            rows[inside] = hours % self.t_out_c.shape[0]
        return rows

    def at(self, time_s: NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
        """Outdoor temperature and horizontal irradiance at UTC instants, as the engine applies."""
        local = np.asarray(time_s, dtype=np.int64) + int(self.utc_offset_h * 3600)
        row = self._index(local)
        n = self.t_out_c.shape[0]
        # Fraction of the hour elapsed; the value of row r holds at its end.
        fraction = (local % 3600) / 3600.0
        before = (row - 1) % n
        t_out = (1 - fraction) * self.t_out_c[before] + fraction * self.t_out_c[row]
        # Irradiance: an hour's total stands for its middle.
        shifted = fraction - 0.5
        upcoming = np.where(shifted >= 0, (row + 1) % n, row)
        previous = np.where(shifted >= 0, row, before)
        weight = np.where(shifted >= 0, shifted, shifted + 1.0)
        dni = (1 - weight) * self.dni_wm2[previous] + weight * self.dni_wm2[upcoming]
        dhi = (1 - weight) * self.dhi_wm2[previous] + weight * self.dhi_wm2[upcoming]
        cos_z = solar_cos_zenith(np.asarray(time_s), self.latitude_deg, self.longitude_deg)
        ghi = dhi * (cos_z > 0) + dni * np.maximum(cos_z, 0.0)
        return np.asarray(t_out), np.asarray(ghi)


def read_epw(path: str | Path) -> Epw:
    with open(path, newline="", encoding="latin-1") as handle:
        rows = list(csv.reader(handle))
    if not rows or not rows[0] or rows[0][0] != "LOCATION" or len(rows[0]) < 10:
        raise WeatherFileError(f"{path}: line 1 is not an EPW LOCATION header")
    try:
        latitude, longitude, offset = (float(rows[0][i]) for i in (6, 7, 8))
    except ValueError as err:
        raise WeatherFileError(f"{path}: line 1: unreadable location ({err})") from err
    data = rows[8:]
    if len(data) < 8760:
        raise WeatherFileError(f"{path}: {len(data)} hourly rows, expected 8760 or more")
    columns: dict[str, list[float]] = {k: [] for k in ("month", "day", "hour", "t", "dni", "dhi")}
    for line, row in enumerate(data, start=9):
        try:
            columns["month"].append(int(row[1]))
            columns["day"].append(int(row[2]))
            columns["hour"].append(int(row[3]))
            columns["t"].append(float(row[6]))
            columns["dni"].append(float(row[14]))
            columns["dhi"].append(float(row[15]))
        except (ValueError, IndexError) as err:
            raise WeatherFileError(f"{path}: line {line}: {err}") from err
    return Epw(
        latitude_deg=latitude,
        longitude_deg=longitude,
        utc_offset_h=offset,
        month=np.array(columns["month"], dtype=np.int64),
        day=np.array(columns["day"], dtype=np.int64),
        hour=np.array(columns["hour"], dtype=np.int64),
        t_out_c=np.array(columns["t"]),
        dni_wm2=np.array(columns["dni"]),
        dhi_wm2=np.array(columns["dhi"]),
    )


def _erbs_diffuse_fraction(kt: FloatArray) -> FloatArray:
    """Erbs et al. (1982): the diffuse share of global horizontal irradiance from the clearness."""
    return np.where(
        kt <= 0.22,
        1.0 - 0.09 * kt,
        np.where(
            kt <= 0.80,
            0.9511 - 0.1604 * kt + 4.388 * kt**2 - 16.638 * kt**3 + 12.336 * kt**4,
            0.165,
        ),
    )


def generated_oslo_epw(path: str | Path, year: int = 2025, seed: int = 2025) -> None:
    """Write a year of synthetic Oslo-like weather as an EPW, for users without a weather file.

    Temperatures and global irradiance from :func:`service.sim.weather.synthetic_weather`;
    direct and diffuse parts by the Erbs decomposition; humidity, pressure
    and wind set to plain constants (80 %, 1000 hPa, 3 m/s from the south),
    which a heating study barely feels.
    """
    from service.sim.weather import OSLO_LATITUDE_DEG, OSLO_LONGITUDE_DEG, synthetic_weather

    offset_h = 1
    local_start = int(datetime(year, 1, 1, tzinfo=UTC).timestamp())
    # Row h is the hour ending at h:00 local standard time; sample its middle.
    middle_s = local_start - offset_h * 3600 + 3600 * np.arange(8760, dtype=np.int64) + 1800
    weather = synthetic_weather(middle_s, np.random.default_rng(seed))
    cos_z = solar_cos_zenith(middle_s, OSLO_LATITUDE_DEG, OSLO_LONGITUDE_DEG)
    doy = (middle_s - local_start) / 86400.0
    extraterrestrial = 1367.0 * (1 + 0.033 * np.cos(2 * np.pi * doy / 365.0))
    horizontal_top = extraterrestrial * np.maximum(cos_z, 0.0)
    kt = np.where(horizontal_top > 1.0, weather.ghi_wm2 / np.maximum(horizontal_top, 1.0), 0.0)
    dhi = np.clip(_erbs_diffuse_fraction(np.clip(kt, 0, 1)) * weather.ghi_wm2, 0, None)
    dni = np.where(cos_z > 0.05, (weather.ghi_wm2 - dhi) / np.maximum(cos_z, 0.05), 0.0)
    cloud_tenths = np.clip(np.round(10 * (1 - np.clip(kt / 0.75, 0, 1))), 0, 10)
    header = [
        f"LOCATION,Oslo (generated),-,NOR,heatmpc synthetic,000000,{OSLO_LATITUDE_DEG},"
        f"{OSLO_LONGITUDE_DEG},{offset_h:.1f},96.0",
        "DESIGN CONDITIONS,0",
        "TYPICAL/EXTREME PERIODS,0",
        "GROUND TEMPERATURES,0",
        "HOLIDAYS/DAYLIGHT SAVINGS,No,0,0,0",
        "COMMENTS 1,Synthetic Oslo-like weather generated by heatmpc (not measured data)",
        "COMMENTS 2,Oslo Blindern normals; irradiance Haurwitz clear sky times clouds",
        "DATA PERIODS,1,1,Data,Sunday, 1/ 1,12/31",
    ]
    lines = list(header)
    for i in range(8760):
        moment = datetime.fromtimestamp(local_start + 3600 * i, tz=UTC)
        t = float(weather.t_out_c[i])
        lines.append(
            ",".join(
                str(v)
                for v in (
                    year,
                    moment.month,
                    moment.day,
                    moment.hour + 1,
                    60,
                    "?9?9?9?9E0?9?9?9?9?9?9?9?9?9?9?9?9?9?9?9*9*9?9?9?9",
                    f"{t:.1f}",
                    f"{t - 4.0:.1f}",
                    80,
                    100000,
                    9999,
                    9999,
                    9999,
                    f"{weather.ghi_wm2[i]:.0f}",
                    f"{dni[i]:.0f}",
                    f"{dhi[i]:.0f}",
                    999999,
                    999999,
                    999999,
                    9999,
                    180,
                    3.0,
                    int(cloud_tenths[i]),
                    int(cloud_tenths[i]),
                    9999,
                    99999,
                    9,
                    999999999,
                    999,
                    0.999,
                    999,
                    99,
                    999,
                    999,
                    99,
                )
            )
        )
    Path(path).write_text("\n".join(lines) + "\n", encoding="latin-1")


def bundled_epw(name: str = OSLO_TMYX_EPW) -> Path:
    """The path of a weather file shipped in the package's ``data/weather`` folder."""
    resource = files("service.data") / "weather" / name
    # EnergyPlus opens the file by name: the package must be installed as files, not zipped.
    if not isinstance(resource, Path) or not resource.is_file():
        raise WeatherFileError(f"{name}: not found in the installed package's data/weather")
    return resource


def weather_file(choice: str | None, folder: Path) -> Path:
    """The EPW a command runs on: ``None`` the bundled Oslo TMYx, ``generated`` the synthetic year.

    The synthetic year is written to ``folder/generated_oslo.epw``; any other
    choice is a path, read once here so that a bad file is refused before a
    run starts.
    """
    if choice is None:
        return bundled_epw()
    if choice == GENERATED:
        folder.mkdir(parents=True, exist_ok=True)
        target = folder / "generated_oslo.epw"
        generated_oslo_epw(target)
        return target
    path = Path(choice)
    try:
        read_epw(path)
    except OSError as err:
        raise WeatherFileError(f"{path}: {err.strerror or err}") from err
    return path
