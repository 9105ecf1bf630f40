"""A plan call's life, without ROS: a slot, the plan's run through the session, its studies, its answer.

The node hands :class:`PlanCalls` its ROS ends: ``new_future`` (the futures the calls' coroutines await, the
executor's own), ``outputs`` (:class:`CallOutputs`: the plan's scene, bag and answer message), ``dispatch``
(hand pending jobs to the workers) and a logger. A call never blocks a thread: it awaits futures that the
session completes (a slot handed over, the plan's verdict, its study's verdict).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

from ..core.metrics import CostWeights
from ..core.model import Scene
from .goals import Cancellation
from .intake import PlanCall, PlanRequest
from .session import PlanVerdict, ResultT, ScoresT, Session, Verdict
from .study_driver import StudyAnswer, StudyDriver

__all__ = ["CallOutputs", "Logger", "PlanCalls", "Unanswered"]

AnswerT = TypeVar("AnswerT")


class Completion(Protocol):
    """A future a coroutine awaits (rclpy's Future)."""

    def set_result(self, result: Any) -> None: ...

    def __await__(self) -> Generator[Any, None, Any]: ...


class Logger(Protocol):
    def info(self, message: str) -> Any: ...

    def warning(self, message: str) -> Any: ...

    def error(self, message: str) -> Any: ...


class CallOutputs(Protocol[AnswerT]):
    """What a plan leaves behind (ros/plan_outputs.PlanOutputs)."""

    async def start(self, call: PlanCall, cancellation: Cancellation | None = None) -> tuple[str, list[str]]:
        """Open its bag (if recorded) and publish its scene: (bag path or "", the call's notes); a
        ``cancellation`` ends the wait for the bag."""

    def answer(self, call: PlanCall, scores: Any, error: str, notes: list[str], elapsed_s: float,
               studies: StudyAnswer | None, bag_path: str) -> AnswerT:
        """The plan's answer: from the ranking ``scores``, or (None) failed with ``error``."""

    def finish(self, result: AnswerT) -> None:
        """Publish the answer (the recorder then closes the bag)."""

    async def abandon(self, plan_id: str) -> None:
        """Close the bag of a plan that ends without an answer."""

    def ended(self, plan_id: str) -> None:
        """The plan is over."""


@dataclass(frozen=True)
class Unanswered:
    """A call that ended without a plan's answer (cancelled while in line, or an internal error): why."""

    plan_id: str
    message: str


class PlanCalls(Generic[ResultT, ScoresT, AnswerT]):
    """Runs the planner's calls over its ``session``; ``studies`` runs their studies once they are ranked.

    ranked_with : the weights a ranking was scored with and its optimum's candidate id (-1: none feasible).
    steps : the simulation steps of every rollout (a feasible result has as many).
    """

    def __init__(self, session: Session[ResultT, ScoresT], studies: StudyDriver[ResultT],
                 outputs: CallOutputs[AnswerT], dispatch: Callable[[float], None],
                 new_future: Callable[[], Completion], log: Logger,
                 ranked_with: Callable[[ScoresT], tuple[CostWeights, int]], steps: int) -> None:
        self.session, self.studies, self.outputs = session, studies, outputs
        self._dispatch, self._future, self._log, self._ranked_with = dispatch, new_future, log, ranked_with
        self._steps = steps
        self._plan_counter = itertools.count(1)

    async def run(self, asked: PlanRequest, scene: Scene, dropped_points: int, notes: Sequence[str],
                  called_at: float, cancellation: Cancellation | None = None) -> AnswerT | Unanswered:
        """THE plan call of a checked request on ``scene`` (the scene topics'; ``dropped_points`` and ``notes``:
        what their conversion dropped and found; ``called_at``: ``time.monotonic()`` at the call): a plan id, a
        slot, the plan, its answer. ``cancellation`` stops it (an action goal's)."""
        plan_id = f"plan_{time.strftime('%Y%m%d_%H%M%S')}_{next(self._plan_counter)}"
        if notes:
            self._log.warning(f"plan {plan_id}: {'; '.join(notes)}")
        call = asked.call(plan_id, scene, dropped_points, tuple(notes), called_at)
        if cancellation is not None:
            cancellation.plan_id = plan_id
        if not await self._acquire_slot(plan_id, cancellation):
            return Unanswered(plan_id, f"cancelled ({cancellation.reason if cancellation else ''}) while waiting "
                                       f"for a slot: 0 rollouts ran")
        try:
            return await self._run_plan(call, cancellation)
        except Exception as error:  # a bug must not take the planner down: the caller gets the error
            self._log.error(f"plan {plan_id}: internal error: {error!r}")
            await self.outputs.abandon(plan_id)
            return Unanswered(plan_id, f"internal error: {error!r}")
        finally:
            self.session.remove(plan_id)
            self.outputs.ended(plan_id)
            self.session.slots.release()

    async def _acquire_slot(self, plan_id: str, cancellation: Cancellation | None) -> bool:
        """Wait for one of the ``max_plans`` slots (FIFO). False when the call was cancelled while in line."""
        granted = self._future()

        def grant() -> None:
            granted.set_result(True)

        def leave(_why: str) -> bool:
            left = self.session.slots.withdraw(grant)
            if left:
                granted.set_result(False)
            return left

        queued = self.session.slots.acquire(grant)
        if queued:
            self._log.info(f"plan {plan_id}: waiting for a slot ({self.session.slots.size} plans running, "
                           f"{queued} in line)")
            if cancellation is not None:
                cancellation.waiting(queued, leave)
            return bool(await granted)  # the plan that finished handed its slot over
        return True

    async def _run_plan(self, call: PlanCall, cancellation: Cancellation | None) -> AnswerT:
        plan_id, scene, log = call.plan_id, call.scene, self._log
        bag_path, notes = await self.outputs.start(call, cancellation)
        finished = self._future()
        self.session.start(plan_id, scene.candidates, self._steps, time.monotonic(), finished.set_result,
                           tuple(notes))
        if cancellation is not None:
            cancellation.bind(lambda why: self.session.cancel(plan_id, why))
        self.session.expect_study(plan_id, call.study.rollouts(len(scene.candidates)))
        self._dispatch(time.monotonic())
        workers = self.session.live_workers(time.monotonic()) or "none yet"
        log.info(f"plan {plan_id}: {len(scene.candidates)} candidates, {len(scene.forbidden)} forbidden points, "
                 f"{len(scene.path_poses)} path poses; workers: {workers}")
        verdict: Verdict = await finished
        if verdict.kind is PlanVerdict.CANCELLED:
            log.warning(f"plan {plan_id}: {verdict.reason}")
            await self.outputs.abandon(plan_id)  # its bag closes now, marked incomplete
        elif verdict.kind is PlanVerdict.OPTIMUM_LOST:
            log.warning(f"plan {plan_id}: {verdict.reason}")
            self.session.note(plan_id, verdict.reason)
        elif not verdict.kind.ranked:
            log.error(f"plan {plan_id} failed: {verdict.reason}")
        studies = await self._run_studies(call) if verdict.kind.ranked and call.study.asked else None
        result = self.outputs.answer(call, self.session.scores(plan_id) if verdict.kind.ranked else None,
                                     verdict.reason, self.session.notes(plan_id),
                                     time.monotonic() - call.called_at, studies, bag_path)
        self.outputs.finish(result)  # answered now: the recorder closes the bag and writes the report
        return result

    async def _run_studies(self, call: PlanCall) -> StudyAnswer | None:
        """Hand out the call's study jobs as ordinary jobs, wait for every result, summarise them (core's
        functions, as offline). None, with a note in the answer, when the study failed: the ranking stands."""
        scores = self.session.scores(call.plan_id)
        assert scores is not None
        finished = self._future()
        run = self.studies.start(call, *self._ranked_with(scores), time.monotonic(), finished.set_result)
        try:
            self._log.info(f"plan {call.plan_id}: {len(run.jobs)} study jobs")
            self._dispatch(time.monotonic())
            verdict: Verdict = await finished
        finally:
            self.studies.end(call.plan_id)
        if verdict.kind is not PlanVerdict.DONE:
            self._log.error(f"plan {call.plan_id}: the studies failed: {verdict.reason}")
        return self.studies.answer(call, run, verdict)
