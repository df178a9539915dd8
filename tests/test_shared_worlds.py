"""Server processes sharing a database take turns of one episode: a world in memory that is behind is rebuilt, and no
turn is lost or stored twice."""

from __future__ import annotations

import pytest

from askloop.backend.core.db import make_engine, make_session_factory
from askloop.backend.schemas.worlds import HouseholdEpisodeCreate
from askloop.backend.services.episodes import EpisodeService
from askloop.sim import make


@pytest.mark.parametrize("answerer", ["model", "volunteer_then_model"])
def test_turns_taken_in_turn_by_two_processes_follow_one_world(database_url: str, answerer: str) -> None:
    engine = make_engine(database_url)
    sessions = make_session_factory(engine)
    first, second = EpisodeService(shared=True), EpisodeService(shared=True)  # as two server processes
    actions = ["look", "inventory", "look", "think: hmm", "inventory", "look"]
    timeout = {"answer_timeout_s": 60} if answerer == "volunteer_then_model" else {}
    options = HouseholdEpisodeCreate(env="alfworld", seed=3, answerer=answerer, **timeout)
    with sessions() as session:
        episode, _ = first.create(session, options)
        # the second process has the world in memory too, from a step it took first: then the first one takes two
        takers = [second, first, first, second, first, second]
        results = [taker.step(session, episode.id, action) for taker, action in zip(takers, actions, strict=True)]
        stored = second.get(session, episode.id).turns
    played = make("alfworld", **options.world_options())
    played.reset(seed=3)
    expected = [played.step(action)[0] for action in actions]
    assert [result.index for result in results] == list(range(len(actions)))
    assert [result.observation for result in results] == expected
    assert [(turn.index, turn.text, turn.reply) for turn in stored] == list(
        zip(range(len(actions)), actions, expected, strict=True)
    )
    engine.dispose()
