"""Taking turns: an agent's steps taken by their worlds and stored, those of different episodes together."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from datetime import timedelta
from typing import Any

from sqlalchemy.orm import Session

from askloop.backend.models import utcnow
from askloop.backend.schemas.episodes import StepResult
from askloop.backend.services.answer_types import PendingQuestion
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
    answered_by_model,
    deferring_observer,
)
from askloop.backend.services.turn_records import CompletedTurn, LLMCalls, completed_turn
from askloop.backend.store import episodes as episode_store
from askloop.backend.store import questions as question_store
from askloop.backend.store.episodes import CallLike
from askloop.backend.store.idempotency import Reply, RequestKey


@dataclass(frozen=True)
class Step:
    """An agent's turn to take: its episode's row id, its text, and the model calls behind it."""

    episode_row_id: int
    text: str
    llm_calls: LLMCalls = ()
    rebuilds: int = 0
    """How many times its world was rebuilt for it (other processes had taken turns)."""
    request: RequestKey | None = None
    """Its ``Idempotency-Key``: the step's reply is stored with its turn or question."""


@dataclass(frozen=True)
class _Asked:
    """A turn that poses a question to a volunteer: the question to store, and the turn awaiting its answer."""

    question: question_store.NewQuestion
    deferred: DeferredAsk


