"""Episodes: create one, take a turn, read them back. REST and the CLI both go through here.

Live worlds are kept in memory while they are played. A world that is not (after a restart, a
failed commit, or ``idle_s`` seconds without a turn) is rebuilt by replaying the stored turns
from the stored seed: worlds are deterministic, and the stored answers are replayed rather than
asked again. The SQL is in ``store``.
"""

from __future__ import annotations

import json
import logging
import random
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import datetime, timedelta
from functools import partial
from typing import TYPE_CHECKING, Any, Literal, Protocol, Self, TypeVar

from pydantic import BaseModel
from sqlalchemy import Connection
from sqlalchemy.orm import Session

from askloop import sim
from askloop.backend.core.config import IDLE_EPISODE_S
from askloop.backend.models import Episode, utcnow
from askloop.backend.schemas import EpisodeCreated, StepResult
from askloop.backend.services import photos
from askloop.backend.store import episodes as episode_store
from askloop.backend.store import questions as question_store
from askloop.backend.store.episodes import CallLike, StoredEpisode, TurnRow
from askloop.backend.worlds import InvalidWorldError, OpenEpisodeCreate, WorldOptions, options_for
from askloop.sim.core import Answerer, AskingEnv, classify, replaying
from askloop.sim.open_world import BRIEFING, Observer, OpenWorld, replaying_observations
from askloop.sim.registry import TurnLimit

if TYPE_CHECKING:
    from askloop.agents.llm_human import HumanConversation

log = logging.getLogger("askloop")
MAX_REFS = 10_000
MAX_REBUILDS = 3
"""Rebuilds of a world behind the database (other processes took turns meanwhile) for one turn, at most."""
SERVER_SEEDS = 2**53
"""A seed the server chooses is one of these: too many to find the one behind an episode by trying them, and each
one exact as a JSON number in any client (a JavaScript number holds integers up to 2**53)."""
Result = TypeVar("Result")
Pacing = Callable[[], object]
"""What a step's response waits for once the turn is stored (a realtime 3D view playing its motion)."""
LLMCalls = Sequence[CallLike | Mapping[str, Any]]
"""The agent's model calls behind a turn (``CallRecord``s, or their ``as_dict()``), stored with it."""


class EpisodeNotFoundError(LookupError):
    def __init__(self, episode_id: int | str) -> None:
        super().__init__(f"episode {episode_id} does not exist" if isinstance(episode_id, str) else "no such episode")


class AnswererFailedError(RuntimeError):
    """The LLM human model's endpoint failed for good (after the client's retries): nothing was stored."""

    def __init__(self, error: Exception) -> None:
        super().__init__(f"the LLM human model's endpoint failed, so the turn was not stored; send it again ({error})")


class EpisodeFinishedError(RuntimeError):
    def __init__(self, episode_id: int, outcome: str | None) -> None:
        super().__init__(f"the episode is finished ({outcome}); start a new episode")


class QuestionPendingError(RuntimeError):
    def __init__(self, episode_id: int, question_id: int) -> None:
        super().__init__(
            f"the episode is waiting for the answer to question {question_id} "
            f"(GET /api/questions/{question_id}); its next step comes after that"
        )
        self.question_id = question_id


@dataclass(frozen=True)
class PendingQuestion:
    """An ``ask:`` turn stored as a question: the turn ``index`` is completed when its answer arrives."""

    episode_id: int
    index: int
    question_id: int


@dataclass(frozen=True)
class Reply:
    """Who answers a pending question: a volunteer with ``text``, or the human model (``text`` None)."""

    actor: Literal["volunteer", "model"]
    text: str | None = None
    volunteer: str | None = None
    """The volunteer's anonymous id."""
    photo: bool = False
    """Open world: a photo comes with the observation (the claim stores it)."""
    ending: bool | None = None
    """Open world: the volunteer ends the episode with this reply, saying whether the task was done."""


