"""Runs with people: volunteers answer a run's questions over the real socket, episodes waiting for them hold no
worker thread and no database connection, a run plays at most ``max_active`` at once and can be paused, and a worker
killed while an episode waits loses nothing (on SQLite and PostgreSQL)."""

from __future__ import annotations

import base64
import queue
import signal
import statistics
import threading
import time
from collections import Counter
from collections.abc import Iterator
from datetime import timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import event, update

from askloop.backend.core.config import Settings
from askloop.backend.core.db import make_engine, make_session_factory, write
from askloop.backend.main import create_app
from askloop.backend.models import RunItem, utcnow
from askloop.backend.services.episodes import EpisodeService
from askloop.backend.services.run_worker import RunWorker
from askloop.backend.store import runs as run_store
from askloop.sim.open_world import first_observation
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.cli import cli, on_server
from tests.support.llm import FAST as LLM_FAST
from tests.support.open_world import PACK_UP, observe, png
from tests.support.openai_stub import scripted_openai
from tests.support.people import (
    HOUSEHOLD,
    answer,
    human_reply,
    one_episode_each_and_no_question_twice,
    pending,
    questions_in,
    rows,
    until,
)
from tests.support.runs import expected_play, start_worker, stop_worker, wait_for
from tests.support.serving import serving_in_a_thread
from tests.support.study import study_run
from tests.support.volunteers import FAST, ask, connected, join, listened, start

PATIENT = {**LLM_FAST, "timeout": 30.0}
"""The stub model's client: a loaded machine's slow reply is waited for, not retried into a failed episode."""


@pytest.fixture
def app_client(database_url: str) -> Iterator[TestClient]:
    """The API with its question desk and no worker of its own: each test brings its worker."""
    app = create_app(Settings(database_url=database_url, run_concurrency=0, **FAST))
    with TestClient(app, headers=RESEARCHER_HEADERS) as client:
        yield client
    app.state.engine.dispose()


@pytest.fixture
def worker(app_client: TestClient, database_url: str) -> Iterator[tuple[RunWorker, object]]:
    """A run worker in a thread of this process on an engine of its own (whose pool shows what it holds), told of
    answers by the app's notifier; with its engine."""
    engine = make_engine(database_url)
    run_worker = RunWorker(
        make_session_factory(engine),
        EpisodeService(shared=True),  # the app's desk stores the answers
        concurrency=1,  # one pool thread: the episodes waiting for people take none of it
        lease_s=3.0,
        notifier=app_client.app.state.notifier,  # type: ignore[attr-defined]
    )
    run_worker.start()
    yield run_worker, engine
    run_worker.stop()
    engine.dispose()


def held_connections(engine: Any) -> int:
    """The connections of the engine's pool checked out, but for SQLite's writer's own, most of 20 looks in 0.4 s (the
    worker's heartbeat takes one for a moment)."""
    kept = engine.group_commit.connections if hasattr(engine, "group_commit") else 0
    looks = []
    for _ in range(20):
        looks.append(engine.pool.checkedout() - kept)
        time.sleep(0.02)
    return statistics.median_low(looks)


def start_run(client: TestClient, rooms: list[int], **options: object) -> str:
    body = {**HOUSEHOLD, "agent": {"name": "expert-asker"}, "answerer": "volunteer", "rooms": rooms, **options}
    reply = client.post("/api/runs", json=body)
    assert reply.status_code == 202, reply.text
    return reply.json()["id"]