class TurnTaking(LiveWorlds):
    """Takes agents' turns in the live worlds and stores them."""

    def step(self, session: Session, episode_row_id: int, text: str, *, llm_calls: LLMCalls = ()) -> StepResult:
        """Take one turn and commit it before returning it (episodes answered by the human model)."""
        result = self.take(session, episode_row_id, text, llm_calls=llm_calls)
        if isinstance(result, PendingQuestion):
            raise QuestionPendingError(result.question_id)
        return result

    def take(
        self, session: Session, episode_row_id: int, text: str, *, llm_calls: LLMCalls = ()
    ) -> StepResult | PendingQuestion:
        """Take one turn and commit it; a volunteer's question is committed as pending and returned as such."""
        (taken,) = self.take_all(session, [Step(episode_row_id, text, llm_calls)])
        if isinstance(taken, Exception):
            raise taken
        return taken

    def take_all(self, session: Session, steps: Sequence[Step]) -> list[StepResult | PendingQuestion | Exception]:
        """Take turns and commit them, those of different episodes in one transaction (a second step of an episode
        comes after it); a volunteer's question is committed as pending and returned as such. Each step's outcome, in
        order, or the error that stopped it (the others go on).

        A step's ``llm_calls``, the agent's model calls that produced its text, are stored with its turn, and so are
        the LLM human model's; a volunteer's question stores the agent's calls with the question's turn.
        """
        self.evict_idle()
        outcomes: dict[int, StepResult | PendingQuestion | Exception] = {}
        again: list[int] = []  # taken after these: a second step of an episode
        stale: set[int] = set()  # taken again: its world was behind the database

        def behind(position: int) -> None:
            """The step's world was behind the database (and is retired): taken again once it is rebuilt, a few times
            at most."""
            if steps[position].rebuilds >= MAX_REBUILDS:
                outcomes[position] = unreachable(steps[position].episode_row_id)
            else:
                stale.add(position)

        with Holding() as holding:
            for position in holding.in_episode_order([step.episode_row_id for step in steps]):
                episode_row_id = steps[position].episode_row_id
                if episode_row_id in holding.locked:
                    again.append(position)
                    continue
                try:
                    holding.locked[episode_row_id] = self._acquire(session, episode_row_id)
                except Exception as error:
                    outcomes[position] = error
            states = self._turn_states(session, holding.locked)
            taken: list[tuple[int, CompletedTurn | _Asked]] = []
            for position in holding.in_episode_order([step.episode_row_id for step in steps]):
                step = steps[position]
                if position in outcomes or position in again:
                    continue
                live = holding.locked[step.episode_row_id]
                try:
                    taken.append((position, self._take_turn(live, step, states.get(step.episode_row_id))))
                except StaleWorld:
                    behind(position)
                except QuestionPendingError as error:
                    outcomes[position] = error  # nothing was taken
                except Exception as error:
                    self._discard_world(session, step.episode_row_id, live)
                    outcomes[position] = error
            stored = self._store_taken(session, [(steps[p].episode_row_id, item) for p, item in taken], holding)
            for (position, _), outcome in zip(taken, stored, strict=True):
                if isinstance(outcome, StaleWorld):
                    behind(position)
                else:
                    outcomes[position] = outcome
        if later := sorted({*again, *stale}):
            retried = [replace(steps[p], rebuilds=steps[p].rebuilds + (p in stale)) for p in later]
            outcomes.update(zip(later, self.take_all(session, retried), strict=True))
        return [outcomes[position] for position in range(len(steps))]

    def _turn_states(self, session: Session, locked: dict[int, LiveEpisode]) -> dict[int, tuple[int | None, int]]:
        """The stored state (``question_store.turn_states``) of those of these episodes whose turns need it: those a
        volunteer answers (a question may wait), and when other server processes take turns too, those an LLM answers
        (its call is not made from a world that is behind). The rule-based model's world that is behind needs no read
        (one round trip less a step): its turn's row is refused when stored (``episode_store.is_turn_taken``), and the
        world rebuilt."""
        by_llm = {i for i, live in locked.items() if live.options is not None and live.options.answerer == "llm_model"}
        needed = [i for i, live in locked.items() if not answered_by_model(live) or (self.shared and i in by_llm)]
        return question_store.turn_states(session, needed) if needed else {}

    def _take_turn(self, live: LiveEpisode, step: Step, state: tuple[int | None, int] | None) -> CompletedTurn | _Asked:
        """The step taken by the world (its lock held): its turn or its question, to be stored."""
        assert live.env is not None and live.options is not None
        by_model = answered_by_model(live)
        if state is not None:
            waiting, stored = state
            if waiting is not None:
                raise QuestionPendingError(waiting)
            # Another server process took turns meanwhile. One that answered the question this world asked needs no
            # rebuild: a world keeps nothing of a reply (it is only the turn's observation).
            if self.shared and live.env.turns != stored:
                self._retire(step.episode_row_id, live)
                raise StaleWorld
        index = live.env.turns
        calls: list[tuple[episode_store.Role, CallLike | Mapping[str, Any]]] = [
            (episode_store.agents_role(call), call) for call in step.llm_calls
        ]
        if by_model:
            if live.conversation is not None:
                live.conversation.last_call = None
            outcome = live.env.step(step.text)  # an LLM human model's endpoint failing raises here: nothing is stored
            if live.conversation is not None and live.conversation.last_call is not None:
                calls.append(("answerer", live.conversation.last_call))
            actor = live.options.answerer
            turn = completed_turn(step.episode_row_id, step.text, index, outcome, actor=actor, llm_calls=calls)
            return _with_reply(turn, step.request)
        with CaptureQuestion(live.env) as capture:
            outcome = live.env.step(step.text)
        observing = deferring_observer(live.env)
        posed = observing is not None and observing.take_posed()  # an open world's action, for the volunteer
        if capture.asked is None and not posed:  # not a question, or one the world refused itself
            turn = completed_turn(step.episode_row_id, step.text, index, outcome, actor="env", llm_calls=calls)
            return _with_reply(turn, step.request)
        timeout = getattr(live.options, "answer_timeout_s", None)
        model_after = (
            utcnow() + timedelta(seconds=timeout)
            if live.options.answerer == "volunteer_then_model" and timeout
            else None
        )
        question = question_store.NewQuestion(
            episode_id=step.episode_row_id,
            index=index,
            text=step.text,
            briefing=outcome[4]["privileged"],
            model_after=model_after,
            kind="action" if posed else "question",
            sticky=observing is not None,
            llm_calls=step.llm_calls,
            reply=Reply(step.request, 202) if step.request is not None else None,
        )
        return _Asked(question, DeferredAsk(index, outcome, capture.model))

    def _store_taken(
        self, session: Session, taken: list[tuple[int, CompletedTurn | _Asked]], holding: Holding
    ) -> list[StepResult | PendingQuestion | Exception]:
        """Commit the turns and questions taken (by episode id) together: each one's outcome. If they cannot be stored
        together, each is stored on its own (one that fails alone fails alone)."""
        if not taken:
            return []
        turns = [item.write for _, item in taken if isinstance(item, CompletedTurn)]
        questions = [item.question for _, item in taken if isinstance(item, _Asked)]
        try:
            question_ids = iter(question_store.add_steps(session, turns, questions))
        except Exception as error:
            if len(taken) > 1:
                return [outcome for item in taken for outcome in self._store_taken(session, [item], holding)]
            episode_row_id = taken[0][0]
            self._discard_world(session, episode_row_id, holding.locked[episode_row_id])
            return [StaleWorld() if episode_store.is_turn_taken(error) else error]
        outcomes: list[StepResult | PendingQuestion | Exception] = []
        for episode_row_id, item in taken:
            live = holding.locked[episode_row_id]
            if isinstance(item, _Asked):
                live.deferred = item.deferred
                outcomes.append(PendingQuestion(episode_row_id, item.question.index, next(question_ids)))
            else:
                outcomes.append(item.result)
                holding.stepped(episode_row_id, self._stepped(episode_row_id, live, item))
        return outcomes


def _with_reply(turn: CompletedTurn, request: RequestKey | None) -> CompletedTurn:
    """The turn, to be stored with its step's reply (200, the step result) if the step came with a key."""
    if request is None:
        return turn
    return replace(turn, write=replace(turn.write, reply=Reply(request, 200, turn.result.model_dump_json())))
