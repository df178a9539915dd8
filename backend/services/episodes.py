"""Episodes: create one, take a turn, read them back. REST and the CLI both go through here.

Live worlds are kept in memory. A world that is not (after a restart, or after a failed commit)
is rebuilt by replaying the stored turns from the stored seed: worlds are deterministic, and
the stored answers are replayed rather than asked again.
"""

from __future__ import annotations

import json
import random
import threading
from dataclasses import dataclass, field
from typing import Any, Protocol

from sqlalchemy import func, insert, select, update
from sqlalchemy.orm import Session, selectinload

from askloop.backend.models import Episode, Turn, utcnow
from askloop.backend.schemas import StepResult
from askloop.backend.worlds import ArmEpisodeCreate, HouseholdEpisodeCreate, InvalidWorldError, options_for
from askloop.sim.core import AskingEnv


class EpisodeNotFoundError(LookupError):
    def __init__(self, episode_id: int) -> None:
        super().__init__(f"episode {episode_id} does not exist")


class EpisodeFinishedError(RuntimeError):
    def __init__(self, episode: Episode) -> None:
        super().__init__(f"episode {episode.id} is finished ({episode.outcome}); start a new episode")


class EpisodeObserver(Protocol):
    """Something that follows live episodes, such as the 3D viewer of the arm."""

    def started(self, episode_id: int, env: AskingEnv, options: Any) -> None: ...

    def stepped(self, episode_id: int, info: dict[str, Any]) -> None: ...

    def finished(self, episode_id: int) -> None: ...


@dataclass
class LiveEpisode:
    env: AskingEnv
    options: HouseholdEpisodeCreate | ArmEpisodeCreate
    lock: threading.Lock = field(default_factory=threading.Lock)
    finished: bool = False
    broken: bool = False