def test_a_volunteer_run_finishes_answered_over_the_socket_and_its_waiting_episodes_hold_nothing(
    app_client: TestClient, worker: tuple[RunWorker, object], database_url: str
) -> None:
    run_worker, engine = worker
    rooms = [3, 5, 7]
    run_id = start_run(app_client, rooms, max_active=3)
    until(lambda: pending(database_url, run_id) == 3, what="three questions asked")
    until(lambda: run_worker.parked() == 3, what="three episodes parked")
    assert run_worker.moving() == 0  # no pool thread is busy while they wait (there is one, for three episodes)
    assert run_worker.asked_in_pool() == []  # what the study bench samples: no waiting episode in the pool
    assert held_connections(engine) == 0  # and none holds a database connection
    run = app_client.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "running" and run["progress"]["running"] == 3 and run["max_active"] == 3

    volunteer = join(app_client, "ada")
    with connected(app_client, volunteer) as socket:
        answer(socket, sum(questions_in(room) for room in rooms))
    run = wait_for(app_client, run_id)
    assert run["status"] == "done" and run["results"]["successes"] == len(rooms), run
    assert one_episode_each_and_no_question_twice(database_url, run_id) == ["won"] * len(rooms)


def test_an_episode_moving_on_after_an_answer_holds_no_database_connection_through_its_model_calls(
    app_client: TestClient, worker: tuple[RunWorker, object], database_url: str
) -> None:
    _run_worker, engine = worker
    room = 8  # its episode asks twice
    held: Counter[str] = Counter()  # connections of the worker's engine checked out, by thread
    event.listen(engine, "checkout", lambda *_: held.update([threading.current_thread().name]))
    event.listen(engine, "checkin", lambda *_: held.subtract([threading.current_thread().name]))
    with make_session_factory(engine)() as session:  # SQLite's writer opens its connection, kept, in this thread
        write(session, lambda _connection: None)
    looks: list[int] = []
    with scripted_openai() as model:
        first, played, _ = expected_play("aba", HOUSEHOLD, room)
        model.follow_episode(first, played)
        # the worker's one pool thread is the one waiting for this reply
        model.on_request = lambda: looks.append(sum(n for name, n in held.items() if name.startswith("askloop-run_")))
        run_id = start_run(
            app_client, [room], agent={"name": "aba", "base_url": model.base_url, "model": "m", **PATIENT}
        )
        volunteer = join(app_client, "ada")
        with connected(app_client, volunteer) as socket:
            answer(socket, questions_in(room))
        run = wait_for(app_client, run_id)
    assert run["status"] == "done" and run["results"]["successes"] == 1, run
    assert len(looks) == len(played) and looks == [0] * len(played)  # none, the calls after an answer too


def test_the_server_s_own_worker_plays_a_volunteer_run(client: TestClient, database_url: str) -> None:
    run_id = start_run(client, [5])
    volunteer = join(client, "ada")
    with connected(client, volunteer) as socket:
        answer(socket, questions_in(5))
    run = wait_for(client, run_id)
    assert run["status"] == "done" and run["results"]["successes"] == 1, run
    assert client.app.state.run_worker.moving() == 0  # type: ignore[attr-defined]
    assert one_episode_each_and_no_question_twice(database_url, run_id) == ["won"]


def test_a_run_plays_at_most_max_active_episodes_and_a_paused_one_starts_none_but_hears_its_answers(
    app_client: TestClient, worker: tuple[RunWorker, object], database_url: str
) -> None:
    rooms = [8, 3, 7]  # room 8's episode asks twice
    run_id = start_run(app_client, rooms, max_active=1)
    most = []

    def progress() -> dict[str, int]:
        return app_client.get(f"/api/runs/{run_id}").json()["progress"]

    def claimed() -> None:
        most.append(progress()["running"])

    volunteer = join(app_client, "ada")
    with connected(app_client, volunteer) as socket:
        answer(socket, 1, between=claimed)
        until(lambda: pending(database_url, run_id) == 1, what="room 8's second question")
        paused = app_client.post(f"/api/runs/{run_id}/pause")
        assert paused.status_code == 200 and paused.json()["status"] == "paused", paused.text
        assert app_client.post(f"/api/runs/{run_id}/pause").status_code == 409
        answer(socket, 1)  # the waiting episode's answer reaches its agent: it goes on to its end
        until(lambda: progress()["done"] == 1, what="room 8 done while paused")
        time.sleep(1.5)  # a worker's rounds, more than one
        now = progress()
        assert (now["done"], now["running"], now["queued"]) == (1, 0, 2), now  # a paused run starts nothing
        resumed = app_client.post(f"/api/runs/{run_id}/resume")
        assert resumed.status_code == 200 and resumed.json()["status"] == "running", resumed.text
        assert app_client.post(f"/api/runs/{run_id}/resume").status_code == 409
        answer(socket, sum(questions_in(room) for room in rooms[1:]), between=claimed)
    run = wait_for(app_client, run_id)
    assert run["status"] == "done" and run["results"]["successes"] == len(rooms), run
    assert max(most) == 1  # one episode at a time
    assert one_episode_each_and_no_question_twice(database_url, run_id) == ["won"] * len(rooms)


