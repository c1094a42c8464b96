"""The house controller's margins as the service stores them: one row per house and version.

The rules are the controller's (:mod:`service.core.controller`: when to learn,
from what, the predecessor's floor); this module turns stored rows into
:class:`~service.core.controller.Margins` and back, and reads the house's
record and its version's parent for a learning. The control service learns
after the slot's step is stored and published (never between the reading
and the command), under the house's lock, in a short transaction of its
own; and before a step whose version has no margins of its own yet (a
version adopted since the last step). A house with no row at all (just
created, or stored before back-offs were) starts from the prior as learned
at its first step, and learns at its phase, so that a fleet upgraded at
once does not learn every house in one slot.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from service.control.data import backoff_settings, house_config, series_from_rows
from service.core.backoff import Backoff
from service.core.controller import ControllerState, HouseConfig, Margins, relearn
from service.core.readings import SensorRules
from service.core.series import SLOT_S
from service.core.step import ModelVersion
from service.store import backoffs, repo
from service.store.models import BackoffRow, House

DAY_S = 86400


def _backoff(lead: list[float] | None, clock: list[float] | None) -> Backoff | None:
    if lead is None:
        return None
    return Backoff(
        np.asarray(lead, dtype=float), None if clock is None else np.asarray(clock, dtype=float)
    )


def margins_of(row: BackoffRow | None, config: HouseConfig) -> Margins | None:
    """The stored margins of ``row`` if they were learned under the house's settings now
    (its quantile and horizon, the upper margin on or off), else None: to be learned."""
    s = config.backoff
    if row is None or s is None or row.quantile != s.quantile:
        return None
    lower = _backoff(row.by_lead_k, row.by_clock_k)
    upper = _backoff(row.up_by_lead_k, row.up_by_clock_k)
    if lower is None or lower.by_lead_k.shape[0] != config.horizon_slots:
        return None
    if (upper is not None) != s.upper:
        return None
    return Margins(lower, upper, row.version, row.learned_s)


def _listed(values: np.ndarray | None) -> list[float] | None:
    """Whole floats: the margins a step reads back are the ones learned."""
    return None if values is None else [float(v) for v in values]


def row_of(house: House, config: HouseConfig, margins: Margins, readings: int) -> BackoffRow:
    """``margins`` as the stored row of the house's version (not yet added to a session)."""
    assert config.backoff is not None
    upper = margins.upper
    return BackoffRow(
        house_id=house.id,
        version=margins.version,
        learned_s=margins.learned_s,
        quantile=config.backoff.quantile,
        by_lead_k=_listed(margins.lower.by_lead_k),
        by_clock_k=_listed(margins.lower.by_clock_k),
        up_by_lead_k=None if upper is None else _listed(upper.by_lead_k),
        up_by_clock_k=None if upper is None else _listed(upper.by_clock_k),
        readings=readings,
        created_s=repo.now_s(),
    )


def learn(
    db: Session, house: House, config: HouseConfig, version: ModelVersion, slot_s: int
) -> tuple[Margins, int]:
    """The margins of the house's active version learned for slot ``slot_s``, from its record
    of the ``history_days`` before it, and the readings they were learned from.

    Only reads: the caller stores them (:func:`row_of`), in a short transaction of
    its own, so that the arithmetic holds no write lock.
    """
    s = config.backoff
    assert s is not None
    start = slot_s - round(s.history_days * DAY_S)
    first = repo.first_samples_s(db, [house.id]).get(house.id)
    if first is not None:
        start = max(start, first // SLOT_S * SLOT_S)
    samples = repo.samples_between(db, house.id, start, slot_s)
    steps = repo.steps_between(db, house.id, start, slot_s)
    record = series_from_rows(house, samples, steps, start, slot_s) if samples else None
    state = _with_predecessor(db, house, config, version.version)
    margins = relearn(config, state, version, record, slot_s).margins
    assert margins is not None
    readings = 0 if record is None else int(np.isfinite(record.t_in_c).sum())
    return margins, readings


def _with_predecessor(
    db: Session, house: House, config: HouseConfig, version: int
) -> ControllerState:
    """The controller's state for a learning: the margins of the version ``version`` replaced
    (its parent's stored row, if learned under today's settings) and the end of its fit."""
    stored = repo.parameter_set(db, house.id, version)
    if stored is None or stored.parent_version is None:
        return ControllerState()
    parent = margins_of(backoffs.of_version(db, house.id, stored.parent_version), config)
    return ControllerState(predecessor=parent, fitted_until_s=stored.training_end_s)


def learn_after_steps(
    sessions: sessionmaker[Session],
    version_of: Callable[[Session, House], ModelVersion],
    sensor: SensorRules,
    slot_s: int,
    house_ids: Sequence[str],
) -> dict[str, Exception]:
    """Learn the margins of ``house_ids`` for slot ``slot_s`` (the one after their steps);
    what failed, by house (a house's failure is its own).

    All are read and computed first, then stored in one short transaction:
    no write lock is held while they are computed (SQLite has one writer).
    """
    rows: list[BackoffRow] = []
    failed: dict[str, Exception] = {}
    with sessions() as db:
        for house_id in house_ids:
            house = db.get(House, house_id)
            if house is None or backoff_settings(house) is None or house.active_version is None:
                continue
            try:
                config = house_config(house, sensor)
                margins, readings = learn(db, house, config, version_of(db, house), slot_s)
                rows.append(row_of(house, config, margins, readings))
            except Exception as err:
                failed[house_id] = err
    if rows:
        with sessions.begin() as db:
            backoffs.store(db, rows)
    return failed
