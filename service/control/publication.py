"""After a batch's commit: each house's incidents, its command and plan published, then the
back-offs that are due learned.

The commands go out only once their steps are on disk (:mod:`service.control.steps`
returns the outcomes after the commit), each handled here once. A failure is
logged once when it starts and once when it clears
(:mod:`service.control.incidents`): a step, its MPC, its publication, its
back-off. The houses' locks are still held, so that a house's back-off is
learned before its next step.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable

from sqlalchemy.orm import Session, sessionmaker

from service.control.incidents import Incidents, cause
from service.control.steps import Outcome, StepResult
from service.core.mpc import INACCURATE, OPTIMAL
from service.core.step import MANUAL
from service.observability.logs import log_step
from service.observability.metrics import record_step
from service.schemas.common import from_s

Publisher = Callable[[StepResult], Awaitable[None]]
Relearn = Callable[[int, list[str]], dict[str, Exception]]
"""Learn the due margins of these houses after their steps of this slot (in a worker
thread); what failed, by house (:func:`service.control.backoffs.learn_after_steps`)."""


class Publication:
    """Hands a batch's outcomes on: incidents, metrics and log, bus, job pool, back-offs."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        incidents: Incidents,
        relearn: Relearn,
        publish: Publisher | None = None,
        job_queued: Callable[[], None] | None = None,
    ):
        self.sessions = sessions
        self.incidents = incidents
        self.relearn = relearn
        self.publish = publish
        self.job_queued = job_queued

    async def deliver(self, slot_s: int, outcomes: dict[str, Outcome]) -> list[StepResult]:
        """The outcomes of a committed batch of ``slot_s``; the steps that were stored."""
        at = from_s(slot_s).isoformat()
        results: list[StepResult] = []
        for house_id, outcome in outcomes.items():
            if isinstance(outcome, Exception):
                what = f"control step of {house_id}"
                self.incidents.failed(f"step:{house_id}", what, at, cause(outcome), exc=outcome)
                continue
            self.incidents.cleared(f"step:{house_id}", at)
            self.incidents.cleared(f"samples:{house_id}", at)
            self._record(outcome, at)
            if self.publish is not None:
                try:
                    await self.publish(outcome)
                except Exception as err:  # the step is stored; the bus will carry the next one
                    what = f"publishing the steps of {house_id}"
                    self.incidents.failed(f"publish:{house_id}", what, at, cause(err), exc=err)
                else:
                    self.incidents.cleared(f"publish:{house_id}", at)
            results.append(outcome)
        if any(r.job_id is not None for r in results) and self.job_queued is not None:
            self.job_queued()
        learning = [r.house_id for r in results if r.learn_backoff]
        if learning:  # after the commands are out
            await self._learn(slot_s, learning, at)
        return results

    def _record(self, result: StepResult, at: str) -> None:
        house_id, decision = result.house_id, result.decision
        solve_time_s = None if decision.plan is None else decision.plan.solve_time_s
        record_step(house_id, decision.status, decision.flags, solve_time_s, decision.error_s)
        log_step(house_id, at, decision.status, decision.command_w, decision.error_s, solve_time_s)
        if decision.status in (OPTIMAL, INACCURATE, MANUAL):
            self.incidents.cleared(f"mpc:{house_id}", at)
        else:
            detail = decision.plan.detail if decision.plan is not None else ""
            why = f"{decision.status} ({detail})" if detail else decision.status
            self.incidents.failed(f"mpc:{house_id}", f"the MPC of {house_id}", at, why)

    async def _learn(self, slot_s: int, learning: list[str], at: str) -> None:
        try:
            failed = await asyncio.to_thread(self.relearn, slot_s, learning)
        except Exception as err:  # the steps go on with the back-off they had
            failed = dict.fromkeys(learning, err)
        for house_id in learning:
            key, error = f"backoff:{house_id}", failed.get(house_id)
            if error is None:
                self.incidents.cleared(key, at)
            else:
                what = f"learning the back-off of {house_id}"
                self.incidents.failed(key, what, at, cause(error), exc=error)