def test_a_paused_run_s_lapsed_items_are_not_claimed_again_until_it_is_resumed(database_url: str) -> None:
    run_id, _ = study_run(database_url, [3, 9])  # both claimed by a worker that then died: their leases lapse
    sessions = make_session_factory(make_engine(database_url))
    with sessions() as session:
        assert run_store.pause(session, run_id)
        session.execute(update(RunItem).values(lease_until=utcnow() - timedelta(seconds=5)))
        session.commit()
        assert run_store.claim(session, "another worker", 5, 30.0) == []  # a paused run starts nothing, nor carries on
        assert run_store.resume(session, run_id)
        carried_on = run_store.claim(session, "another worker", 5, 30.0)
    assert [(item.room, item.attempts, item.episode_id is not None) for item in carried_on] == [
        (3, 2, True),
        (9, 2, True),
    ]


def test_a_run_without_max_active_plays_as_many_episodes_as_volunteers_are_connected_and_not_paused(
    app_client: TestClient, worker: tuple[RunWorker, object], database_url: str
) -> None:
    run_id = start_run(app_client, [3, 5, 7, 9])

    def running() -> int:
        return app_client.get(f"/api/runs/{run_id}").json()["progress"]["running"]

    until(lambda: pending(database_url, run_id) == 1, what="a first question")
    time.sleep(1.5)  # more than a worker's round: nobody is connected, and one episode (at least one) plays
    assert running() == 1
    ada, bea, cid = join(app_client, "ada"), join(app_client, "bea"), join(app_client, "cid")
    paused = app_client.post(f"/api/review/volunteers/{cid['anonymous_id']}/pause", json={"paused": True})
    assert paused.status_code == 200, paused.text
    with connected(app_client, ada), connected(app_client, bea), connected(app_client, cid):
        until(lambda: running() == 2, what="a second episode for a second volunteer")
        time.sleep(1.5)
        assert running() == 2  # not three: the third volunteer is paused
    assert app_client.post(f"/api/runs/{run_id}/cancel").status_code == 200


def test_a_worker_looks_for_items_when_a_place_may_have_come_free_not_at_every_question_and_answer(
    app_client: TestClient, database_url: str
) -> None:
    engine = make_engine(database_url)
    run_worker = RunWorker(
        make_session_factory(engine),
        EpisodeService(shared=True),
        concurrency=4,  # threads to spare: only the run's max_active holds its episodes back
        lease_s=3.0,
        poll_s=60.0,  # no poll in the test's time: every look is one the worker was told to take
        notifier=app_client.app.state.notifier,  # type: ignore[attr-defined]
    )
    looks = 0  # how many times the worker looked for items to play while it was playing one

    def looked(_connection: object, _cursor: object, statement: str, *_: object) -> None:
        nonlocal looks
        if statement.startswith("SELECT runs.id, runs.episode, runs.max_active") and (
            run_worker.moving() or run_worker.parked()
        ):
            looks += 1

    event.listen(engine, "before_cursor_execute", looked)
    run_worker.start()
    rooms = [8, 3, 5, 7]
    try:
        run_id = start_run(app_client, rooms, max_active=1)
        volunteer = join(app_client, "ada")
        with connected(app_client, volunteer) as socket:
            answer(socket, sum(questions_in(room) for room in rooms))
        run = wait_for(app_client, run_id)
    finally:
        run_worker.stop()
        engine.dispose()
    assert run["status"] == "done" and run["results"]["successes"] == len(rooms), run
    # One look after each claim that found an episode (more may be free), and none at every question asked and every
    # answer, nor at every heartbeat (10 here before).
    assert looks <= len(rooms) + 2, looks


