"""Synthetic weather with an Oslo-like climate, for users without a weather file.

Outdoor temperature: the monthly normals of Oslo Blindern interpolated over
the year, a diurnal swing peaking mid-afternoon (larger under clear skies),
and a synoptic anomaly (an AR(1) process, about a 3-day memory, 3.5 K
standard deviation). Global horizontal irradiance: the Haurwitz clear-sky
model, ``GHI = 1098 cos z exp(−0.057 / cos z)``, at the sun's position
(Spencer's declination and equation of time), times a cloud factor that is
itself an AR(1) process with a one-day memory.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# Oslo Blindern monthly mean temperatures (°C), January to December.
OSLO_MONTHLY_MEAN_C = (-4.3, -4.0, -0.2, 4.5, 10.8, 15.2, 16.4, 15.2, 10.8, 6.3, 0.7, -3.1)
OSLO_LATITUDE_DEG = 59.94
OSLO_LONGITUDE_DEG = 10.72


@dataclass(frozen=True, slots=True)
class Weather:
    time_s: NDArray[np.int64]
    t_out_c: FloatArray
    ghi_wm2: FloatArray


def solar_cos_zenith(
    time_s: NDArray[np.int64], latitude_deg: float, longitude_deg: float
) -> FloatArray:
    """Cosine of the solar zenith angle at UTC seconds ``time_s`` (negative at night)."""
    days = np.asarray(time_s, dtype=float) / 86400.0
    gamma = 2.0 * np.pi * ((days % 365.2422) / 365.2422)
    decl = (
        0.006918
        - 0.399912 * np.cos(gamma)
        + 0.070257 * np.sin(gamma)
        - 0.006758 * np.cos(2 * gamma)
        + 0.000907 * np.sin(2 * gamma)
    )
    eot_min = 229.18 * (
        0.000075
        + 0.001868 * np.cos(gamma)
        - 0.032077 * np.sin(gamma)
        - 0.014615 * np.cos(2 * gamma)
        - 0.040849 * np.sin(2 * gamma)
    )
    solar_min = (days % 1.0) * 1440.0 + eot_min + 4.0 * longitude_deg
    hour_angle = np.radians(solar_min / 4.0 - 180.0)
    lat = np.radians(latitude_deg)
    return np.asarray(np.sin(lat) * np.sin(decl) + np.cos(lat) * np.cos(decl) * np.cos(hour_angle))


def _ar1(n: int, memory_steps: float, std: float, rng: np.random.Generator) -> FloatArray:
    from scipy.signal import lfilter

    phi = np.exp(-1.0 / memory_steps)
    noise = rng.normal(0.0, std * np.sqrt(1.0 - phi**2), n)
    start = rng.normal(0.0, std)
    out, _ = lfilter([1.0], [1.0, -phi], noise, zi=[phi * start])
    return np.asarray(out)


def synthetic_weather(
    time_s: NDArray[np.int64],
    rng: np.random.Generator,
    *,
    latitude_deg: float = OSLO_LATITUDE_DEG,
    longitude_deg: float = OSLO_LONGITUDE_DEG,
    monthly_mean_c: tuple[float, ...] = OSLO_MONTHLY_MEAN_C,
) -> Weather:
    """Weather at the slot times ``time_s`` (UTC seconds, 15 min apart)."""
    n = time_s.shape[0]
    steps_per_day = 96.0
    doy = (np.asarray(time_s, dtype=float) / 86400.0) % 365.2422
    month_mid = (np.arange(12) + 0.5) * 365.2422 / 12.0
    seasonal = np.interp(
        doy,
        np.r_[month_mid - 365.2422, month_mid, month_mid + 365.2422],
        np.tile(monthly_mean_c, 3),
    )
    cloud = 1.0 / (1.0 + np.exp(-_ar1(n, steps_per_day, 1.5, rng)))  # 0 clear … 1 overcast
    cos_z = solar_cos_zenith(time_s, latitude_deg, longitude_deg)
    clear = np.where(cos_z > 0.01, 1098.0 * cos_z * np.exp(-0.057 / np.maximum(cos_z, 0.01)), 0.0)
    ghi = clear * (1.0 - 0.75 * cloud**1.5)
    local_solar_h = ((np.asarray(time_s, dtype=float) / 3600.0) + longitude_deg / 15.0) % 24.0
    diurnal = (1.0 + 3.0 * (1.0 - cloud)) * np.cos(2.0 * np.pi * (local_solar_h - 15.0) / 24.0)
    t_out = seasonal + diurnal + _ar1(n, 3.0 * steps_per_day, 3.5, rng)
    return Weather(time_s=np.asarray(time_s), t_out_c=t_out, ghi_wm2=ghi)
