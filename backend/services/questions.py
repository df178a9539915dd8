"""The question desk: pending questions offered to connected volunteers, one at a time, and their answers delivered once.

Routing state lives in the database (``question_store``); this process holds only the sockets
of the volunteers connected to it. A round of the desk answers what the human model must
answer (``volunteer_then_model`` past its timeout), ends lapsed leases, and offers every
question nobody holds to a free volunteer: first to those it was never offered to, then to
whoever had it least often and longest ago. It runs when something changes (a question, an
answer, a skip, a connection) and at the next deadline, once the steps being taken here have
landed (a moment at most: questions asked at once go out in one round, here and in the other
processes); nothing is polled by the browser.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import cached_property, partial

from pydantic import BaseModel
from sqlalchemy.orm import Session

from askloop.backend.schemas.episodes import StepResult
from askloop.backend.schemas.volunteers import MAX_ANSWER
from askloop.backend.services.answer_types import ENDINGS
from askloop.backend.services.batches import Batches
from askloop.backend.services.episode_errors import EpisodeFinishedError, QuestionPendingError
from askloop.backend.services.notifier import DESK
from askloop.backend.services.question_routing import Connected, Push
from askloop.backend.services.volunteer_answers import (
    Delivering,
    Photo,
    VolunteerAnswer,
    Who,
    claim_for,
    refusal_of,
)
from askloop.backend.services.volunteer_connections import VolunteerConnections
from askloop.backend.services.volunteer_messages import (
    AnswerStored,
    Ended,
    QuestionOffered,
    Refused,
    ServerMessage,
    Skipped,
)
from askloop.backend.store import episodes as episode_store
from askloop.backend.store import offers as offer_store
from askloop.backend.store import open_world as open_store
from askloop.backend.store import questions as question_store

log = logging.getLogger("askloop")


@dataclass(frozen=True)
class Taken:
    """An answer taken: the reply to its volunteer and, if it was delivered, the next question offered to them."""

    reply: AnswerStored | Refused
    next_question: QuestionOffered | None = None
    round_needed: bool = True
    """With a next question: the desk has a round to run (a volunteer lost a race, or the offer lapses before the
    round it planned next)."""


class QuestionDesk(VolunteerConnections):
    """Routes the questions to the volunteers connected here, and takes their answers, skips and endings."""

    @cached_property
    def _answers(self) -> Batches[VolunteerAnswer, Taken]:
        """The volunteers' answers: those that come together are stored in one transaction."""
        return Batches(partial(self.in_session, self._store_answers), "question-desk-answers")

    async def close(self) -> None:
        await super().close()
        await self._answers.close()

    async def answer(
        self, connected: Who, question_id: int, text: str, photo: Photo | None = None
    ) -> AnswerStored | Refused:
        """Take a volunteer's answer (or, in the open world, what they see, with a ``photo``): delivered if they hold the
        question's lease, else stored as late (without the photo). Answers that come together are stored together. The
        next question offered to them, if any, is sent on their socket."""
        reply, following = await self.answer_then_next(connected, question_id, text, photo)
        await self._push([(connected.volunteer_id, message) for message in following])
        return reply

    async def answer_then_next(
        self, connected: Who, question_id: int, text: str, photo: Photo | None = None
    ) -> tuple[AnswerStored | Refused, list[ServerMessage]]:
        """``answer``, returning the next question offered to the volunteer (committed with the answer's round trip to
        the worker thread, not in a later round) for the caller to send after the reply."""
        text = text.strip()
        if not text:
            return Refused(detail="the answer is empty"), []
        if len(text) > MAX_ANSWER:
            return Refused(detail=f"the answer is over {MAX_ANSWER} characters; nothing was stored"), []
        taken = await self._answers(VolunteerAnswer(connected, question_id, text, photo))
        outcome = taken.reply
        quota = self._invited.get(connected.volunteer_id)
        reached_quota = quota is not None and isinstance(outcome, AnswerStored) and outcome.answered >= quota
        if taken.next_question is not None:
            self.notifier.publish(DESK)  # a question offered: the study's live page reads it
        # free for a question that waits (unless offered one already), or to be told their part is over
        if (self._unplaced if taken.next_question is None else taken.round_needed) or reached_quota:
            self.poke()
        return outcome, [taken.next_question] if taken.next_question is not None else []

    def _store_answers(self, session: Session, answers: list[VolunteerAnswer]) -> list[Taken | Exception]:
        """Each answer's message for its volunteer once stored (or the error that stopped it): those delivered in one
        transaction, the late ones in another; then the next questions of those delivered whose volunteers are
        connected here, offered in a third."""
        found = question_store.answering(session, [answer.key for answer in answers])
        offered = [found.get(answer.key) for answer in answers]
        refusals = [refusal_of(answer, offer) for answer, offer in zip(answers, offered, strict=True)]
        held = [(i, offer) for i, offer in enumerate(offered) if refusals[i] is None and offer and offer.held]
        delivering: dict[int, Delivering] = {}
        for i, offer in held:
            delivering.setdefault(offer.question.id, Delivering(offer, answers[i]))
        replies = [(offer.question, answers[i].reply()) for i, offer in held]
        delivered = self.episodes.answer(session, replies, claim_for(delivering)) if held else []
        outcomes: dict[int, BaseModel | Exception | None] = {}
        for (i, offer), outcome in zip(held, delivered, strict=True):
            if isinstance(outcome, Exception):  # nothing of it was stored: what they typed is kept, as late
                log.error("question desk: an answer to question %s failed", offer.question.id, exc_info=outcome)
            elif outcome is not None:
                self._answered(offer.question, outcome)
            outcomes[i] = outcome
        late = [
            i for i, refusal in enumerate(refusals) if refusal is None and not isinstance(outcomes.get(i), BaseModel)
        ]
        try:
            question_store.add_late_answers(session, [answers[i].row(found[answers[i].key]) for i in late])
        except Exception as error:
            failed: Exception | None = error
        else:
            failed = None
        taken: list[AnswerStored | Refused | Exception] = []
        for i, answer in enumerate(answers):
            result = outcomes.get(i)
            if (refusal := refusals[i]) is not None:
                taken.append(refusal)
            elif failed is not None and i in late:
                taken.append(failed)
            elif isinstance(result, Exception):  # the lease is still theirs: they may send it again
                taken.append(Refused(detail="your answer could not be delivered (it is kept): send it again"))
            else:
                taken.append(self._answered_message(session, answer, found[answer.key], result))
        delivered_by = {a.who.volunteer_id for i, a in enumerate(answers) if isinstance(outcomes.get(i), BaseModel)}
        following, round_needed = self._following(session, [v for v in delivered_by if v in self._links])
        return [
            Taken(reply, following.get(answer.who.volunteer_id), round_needed)
            if isinstance(reply, BaseModel)
            else reply
            for answer, reply in zip(answers, taken, strict=True)
        ]

    def _following(self, session: Session, volunteer_ids: list[int]) -> tuple[dict[int, QuestionOffered], bool]:
        """The next questions of these volunteers, whose answers were just delivered, by volunteer id; and whether a
        round is needed (if placing them failed, the round places them)."""
        if not volunteer_ids:
            return {}, True
        try:
            # what was read since the answers' commit ends (it holds no writes: on SQLite the answers' snapshot, older than
            # their commit), then each statement on its own, the offer's one included (it is atomic): on PostgreSQL
            # without the BEGIN and COMMIT round trips around them
            session.commit()
            session.connection(execution_options={"isolation_level": "AUTOCOMMIT"})
            placed, round_needed = self._next_questions(session, volunteer_ids)
        except Exception:
            session.rollback()
            log.exception("question desk: the next questions of volunteers %s were not offered", volunteer_ids)
            return {}, True
        return {v: message for v, message in placed if isinstance(message, QuestionOffered)}, round_needed

    @staticmethod
    def _answered_message(
        session: Session, answer: VolunteerAnswer, offered: question_store.Answering, delivered: BaseModel | None
    ) -> AnswerStored:
        message = AnswerStored(
            question_id=answer.question_id, late=delivered is None, answered=offered.answered + (delivered is not None)
        )
        if isinstance(delivered, StepResult) and delivered.done and offered.question.sticky:
            try:  # the answer is stored: a failure here is logged, and the hold lapses with its holder's leaving
                open_store.end_hold(session, offered.question.episode_id, "finished")
                message.episode_over = episode_store.public_id_of(session, offered.question.episode_id)
            except Exception:
                session.rollback()
                log.exception("question desk: the hold of episode %s did not end", offered.question.episode_id)
        return message

    async def skip(self, connected: Connected, question_id: int) -> Skipped:
        def skip(session: Session) -> bool:
            held = offer_store.held_offer(session, connected.volunteer_id, question_id)
            return held is not None and offer_store.end_offer(session, held.id, "skipped")

        skipped = await self.in_session(skip)
        self._tell_others = self._tell_others or skipped
        self.poke()
        return Skipped(question_id=question_id, skipped=skipped)

    # -- the open world: the holder of an episode ends it ----------------------------------------

    async def end_episode(self, connected: Who, episode_row_id: str, done: bool) -> Ended | Refused:
        """The holder ends their open episode, saying whether the task was done (outcome ``won`` or ``lost``).

        A step waiting for them gets the ending as its observation; otherwise the episode just finishes."""
        outcome = await self.in_session(self._end_episode, connected, episode_row_id, done)
        self.poke()
        return outcome

    def _end_episode(self, session: Session, connected: Who, public_id: str, done: bool) -> Ended | Refused:
        ref = episode_store.episode_ref(session, public_id)
        if ref is None or not self._may_end(session, connected.volunteer_id, ref.id):
            return Refused(detail=f"you do not hold episode {public_id}")
        episode_row_id = ref.id
        try:
            self.episodes.finish(session, episode_row_id, "won" if done else "lost")
        except EpisodeFinishedError:
            pass  # ended meanwhile (its last turn): the hold ends below
        except QuestionPendingError as pending:
            ending = VolunteerAnswer(connected, pending.question_id, ENDINGS[done], ending=done)
            offered = question_store.answering(session, [ending.key]).get(ending.key)
            if offered is None or offered.offer.ended is not None:
                return Refused(detail="the agent's step is not yours to end: wait for it to reach you")
            answering = {offered.question.id: Delivering(offered, ending)}
            (delivered,) = self.episodes.answer(session, [(offered.question, ending.reply())], claim_for(answering))
            if isinstance(delivered, Exception):
                raise delivered from None
            if delivered is not None:
                self._answered(offered.question, delivered)
        open_store.end_hold(session, episode_row_id, "finished")
        self.notifier.publish(f"episode:{episode_row_id}")
        return Ended(episode_id=public_id, outcome=episode_store.episode_heading(session, episode_row_id).outcome)

    @staticmethod
    def _may_end(session: Session, volunteer_id: int, episode_row_id: int) -> bool:
        """Whether the volunteer holds the episode, or holds the step it waits for (taking it over from a holder who
        left)."""
        if open_store.held_episode(session, volunteer_id) == episode_row_id:
            return True
        waiting = question_store.pending_question_id(session, episode_row_id)
        return waiting is not None and offer_store.held_offer(session, volunteer_id, waiting) is not None

    def end_hold(self, session: Session, episode_row_id: int) -> Push | None:
        """An episode just finished by its evaluator's step: if it is an open one, its hold ends; returns the message
        for its holder."""
        holder = open_store.end_hold(session, episode_row_id, "finished")
        if holder is None:
            return None
        heading = episode_store.episode_heading(session, episode_row_id)
        return holder, Ended(episode_id=heading.public_id, outcome=heading.outcome)