def test_a_volunteer_then_model_run_is_answered_by_the_model_when_nobody_answers_in_time(
    app_client: TestClient, worker: tuple[RunWorker, object], database_url: str
) -> None:
    run_id = start_run(app_client, [3], answerer="volunteer_then_model", answer_timeout_s=1)
    run = wait_for(app_client, run_id, timeout=90)
    assert run["status"] == "done" and run["results"]["successes"] == 1, run
    actors = {row[0] for row in rows(database_url, "SELECT actor FROM turns WHERE kind = 'ask'")}
    assert actors == {"model"}
    one_episode_each_and_no_question_twice(database_url, run_id)


def test_cancelling_a_run_withdraws_its_questions_from_the_volunteers_at_once_and_they_get_other_work(
    app_client: TestClient, worker: tuple[RunWorker, object], database_url: str
) -> None:
    run_id = start_run(app_client, [3])
    volunteer = join(app_client, "ada")
    with connected(app_client, volunteer) as socket:
        messages = listened(socket)
        offered = next_message(messages, "question")
        assert app_client.post(f"/api/runs/{run_id}/cancel").status_code == 200
        withdrawn = next_message(messages, "withdrawn", within=10.0)  # not at the lease's end (60 s)
        assert (withdrawn["question_id"], withdrawn["reason"]) == (offered["question_id"], "cancelled")
        other = start(app_client)
        asked = ask(app_client, other["id"], "ask: Where is the pot?")
        assert asked.status_code == 202, asked.text
        assert next_message(messages, "question", within=10.0)["question_id"] == asked.json()["question_id"]
    [(status,)] = rows(database_url, "SELECT status FROM questions WHERE id = :q", q=offered["question_id"])
    assert status == "withdrawn"  # nobody is offered it again
    assert rows(database_url, "SELECT ended FROM offers WHERE question_id = :q", q=offered["question_id"]) == [
        ("withdrawn",)
    ]
    until(
        lambda: (
            rows(database_url, "SELECT status, outcome FROM episodes WHERE run_id = :r", r=run_id)
            == [("finished", "cancelled")]
        ),
        what="the worker closed the cancelled episode",
    )


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_on_sqlite_a_standalone_worker_s_questions_reach_the_server_s_desk_without_waiting_for_its_longest_nap(
    app_client: TestClient, database_url: str
) -> None:
    rooms = [3, 9]  # one question each: the second is asked after the first's answer, by the other process
    run_id = start_run(app_client, rooms, max_active=1)
    standalone = start_worker(database_url, concurrency=1, lease_s=5.0)
    try:
        volunteer = join(app_client, "ada")
        with connected(app_client, volunteer) as socket:
            messages = listened(socket)
            for within in (60.0, 15.0):  # the first once the worker is up; the next well before the desk's 30 s nap
                offered = next_message(messages, "question", within=within)
                socket.send_json(
                    {"type": "answer", "question_id": offered["question_id"], "text": human_reply(offered)}
                )
                next_message(messages, "answered")
            run = wait_for(app_client, run_id)
    finally:
        stop_worker(standalone)
    assert run["status"] == "done" and run["results"]["successes"] == len(rooms), run


def next_message(messages: queue.Queue[Any], kind: str, within: float = 30.0) -> Any:
    """The next message of type ``kind`` (those before it skipped), within ``within`` seconds."""
    deadline = time.monotonic() + within
    while True:
        message = messages.get(timeout=max(deadline - time.monotonic(), 0.01))
        if message["type"] == kind:
            return message


