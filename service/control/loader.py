"""What the control steps of one slot read, for a batch of houses in a few queries.

A step of house h at slot k needs: the house, its last step before k (the
state carried), its samples and steps since ``k − memory`` (a week back
for a house without a state to carry), its forecast over the horizon (or,
where none covers it, two days of weather for persistence), its overrides,
its prices over the horizon, its back-offs and whether a job is open. One
query each for the whole batch, grouped by house, instead of one each per
house: a tenth of the queries' round trips, and the step's cost is then
mostly its arithmetic.

:func:`load_slot` reads; :func:`house_state` and :func:`house_inputs` turn
one house's rows into its controller's values
(:class:`~service.core.controller.ControllerState`, and through
:func:`~service.core.controller.horizon_inputs` the
:class:`~service.core.horizon.HorizonInputs`). Nothing here decides.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from sqlalchemy.orm import Session

from service.control.backoffs import margins_of
from service.control.data import house_config, recent_slots, series_from_rows
from service.core.comfort import Override as CoreOverride
from service.core.controller import ControllerState, HouseConfig, horizon_inputs, hour_used_kwh
from service.core.controller import prior as prior_margins
from service.core.device_response import DeviceTrack, broken
from service.core.horizon import Forecast, HorizonInputs, slot_starts
from service.core.readings import SensorRules
from service.core.series import SLOT_S, Series
from service.core.step import HouseState, ModelVersion, carried, initial_state
from service.store import backoffs, prices, repo
from service.store.models import BackoffRow, ControlStep, House, Override
from service.store.repo import ForecastRow, SampleRow, StepRow

DAY_S = 86400
STATE_HISTORY_DAYS = 7
"""The history a new version's state is estimated from."""
PERSISTENCE_DAYS = 2
"""The weather kept for a persistence forecast (the day before the horizon's)."""


@dataclass(frozen=True, slots=True)
class SlotData:
    """A batch of houses' rows for their steps of ``slot_s`` (see :func:`load_slot`)."""

    slot_s: int
    houses: dict[str, House]
    stepped: set[str]
    configs: dict[str, HouseConfig]
    previous: dict[str, ControlStep]
    start_s: dict[str, int]
    samples: dict[str, list[SampleRow]]
    steps: dict[str, list[StepRow]]
    first_sample_s: dict[str, int]
    forecasts: dict[str, list[ForecastRow]]
    history: dict[str, list[SampleRow]]
    overrides: dict[str, list[Override]]
    open_jobs: set[str]
    prices: dict[str, dict[int, float]]
    backoffs: dict[str, dict[int, BackoffRow]]
    kept: dict[str, Kept]
    """The resident states that resume from the last stored step (:class:`Resident`)."""
    devices: dict[str, DeviceTrack]
    """What each house's resident state learned of its setpoint device, resuming or not (a
    new version's state is rebuilt, its device is the same); its run of setpoints carried
    only from the slot just before."""

    def resumes(self, house: House, kept: Kept) -> bool:
        """``kept`` is the state the house's last stored step left, and that step was the slot
        just before this one, of the active version, carried (:meth:`carries`)."""
        previous = self.previous.get(house.id)
        return (
            previous is not None
            and self.carries(house)
            and previous.slot_s == self.slot_s - SLOT_S
            and kept.slot_s == previous.slot_s
            and kept.version == previous.version
            and kept.x_filt == (previous.ti_filt_c, previous.te_filt_c)
        )

    def carries(self, house: House) -> bool:
        """The state is carried from the last step: same version, at most a day before, and
        an estimate (a step before the house's first reading planned from a default)."""
        previous = self.previous.get(house.id)
        first_s = self.first_sample_s.get(house.id)
        return (
            previous is not None
            and previous.version == house.active_version
            and self.slot_s - previous.slot_s <= DAY_S
            and (previous.t_in_c is not None or (first_s is not None and first_s < previous.slot_s))
        )


