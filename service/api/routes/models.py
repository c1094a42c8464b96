"""Parameter-set versions and re-identification jobs."""

from __future__ import annotations

from fastapi import APIRouter, Request

from service.api.deps import RowId, StoreDep, Writer
from service.api.errors import NotFoundError
from service.api.routes.houses import ERRORS, house_or_404
from service.control import houses
from service.schemas.common import from_s
from service.schemas.rest import JobOut, JobRequest, ParameterSetIn, ParameterSetOut
from service.store import repo
from service.store.models import House, Job, ParameterSet

router = APIRouter(tags=["models"])


def set_out(row: ParameterSet, house: House) -> ParameterSetOut:
    return ParameterSetOut(
        version=row.version,
        status=row.status,
        active=house.active_version == row.version,
        parent_version=row.parent_version,
        trigger=row.trigger,
        reason=row.reason,
        training_start=from_s(row.training_start_s) if row.training_start_s is not None else None,
        training_end=from_s(row.training_end_s) if row.training_end_s is not None else None,
        params=houses.shown_params(row.params),
        fit=row.fit,
        created=from_s(row.created_s),
    )


def job_out(job: Job) -> JobOut:
    return JobOut(
        id=job.id,
        house=job.house_id,
        kind=job.kind,
        trigger=job.trigger,
        strategy=job.strategy,
        status=job.status,
        training_start=from_s(job.training_start_s),
        training_end=from_s(job.training_end_s),
        result_version=job.result_version,
        error=job.error,
        requested=from_s(job.requested_s),
        started=from_s(job.started_s) if job.started_s else None,
        finished=from_s(job.finished_s) if job.finished_s else None,
    )


@router.get(
    "/houses/{house_id}/parameter-sets", operation_id="list_parameter_sets", responses=ERRORS
)
def list_parameter_sets(house_id: str, store: StoreDep) -> list[ParameterSetOut]:
    with store() as db:
        house = house_or_404(db, house_id)
        return [set_out(row, house) for row in repo.parameter_sets(db, house_id)]


@router.get(
    "/houses/{house_id}/parameter-sets/{version}",
    operation_id="get_parameter_set",
    responses={404: {"description": "no such house or version"}},
)
def get_parameter_set(house_id: str, version: RowId, store: StoreDep) -> ParameterSetOut:
    with store() as db:
        house = house_or_404(db, house_id)
        row = repo.parameter_set(db, house_id, version)
        if row is None:
            raise NotFoundError(f"house {house_id!r} has no parameter set {version}")
        return set_out(row, house)


@router.post(
    "/houses/{house_id}/parameter-sets",
    status_code=201,
    operation_id="upload_parameter_set",
    dependencies=[Writer],
    responses={**ERRORS, 422: {"description": "not physical: the parameter and the reason"}},
)
def upload_parameter_set(
    house_id: str, body: ParameterSetIn, store: StoreDep, activate: bool = True
) -> ParameterSetOut:
    """A parameter set from elsewhere (an energy audit, an offline fit), as a new version."""
    document = body.model_dump(exclude_none=True)
    with store.begin() as db:
        house = house_or_404(db, house_id)
        row = houses.upload_parameter_set(db, house, document, activate=activate)
        return set_out(row, house)


@router.post(
    "/houses/{house_id}/parameter-sets/{version}/activate",
    operation_id="activate_parameter_set",
    dependencies=[Writer],
    responses={404: {"description": "no such house or version"}, 409: {"description": "rejected"}},
)
def activate_parameter_set(house_id: str, version: RowId, store: StoreDep) -> ParameterSetOut:
    """Make a version the active one (a roll-back), from the next control step on."""
    with store.begin() as db:
        house = house_or_404(db, house_id)
        return set_out(houses.activate(db, house, version), house)


@router.get("/houses/{house_id}/jobs", operation_id="list_jobs", responses=ERRORS)
def list_jobs(house_id: str, store: StoreDep) -> list[JobOut]:
    with store() as db:
        house_or_404(db, house_id)
        return [job_out(j) for j in repo.jobs_of(db, house_id)]


@router.post(
    "/houses/{house_id}/jobs",
    status_code=202,
    operation_id="request_job",
    dependencies=[Writer],
    responses={**ERRORS, 409: {"description": "a job of this house is queued or running"}},
)
def request_job(house_id: str, body: JobRequest, store: StoreDep, request: Request) -> JobOut:
    """Ask for a re-identification on the last 7 days now."""
    with store.begin() as db:
        out = job_out(houses.request_job(db, house_or_404(db, house_id), body.strategy))
    request.app.state.jobs.wake()
    return out


@router.get(
    "/jobs/{job_id}", operation_id="get_job", responses={404: {"description": "no such job"}}
)
def get_job(job_id: RowId, store: StoreDep) -> JobOut:
    with store() as db:
        job = db.get(Job, job_id)
        if job is None:
            raise NotFoundError(f"job {job_id} does not exist")
        return job_out(job)
