"""Abandoned episodes leave memory (their worlds, 3D viewers, threads and ports) and come back from the database."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from askloop.backend.core.config import Settings
from askloop.backend.main import create_app
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.rest_episode import row_id

IDLE_S = 0.3
ABANDONED = 120  # half household, half arm; without eviction: 120 live worlds, 60 viewers, 120 more threads
HOUSEHOLD = {"env": "alfworld", "max_steps": 100}
ARM = {"env": "arm", "task": "task1", "params": {"x": 3}, "max_steps": 100}
MISS = "move_to(0.26, 0.48, 0.3, 0.45)"  # nothing there (seed 3): the arm moves, the episode goes on


@pytest.fixture
def app(database_url: str) -> Iterator[FastAPI]:
    app = create_app(Settings(database_url=database_url, idle_episode_s=IDLE_S))
    yield app
    app.state.engine.dispose()


def viewer_threads() -> int:
    return sum(thread.name.startswith("live3d-") and thread.name != "live3d-reaper" for thread in threading.enumerate())


def wait_for(predicate, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


def step(client: TestClient, episode_id: str, text: str) -> dict:
    response = client.post(f"/api/episodes/{episode_id}/steps", json={"text": text})
    assert response.status_code == 200, response.text
    return response.json()


@pytest.mark.slow
def test_abandoned_episodes_are_dropped_and_rebuilt_from_the_database(app: FastAPI) -> None:
    service, hub = app.state.episodes, app.state.live3d
    with TestClient(app, headers=RESEARCHER_HEADERS) as client:
        step(client, client.post("/api/episodes", json=HOUSEHOLD).json()["id"], "look")  # warm up the worker threads
        threads_before = threading.active_count()
        peak_live = peak_viewers = peak_threads = 0
        ids = []
        for n in range(ABANDONED):
            body = {**(ARM if n % 2 else HOUSEHOLD), "seed": n}
            episode = client.post("/api/episodes", json=body).json()
            step(client, episode["id"], "think: I will come back later")
            ids.append(episode["id"])
            peak_live = max(peak_live, service.live_count)
            peak_viewers = max(peak_viewers, hub.counts()["viewers"])
            peak_threads = max(peak_threads, threading.active_count())
        assert peak_live <= 40 and peak_viewers <= 20, (peak_live, peak_viewers)
        assert peak_threads - threads_before <= 60, (threads_before, peak_threads)

        assert wait_for(lambda: hub.counts()["viewers"] == 0 and viewer_threads() == 0)
        time.sleep(IDLE_S)
        reference = client.post("/api/episodes", json={**HOUSEHOLD, "seed": 0}).json()  # this create evicts the rest
        assert service.live_count == 1
        step(client, reference["id"], "think: I will come back later")

        household, arm = ids[0], ids[3]  # seeds 0 and 3, long dropped from memory
        assert step(client, household, "inventory") == step(client, reference["id"], "inventory")
        assert step(client, arm, MISS)["observation"].startswith("Nothing was picked up at (0.26, 0.48)")
        viewer = hub.viewer(row_id(app, arm))  # the view of an evicted arm episode is rebuilt on demand
        assert viewer is not None and viewer.mode == "live" and not viewer.closed
        assert wait_for(lambda: viewer.closed and hub.counts()["viewers"] == 0)  # played out, idle: closed again


def test_nothing_is_kept_for_an_episode_that_does_not_exist(app: FastAPI) -> None:
    service, hub = app.state.episodes, app.state.live3d
    with TestClient(app, headers=RESEARCHER_HEADERS) as client:
        for missing in ("999999", "nosuchepisode"):
            response = client.post(f"/api/episodes/{missing}/steps", json={"text": "look"})
            assert response.status_code == 404 and "does not exist" in response.json()["detail"]
            assert client.get(f"/viser/{missing}/").status_code == 404
        assert service.live_count == 0
        assert hub.counts() == {"viewers": 0, "draining": 0, "rebuilding": 0}


def test_rebuilding_one_episode_does_not_hold_up_the_others(app: FastAPI) -> None:
    service, sessions = app.state.episodes, app.state.session_factory
    with TestClient(app, headers=RESEARCHER_HEADERS) as client:
        slow = client.post("/api/episodes", json={**ARM, "seed": 3}).json()["id"]
        for _ in range(15):  # a long history: its replay runs the physics of every move again
            step(client, slow, MISS)
        quick = client.post("/api/episodes", json={**HOUSEHOLD, "seed": 1, "max_steps": 10_000}).json()["id"]
        time.sleep(IDLE_S * 2)
        step(client, quick, "look")  # evicts both; the quick one is rebuilt at once
        assert service.live_count == 1

        rebuilt = threading.Event()

        def rebuild_slow() -> None:
            with sessions() as session:
                service.step(session, row_id(app, slow), MISS)
            rebuilt.set()

        thread = threading.Thread(target=rebuild_slow)
        thread.start()
        steps_meanwhile = 0
        try:
            while not rebuilt.is_set():
                step(client, quick, "think: still here")
                steps_meanwhile += not rebuilt.is_set()
                time.sleep(0.01)  # a client's pace, not a busy loop that starves the rebuild of the GIL
        finally:
            thread.join()
        assert steps_meanwhile >= 3