@dataclass(frozen=True, slots=True)
class Kept:
    """A house's controller state as its last step left it, kept resident between slots."""

    version: int
    state: ControllerState

    @property
    def slot_s(self) -> int:
        """The slot of the step that left it (its last record's)."""
        return self.state.step.recent[-1].slot_s

    @property
    def x_filt(self) -> tuple[float, float] | None:
        """``x[k|k]`` of that step."""
        return self.state.step.recent[-1].x_filt


class Resident:
    """The controller states of the houses this replica steps, kept between their slots.

    A kept state is used only where it is the state the last stored step left
    (the same slot, version and ``x[k|k]``) and that step was the slot just
    before (:meth:`SlotData.resumes`); a restart, a takeover, a new version or a
    slot missed rebuilds it from the rows (:func:`house_state`).
    """

    def __init__(self) -> None:
        self._kept: dict[str, Kept] = {}
        self._guard = threading.Lock()  # batches run in worker threads

    def get(self, house_id: str) -> Kept | None:
        with self._guard:
            return self._kept.get(house_id)

    def keep(self, house_id: str, slot_s: int, version: int, state: ControllerState) -> None:
        last = state.step.recent[-1] if state.step.recent else None
        if last is None or last.slot_s != slot_s or last.x_filt is None:
            return
        with self._guard:
            self._kept[house_id] = Kept(version, state)

    def retain(self, keep: Callable[[str], bool]) -> None:
        """Forget the houses for which ``keep`` is false (those that passed to another)."""
        with self._guard:
            for house_id in [h for h in self._kept if not keep(h)]:
                del self._kept[house_id]


