"""The rules of houses and their parameter sets, in one place for the API and the jobs.

A house is created with version 1 of its parameter sets, the project's
example passive house. Without a ``mode`` given it starts in ``shadow`` (it
plans and learns, commands nothing) until its first own accepted
identification, or until the operator sets a mode: real radiators are not
driven by the model of another house.

Versions are consecutive per house (1, 2, 3…): a new one takes the next
number, and a writer that lost the race for a number (the unique index on
house and version) takes the one after. A new active version, and the end
of every job, restarts the ErrorS window (:mod:`service.core.adaptation`):
the error of the model that was replaced is not held against the new one.
A house has at most one open (queued or running) job: a partial unique
index says so in the database, so concurrent requests cannot open two.

The caller owns the transaction; conflicts are taken under a SAVEPOINT, so
the caller's other writes survive them. The rules raise the small errors
below, which the API answers with 404, 409 and 422.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.core.model import EXAMPLE_HOUSE
from service.core.series import SLOT_S
from service.io.params_json import ParamsFileError, params_from_dict, params_to_dict
from service.store import repo
from service.store.models import House, Job, ParameterSet

DAY_S = 86400
VERSION_ATTEMPTS = 20
"""Racing writers of one house's versions: each loses at most once per other writer."""
METADATA_MAX_DEPTH = 8
METADATA_MAX_ITEMS = 10_000
SHADOW_REASON = "shadow until the house's own model is identified (or the mode is set)"


class HouseRuleError(ValueError):
    """A request that the rules of houses refuse."""


class NotFoundError(HouseRuleError):
    """No such house, version or job."""


class ConflictError(HouseRuleError):
    """The state of the house does not allow it: the id is taken, a job is open…"""


class InvalidError(HouseRuleError):
    """The document itself is refused; ``field`` names where."""

    def __init__(self, message: str, field: str = "body"):
        super().__init__(message)
        self.field = field


def get_house(db: Session, house_id: str) -> House:
    house = db.get(House, house_id)
    if house is None:
        raise NotFoundError(f"house {house_id!r} does not exist")
    return house


def create_house(
    db: Session, house_id: str, settings: dict[str, Any], comfort: dict[str, Any], *, mode_set: bool
) -> House:
    """A new house with the example model as version 1; ``ConflictError`` if the id is taken.

    Without ``mode_set`` the house is in ``shadow`` until its first own
    accepted identification (:func:`adopt_identified`).
    """
    now = repo.now_s()
    house = House(
        id=house_id,
        **{**settings, "mode": settings["mode"] if mode_set else "shadow"},
        comfort=comfort,
        active_version=1,
        window_start_s=0,
        created_s=now,
        shadow_until_identified=not mode_set,
    )
    try:
        with db.begin_nested():
            db.add(house)
    except IntegrityError as err:  # another request created it first
        raise ConflictError(f"house {house_id!r} already exists") from err
    add_parameter_set(
        db,
        house,
        params=params_to_dict(EXAMPLE_HOUSE),
        status="accepted",
        parent_version=None,
        trigger="default",
        reason="the default model of a new house",
    )
    return house


def update_house(house: House, changes: dict[str, Any]) -> House:
    """Apply ``changes``; a mode the operator sets ends the wait in shadow."""
    for key, value in changes.items():
        setattr(house, key, value)
    if "mode" in changes:
        house.shadow_until_identified = False
    return house


def mode_reason(house: House) -> str | None:
    """Why the house is in its mode, when the service chose it."""
    return SHADOW_REASON if house.shadow_until_identified else None


def restart_error_window(db: Session, house: House) -> None:
    """ErrorS counts the control steps after the house's last one only."""
    last = repo.last_step(db, house.id)
    house.window_start_s = last.slot_s if last else 0


def add_parameter_set(db: Session, house: House, **fields: Any) -> ParameterSet:
    """The house's next version with ``fields``; a number taken meanwhile is skipped."""
    for _ in range(VERSION_ATTEMPTS):
        row = ParameterSet(
            house_id=house.id,
            version=repo.next_version(db, house.id),
            created_s=repo.now_s(),
            **fields,
        )
        try:
            with db.begin_nested():
                db.add(row)
        except IntegrityError:
            continue
        return row
    raise ConflictError(f"house {house.id!r}: too many parameter sets written at once, try again")