class EpisodeService:
    """Owns the live worlds; every method takes the database session it should use."""

    def __init__(self, observers: list[EpisodeObserver] | None = None) -> None:
        self._live: dict[int, LiveEpisode] = {}
        self._guard = threading.Lock()
        self.observers = observers or []

    def create(self, session: Session, options: HouseholdEpisodeCreate | ArmEpisodeCreate) -> tuple[Episode, dict[str, Any]]:
        """Build the world, store the episode, and return it with the first step's info."""
        seed = options.seed if options.seed is not None else random.SystemRandom().randrange(2**31)
        env, observation, info = _start(options, seed)
        try:
            json.dumps(options.settings(), allow_nan=False)
        except ValueError:
            raise InvalidWorldError("the request holds NaN or infinite numbers, which cannot be stored") from None
        episode = Episode(
            env=options.env,
            seed=seed,
            task=env.world.task,
            observation=observation,
            config=options.settings(),
            answerer=options.answerer,
            agent=options.agent,
        )
        session.add(episode)
        session.commit()
        self._live[episode.id] = LiveEpisode(env, options)
        for observer in self.observers:
            observer.started(episode.id, env, options)
        return episode, info

    def step(self, session: Session, episode_id: int, text: str) -> StepResult:
        """Take one turn and commit it before returning it."""
        while True:
            live = self._live_episode(session, episode_id)
            with live.lock:
                if live.broken:  # a turn failed while we waited: take the world rebuilt from what is stored
                    continue
                if live.finished:
                    raise EpisodeFinishedError(session.get(Episode, episode_id))  # type: ignore[arg-type]
                try:
                    result, info = self._take_turn(session, episode_id, live, text)
                except BaseException:
                    session.rollback()
                    # The world may have moved on without the turn being stored: nobody may use it again.
                    live.broken = True
                    self._forget(episode_id, live)
                    raise
                live.finished = result.done
                break
        for observer in self.observers:
            observer.stepped(episode_id, info)
            if result.done:
                observer.finished(episode_id)
        if result.done:
            self._forget(episode_id, live)
        return result

    def _forget(self, episode_id: int, live: LiveEpisode) -> None:
        with self._guard:
            if self._live.get(episode_id) is live:
                del self._live[episode_id]

    def _take_turn(self, session: Session, episode_id: int, live: LiveEpisode, text: str) -> tuple[StepResult, dict[str, Any]]:
        created = utcnow()
        index = live.env.turns
        observation, reward, terminated, truncated, info = live.env.step(text)
        actor = live.options.answerer if info["actor"] == "answerer" else "env"
        motion = info.get("motion")
        done = terminated or truncated
        replied = utcnow()
        turn = dict(
            episode_id=episode_id,
            index=index,
            kind=info["kind"],
            text=text,
            reply=observation,
            actor=actor,
            reward=reward,
            motion=_encode_motion(motion) if motion is not None else None,
            created_at=created,
            replied_at=replied,
        )
        insert_turn = insert(Turn.__table__)
        # Most turns are one INSERT committed on its own (one round trip: no BEGIN, no COMMIT);
        # a turn that also changes the episode writes both in one transaction.
        engine = session.get_bind()
        if reward or done:
            changes: dict[str, Any] = {"total_reward": Episode.total_reward + reward}
            if done:
                outcome = "won" if info.get("won") else "truncated" if truncated else "lost"
                changes.update(status="finished", outcome=outcome, ended_at=replied)
            with engine.begin() as connection:
                connection.execute(insert_turn, [turn])
                connection.execute(update(Episode).where(Episode.id == episode_id).values(**changes))
        else:
            with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as connection:
                connection.execute(insert_turn, [turn])  # a list: no RETURNING of the new id
        result = StepResult(
            index=index,
            kind=info["kind"],
            observation=observation,
            actor=actor,
            reward=reward,
            done=done,
            terminated=terminated,
            truncated=truncated,
            won=bool(info.get("won")),
            admissible_commands=info.get("admissible_commands", []),
        )
        return result, info

    def _live_episode(self, session: Session, episode_id: int) -> LiveEpisode:
        with self._guard:
            live = self._live.get(episode_id)
            if live is not None:
                return live
            episode = session.get(Episode, episode_id)
            if episode is None:
                raise EpisodeNotFoundError(episode_id)
            if episode.status != "running":
                raise EpisodeFinishedError(episode)
            live = self._live[episode_id] = self._restore(session, episode)
            return live

    def _restore(self, session: Session, episode: Episode) -> LiveEpisode:
        """Rebuild a live world by replaying its stored turns."""
        options = options_for(episode.env, episode.config)
        turns = session.scalars(select(Turn).where(Turn.episode_id == episode.id).order_by(Turn.index)).all()
        answers = iter([t.reply for t in turns if t.kind == "ask" and t.actor != "env"])
        env, _, _ = _start(options, episode.seed, answerer=lambda _question: next(answers))
        for turn in turns:
            env.step(turn.text)
        env.answerer = env.world.answer
        return LiveEpisode(env, options)

    def get(self, session: Session, episode_id: int) -> Episode:
        episode = session.scalars(
            select(Episode)
            .where(Episode.id == episode_id)
            .options(selectinload(Episode.turns))
            .execution_options(populate_existing=True)  # turns are written outside this session
        ).one_or_none()
        if episode is None:
            raise EpisodeNotFoundError(episode_id)
        return episode

    def page(
        self, session: Session, *, env: str | None, status: str | None, limit: int, offset: int, agent: str | None = None
    ) -> tuple[list[Episode], int]:
        query = select(Episode)
        if env:
            query = query.where(Episode.env == env)
        if status:
            query = query.where(Episode.status == status)
        if agent is not None:
            query = query.where(Episode.agent == agent)
        total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
        items = session.scalars(query.order_by(Episode.id.desc()).limit(limit).offset(offset)).all()
        return list(items), total


def _start(
    options: HouseholdEpisodeCreate | ArmEpisodeCreate, seed: int, answerer: Any = None
) -> tuple[AskingEnv, str, dict[str, Any]]:
    try:
        world = options.build_world()
        env = AskingEnv(world, answerer=answerer, max_turns=options.max_steps)
        observation, info = env.reset(seed=seed)
    except ValueError as error:
        raise InvalidWorldError(str(error)) from None
    return env, observation, info


def _encode_motion(motion: Any) -> bytes:
    from askloop.sim.arm.motion import encode

    return encode(motion)