@pytest.mark.slow
def test_a_worker_killed_while_an_episode_waits_loses_nothing_and_another_carries_it_on(
    app_client: TestClient, database_url: str
) -> None:
    rooms = [3, 5]
    with scripted_openai() as model:
        turns = 0
        for room in rooms:
            first, played, _ = expected_play("aba", HOUSEHOLD, room)
            model.follow_episode(first, played)
            turns += len(played)
        agent = {"name": "aba", "base_url": model.base_url, "model": "m", **PATIENT}
        run_id = start_run(app_client, rooms, agent=agent, max_active=2)
        killed = start_worker(database_url, concurrency=2, lease_s=1.0)
        try:
            until(lambda: pending(database_url, run_id) == 2, timeout=60, what="two questions asked by the worker")
            asked_before = {question_id for (question_id,) in rows(database_url, "SELECT id FROM questions")}
        finally:
            killed.send_signal(signal.SIGKILL)
            killed.wait()
        volunteer = join(app_client, "ada")
        with connected(app_client, volunteer) as socket:
            answered = answer(socket, 1)  # answered while no worker is alive: the answer waits in the database
            engine = make_engine(database_url)
            carrying_on = RunWorker(
                make_session_factory(engine),
                EpisodeService(shared=True),
                concurrency=2,
                lease_s=1.0,
                notifier=app_client.app.state.notifier,  # type: ignore[attr-defined]
            )
            carrying_on.start()
            try:
                answered += answer(socket, sum(questions_in(room) for room in rooms) - 1)
                run = wait_for(app_client, run_id, timeout=60)
            finally:
                carrying_on.stop()
                engine.dispose()
        asked_the_model = len(model.requests)
    assert run["status"] == "done" and run["results"]["successes"] == len(rooms), run
    assert asked_before <= set(answered) and len(answered) == len(set(answered))  # the same questions, answered once
    assert one_episode_each_and_no_question_twice(database_url, run_id) == ["won"] * len(rooms)
    assert rows(database_url, "SELECT max(attempts) FROM run_items")[0][0] == 2  # the items were claimed again
    assert asked_the_model == turns  # the turns replayed were given their stored replies: no model call twice


def test_an_open_world_run_of_aba_is_played_by_a_person_from_first_look_to_the_end(
    app_client: TestClient, worker: tuple[RunWorker, object], database_url: str
) -> None:
    seen = "A laptop on a desk, a water bottle and a backpack."
    with scripted_openai() as model:
        model.follow_episode(
            first_observation(PACK_UP, seen), ["ask: Which bag should I use?", "put the laptop in the backpack"]
        )
        agent = {"name": "aba", "base_url": model.base_url, "model": "m", **PATIENT}
        refused = app_client.post("/api/runs", json={"env": "open", "agent": agent, "tasks": [PACK_UP], "rooms": [0]})
        assert refused.status_code == 422 and "leave out rooms" in refused.text
        reply = app_client.post("/api/runs", json={"env": "open", "agent": agent, "tasks": [PACK_UP], "max_steps": 3})
        assert reply.status_code == 202, reply.text
        run_id = reply.json()["id"]
        volunteer = join(app_client, "ada")
        with connected(app_client, volunteer) as socket:
            look = socket.receive_json()
            assert (look["kind"], look["task"]) == ("look", PACK_UP), look
            assert observe(app_client, volunteer, look["question_id"], seen).status_code == 200
            question = socket.receive_json()
            assert (question["kind"], question["question"]) == ("question", "ask: Which bag should I use?"), question
            socket.send_json({"type": "answer", "question_id": question["question_id"], "text": "The backpack."})
            action = socket.receive_json()
            while action["type"] != "question":  # the answer's acknowledgement first
                action = socket.receive_json()
            assert (action["kind"], action["question"]) == ("action", "put the laptop in the backpack"), action
            done = "The laptop is in the backpack."
            assert observe(app_client, volunteer, action["question_id"], done).status_code == 200
            run = wait_for(app_client, run_id)
    assert run["status"] == "done" and run["progress"]["done"] == 1, run
    turns = rows(database_url, 'SELECT text, reply FROM turns ORDER BY "index"')
    assert [tuple(turn) for turn in turns[:2]] == [
        ("ask: Which bag should I use?", "The backpack."),
        ("put the laptop in the backpack", done),
    ]
    assert rows(database_url, "SELECT task, status, outcome FROM episodes") == [(PACK_UP, "finished", "truncated")]


