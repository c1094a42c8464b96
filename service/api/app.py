"""The composition root: ``create_app(settings)`` builds everything the service runs."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from importlib.metadata import version
from typing import Any, Literal

from fastapi import APIRouter, FastAPI, Request

from service.api import errors
from service.api.deps import Credentials, Reader, may_read, optional_for_reads
from service.api.limits import BodyLimit
from service.api.routes import data, houses, metrics, models, prices
from service.api.ui import routes as ui
from service.control.clock import WallClock
from service.control.jobs import JobRunner
from service.control.service import ControlService
from service.control.status import alarms as house_alarms
from service.control.steps import StepResult
from service.schemas.rest import HealthOut
from service.settings import Settings
from service.store import repo
from service.store.db import make_engine, make_sessions, unavailable_cause, upgrade

log = logging.getLogger(__name__)
API_PREFIX = "/api/v1"
COMMON_RESPONSES: dict[int | str, dict[str, Any]] = {
    400: {"description": "the body could not be read as JSON"},
    401: {"description": "a bearer token is required (writes; reads too with a read token)"},
    403: {"description": "the bearer token is not valid here"},
    413: {"description": "the request body is larger than the limit (max_body_bytes)"},
    503: {
        "description": "the database is unavailable: try again after Retry-After",
        "headers": {
            "Retry-After": {"description": "seconds", "schema": {"type": "integer"}},
        },
    },
}


def create_app(settings: Settings, *, start_services: bool = True) -> FastAPI:
    """The FastAPI application; with ``start_services`` its lifespan runs the loop, jobs and bus."""

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if not start_services:
            yield
            return
        await asyncio.to_thread(upgrade, settings.db_url)
        engine = make_engine(settings.db_url)
        sessions = make_sessions(engine)
        clock = WallClock()  # the one clock of the control wing: its slots, leases and waits
        jobs = JobRunner(sessions, settings.job_workers, lease_s=settings.job_lease_s, clock=clock)
        tasks: list[asyncio.Task[None]] = []
        requeued = await asyncio.to_thread(jobs.requeue_interrupted)
        if requeued:
            log.info("re-queued %d interrupted job(s)", requeued)
        bus: Any = None
        buses: list[Any] = []  # Zenoh's, MQTT's: each publishes every step

        async def publish(result: StepResult) -> None:
            # A blocking put must not hold up the event loop; one bus failing does not keep
            # the step from the others.
            outcomes = await asyncio.gather(
                *(asyncio.to_thread(b.publish_step, result) for b in buses),
                return_exceptions=True,
            )
            for outcome in outcomes:
                if isinstance(outcome, BaseException):
                    raise outcome

        control = ControlService(
            sessions,
            settings,
            publish=publish,
            job_queued=jobs.wake,
            replica=jobs.replica,
            clock=clock,
        )
        jobs.house_lock = control.lock
        app.state.settings, app.state.sessions = settings, sessions
        app.state.control, app.state.jobs = control, jobs
        ingress: Any = None
        mqtt: Any = None
        connecting: list[asyncio.Task[None]] = []  # done once connected: not watched by /health
        if settings.zenoh_enabled or settings.mqtt_url is not None:
            from service.bus.ingress import Ingress

            ingress = Ingress(settings, sessions, control, asyncio.get_running_loop())
        if settings.zenoh_enabled:
            from service.bus.zenoh_bus import ZenohBus

            bus = ZenohBus(settings, sessions, ingress)
            await asyncio.to_thread(bus.try_open)
            buses.append(bus)
        if settings.mqtt_url is not None:
            from service.bus.mqtt_bus import MqttBus

            # Under the simulated clock a slot's valid_until says nothing of the wall's.
            mqtt = MqttBus(settings, sessions, ingress, clock if settings.clock == "wall" else None)
            mqtt.start()
            buses.append(mqtt)
        app.state.bus, app.state.mqtt, app.state.ingress = bus, mqtt, ingress
        tasks.append(asyncio.create_task(jobs.run(), name="jobs"))
        app.state.tasks = tasks
        if ingress is not None:
            tasks.append(asyncio.create_task(ingress.consume(), name="bus"))
        if bus is not None:
            connecting.append(asyncio.create_task(bus.run(), name="zenoh"))
        if settings.clock == "wall" or control.shared:  # the slots; the sweep of replicas
            tasks.append(asyncio.create_task(control.run(), name=f"{settings.clock}-clock"))
        if settings.clock == "sim":  # slots whose samples arrived while the service was down
            await control.catch_up()
        zenoh = "off" if bus is None else "open" if bus.is_open else "connecting"
        broker = "off" if mqtt is None else mqtt.where
        log.info("heatmpc serving (clock %s, zenoh %s, mqtt %s)", settings.clock, zenoh, broker)
        try:
            yield
        finally:
            for task in tasks + connecting:
                task.cancel()
            await asyncio.gather(*tasks, *connecting, return_exceptions=True)
            if ingress is not None:
                await ingress.drain()
            for each in buses:
                await asyncio.to_thread(each.close)
            jobs.close()
            engine.dispose()

    app = FastAPI(
        title="heatmpc",
        version=version("heatmpc"),
        description="Supervisory MPC of home heating with adaptive 3R2C grey-box models.",
        lifespan=lifespan,
        docs_url=None,  # served by service.api.ui from the package's files, not a CDN
        redoc_url=None,
    )
    app.state.settings = settings
    errors.install(app)
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    api = APIRouter(prefix=API_PREFIX, dependencies=[Reader], responses=COMMON_RESPONSES)
    api.include_router(houses.router)
    api.include_router(data.router)
    api.include_router(prices.router)
    api.include_router(models.router)
    app.include_router(api)
    app.include_router(metrics.router)
    app.include_router(ui.router)
    document = app.openapi

    def openapi() -> dict[str, Any]:
        return optional_for_reads(document()) if app.openapi_schema is None else app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]

    @app.get("/health", operation_id="health", tags=["health"], response_model_exclude_unset=True)
    def health(request: Request, credentials: Credentials) -> HealthOut:
        """Whether the database answers, the bus is open, and what needs attention.

        With a read token set, a caller without a token learns the status
        alone (liveness); a token holder gets the detail.
        """
        sessions = request.app.state.sessions
        alarms: list[str] = []
        try:
            with sessions() as db:
                every = repo.houses(db)
                count = len(every)
                queued = repo.count_jobs(db, "queued")
                last = repo.last_steps(db)  # one query for the fleet, not one a house
                for house in every:
                    found = house_alarms(db, house, last.get(house.id))
                    alarms += [f"house {house.id}: {a}" for a in found]
            database = True
            request.app.state.database_outage.up()
        except Exception as err:  # the database itself is what failed: say so, don't raise
            database, count, queued = False, 0, 0
            cause = unavailable_cause(err)
            if cause is not None:
                request.app.state.database_outage.down(cause, refused=False)
            alarms.append(f"database unavailable: {cause or type(err).__name__}")
        for task in getattr(request.app.state, "tasks", []):
            if task.done() and not task.cancelled():
                alarms.append(f"the {task.get_name()} task has stopped")
        control = request.app.state.control
        alarms += control.incidents.alarms()
        bus = request.app.state.bus
        zenoh = None if bus is None else bus.is_open
        if zenoh is False:
            alarms.append("the Zenoh session is not open: connecting")
        mqtt = getattr(request.app.state, "mqtt", None)
        broker = None if mqtt is None else mqtt.is_open
        if mqtt is not None and not broker:
            refusal = f" ({mqtt.refusal})" if mqtt.refusal else ""
            alarms.append(f"the MQTT broker {mqtt.where} is not connected{refusal}: connecting")
        ingress = getattr(request.app.state, "ingress", None)
        healthy = database and not alarms and zenoh is not False
        status: Literal["ok", "degraded"] = "ok" if healthy else "degraded"
        if not may_read(settings, credentials):
            return HealthOut(status=status)
        return HealthOut(
            status=status,
            database=database,
            zenoh=zenoh,
            mqtt=broker,
            clock=settings.clock,
            houses=count,
            jobs_queued=queued,
            alarms=alarms,
            dropped=dict(ingress.dropped) if ingress is not None else {},
        )

    return app
