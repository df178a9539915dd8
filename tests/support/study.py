"""A run with people whose episodes a test starts itself, as a run worker would: the run and its items stored, each
item claimed, and its episode created as the run's, linked to its item in the same commit (no agent plays them)."""

from __future__ import annotations

import secrets

from sqlalchemy.orm import Session

from askloop.backend.core.db import make_engine, make_session_factory
from askloop.backend.models import Episode, Run
from askloop.backend.services import runs
from askloop.backend.services.episodes import EpisodeService
from askloop.backend.store import runs as run_store

AGENT = "expert-asker"
STUDY_EPISODE = {"env": "alfworld", "split": "id", "answerer": "volunteer"}
WORKER = "a study's test worker"


def study_run(database_url: str, rooms: list[int], seed: int = 0) -> tuple[str, list[str]]:
    """A running run whose volunteers answer, with one episode started in each of ``rooms`` (agent seed ``seed``): its
    id and its episodes' public ids, in the order of ``rooms``."""
    engine = make_engine(database_url)
    episodes = EpisodeService(shared=database_url.startswith("postgresql"))
    try:
        with make_session_factory(engine)() as session:
            run = Run(
                id=secrets.token_hex(8),
                agent_name=AGENT,
                agent_config={"name": AGENT},
                agent_options={},
                episode=STUDY_EPISODE,
                rooms=rooms,
                seeds=[seed],
                code_version="test",
                max_active=len(rooms),  # all started at once, whoever is connected
            )
            run_store.add_run(session, run, [(room, seed) for room in rooms])
            claimed = sorted(run_store.claim(session, WORKER, len(rooms), 3600, run_id=run.id), key=lambda i: i.id)
            started = []
            for item in claimed:

                def attach(session: Session, episode: Episode, item: run_store.ClaimedItem = item) -> None:
                    assert run_store.attach_episode(session, item, WORKER, episode.id)

                options = runs.episode_options(run.episode, item.room, AGENT)
                episode, _ = episodes.create(session, options, run_id=run.id, with_it=attach)
                started.append(episode.public_id)
            return run.id, started
    finally:
        engine.dispose()
