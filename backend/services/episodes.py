"""Episodes: create one, take a turn, answer its questions, read them back. REST and the CLI both go through here.

``EpisodeService`` is made of its jobs: the live worlds (``live_worlds``), taking turns (``turns``) and completing
questions with their answers (``answers``). The SQL is in ``store``.
"""

from __future__ import annotations

import json
import random
from collections.abc import Callable
from typing import Any

from sqlalchemy.orm import Session

from askloop.backend.models import Episode
from askloop.backend.schemas.worlds import InvalidWorldError, WorldOptions
from askloop.backend.services.answers import Answering
from askloop.backend.services.idempotency import Reply
from askloop.backend.services.live_worlds import (
    DeferringObserver,
    LiveEpisode,
    deferring_observer,
    failing_clearly,
    new_conversation,
    start_world,
)
from askloop.backend.services.turns import TurnTaking
from askloop.backend.store import episodes as episode_store
from askloop.backend.store import idempotency as idempotency_store
from askloop.backend.store import questions as question_store
from askloop.sim.core import TurnLimit
from askloop.sim.open_world import BRIEFING

SERVER_SEEDS = 2**53
"""A seed the server chooses is one of these: too many to find the one behind an episode by trying them, and each
one exact as a JSON number in any client (a JavaScript number holds integers up to 2**53)."""


class EpisodeService(TurnTaking, Answering):
    """Creates episodes, takes their turns and answers in the live worlds, and reads them back; every method takes the
    database session it should use."""

    def create(
        self,
        session: Session,
        options: WorldOptions,
        *,
        run_id: str | None = None,
        owner_key_id: int | None = None,
        with_it: Callable[[Session, Episode], None] | None = None,
        reply: Callable[[Episode, dict[str, Any], int | None], Reply] | None = None,
        guard: Callable[[Session], None] | None = None,
    ) -> tuple[Episode, dict[str, Any]]:
        """Build the world, store the episode (as one of run ``run_id``'s, owned by the evaluator key ``owner_key_id``
        if given, committed with what ``with_it`` writes and with the reply to its ``Idempotency-Key`` that ``reply``
        makes of it, its first step's info and its ``look``), and return it with the first step's info. ``guard``
        runs in the transaction that stores it, just before, and may refuse it by raising (a quota's check).

        An open episode's first observation is a volunteer's: it is stored with it as a pending ``look`` (index -1).
        """
        self.evict_idle()
        seed = options.seed if options.seed is not None else random.SystemRandom().randrange(SERVER_SEEDS)
        conversation = new_conversation(options)
        env, observation, info = start_world(
            options,
            seed,
            answerer=failing_clearly(conversation) if conversation else None,
            observer=DeferringObserver(),
        )
        try:
            json.dumps([options.settings(), options.agent_config], allow_nan=False)
        except ValueError:
            raise InvalidWorldError("the request holds NaN or infinite numbers, which cannot be stored") from None
        looks = (looking := deferring_observer(env)) is not None and looking.take_posed()

        def store_with_it(session: Session, episode: Episode) -> None:
            look_id = question_store.add_look(session, episode.id, BRIEFING) if looks else None
            if with_it is not None:
                with_it(session, episode)
            if reply is not None:
                idempotency_store.add_reply(session, reply(episode, info, look_id))

        if guard is not None:
            guard(session)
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
            with_it=store_with_it,
        )
        with self._guard:
            self._live[episode.id] = LiveEpisode(env, options, conversation=conversation)
        self._remember(episode.public_id, episode_store.EpisodeRef(episode.id, episode.owner_key_id))
        self._notify(episode.id, lambda observer: observer.started(episode.id, env, options))
        return episode, info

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


def _task_type(env: TurnLimit) -> str | None:
    """The household task's ALFWorld type (the first task's, in Multiround); None for the arm."""
    goal = getattr(env.world, "goal", None)
    return getattr(goal, "type", None)
