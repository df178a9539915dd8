"""The live worlds: running episodes kept in memory while they are played, rebuilt from the database when not.

A world that is not in memory (after a restart, a failed commit, or ``idle_s`` seconds without a turn) is rebuilt by
replaying the stored turns from the stored seed: worlds are deterministic, and the stored answers are replayed rather
than asked again.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING, Any, Protocol, Self, TypeVar

from sqlalchemy.orm import Session

from askloop import sim
from askloop.backend.core.config import IDLE_EPISODE_S
from askloop.backend.models import Episode
from askloop.backend.schemas.worlds import InvalidWorldError, OpenEpisodeCreate, WorldOptions
from askloop.backend.services.episode_errors import (
    AnswererFailedError,
    EpisodeFinishedError,
    EpisodeNotFoundError,
)
from askloop.backend.services.turn_records import CompletedTurn
from askloop.backend.services.worlds import options_for
from askloop.backend.store import episodes as episode_store
from askloop.backend.store.episodes import StoredEpisode
from askloop.sim.core import Answerer, AskingEnv, Transition, TurnLimit, classify, replaying
from askloop.sim.open_world import Observer, OpenWorld, replaying_observations

if TYPE_CHECKING:
    from askloop.agents.llm_human import HumanConversation

log = logging.getLogger("askloop")
MAX_REFS = 10_000
MAX_REBUILDS = 3
"""Rebuilds of a world behind the database (other processes took turns meanwhile) for one turn, at most."""
Result = TypeVar("Result")
Pacing = Callable[[], object]
"""What a step's response waits for once the turn is stored (a realtime 3D view playing its motion)."""


class StaleWorld(Exception):
    """The world in memory is behind the database."""


@dataclass
class DeferredAsk:
    """An ``ask:`` turn the world has taken whose answer is still to come."""

    index: int
    outcome: Transition
    model: Callable[[], str]
    """The human model's answer to it."""


class CaptureQuestion:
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


class DeferringObserver:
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


def deferring_observer(env: TurnLimit) -> DeferringObserver | None:
    world = env.world
    return world.observer if isinstance(world, OpenWorld) and isinstance(world.observer, DeferringObserver) else None


class EpisodeObserver(Protocol):
    """Something that follows live episodes, such as the 3D viewer of the arm.

    Its calls come after the turn is stored; an error in one is logged and the step still
    succeeds. ``stepped`` is called in turn order while the episode's lock is held, so it must
    be quick: what the response should wait for, it returns as a ``Pacing``.
    """

    def started(self, episode_row_id: int, env: TurnLimit, options: Any) -> None: ...

    def stepped(self, episode_row_id: int, info: dict[str, Any]) -> Pacing | None: ...

    def finished(self, episode_row_id: int) -> None: ...


@dataclass(eq=False)
class LiveEpisode:
    """A running episode in memory: its world (None until rebuilt from the database) and the lock its turns take."""

    env: TurnLimit | None = None
    options: WorldOptions | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)
    used: float = field(default_factory=time.monotonic)
    retired: bool = False
    """Dropped from memory (finished, idle, or its world moved on without the turn being stored): ask again."""
    deferred: DeferredAsk | None = None
    """The pending question's turn, when a volunteer answers and the world has taken it."""
    conversation: HumanConversation | None = None
    """The LLM human model's conversation with this episode (``"answerer": "llm_model"``)."""


class Holding:
    """The episodes' locks that one call takes, in the order of their ids (no two threads then each wait for a lock the
    other holds), all released when it ends; then what the responses wait for (``Pacing``)."""

    def __init__(self) -> None:
        self.locked: dict[int, LiveEpisode] = {}
        self._pacing: list[tuple[int, Pacing]] = []

    @staticmethod
    def in_episode_order(episode_ids: Sequence[int]) -> list[int]:
        """The positions of these items, in the order their episodes' locks are taken (an episode's own in order)."""
        return sorted(range(len(episode_ids)), key=episode_ids.__getitem__)

    def stepped(self, episode_row_id: int, pacing: list[Pacing | None]) -> None:
        self._pacing += [(episode_row_id, wait) for wait in pacing if wait is not None]

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        for live in self.locked.values():
            live.lock.release()
        for episode_row_id, wait in self._pacing:
            after_stored(episode_row_id, wait)