def test_an_open_world_vision_agent_played_by_the_worker_sees_the_volunteer_s_photos(
    app_client: TestClient, worker: tuple[RunWorker, object]
) -> None:
    desk, mug = png((120, 80, 40)), png((200, 30, 30))
    with scripted_openai() as model:
        model.script("go to the desk.", "take the mug.")
        agent = {"name": "aba", "base_url": model.base_url, "model": "m", "vision": True, **PATIENT}
        reply = app_client.post("/api/runs", json={"env": "open", "agent": agent, "tasks": [PACK_UP], "max_steps": 5})
        assert reply.status_code == 202, reply.text
        volunteer = join(app_client, "ada")
        with connected(app_client, volunteer) as socket:
            for kind, seen, photo in (("look", "A desk and a red mug.", desk), ("action", "You are at the desk.", mug)):
                step = socket.receive_json()
                while step["type"] != "question":  # the acknowledgements of what was seen first
                    step = socket.receive_json()
                assert step["kind"] == kind, step
                upload = {"media_type": "image/png", "data": base64.b64encode(photo).decode()}
                assert observe(app_client, volunteer, step["question_id"], seen, **upload).status_code == 200
            last = socket.receive_json()
            while last["type"] != "question":
                last = socket.receive_json()
            socket.send_json({"type": "end", "episode_id": last["episode_id"], "done": True})
            run = wait_for(app_client, reply.json()["id"])
        first, second = (request["body"]["messages"][1]["content"] for request in model.requests)
    assert run["status"] == "done", run
    images = [
        [part["image_url"]["url"] for part in content if part["type"] == "image_url"] for content in (first, second)
    ]
    desk_url, mug_url = (f"data:image/png;base64,{base64.b64encode(photo).decode()}" for photo in (desk, mug))
    assert images == [[desk_url], [desk_url, mug_url]]  # each photo after its observation, as over REST


def test_askloop_eval_starts_a_run_with_people_on_a_server_and_refuses_one_in_process(
    tmp_path, monkeypatch, capsys
) -> None:
    database_url = f"sqlite:///{tmp_path / 'server.db'}"
    with serving_in_a_thread(database_url) as base:
        options = ["--agent", "expert-asker", "--episodes", "1", "--seed", "3", "--split", "id"]
        people = ["--answerer", "volunteer_then_model", "--answer-timeout-s", "1"]
        code, out, err = cli(
            tmp_path,
            monkeypatch,
            capsys,
            "eval",
            *on_server(base),
            "--quiet",
            *options,
            *people,
        )
        assert code == 0, err
        assert out.splitlines()[0].startswith("expert-asker on alfworld: success 100.0% (1/1)"), out
        code, _, err = cli(
            tmp_path,
            monkeypatch,
            capsys,
            "eval",
            *on_server(base),
            "--quiet",
            "--env",
            "open",
            "--agent",
            "expert-asker",
            "--instruction",
            PACK_UP,
        )
        assert code == 2 and "agent 'expert-asker' plays only alfworld, not open" in err, err
    code, _, err = cli(tmp_path, monkeypatch, capsys, "eval", *options, "--answerer", "volunteer")
    assert (code, err) == (2, "askloop eval: people answer a run on a server: give --server\n")
    actors = rows(database_url, "SELECT DISTINCT actor FROM turns WHERE kind = 'ask'")
    assert [actor for (actor,) in actors] == ["model"]  # nobody answered within the second: the human model did
