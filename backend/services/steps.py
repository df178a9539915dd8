"""Evaluators' steps, each taken in a worker thread; the quick ones that come together are taken together.

A burst of steps (32 evaluators stepping at once, 20 episodes asking) then takes one worker thread and
one transaction (one commit), not one thread taking turns at the interpreter and one commit each. Only
steps of episodes in memory count as quick (``LiveWorlds.is_quick``): a motion to simulate or a model to
call is taken on its own, and holds up no other step.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from askloop.backend.schemas.episodes import StepResult
from askloop.backend.services.answer_types import PendingQuestion
from askloop.backend.services.batches import Batches
from askloop.backend.services.episodes import EpisodeService
from askloop.backend.services.idempotency import RequestKey
from askloop.backend.services.question_routing import Push
from askloop.backend.services.questions import QuestionDesk
from askloop.backend.services.turn_records import LLMCalls
from askloop.backend.services.turns import Step

log = logging.getLogger("askloop")
Taken = tuple[StepResult | PendingQuestion, Push | None]
"""A step's outcome, and the message for the holder of the open episode it ended, if any."""


@dataclass(frozen=True)
class EvaluatorStep:
    """A step as an evaluator sent it: their key (None for the researcher), the episode's public id, the turn, and
    its ``Idempotency-Key`` if it had one."""

    key_id: int | None
    episode_id: str
    text: str
    llm_calls: LLMCalls = ()
    request: RequestKey | None = None


class StepTaker:
    """Takes the evaluators' steps for the step route: quick ones in batches, the others each in a thread of its own."""

    def __init__(self, sessions: sessionmaker[Session], episodes: EpisodeService, desk: QuestionDesk) -> None:
        self.sessions = sessions
        self.episodes = episodes
        self.desk = desk
        self._together: Batches[EvaluatorStep, Taken] = Batches(
            lambda requests: run_in_threadpool(self._take, requests), "steps"
        )

    async def take(self, request: EvaluatorStep) -> Taken:
        """Take the step and commit it (``EpisodeService.take``); a volunteer's question is pending, and routed."""
        with self.desk.taking_step():
            if self.episodes.is_quick(request.episode_id, request.text):
                return await self._together(request)
            (taken,) = await run_in_threadpool(self._take, [request])
        if isinstance(taken, Exception):
            raise taken
        return taken

    def _take(self, requests: list[EvaluatorStep]) -> list[Taken | Exception]:
        outcomes: list[Taken | Exception | None] = [None] * len(requests)
        rows: dict[int, int] = {}  # by position: the episodes' row ids
        with self.sessions() as session:
            for position, request in enumerate(requests):
                try:
                    rows[position] = self.episodes.resolve(session, request.episode_id, request.key_id)
                except Exception as error:  # not found, or not theirs
                    outcomes[position] = error
            stored: list[int] = []  # the episodes whose steps were stored, announced together
            asked = False
            steps = [Step(rows[p], requests[p].text, requests[p].llm_calls, request=requests[p].request) for p in rows]
            for (position, row_id), result in zip(rows.items(), self.episodes.take_all(session, steps), strict=True):
                if isinstance(result, Exception):
                    outcomes[position] = result
                    continue
                ended = None
                if isinstance(result, StepResult) and result.done:
                    try:  # the step is stored: a failure here is logged, and the hold lapses with its holder's leaving
                        ended = self.desk.end_hold(session, row_id)
                    except Exception:
                        session.rollback()
                        log.exception("steps: the hold of episode %s did not end", row_id)
                outcomes[position] = (result, ended)
                stored.append(row_id)
                asked = asked or isinstance(result, PendingQuestion)
            self.desk.announce(stored, asked=asked)
        assert all(outcome is not None for outcome in outcomes)
        return [outcome for outcome in outcomes if outcome is not None]

    async def close(self) -> None:
        await self._together.close()