def load_slot(
    db: Session,
    house_ids: Sequence[str],
    slot_s: int,
    sensor: SensorRules,
    *,
    lock: bool,
    resident: Resident | None = None,
) -> SlotData:
    """Everything the steps of ``slot_s`` read for ``house_ids``, in a few queries.

    The samples and steps are read from each house's own window start;
    houses sharing a start (the steady state: all of them) share a query. A
    house whose state is resident (:class:`Resident`) reads only from its
    last step on.
    """
    houses = repo.houses_by_id(db, house_ids, lock=lock)
    ids = [h for h in house_ids if h in houses]
    stepped = repo.stepped_at(db, slot_s, ids)
    ids = [h for h in ids if h not in stepped and houses[h].active_version is not None]
    configs = {h: house_config(houses[h], sensor) for h in ids}
    horizon_end = slot_s + max((houses[h].horizon_slots for h in ids), default=0) * SLOT_S
    data = SlotData(
        slot_s=slot_s,
        houses=houses,
        stepped=stepped,
        configs=configs,
        previous=repo.last_steps(db, ids, slot_s),
        start_s={},
        samples={},
        steps={},
        first_sample_s=repo.first_samples_s(db, ids),
        forecasts={},
        history={},
        overrides={},
        open_jobs=repo.houses_with_open_job(db, ids),
        prices=prices.of_houses(db, ids, slot_s, horizon_end),
        backoffs=backoffs.of_houses(db, ids),
        kept={},
        devices={},
    )
    if resident is not None:
        for h in ids:
            kept = resident.get(h)
            if kept is not None and data.resumes(houses[h], kept):
                data.kept[h] = kept
            if kept is not None:
                device = kept.state.step.device
                data.devices[h] = device if kept.slot_s == slot_s - SLOT_S else broken(device)
    by_start: dict[int, list[str]] = {}
    for h in ids:
        start = slot_s - configs[h].rules.memory_slots * SLOT_S
        if h in data.kept:  # from its last step, and the slot's clock hour (the peak term's)
            start = min(data.previous[h].slot_s, slot_s // 3600 * 3600)
        elif data.carries(houses[h]):
            start = min(start, data.previous[h].slot_s)
        else:
            start = min(start, slot_s - STATE_HISTORY_DAYS * DAY_S)
        data.start_s[h] = start
        by_start.setdefault(start, []).append(h)
    for start, group in by_start.items():
        data.samples.update(repo.samples_of(db, group, start, slot_s + SLOT_S))
        data.steps.update(repo.steps_of(db, group, start, slot_s))
    if ids:
        data.forecasts.update(repo.forecasts_of(db, ids, slot_s - SLOT_S, horizon_end))
        data.overrides.update(repo.overrides_of(db, ids, slot_s, horizon_end + SLOT_S))
    persisting = [
        h for h in ids if h in data.first_sample_s and not _covered(data, houses[h])
    ]  # persistence needs the last days' weather
    if persisting:
        start = slot_s - PERSISTENCE_DAYS * DAY_S
        data.history.update(repo.samples_of(db, persisting, start, slot_s))
    return data


def _horizon_end_s(house: House, slot_s: int) -> int:
    return slot_s + house.horizon_slots * SLOT_S


def _forecast_points(data: SlotData, house: House) -> list[ForecastRow]:
    end = _horizon_end_s(house, data.slot_s)
    return [p for p in data.forecasts.get(house.id, []) if p.time_s <= end]


def _covered(data: SlotData, house: House) -> bool:
    points = _forecast_points(data, house)
    return bool(points) and points[-1].time_s >= _horizon_end_s(house, data.slot_s) - SLOT_S


def house_state(
    data: SlotData, house: House, version: ModelVersion
) -> tuple[ControllerState, float]:
    """The house's controller state at the slot and the slot's indoor reading.

    ``x[k|k−1]`` is carried from the last step of the same version
    through the samples recorded since; after a gap of more than a day,
    or for a new version, it is re-estimated from a week of history. The
    margins are the version's stored ones (None where they are still to be
    learned); a house with none stored at all starts from the prior
    (:func:`needs_prior`).
    """
    slot_s, config = data.slot_s, data.configs[house.id]
    start = data.start_s[house.id]
    rows = data.samples.get(house.id, [])
    steps = data.steps.get(house.id, [])
    reading = float("nan")
    if rows and rows[-1].time_s == slot_s:
        reading = float("nan") if rows[-1].t_in_c is None else float(rows[-1].t_in_c)
        rows = rows[:-1]
    record = series_from_rows(house, rows, steps, start, slot_s)
    x_pred: np.ndarray | None
    if data.carries(house):
        previous = data.previous[house.id]
        since = record.slice((previous.slot_s - start) // SLOT_S, len(record))
        x_filt = np.array([previous.ti_filt_c, previous.te_filt_c])
        x_pred = carried(x_filt, since, version.model, take_first=previous.t_in_c is None)
    else:
        x_pred = _taking_over(version, record)
    first_sample_s = data.first_sample_s.get(house.id)
    kept = data.kept.get(house.id)
    if kept is None:
        recent = recent_slots(record, rows, steps, config.rules.memory_slots)
    else:  # the last slot as recorded since its step: the power applied, a late reading
        last = recent_slots(record, rows, steps, 1)
        recent = (*kept.state.step.recent[:-1], *last)[-config.rules.memory_slots :]
    step = HouseState(
        x_pred=None if x_pred is None else (float(x_pred[0]), float(x_pred[1])),
        recent=recent,
        window_start_s=house.window_start_s,
        history_slots=0 if first_sample_s is None else (slot_s - first_sample_s) // SLOT_S,
        job_open=house.id in data.open_jobs,
        device=data.devices.get(house.id, DeviceTrack()),
    )
    stored = data.backoffs.get(house.id, {})
    margins = margins_of(stored.get(version.version), config)
    if needs_prior(data, house):
        margins = prior_margins(config, version.version, slot_s)
    return ControllerState(step=step, margins=margins), reading


def _taking_over(version: ModelVersion, record: Series) -> np.ndarray | None:
    """``x[k|k−1]`` of a version taking over at the end of ``record``: a version fitted to
    the house's record runs its predictor over the days it was fitted to from its own
    ``Te0`` (as the in-process loop adopts it), then on through the slots since; any other
    estimates its state from the whole record
    (:func:`~service.core.step.initial_state`)."""
    if version.fitted is not None:
        start_s, end_s, te0_c = version.fitted
        first = (start_s - int(record.time_s[0])) // SLOT_S if len(record) else -1
        stop = (end_s - int(record.time_s[0])) // SLOT_S if len(record) else -1
        if 0 <= first < stop <= len(record) and start_s % SLOT_S == 0:
            x = initial_state(version.params, record.slice(first, stop), te0_c)
            if x is not None and stop < len(record):
                # x[k|k−1] at the fit's end: on through the slots since, readings included.
                x = carried(x, record.slice(stop, len(record)), version.model, take_first=True)
            return x
    return initial_state(version.params, record)


def needs_prior(data: SlotData, house: House) -> bool:
    """The house learns a back-off and has none stored at all: its step stores the prior."""
    return data.configs[house.id].backoff is not None and not data.backoffs.get(house.id)


def house_inputs(data: SlotData, house: House, state: ControllerState) -> HorizonInputs:
    """The horizon of the house's step (:func:`~service.core.controller.horizon_inputs`) from
    its rows: the forecast (else two days of weather for persistence), the overrides, the
    prices stored for the horizon's slots, the heat of the hour so far."""
    slot_s, config = data.slot_s, data.configs[house.id]
    points = _forecast_points(data, house)
    forecast = None
    if points:
        forecast = Forecast(
            time_s=np.array([p.time_s for p in points], dtype=np.int64),
            t_out_c=np.array([p.t_out_c for p in points]),
            ghi_wm2=np.array([p.ghi_wm2 for p in points]),
            q_int_w=(
                np.array([p.q_int_w for p in points])
                if all(p.q_int_w is not None for p in points)
                else None
            ),
        )
    history = None
    if house.id in data.first_sample_s and not _covered(data, house):
        start = slot_s - PERSISTENCE_DAYS * DAY_S
        history = series_from_rows(house, data.history.get(house.id, []), [], start, slot_s)
    overrides = [
        CoreOverride(o.start_s, o.end_s, o.low_c, o.high_c)
        for o in data.overrides.get(house.id, [])
        if o.start_s < _horizon_end_s(house, slot_s) + SLOT_S
    ]
    stored = data.prices.get(house.id)
    price = None
    if stored:
        starts = slot_starts(slot_s, config.horizon_slots)
        price = np.array([stored.get(int(t), np.nan) for t in starts])
    used_kwh = 0.0
    if config.peak_weight_per_kw is not None:
        record = _hour_so_far(data, house)
        # The peak is the electricity's: a heat pump's heat over its COP in each slot.
        power_w = config.heat_source.electric_w(record.q_heat_w, record.t_out_c)
        used_kwh = hour_used_kwh(slot_s, record.time_s, power_w)
    return horizon_inputs(
        config,
        state,
        slot_s,
        forecast=forecast,
        history=history,
        overrides=overrides,
        price_per_kwh=price,
        hour_used_kwh=used_kwh,
    )


def _hour_so_far(data: SlotData, house: House) -> Series:
    """The slots of the slot's clock hour (UTC) before it: each slot's power is what the
    gateway reported, else its step's command (:func:`~service.control.data.series_from_rows`)."""
    hour_s = min(data.slot_s // 3600 * 3600, data.slot_s - SLOT_S)
    rows = [r for r in data.samples.get(house.id, []) if hour_s <= r.time_s < data.slot_s]
    steps = [s for s in data.steps.get(house.id, []) if hour_s <= s.slot_s < data.slot_s]
    return series_from_rows(house, rows, steps, hour_s, data.slot_s)
