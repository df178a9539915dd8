"""The episode store: what is written when, what a read loads, and migration 0002 on old rows."""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, event, select, text, update
from sqlalchemy.exc import InvalidRequestError

from askloop.backend.core.config import Settings
from askloop.backend.core.migrate import upgrade_database
from askloop.backend.main import create_app
from askloop.backend.models import Episode, Turn, new_public_id
from askloop.backend.services.live_worlds import Pacing
from askloop.backend.store.episodes import read_stored
from askloop.sim.arm.motion import decode, encode
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.postgres import scratch_database
from tests.support.rest_episode import row_id

ARM = {"env": "arm", "task": "task1", "params": {"x": 3}, "seed": 3}
MOVES = [
    "move_to(0.26, 0.48, 0.3, 0.45)",
    "move_to(0.3, 0.2, 0.35, -0.3)",
    "move_to(0.3, -0.3, 0.28, 0.1)",
    "move_to(0.28, 0.1, 0.3, 0.2)",
]  # nothing at any of them: the arm moves (each ends elsewhere), the episode goes on
ROOM = {
    "receptacles": [{"name": "diningtable 1"}, {"name": "sidetable 1"}],
    "objects": [{"name": "mug 1", "in": "diningtable 1"}],
    "task": {"type": "pick_and_place_simple", "object": "mug", "target": "sidetable"},
}


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def empty_database_url(request: pytest.FixtureRequest, tmp_path) -> Iterator[str]:
    """A database of each kind with no tables at all."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'empty.db'}"
        return
    with scratch_database() as url:
        yield url


def test_migration_0002_gives_old_episodes_the_public_settings_of_their_day(empty_database_url: str) -> None:
    upgrade_database(empty_database_url, "0001")
    engine = create_engine(empty_database_url)
    old = [
        ("alfworld", {"dialect": "paper", "layout": ROOM, "max_steps": 50}),
        ("alfworld", {"variant": "ambiguous", "alfworld_game": {"game": {"pddl_problem": "(define)"}}}),
        ("alfworld", {"split": "ood", "retired_option": 7}),
        ("arm", {"task": "task2", "params": {"y": 2}, "pace": "fast"}),
    ]
    with engine.begin() as connection:
        for env, config in old:
            connection.execute(
                text(
                    "INSERT INTO episodes (env, seed, task, observation, config, answerer, status, total_reward, created_at) "
                    "VALUES (:env, 1, 't', 'o', :config, 'model', 'running', 0, CURRENT_TIMESTAMP)"
                ),
                {"env": env, "config": json.dumps(config)},
            )
    upgrade_database(empty_database_url)
    with engine.connect() as connection:
        stored = connection.execute(select(Episode.public_settings).order_by(Episode.id)).scalars().all()
    engine.dispose()
    assert stored == [
        {"dialect": "paper", "max_steps": 50, "room": "layout"},
        {"variant": "ambiguous", "room": "alfworld_game"},
        {"split": "ood", "retired_option": 7},  # an option today's schema refuses is still read back
        {"task": "task2", "params": {"y": 2}, "pace": "fast"},
    ]


def test_reading_an_episode_uses_its_stored_public_settings(client: TestClient) -> None:
    created = client.post("/api/episodes", json={"env": "alfworld", "seed": 2, "layout": ROOM}).json()
    engine = client.app.state.engine  # type: ignore[attr-defined]
    with engine.begin() as connection:  # an option today's request schema no longer knows
        connection.execute(
            update(Episode).where(Episode.public_id == created["id"]).values(config={"retired_option": 1})
        )
    episode = client.get(f"/api/episodes/{created['id']}").json()
    assert episode["settings"] == {
        "env": "alfworld",
        "dialect": "paper",
        "variant": "standard",
        "split": "train",
        "max_steps": 50,
        "room": "layout",
        "human_facts": "initial",
    }


def test_reading_an_episode_leaves_the_motion_blobs_in_the_database(client: TestClient) -> None:
    episode = client.post("/api/episodes", json=ARM).json()
    client.post(f"/api/episodes/{episode['id']}/steps", json={"text": MOVES[0]}).raise_for_status()
    app = client.app
    statements: list[str] = []
    engine = app.state.engine  # type: ignore[attr-defined]
    event.listen(engine, "before_cursor_execute", lambda *args: statements.append(args[2]))
    assert len(client.get(f"/api/episodes/{episode['id']}").json()["turns"]) == 1
    turn_reads = [s for s in statements if "FROM turns" in s]
    assert turn_reads and not any("motion" in s for s in turn_reads)
    stored_id = row_id(app, episode["id"])
    with app.state.session_factory() as session:  # type: ignore[attr-defined]
        turn = app.state.episodes.get(session, stored_id).turns[0]  # type: ignore[attr-defined]
        with pytest.raises(InvalidRequestError):
            turn.motion  # noqa: B018 (deferred, and an accidental load is refused rather than run per turn)
        with_motion = app.state.episodes.get(session, stored_id, motion=True).turns[0]  # type: ignore[attr-defined]
        assert with_motion.motion and with_motion.motion == session.scalar(select(Turn.motion))
        stored = read_stored(session, stored_id)
        assert stored is not None and stored.turns[0].motion is None and stored.turns[0].text == MOVES[0]


class FailingObserver:
    """An observer whose every call fails, as a broken 3D view would."""

    def started(self, episode_id: int, env: Any, options: Any) -> None:
        raise RuntimeError("observer broke at start")

    def stepped(self, episode_id: int, info: dict[str, Any]) -> Pacing | None:
        raise RuntimeError("observer broke on a step")

    def finished(self, episode_id: int) -> None:
        raise RuntimeError("observer broke at the end")


def test_an_observer_failing_after_the_turn_is_stored_is_logged_and_the_step_succeeds(
    client: TestClient, caplog: pytest.LogCaptureFixture
) -> None:
    client.app.state.episodes.observers.insert(0, FailingObserver())  # type: ignore[attr-defined]
    with caplog.at_level(logging.ERROR, logger="askloop"):
        created = client.post("/api/episodes", json={"env": "alfworld", "seed": 1, "max_steps": 2})
        assert created.status_code == 201
        first = client.post(f"/api/episodes/{created.json()['id']}/steps", json={"text": "look"})
        last = client.post(f"/api/episodes/{created.json()['id']}/steps", json={"text": "think: done"})
    assert first.status_code == 200 and first.json()["index"] == 0
    assert last.status_code == 200 and last.json()["done"]
    stored = client.get(f"/api/episodes/{created.json()['id']}").json()
    assert [t["text"] for t in stored["turns"]] == ["look", "think: done"] and stored["status"] == "finished"
    failures = [r for r in caplog.records if "observer failed" in r.getMessage()]
    assert [str(r.exc_info[1]) for r in failures if r.exc_info] == [
        "observer broke at start",
        "observer broke on a step",
        "observer broke on a step",
        "observer broke at the end",
    ]


class MotionRecorder:
    """An observer that keeps every motion in the order it is told of them."""

    def __init__(self) -> None:
        self.motions: list[bytes] = []

    def started(self, episode_id: int, env: Any, options: Any) -> None:
        pass

    def stepped(self, episode_id: int, info: dict[str, Any]) -> Pacing | None:
        self.motions.append(encode(info["motion"]))
        return None

    def finished(self, episode_id: int) -> None:
        pass


@pytest.mark.slow
def test_arm_motion_reaches_the_viewer_in_turn_order_under_concurrent_steps(database_url: str) -> None:
    app = create_app(Settings(database_url=database_url))
    recorder = MotionRecorder()
    app.state.episodes.observers.append(recorder)
    with TestClient(app, headers=RESEARCHER_HEADERS) as client:
        episode_id = row_id(app, client.post("/api/episodes", json={**ARM, "max_steps": 100}).json()["id"])
        service, sessions = app.state.episodes, app.state.session_factory
        start = threading.Barrier(len(MOVES))

        def move(text: str) -> None:
            with sessions() as session:
                start.wait()
                service.step(session, episode_id, text)

        threads = [threading.Thread(target=move, args=(m,)) for m in MOVES]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        with sessions() as session:
            stored = session.scalars(
                select(Turn.motion).where(Turn.episode_id == episode_id).order_by(Turn.index)
            ).all()
        assert len(stored) == len(MOVES) and recorder.motions == list(stored)
        viewer = app.state.live3d.viewer(episode_id)
        viewer.watch()  # someone watches: the viewer is kept while it plays
        deadline = time.monotonic() + 60
        while not viewer.player.idle and time.monotonic() < deadline:
            time.sleep(0.1)
        assert viewer.player.idle
        viewer.unwatch()
        # the view rests where the last turn's motion ends (the stored motions are quantized, hence the nearest)
        distances = [float(abs(viewer.player.poses - decode(blob)[-1]).max()) for blob in stored]
        assert distances.index(min(distances)) == len(MOVES) - 1
        assert min(distances) < 0.2 * sorted(distances)[1]
    app.state.engine.dispose()


def test_an_episode_id_never_starts_with_a_dash() -> None:
    """A CSV export would write such an id with an apostrophe before it (a spreadsheet formula), and a command line
    would take it for an option; one id in 64 would start so without the redraw."""
    ids = [new_public_id() for _ in range(5000)]
    assert not [public_id for public_id in ids if public_id.startswith("-")]
    assert {len(public_id) for public_id in ids} == {16} and len(set(ids)) == len(ids)
