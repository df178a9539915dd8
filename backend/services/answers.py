"""Answers: pending questions' turns completed by their replies and stored, and an open episode ended between turns."""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy.orm import Session

from askloop.backend.schemas.episodes import EpisodeCreated, StepResult
from askloop.backend.services import photos
from askloop.backend.services.answer_types import Claim, Reply
from askloop.backend.services.episode_errors import (
    QuestionPendingError,
    unreachable,
)
from askloop.backend.services.live_worlds import (
    MAX_REBUILDS,
    CaptureQuestion,
    DeferredAsk,
    Holding,
    LiveEpisode,
    LiveWorlds,
    StaleWorld,
    deferring_observer,
)
from askloop.backend.services.turn_records import CompletedTurn, completed_turn
from askloop.backend.store import episodes as episode_store
from askloop.backend.store import questions as question_store


class Answering(LiveWorlds):
    """Completes the live worlds' pending questions with their answers, and stores them."""

    def answer(
        self, session: Session, answers: Sequence[tuple[question_store.QuestionRow, Reply]], claim: Claim
    ) -> list[StepResult | EpisodeCreated | Exception | None]:
        """Complete pending questions' turns, each with its reply, and commit them in one transaction with ``claim``.

        Each answer's outcome, in order: what it delivered, None if its question was answered already (or another
        answer to it came with it), or the error that stopped it (the others go on). An open world's ``look`` becomes
        the episode's first observation (an ``EpisodeCreated``, no turn), stored on its own."""
        self.evict_idle()
        outcomes: list[StepResult | EpisodeCreated | Exception | None] = [None] * len(answers)
        seen: set[int] = set()
        with Holding() as holding:
            completed: list[tuple[int, CompletedTurn]] = []
            for position in holding.in_episode_order([question.episode_id for question, _ in answers]):
                question, reply = answers[position]
                if question.kind == "look" or question.episode_id in seen:
                    continue
                seen.add(question.episode_id)
                try:
                    live, turn = self._complete(session, question, reply)
                except Exception as error:
                    outcomes[position] = error
                    continue
                holding.locked[question.episode_id] = live
                if turn is not None:
                    completed.append((position, turn))
            answered = [(answers[position][0], turn) for position, turn in completed]
            for (position, _), delivered in zip(completed, self._store_answered(session, answered, claim), strict=True):
                outcomes[position] = delivered
            for position, turn in completed:
                episode_row_id = answers[position][0].episode_id
                if isinstance(outcomes[position], StepResult):
                    holding.stepped(episode_row_id, self._stepped(episode_row_id, holding.locked[episode_row_id], turn))
                else:  # answered elsewhere meanwhile, or not stored: this world took a turn that is not stored
                    self._retire(episode_row_id, holding.locked[episode_row_id])
        for position, (question, reply) in enumerate(answers):
            if question.kind == "look":
                try:
                    outcomes[position] = self._answer_look(session, question, reply, claim)
                except Exception as error:
                    outcomes[position] = error
        return outcomes

    def _store_answered(
        self, session: Session, completed: list[tuple[question_store.QuestionRow, CompletedTurn]], claim: Claim
    ) -> list[StepResult | Exception | None]:
        """Commit the completed turns whose questions ``claim`` takes: each one's result, None, or the error. If they
        cannot be stored together, each is stored on its own (one that fails alone fails alone)."""
        if not completed:
            return []
        answered = [(question, turn.result) for question, turn in completed]
        try:
            stored = episode_store.append_answered_turns(
                session, [turn.write for _, turn in completed], lambda connection: claim(connection, answered)
            )
        except Exception as error:
            if len(completed) == 1:
                return [error]
            return [outcome for item in completed for outcome in self._store_answered(session, [item], claim)]
        return [turn.result if ok else None for (_, turn), ok in zip(completed, stored, strict=True)]

    def _complete(
        self, session: Session, question: question_store.QuestionRow, reply: Reply
    ) -> tuple[LiveEpisode, CompletedTurn | None]:
        """The question's episode with its lock taken, and its turn completed by ``reply``, to be stored (None if it was
        answered meanwhile)."""
        for _ in range(MAX_REBUILDS + 1):
            live = self._acquire(session, question.episode_id)
            try:
                return live, self._completed_turn(session, question, reply, live)
            except StaleWorld:
                live.lock.release()  # rebuilt from the database on the next pass
            except BaseException:
                self._discard_world(session, question.episode_id, live)
                live.lock.release()
                raise
        raise unreachable(question.episode_id)

    def _completed_turn(
        self, session: Session, question: question_store.QuestionRow, reply: Reply, live: LiveEpisode
    ) -> CompletedTurn | None:
        """The question's turn completed by ``reply``, to be stored; None if its turn is taken (answered meanwhile)."""
        assert live.env is not None
        deferred = live.deferred
        if deferred is None or deferred.index != question.index:  # rebuilt since it was asked: ask the world again
            if live.env.turns > question.index:  # rebuilt with the question's turn: answered meanwhile, if not pending
                stored = question_store.read_question(session, question.id)
                if stored is not None and stored.status == "pending":
                    raise unreachable(question.episode_id)
                return None
            if live.env.turns != question.index:  # another server process took turns meanwhile
                self._retire(question.episode_id, live)
                raise StaleWorld
            with CaptureQuestion(live.env) as capture:
                outcome = live.env.step(question.text)
            if (observing := deferring_observer(live.env)) is not None:
                observing.take_posed()
            deferred = DeferredAsk(question.index, outcome, capture.model)
        live.deferred = None
        text = reply.text if reply.text is not None else deferred.model()
        _, reward, terminated, truncated, info = deferred.outcome
        info = {**info, "actor": "answerer"}  # the person's reply, to a question or (open world) an action
        if reply.ending is not None:
            reward, terminated, info = float(reply.ending), True, {**info, "won": reply.ending}
        photo = (
            photos.photo_url(episode_store.public_id_of(session, question.episode_id) or "", question.index)
            if reply.photo
            else None
        )
        return completed_turn(
            question.episode_id,
            question.text,
            question.index,
            (text, reward, terminated, truncated, info),
            actor=reply.actor,
            volunteer=reply.volunteer,
            asked_at=question.created_at,
            photo=photo,
        )

    def _answer_look(
        self, session: Session, question: question_store.QuestionRow, reply: Reply, claim: Claim
    ) -> EpisodeCreated | None:
        episode = self.get(session, question.episode_id)
        assert reply.text is not None
        created = EpisodeCreated(
            id=episode.public_id,
            env=episode.env,
            seed=episode.seed if episode.seed_chosen else None,  # the evaluator's own seed, or none
            task=episode.task,
            observation=reply.text,
            photo=photos.photo_url(episode.public_id, -1) if reply.photo else None,
        )
        stored = episode_store.set_first_observation(
            session, episode.id, reply.text, claim=lambda connection: claim(connection, [(question, created)])
        )
        return created if stored else None

    def finish(self, session: Session, episode_row_id: int, outcome: str) -> None:
        """End a running episode with ``outcome`` between turns (an open world's volunteer saying it is over).

        Raises ``QuestionPendingError`` if a turn waits for its reply: that reply ends it instead."""
        self.evict_idle()
        live = self._acquire(session, episode_row_id)
        try:
            if (waiting := question_store.pending_question_id(session, episode_row_id)) is not None:
                raise QuestionPendingError(waiting)
            episode_store.close_episode(session, episode_row_id, outcome)
        except QuestionPendingError:
            raise
        except BaseException:
            self._discard_world(session, episode_row_id, live)
            raise
        else:
            self._retire(episode_row_id, live)
        finally:
            live.lock.release()
        self._notify(episode_row_id, lambda observer: observer.finished(episode_row_id))