Answered = tuple[question_store.QuestionRow, BaseModel]
"""A pending question and what its answer delivers (a step result, or an open world's ``EpisodeCreated``)."""
Claim = Callable[[Connection, Sequence[Answered]], Sequence[bool]]
"""Marks questions answered in the transaction that stores their turns (or an open world's first observation); says
which were claimed (the others were answered already)."""

ENDINGS = {
    True: "The volunteer ended the episode: the task is done.",
    False: "The volunteer ended the episode: the task is not done.",
}

TurnOutcome = tuple[str, float, bool, bool, dict[str, Any]]


class _StaleWorld(Exception):
    """The world in memory is behind the database."""


@dataclass(frozen=True)
class Step:
    """An agent's turn to take: its episode's row id, its text, and the model calls behind it."""

    episode_id: int
    text: str
    llm_calls: LLMCalls = ()
    rebuilds: int = 0
    """How many times its world was rebuilt for it (other processes had taken turns)."""


@dataclass(frozen=True)
class _CompletedTurn:
    """A turn to store (a step's, or a pending question's completed by its reply): its result and its row."""

    result: StepResult
    write: episode_store.TurnWrite
    info: dict[str, Any]


@dataclass(frozen=True)
class _Asked:
    """A turn that poses a question to a volunteer: the question to store, and the turn awaiting its answer."""

    question: question_store.NewQuestion
    deferred: _DeferredAsk


@dataclass
class _DeferredAsk:
    """An ``ask:`` turn the world has taken whose answer is still to come."""

    index: int
    outcome: TurnOutcome
    model: Callable[[], str]
    """The human model's answer to it."""


class _CaptureQuestion:
    """Stands in for the answerer during one step: notes that a question reached it, and how the model would be asked."""

    def __init__(self, env: TurnLimit) -> None:
        assert isinstance(env.env, AskingEnv)
        self.env = env.env
        self.original = env.env.answerer
        self.asked: tuple[str, str] | None = None

    def __call__(self, question: str, facts: str) -> str:
        self.asked = (question, facts)
        return ""

    def __enter__(self) -> Self:
        self.env.answerer = self
        return self

    def __exit__(self, *_exc: object) -> None:
        self.env.answerer = self.original

    def model(self) -> str:
        assert self.asked is not None
        return self.original(*self.asked)


class _DeferringObserver:
    """The open world's observer in the service: stored observations are replayed, and a new action is only noted;
    its observation is the volunteer's, stored when it comes (as a question's answer is)."""

    def __init__(self, stored: list[str] | None = None) -> None:
        self.observe: Observer = replaying_observations(stored or [], self._defer)
        self.posed = False

    def __call__(self, action: str | None) -> str:
        return self.observe(action)

    def _defer(self, action: str | None) -> str:
        self.posed = True
        return ""

    def take_posed(self) -> bool:
        """Whether an observation was asked for since the last call."""
        posed, self.posed = self.posed, False
        return posed


def _deferring_observer(env: TurnLimit) -> _DeferringObserver | None:
    world = env.world
    return world.observer if isinstance(world, OpenWorld) and isinstance(world.observer, _DeferringObserver) else None


class EpisodeObserver(Protocol):
    """Something that follows live episodes, such as the 3D viewer of the arm.

    Its calls come after the turn is stored; an error in one is logged and the step still
    succeeds. ``stepped`` is called in turn order while the episode's lock is held, so it must
    be quick: what the response should wait for, it returns as a ``Pacing``.
    """

    def started(self, episode_id: int, env: TurnLimit, options: Any) -> None: ...

    def stepped(self, episode_id: int, info: dict[str, Any]) -> Pacing | None: ...

    def finished(self, episode_id: int) -> None: ...


@dataclass(eq=False)
class LiveEpisode:
    """A running episode in memory: its world (None until rebuilt from the database) and the lock its turns take."""

    env: TurnLimit | None = None
    options: WorldOptions | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)
    used: float = field(default_factory=time.monotonic)
    retired: bool = False
    """Dropped from memory (finished, idle, or its world moved on without the turn being stored): ask again."""
    deferred: _DeferredAsk | None = None
    """The pending question's turn, when a volunteer answers and the world has taken it."""
    conversation: HumanConversation | None = None
    """The LLM human model's conversation with this episode (``"answerer": "llm_model"``)."""