class LiveWorlds:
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
                raise EpisodeNotFoundError.named(public_id)
            self._remember(public_id, ref)
        if owner_key_id is not None and ref.owner_key_id != owner_key_id:
            raise EpisodeNotFoundError.named(public_id)
        return ref.id

    def _remember(self, public_id: str, ref: episode_store.EpisodeRef) -> None:
        """A public id's row and owner never change: remembered for good (the latest ``MAX_REFS``)."""
        with self._guard:
            self._refs[public_id] = ref
            while len(self._refs) > MAX_REFS:
                self._refs.popitem(last=False)

    def is_quick(self, public_id: str, text: str) -> bool:
        """Whether this turn is sure to be quick, by what is in memory, in a live episode: a thought; an action in a
        world without motion to simulate (the arm's is slow, and its 3D view paces its response); a question that no
        LLM answers. Quick turns that come together are taken together."""
        with self._guard:
            ref = self._refs.get(public_id)
            live = self._live.get(ref.id) if ref is not None else None
        if live is None or live.env is None or live.options is None:
            return False
        kind = classify(text)[0]
        if kind == "act":
            return live.options.env != "arm"
        return kind == "think" or live.options.answerer != "llm_model"

    def get(self, session: Session, episode_row_id: int, *, motion: bool = False) -> Episode:
        """The episode with every turn in order (the arm's motion blobs only if ``motion``)."""
        episode = episode_store.read_episode(session, episode_row_id, motion=motion)
        if episode is None:
            raise EpisodeNotFoundError()
        return episode

    def _acquire(self, session: Session, episode_row_id: int) -> LiveEpisode:
        """The running episode's slot with its lock taken, its world in memory (rebuilt from the database if need be)."""
        while True:
            live = self._live_episode(session, episode_row_id)
            live.lock.acquire()
            if live.retired:  # finished, evicted or broken while we waited: ask the database again
                live.lock.release()
                continue
            if live.env is None:
                try:
                    live.env, live.options, live.conversation = self._restore(session, episode_row_id)
                except BaseException:
                    self._discard_world(session, episode_row_id, live)
                    live.lock.release()
                    raise
            return live

    def _live_episode(self, session: Session, episode_row_id: int) -> LiveEpisode:
        """The episode's slot, made (without its world) if the episode exists and is running."""
        with self._guard:
            live = self._live.get(episode_row_id)
            if live is not None:
                live.used = time.monotonic()
                self._live.move_to_end(episode_row_id)
                return live
        state = episode_store.episode_state(session, episode_row_id)
        if state is None:
            raise EpisodeNotFoundError()
        status, outcome = state
        if status != "running":
            raise EpisodeFinishedError(outcome)
        with self._guard:
            live = self._live.get(episode_row_id)
            if live is None:
                live = self._live[episode_row_id] = LiveEpisode()
            return live

    def _restore(
        self, session: Session, episode_row_id: int
    ) -> tuple[TurnLimit, WorldOptions, HumanConversation | None]:
        """Rebuild a live world by replaying its stored turns (the stored answers, not asked again)."""
        stored = episode_store.read_stored(session, episode_row_id)
        if stored is None:
            raise EpisodeNotFoundError()
        if not stored.running:
            raise EpisodeFinishedError(stored.outcome)
        options = stored_options(stored)
        answers = [t.reply for t in stored.turns if t.kind == "ask" and t.actor != "env"]
        conversation = new_conversation(options)
        answerer = (
            failing_clearly(conversation.replaying(answers))
            if conversation is not None
            else replaying(answers, sim.spec(stored.env).default_answerer())
        )
        seen = [stored.observation] + [t.reply for t in stored.turns if t.kind == "act"]
        env, _, _ = start_world(options, stored.seed, answerer=answerer, observer=DeferringObserver(seen))
        for turn in stored.turns:
            env.step(turn.text)
        return env, options, conversation

    def _discard_world(self, session: Session, episode_row_id: int, live: LiveEpisode) -> None:
        """A turn failed: nothing of it is stored, and the world, which may have moved on, is not used again."""
        session.rollback()
        self._retire(episode_row_id, live)

    def _stepped(self, episode_row_id: int, live: LiveEpisode, turn: CompletedTurn) -> list[Pacing | None]:
        """A turn is stored (its episode's lock held): the observers are told, and an episode it ends is retired.
        Returns what the response waits for."""
        if turn.result.done:
            self._retire(episode_row_id, live)
        stepped = [partial(observer.stepped, episode_row_id, turn.info) for observer in self.observers]
        pacing = [after_stored(episode_row_id, call) for call in stepped]
        if turn.result.done:
            self._notify(episode_row_id, lambda observer: observer.finished(episode_row_id))
        return pacing

    def _notify(self, episode_row_id: int, call: Callable[[EpisodeObserver], object]) -> None:
        for observer in self.observers:
            after_stored(episode_row_id, partial(call, observer))

    def _retire(self, episode_row_id: int, live: LiveEpisode) -> None:
        live.retired = True
        with self._guard:
            if self._live.get(episode_row_id) is live:
                del self._live[episode_row_id]

    def evict_idle(self) -> None:
        """Drop the worlds of episodes that have had no turn for ``idle_s`` seconds."""
        now = time.monotonic()
        with self._guard:
            while self._live:
                episode_row_id, live = next(iter(self._live.items()))  # the least recently used
                if now - live.used <= self.idle_s:
                    return
                if live.lock.acquire(blocking=False):
                    live.retired = True
                    live.lock.release()
                    del self._live[episode_row_id]
                else:  # a long turn is being taken: it is not idle
                    live.used = now
                    self._live.move_to_end(episode_row_id)