def _bounded(value: Any, where: str, depth: int = 0) -> int:
    """The number of values in ``value``; ``InvalidError`` past the depth or size limits."""
    if isinstance(value, dict):
        items = list(value.items())
    elif isinstance(value, list):
        items = list(enumerate(value))
    else:
        return 1
    if depth >= METADATA_MAX_DEPTH:
        raise InvalidError(f"nested deeper than {METADATA_MAX_DEPTH} levels", where)
    count = len(items)
    for key, item in items:
        count += _bounded(item, f"{where}.{key}", depth + 1)
        if count > METADATA_MAX_ITEMS:
            raise InvalidError(f"more than {METADATA_MAX_ITEMS} values", where)
    return count


def upload_parameter_set(
    db: Session, house: House, document: dict[str, Any], *, activate: bool
) -> ParameterSet:
    """A parameter set from elsewhere as the next version, checked whole before it is written.

    Its metadata (``fit``, ``training``, notes) is kept as it is, up to
    ``METADATA_MAX_DEPTH`` levels and ``METADATA_MAX_ITEMS`` values.
    """
    try:
        params, metadata = params_from_dict(document)
    except ParamsFileError as err:
        raise InvalidError(f"parameter set: {err}") from err
    for key, value in metadata.items():
        _bounded(value, key)
    fit = metadata.get("fit")
    row = add_parameter_set(
        db,
        house,
        params=params_to_dict(params, metadata),
        status="accepted",
        parent_version=house.active_version,
        trigger="upload",
        reason="uploaded",
        fit=fit if isinstance(fit, dict) else None,
    )
    if activate:
        _make_active(db, house, row.version)
    return row


def _make_active(db: Session, house: House, version: int) -> None:
    house.active_version = version
    restart_error_window(db, house)


def activate(db: Session, house: House, version: int) -> ParameterSet:
    """Make an accepted version the active one (a roll-back), from the next step on."""
    row = repo.parameter_set(db, house.id, version)
    if row is None:
        raise NotFoundError(f"house {house.id!r} has no parameter set {version}")
    if row.status != "accepted":
        raise ConflictError(f"version {version} was rejected: {row.reason}")
    _make_active(db, house, version)
    return row


def adopt_identified(db: Session, house: House, version: int) -> None:
    """An identification of the house's own data was accepted: it becomes the active version.

    A house waiting in shadow for its own model now gets commands (``mpc``).
    """
    _make_active(db, house, version)
    if house.shadow_until_identified:
        house.mode = "mpc"
        house.shadow_until_identified = False


def queue_job(
    db: Session,
    house: House,
    end_s: int,
    *,
    trigger: str,
    strategy: str,
) -> Job | None:
    """A queued re-identification on the house's training days before ``end_s``; None if one
    is open.

    The database decides (the partial unique index on open jobs), so two
    racing callers cannot both open one; the caller's transaction survives.
    """
    job = Job(
        house_id=house.id,
        kind="identify",
        trigger=trigger,
        strategy=strategy,
        status="queued",
        training_start_s=end_s - round(house.training_days * DAY_S),
        training_end_s=end_s,
        requested_s=repo.now_s(),
        error="",
        attempts=0,
    )
    try:
        with db.begin_nested():
            db.add(job)
    except IntegrityError:
        return None
    return job


def request_job(db: Session, house: House, strategy: str | None) -> Job:
    """A job asked for now, on the 7 days up to the last step; ``ConflictError`` if one is open.

    Without ``strategy`` the house's own, ``full`` for an ``lti`` house.
    """
    last = repo.last_step(db, house.id)
    end_s = (last.slot_s + SLOT_S) if last else repo.now_s() // SLOT_S * SLOT_S
    chosen = strategy or (house.strategy if house.strategy != "lti" else "full")
    job = queue_job(db, house, end_s, trigger="request", strategy=chosen)
    if job is None:
        raise ConflictError(f"house {house.id!r} has a job queued or running")
    return job


def shown_params(document: dict[str, Any]) -> dict[str, Any]:
    """A stored parameter set as it can be answered: metadata past the bounds is left out.

    Sets stored before the bounds held (a document nested hundreds of levels)
    stay readable, and say what was left out.
    """
    shown: dict[str, Any] = {}
    for key, value in document.items():
        try:
            _bounded(value, key)
        except InvalidError as err:
            value = f"(not shown: {err})"
        shown[key] = value
    return shown