class EpisodeService:
    """Owns the live worlds; every method takes the database session it should use.

    A running episode without a turn for ``idle_s`` seconds is dropped from memory (on the next
    create or step of any episode) and rebuilt from the database on its next turn.
    """

    def __init__(
        self, observers: list[EpisodeObserver] | None = None, *, idle_s: float = IDLE_EPISODE_S, shared: bool = False
    ) -> None:
        """``shared``: other server processes may take turns of the same episodes (PostgreSQL), so a world in memory is
        checked against the stored turns before each turn."""
        self.shared = shared
        self._live: OrderedDict[int, LiveEpisode] = OrderedDict()  # least recently used first
        self._guard = threading.Lock()  # the dict only; never held while a world is built or stepped
        self._refs: OrderedDict[str, episode_store.EpisodeRef] = OrderedDict()  # public id to row, most recent last
        self.observers = observers or []
        self.idle_s = idle_s

    @property
    def live_count(self) -> int:
        """Episodes whose slot is in memory (for tests and operators)."""
        with self._guard:
            return len(self._live)

    def resolve(self, session: Session, public_id: str, owner_key_id: int | None = None) -> int:
        """The row id of the episode with this public id, if ``owner_key_id`` (an evaluator's key) owns it.

        Another evaluator's episode is "not found", like one that does not exist.
        """
        with self._guard:
            ref = self._refs.get(public_id)
        if ref is None:
            ref = episode_store.episode_ref(session, public_id)
            if ref is None:
                raise EpisodeNotFoundError(public_id)
            with self._guard:  # a public id's row and owner never change: remembered for good (the latest few)
                self._refs[public_id] = ref
                while len(self._refs) > MAX_REFS:
                    self._refs.popitem(last=False)
        if owner_key_id is not None and ref.owner_key_id != owner_key_id:
            raise EpisodeNotFoundError(public_id)
        return ref.id

    def quick(self, public_id: str, text: str) -> bool:
        """Whether this turn is sure to be quick, by what is in memory: a thought or a question (nothing simulated) in
        a live episode whose questions no LLM answers. Quick turns that come together are taken together."""
        with self._guard:
            ref = self._refs.get(public_id)
            live = self._live.get(ref.id) if ref is not None else None
        if live is None or live.env is None or live.options is None or live.options.answerer == "llm_model":
            return False
        return classify(text)[0] in ("think", "ask")

    def create(
        self,
        session: Session,
        options: WorldOptions,
        *,
        run_id: str | None = None,
        owner_key_id: int | None = None,
        with_it: Callable[[Session, Episode], None] | None = None,
    ) -> tuple[Episode, dict[str, Any]]:
        """Build the world, store the episode (as one of run ``run_id``'s, owned by the evaluator key ``owner_key_id``
        if given, committed with what ``with_it`` writes), and return it with the first step's info.

        An open episode's first observation is a volunteer's: it is stored as a pending ``look`` (index -1).
        """
        self.evict_idle()
        seed = options.seed if options.seed is not None else random.SystemRandom().randrange(SERVER_SEEDS)
        conversation = _conversation(options)
        env, observation, info = _start(
            options,
            seed,
            answerer=_failing_clearly(conversation) if conversation else None,
            observer=_DeferringObserver(),
        )
        try:
            json.dumps([options.settings(), options.agent_config], allow_nan=False)
        except ValueError:
            raise InvalidWorldError("the request holds NaN or infinite numbers, which cannot be stored") from None
        episode = episode_store.add_episode(
            session,
            Episode(
                env=options.env,
                seed=seed,
                seed_chosen=options.seed is not None,
                owner_key_id=owner_key_id,
                task=env.world.task,
                observation=observation,
                config=options.settings(),
                public_settings=options.public_settings(),
                answerer=options.answerer,
                agent=options.agent,
                agent_config=options.agent_config,
                task_type=_task_type(env),
                run_id=run_id,
            ),
            with_it=with_it,
        )
        if (looking := _deferring_observer(env)) is not None and looking.take_posed():
            look = question_store.NewQuestion(episode.id, -1, "", BRIEFING, None, kind="look", sticky=True)
            question_store.add_steps(session, [], [look])
        with self._guard:
            self._live[episode.id] = LiveEpisode(env, options, conversation=conversation)
        self._notify(episode.id, lambda observer: observer.started(episode.id, env, options))
        return episode, info

    def step(self, session: Session, episode_id: int, text: str, *, llm_calls: LLMCalls = ()) -> StepResult:
        """Take one turn and commit it before returning it (episodes answered by the human model)."""
        result = self.take(session, episode_id, text, llm_calls=llm_calls)
        if isinstance(result, PendingQuestion):
            raise QuestionPendingError(episode_id, result.question_id)
        return result

    def take(
        self, session: Session, episode_id: int, text: str, *, llm_calls: LLMCalls = ()
    ) -> StepResult | PendingQuestion:
        """Take one turn and commit it; a volunteer's question is committed as pending and returned as such."""
        (taken,) = self.take_all(session, [Step(episode_id, text, llm_calls)])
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
        with _Holding() as holding:
            for position in holding.in_episode_order([step.episode_id for step in steps]):
                episode_id = steps[position].episode_id
                if episode_id in holding.locked:
                    again.append(position)
                    continue
                try:
                    holding.locked[episode_id] = self._acquire(session, episode_id)
                except Exception as error:
                    outcomes[position] = error
            states = self._turn_states(session, holding.locked)
            taken: list[tuple[int, _CompletedTurn | _Asked]] = []
            for position in holding.in_episode_order([step.episode_id for step in steps]):
                step = steps[position]
                if position in outcomes or position in again:
                    continue
                live = holding.locked[step.episode_id]
                try:
                    taken.append((position, self._take_turn(live, step, states.get(step.episode_id))))
                except _StaleWorld:
                    if step.rebuilds >= MAX_REBUILDS:
                        outcomes[position] = _unreachable(step.episode_id)
                    else:
                        stale.add(position)
                except QuestionPendingError as error:
                    outcomes[position] = error  # nothing was taken
                except Exception as error:
                    self._broken(session, step.episode_id, live)
                    outcomes[position] = error
            stored = self._store_taken(session, [(steps[p].episode_id, item) for p, item in taken], holding)
            outcomes.update(zip((position for position, _ in taken), stored, strict=True))
        if later := sorted({*again, *stale}):
            retried = [replace(steps[p], rebuilds=steps[p].rebuilds + (p in stale)) for p in later]
            outcomes.update(zip(later, self.take_all(session, retried), strict=True))
        return [outcomes[position] for position in range(len(steps))]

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
        with _Holding() as holding:
            completed: list[tuple[int, _CompletedTurn]] = []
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
                episode_id = answers[position][0].episode_id
                if isinstance(outcomes[position], StepResult):
                    holding.stepped(episode_id, self._stepped(episode_id, holding.locked[episode_id], turn))
                else:  # answered elsewhere meanwhile, or not stored: this world took a turn that is not stored
                    self._retire(episode_id, holding.locked[episode_id])
        for position, (question, reply) in enumerate(answers):
            if question.kind == "look":
                try:
                    outcomes[position] = self._answer_look(session, question, reply, claim)
                except Exception as error:
                    outcomes[position] = error
        return outcomes

    def _store_answered(
        self, session: Session, completed: list[tuple[question_store.QuestionRow, _CompletedTurn]], claim: Claim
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

    def finish(self, session: Session, episode_id: int, outcome: str) -> None:
        """End a running episode with ``outcome`` between turns (an open world's volunteer saying it is over).

        Raises ``QuestionPendingError`` if a turn waits for its reply: that reply ends it instead."""
        self.evict_idle()
        live = self._acquire(session, episode_id)
        try:
            if (waiting := question_store.pending_question_id(session, episode_id)) is not None:
                raise QuestionPendingError(episode_id, waiting)
            episode_store.close_episode(session, episode_id, outcome)
        except QuestionPendingError:
            raise
        except BaseException:
            self._broken(session, episode_id, live)
            raise
        else:
            self._retire(episode_id, live)
        finally:
            live.lock.release()
        self._notify(episode_id, lambda observer: observer.finished(episode_id))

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

    def _acquire(self, session: Session, episode_id: int) -> LiveEpisode:
        """The running episode's slot with its lock taken, its world in memory (rebuilt from the database if need be)."""
        while True:
            live = self._live_episode(session, episode_id)
            live.lock.acquire()
            if live.retired:  # finished, evicted or broken while we waited: ask the database again
                live.lock.release()
                continue
            if live.env is None:
                try:
                    live.env, live.options, live.conversation = self._restore(session, episode_id)
                except BaseException:
                    self._broken(session, episode_id, live)
                    live.lock.release()
                    raise
            return live

    def _broken(self, session: Session, episode_id: int, live: LiveEpisode) -> None:
        """A turn failed: nothing of it is stored, and the world, which may have moved on, is not used again."""
        session.rollback()
        self._retire(episode_id, live)

    def _complete(
        self, session: Session, question: question_store.QuestionRow, reply: Reply
    ) -> tuple[LiveEpisode, _CompletedTurn | None]:
        """The question's episode with its lock taken, and its turn completed by ``reply``, to be stored (None if it was
        answered meanwhile)."""
        for _ in range(MAX_REBUILDS + 1):
            live = self._acquire(session, question.episode_id)
            try:
                return live, self._completed_turn(session, question, reply, live)
            except _StaleWorld:
                live.lock.release()  # rebuilt from the database on the next pass
            except BaseException:
                self._broken(session, question.episode_id, live)
                live.lock.release()
                raise
        raise _unreachable(question.episode_id)

    def _stepped(self, episode_id: int, live: LiveEpisode, turn: _CompletedTurn) -> list[Pacing | None]:
        """A turn is stored (its episode's lock held): the observers are told, and an episode it ends is retired.
        Returns what the response waits for."""
        if turn.result.done:
            self._retire(episode_id, live)
        stepped = [partial(observer.stepped, episode_id, turn.info) for observer in self.observers]
        pacing = [_after_stored(episode_id, call) for call in stepped]
        if turn.result.done:
            self._notify(episode_id, lambda observer: observer.finished(episode_id))
        return pacing

    def _notify(self, episode_id: int, call: Callable[[EpisodeObserver], object]) -> None:
        for observer in self.observers:
            _after_stored(episode_id, partial(call, observer))

    def _retire(self, episode_id: int, live: LiveEpisode) -> None:
        live.retired = True
        with self._guard:
            if self._live.get(episode_id) is live:
                del self._live[episode_id]

    def evict_idle(self) -> None:
        """Drop the worlds of episodes that have had no turn for ``idle_s`` seconds."""
        now = time.monotonic()
        with self._guard:
            while self._live:
                episode_id, live = next(iter(self._live.items()))  # the least recently used
                if now - live.used <= self.idle_s:
                    return
                if live.lock.acquire(blocking=False):
                    live.retired = True
                    live.lock.release()
                    del self._live[episode_id]
                else:  # a long turn is being taken: it is not idle
                    live.used = now
                    self._live.move_to_end(episode_id)

    def _turn_states(self, session: Session, locked: dict[int, LiveEpisode]) -> dict[int, tuple[int | None, int]]:
        """The stored state (``question_store.turn_states``) of those of these episodes whose turns need it: those a
        volunteer answers (a question may wait), and all when other server processes take turns too."""
        needed = [i for i, live in locked.items() if self.shared or not _by_model(live)]
        return question_store.turn_states(session, needed) if needed else {}

    def _take_turn(
        self, live: LiveEpisode, step: Step, state: tuple[int | None, int] | None
    ) -> _CompletedTurn | _Asked:
        """The step taken by the world (its lock held): its turn or its question, to be stored."""
        assert live.env is not None and live.options is not None
        by_model = _by_model(live)
        if state is not None:
            waiting, stored = state
            if waiting is not None:
                raise QuestionPendingError(step.episode_id, waiting)
            # Another server process took turns meanwhile. One that answered the question this world asked needs no
            # rebuild: a world keeps nothing of a reply (it is only the turn's observation).
            if self.shared and live.env.turns != stored:
                self._retire(step.episode_id, live)
                raise _StaleWorld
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
            return self._turn(step.episode_id, step.text, index, outcome, actor=live.options.answerer, llm_calls=calls)
        with _CaptureQuestion(live.env) as capture:
            outcome = live.env.step(step.text)
        observing = _deferring_observer(live.env)
        posed = observing is not None and observing.take_posed()  # an open world's action, for the volunteer
        if capture.asked is None and not posed:  # not a question, or one the world refused itself
            return self._turn(step.episode_id, step.text, index, outcome, actor="env", llm_calls=calls)
        timeout = getattr(live.options, "answer_timeout_s", None)
        model_after = (
            utcnow() + timedelta(seconds=timeout)
            if live.options.answerer == "volunteer_then_model" and timeout
            else None
        )
        question = question_store.NewQuestion(
            episode_id=step.episode_id,
            index=index,
            text=step.text,
            briefing=outcome[4]["privileged"],
            model_after=model_after,
            kind="action" if posed else "question",
            sticky=observing is not None,
            llm_calls=step.llm_calls,
        )
        return _Asked(question, _DeferredAsk(index, outcome, capture.model))

    def _store_taken(
        self, session: Session, taken: list[tuple[int, _CompletedTurn | _Asked]], holding: _Holding
    ) -> list[StepResult | PendingQuestion | Exception]:
        """Commit the turns and questions taken (by episode id) together: each one's outcome. If they cannot be stored
        together, each is stored on its own (one that fails alone fails alone)."""
        if not taken:
            return []
        turns = [item.write for _, item in taken if isinstance(item, _CompletedTurn)]
        questions = [item.question for _, item in taken if isinstance(item, _Asked)]
        try:
            question_ids = iter(question_store.add_steps(session, turns, questions))
        except Exception as error:
            if len(taken) > 1:
                return [outcome for item in taken for outcome in self._store_taken(session, [item], holding)]
            episode_id = taken[0][0]
            self._broken(session, episode_id, holding.locked[episode_id])
            return [error]
        outcomes: list[StepResult | PendingQuestion | Exception] = []
        for episode_id, item in taken:
            live = holding.locked[episode_id]
            if isinstance(item, _Asked):
                live.deferred = item.deferred
                outcomes.append(PendingQuestion(episode_id, item.question.index, next(question_ids)))
            else:
                outcomes.append(item.result)
                holding.stepped(episode_id, self._stepped(episode_id, live, item))
        return outcomes

    def _completed_turn(
        self, session: Session, question: question_store.QuestionRow, reply: Reply, live: LiveEpisode
    ) -> _CompletedTurn | None:
        """The question's turn completed by ``reply``, to be stored; None if its turn is taken (answered meanwhile)."""
        assert live.env is not None
        deferred = live.deferred
        if deferred is None or deferred.index != question.index:  # rebuilt since it was asked: ask the world again
            if live.env.turns > question.index:  # rebuilt with the question's turn: answered meanwhile, if not pending
                stored = question_store.read_question(session, question.id)
                if stored is not None and stored.status == "pending":
                    raise _unreachable(question.episode_id)
                return None
            if live.env.turns != question.index:  # another server process took turns meanwhile
                self._retire(question.episode_id, live)
                raise _StaleWorld
            with _CaptureQuestion(live.env) as capture:
                outcome = live.env.step(question.text)
            if (observing := _deferring_observer(live.env)) is not None:
                observing.take_posed()
            deferred = _DeferredAsk(question.index, outcome, capture.model)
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
        return self._turn(
            question.episode_id,
            question.text,
            question.index,
            (text, reward, terminated, truncated, info),
            actor=reply.actor,
            volunteer=reply.volunteer,
            asked_at=question.created_at,
            photo=photo,
        )

    @staticmethod
    def _turn(
        episode_id: int,
        text: str,
        index: int,
        outcome: TurnOutcome,
        *,
        actor: str,
        volunteer: str | None = None,
        asked_at: datetime | None = None,
        photo: str | None = None,
        llm_calls: Sequence[tuple[episode_store.Role, CallLike | Mapping[str, Any]]] = (),
    ) -> _CompletedTurn:
        """The turn's step result and its row (with the episode's outcome if it ends it)."""
        created = asked_at or utcnow()
        observation, reward, terminated, truncated, info = outcome
        motion = info.get("motion")
        result = StepResult(
            index=index,
            kind=info["kind"],
            observation=observation,
            actor=actor if info["actor"] == "answerer" else "env",
            reward=reward,
            done=terminated or truncated,
            terminated=terminated,
            truncated=truncated,
            won=bool(info.get("won")),
            admissible_commands=info.get("admissible_commands", []),
            photo=photo,
        )
        row = TurnRow(
            episode_id=episode_id,
            index=index,
            kind=result.kind,
            text=text,
            reply=observation,
            actor=result.actor,
            reward=reward,
            motion=_encode_motion(motion) if motion is not None else None,
            created_at=created,
            replied_at=utcnow(),
            volunteer=volunteer if result.actor == "volunteer" else None,
            facts=info.get("privileged") if result.kind == "ask" else None,
        )
        ending = ("won" if result.won else "truncated" if truncated else "lost") if result.done else None
        write = episode_store.TurnWrite(row, ending, episode_store.llm_call_rows(episode_id, index, llm_calls))
        return _CompletedTurn(result, write, info)

    def _live_episode(self, session: Session, episode_id: int) -> LiveEpisode:
        """The episode's slot, made (without its world) if the episode exists and is running."""
        with self._guard:
            live = self._live.get(episode_id)
            if live is not None:
                live.used = time.monotonic()
                self._live.move_to_end(episode_id)
                return live
        state = episode_store.episode_state(session, episode_id)
        if state is None:
            raise EpisodeNotFoundError(episode_id)
        status, outcome = state
        if status != "running":
            raise EpisodeFinishedError(episode_id, outcome)
        with self._guard:
            live = self._live.get(episode_id)
            if live is None:
                live = self._live[episode_id] = LiveEpisode()
            return live

    def _restore(self, session: Session, episode_id: int) -> tuple[TurnLimit, WorldOptions, HumanConversation | None]:
        """Rebuild a live world by replaying its stored turns (the stored answers, not asked again)."""
        stored = episode_store.read_stored(session, episode_id)
        if stored is None:
            raise EpisodeNotFoundError(episode_id)
        if not stored.running:
            raise EpisodeFinishedError(episode_id, stored.outcome)
        options = stored_options(stored)
        answers = [t.reply for t in stored.turns if t.kind == "ask" and t.actor != "env"]
        conversation = _conversation(options)
        answerer = (
            _failing_clearly(conversation.replaying(answers))
            if conversation is not None
            else replaying(answers, sim.spec(stored.env).default_answerer())
        )
        seen = [stored.observation] + [t.reply for t in stored.turns if t.kind == "act"]
        env, _, _ = _start(options, stored.seed, answerer=answerer, observer=_DeferringObserver(seen))
        for turn in stored.turns:
            env.step(turn.text)
        return env, options, conversation

    def get(self, session: Session, episode_id: int, *, motion: bool = False) -> Episode:
        """The episode with every turn in order (the arm's motion blobs only if ``motion``)."""
        episode = episode_store.read_episode(session, episode_id, motion=motion)
        if episode is None:
            raise EpisodeNotFoundError(episode_id)
        return episode

    def page(
        self,
        session: Session,
        *,
        env: str | None,
        status: str | None,
        limit: int,
        offset: int,
        agent: str | None = None,
        run_id: str | None = None,
        owner_key_id: int | None = None,
    ) -> tuple[list[Episode], int]:
        return episode_store.page_episodes(
            session,
            env=env,
            status=status,
            agent=agent,
            run_id=run_id,
            owner_key_id=owner_key_id,
            limit=limit,
            offset=offset,
        )


class _Holding:
    """The episodes' locks that one call takes, in the order of their ids (no two threads then each wait for a lock the
    other holds), all released when it ends; then what the responses wait for (``Pacing``)."""

    def __init__(self) -> None:
        self.locked: dict[int, LiveEpisode] = {}
        self._pacing: list[tuple[int, Pacing]] = []

    @staticmethod
    def in_episode_order(episode_ids: Sequence[int]) -> list[int]:
        """The positions of these items, in the order their episodes' locks are taken (an episode's own in order)."""
        return sorted(range(len(episode_ids)), key=episode_ids.__getitem__)

    def stepped(self, episode_id: int, pacing: list[Pacing | None]) -> None:
        self._pacing += [(episode_id, wait) for wait in pacing if wait is not None]

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        for live in self.locked.values():
            live.lock.release()
        for episode_id, wait in self._pacing:
            _after_stored(episode_id, wait)


def _unreachable(episode_id: int) -> RuntimeError:
    """Rebuilt from its stored turns, the episode's world is still not where the turn was taken."""
    return RuntimeError(f"episode {episode_id}: its stored turns do not lead to this turn")


def _by_model(live: LiveEpisode) -> bool:
    """Whether the human model answers the episode's questions (no volunteer: a question never waits)."""
    return live.options is not None and live.options.answerer in ("model", "llm_model")


def _after_stored(episode_id: int, call: Callable[[], Result]) -> Result | None:
    """Run what follows a stored turn; its failure is logged, since the turn is stored whatever it does."""
    try:
        return call()
    except Exception:
        log.exception("episode %s: an observer failed after the turn was stored", episode_id)
        return None


def stored_options(stored: StoredEpisode) -> WorldOptions:
    """The options a stored episode's world was built from."""
    return options_for(stored.env, stored.config, stored.answerer)


def _conversation(options: WorldOptions) -> HumanConversation | None:
    """A new conversation of the episode's LLM human model, if it has one."""
    human = options.human_model()
    return None if human is None else human.conversation()


def _failing_clearly(answerer: Answerer) -> Answerer:
    """The LLM human model's ``answerer``, its endpoint's failure raised as ``AnswererFailedError``."""
    from askloop.agents.llm_client import LLMCallError  # loaded already, with the model (not on every start)

    def answer(question: str, facts: str) -> str:
        try:
            return answerer(question, facts)
        except LLMCallError as error:
            raise AnswererFailedError(error) from error

    return answer


def _task_type(env: TurnLimit) -> str | None:
    """The household task's ALFWorld type (the first task's, in Multiround); None for the arm."""
    goal = getattr(env.world, "goal", None)
    return getattr(goal, "type", None)


def _start(
    options: WorldOptions, seed: int, answerer: Answerer | None = None, observer: Observer | None = None
) -> tuple[TurnLimit, str, dict[str, Any]]:
    """The world built and reset; an open world observes through ``observer``."""
    try:
        env = options.make_env(answerer, **({"observer": observer} if isinstance(options, OpenEpisodeCreate) else {}))
        observation, info = env.reset(seed=seed)
    except ValueError as error:
        raise InvalidWorldError(str(error)) from None
    return env, observation, info


def _encode_motion(motion: Any) -> bytes:
    from askloop.sim.arm.motion import encode

    return encode(motion)