def answered_by_model(live: LiveEpisode) -> bool:
    """Whether the human model answers the episode's questions (no volunteer: a question never waits)."""
    return live.options is not None and live.options.answerer in ("model", "llm_model")


def after_stored(episode_row_id: int, call: Callable[[], Result]) -> Result | None:
    """Run what follows a stored turn; its failure is logged, since the turn is stored whatever it does."""
    try:
        return call()
    except Exception:
        log.exception("episode %s: an observer failed after the turn was stored", episode_row_id)
        return None


def stored_options(stored: StoredEpisode) -> WorldOptions:
    """The options a stored episode's world was built from."""
    return options_for(stored.env, stored.config, stored.answerer)


def new_conversation(options: WorldOptions) -> HumanConversation | None:
    """A new conversation of the episode's LLM human model, if it has one."""
    human = options.human_model()
    return None if human is None else human.conversation()


def failing_clearly(answerer: Answerer) -> Answerer:
    """The LLM human model's ``answerer``, its endpoint's failure raised as ``AnswererFailedError``."""
    from askloop.agents.llm_calls import LLMCallError  # loaded already, with the model (not on every start)

    def answer(question: str, facts: str) -> str:
        try:
            return answerer(question, facts)
        except LLMCallError as error:
            log.warning("the LLM human model's endpoint failed: %s", error)
            raise AnswererFailedError() from error

    return answer


def start_world(
    options: WorldOptions, seed: int, answerer: Answerer | None = None, observer: Observer | None = None
) -> tuple[TurnLimit, str, dict[str, Any]]:
    """The world built and reset; an open world observes through ``observer``."""
    try:
        env = options.make_env(answerer, **({"observer": observer} if isinstance(options, OpenEpisodeCreate) else {}))
        observation, info = env.reset(seed=seed)
    except ValueError as error:
        raise InvalidWorldError(str(error)) from None
    return env, observation, info
