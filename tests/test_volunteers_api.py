"""Volunteers answering questions, through the API and the volunteers' socket, on SQLite and PostgreSQL."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi import FastAPI, WebSocket
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, event, text
from starlette.websockets import WebSocketDisconnect
from websockets.sync.client import connect as connect_socket

from askloop.backend.api.routes.volunteers import PageSocket
from askloop.backend.core.migrate import upgrade_database
from askloop.backend.schemas.worlds import HouseholdEpisodeCreate
from askloop.backend.services.steps import EvaluatorStep
from askloop.backend.services.volunteer_answers import VolunteerRef
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.database import rows
from tests.support.openai_stub import scripted_openai
from tests.support.postgres import empty_postgres
from tests.support.served_volunteers import ask_without_waiting, volunteer_episode
from tests.support.serving import running_server
from tests.support.volunteers import ask, connected, join, receive_json, serving, start


@pytest.fixture
def client(database_url: str) -> Iterator[TestClient]:
    with serving(database_url) as test_client:
        yield test_client


def test_who_answers_is_chosen_per_episode(client: TestClient) -> None:
    for answerer in ("model", "volunteer", "volunteer_then_model"):
        created = client.post("/api/episodes", json={"env": "alfworld", "seed": 1, "answerer": answerer}).json()
        assert client.get(f"/api/episodes/{created['id']}").json()["answerer"] == answerer
    wrong = client.post("/api/episodes", json={"env": "alfworld", "answerer": "model", "answer_timeout_s": 5})
    assert wrong.status_code == 422 and "answer_timeout_s" in wrong.json()["detail"]
    for bad in ({"answerer": "volunteer_then_model", "answer_timeout_s": 0}, {"answerer": "oracle"}):
        assert client.post("/api/episodes", json={"env": "alfworld", **bad}).status_code == 422
    assert client.get("/api/episodes").json()["total"] == 3


def test_a_question_waits_and_the_episode_refuses_other_steps_meanwhile(client: TestClient, database_url: str) -> None:
    volunteer = join(client, "Bo")
    episode = start(client)
    pending = ask(client, episode["id"])
    assert pending.status_code == 202
    question_id = pending.json()["question_id"]
    assert pending.json() == {"index": 0, "question_id": question_id, "pending": True}
    blocked = client.post(f"/api/episodes/{episode['id']}/steps", json={"text": "look"})
    assert blocked.status_code == 409 and blocked.json()["question_id"] == question_id
    assert f"question {question_id}" in blocked.json()["detail"]
    assert client.get(f"/api/questions/{question_id}", params={"wait": 0}).status_code == 202
    assert client.get(f"/api/episodes/{episode['id']}").json()["turns"] == []
    # Other episodes are not held up by the person thinking.
    other = client.post("/api/episodes", json={"env": "alfworld", "seed": 5}).json()
    assert (
        client.post(f"/api/episodes/{other['id']}/steps", json={"text": "ask: where is the mug?"}).json()["actor"]
        == "model"
    )

    with connected(client, volunteer) as socket:
        offered = socket.receive_json()
        assert (offered["type"], offered["question_id"], offered["question"]) == (
            "question",
            question_id,
            "ask: where is the mug?",
        )
        assert offered["task"] == episode["task"] and offered["dialogue"] == []
        room = HouseholdEpisodeCreate(env="alfworld").build_world()
        _, info = room.reset(seed=5)
        assert offered["briefing"] == info["privileged"]  # the room's true placement of objects
        socket.send_json({"type": "answer", "question_id": question_id, "text": "In the drawer."})
        assert socket.receive_json() == {"type": "answered", "question_id": question_id, "late": False, "answered": 1}
    answered = client.get(f"/api/questions/{question_id}")
    assert answered.status_code == 200
    assert (answered.json()["observation"], answered.json()["actor"], answered.json()["index"]) == (
        "In the drawer.",
        "volunteer",
        0,
    )
    [turn] = client.get(f"/api/episodes/{episode['id']}").json()["turns"]
    assert (turn["reply"], turn["actor"], turn["volunteer"]) == (
        "In the drawer.",
        "volunteer",
        volunteer["anonymous_id"],
    )
    after = client.post(f"/api/episodes/{episode['id']}/steps", json={"text": "think: go on"})
    assert after.status_code == 200 and after.json()["index"] == 1 and after.json()["actor"] == "env"
    assert rows(database_url, "SELECT text, late FROM answers") == [("In the drawer.", False)]


def test_a_waiting_step_returns_the_answer_as_its_observation(client: TestClient) -> None:
    volunteer = join(client)
    episode = start(client)
    got: dict[str, Any] = {}
    with connected(client, volunteer) as socket:
        asking = threading.Thread(target=lambda: got.update(response=ask(client, episode["id"], wait=20)))
        asking.start()
        offered = socket.receive_json()
        socket.send_json({"type": "answer", "question_id": offered["question_id"], "text": "On the table."})
        assert socket.receive_json()["late"] is False
        asking.join(timeout=20)
    assert got["response"].status_code == 200
    assert (got["response"].json()["observation"], got["response"].json()["kind"]) == ("On the table.", "ask")


def test_an_answer_whose_wake_up_never_comes_is_read_when_the_wait_ends(tmp_path: Path) -> None:
    """Answered through another app on the same database, whose wake-ups stay in its own process: the evaluator waiting
    here gets the answer at the wait's deadline, not a 202."""
    database_url = f"sqlite:///{tmp_path / 'askloop.db'}"
    upgrade_database(database_url)
    with serving(database_url) as waiting_here, serving(database_url) as answered_there:
        volunteer = join(answered_there)
        question_id = ask(waiting_here, start(waiting_here)["id"]).json()["question_id"]
        with connected(answered_there, volunteer) as socket:
            assert socket.receive_json()["question_id"] == question_id
            got: dict[str, Any] = {}
            waiting = threading.Thread(
                target=lambda: got.update(
                    response=waiting_here.get(f"/api/questions/{question_id}", params={"wait": 3})
                )
            )
            began = time.monotonic()
            waiting.start()
            time.sleep(1)  # the wait has read the question, pending
            socket.send_json({"type": "answer", "question_id": question_id, "text": "In the drawer."})
            assert socket.receive_json()["late"] is False
            waiting.join(timeout=20)
    assert time.monotonic() - began >= 3  # no wake-up reached the wait: it ran to its deadline
    assert got["response"].status_code == 200, got["response"].text
    assert got["response"].json()["observation"] == "In the drawer."


def test_an_answer_is_delivered_once_and_every_other_one_is_kept_as_late(client: TestClient, database_url: str) -> None:
    volunteer = join(client)
    episode = start(client)
    question_id = ask(client, episode["id"]).json()["question_id"]
    with connected(client, volunteer) as socket:
        assert socket.receive_json()["question_id"] == question_id
        socket.send_json({"type": "answer", "question_id": question_id, "text": "x" * 2001})
        too_long = socket.receive_json()
        assert too_long["type"] == "error" and "2000" in too_long["detail"]
        socket.send_json({"type": "answer", "question_id": question_id + 1000, "text": "hi"})
        assert "not offered to you" in socket.receive_json()["detail"]
        socket.send_json({"type": "answer", "question_id": question_id, "text": "First."})
        assert socket.receive_json()["late"] is False
        socket.send_json({"type": "answer", "question_id": question_id, "text": "Second."})
        assert socket.receive_json() == {"type": "answered", "question_id": question_id, "late": True, "answered": 1}
    turns = client.get(f"/api/episodes/{episode['id']}").json()["turns"]
    assert [t["reply"] for t in turns] == ["First."]
    assert rows(database_url, "SELECT text, late FROM answers ORDER BY id") == [("First.", False), ("Second.", True)]


def test_answers_that_come_together_are_each_delivered_once_or_kept_as_late(
    client: TestClient, database_url: str
) -> None:
    volunteers = [join(client) for _ in range(3)]
    episodes = [start(client, seed=seed) for seed in (5, 6, 7)]
    with ExitStack() as sockets:
        opened = [sockets.enter_context(connected(client, volunteer)) for volunteer in volunteers]
        asked = {ask(client, episode["id"]).json()["question_id"]: episode for episode in episodes}
        held = [socket.receive_json()["question_id"] for socket in opened]
        assert sorted(held) == sorted(asked)
        desk = client.app.state.questions  # type: ignore[attr-defined]
        who = [
            VolunteerRef(volunteer_id, volunteer["anonymous_id"])
            for volunteer in volunteers
            for (volunteer_id,) in rows(
                database_url, f"SELECT id FROM volunteers WHERE anonymous_id = '{volunteer['anonymous_id']}'"
            )
        ]
        answers = [
            (who[0], held[0], "First."),
            (who[0], held[0], "Again."),  # sent twice: the second is late
            (who[2], held[0], "Not mine."),  # never offered to them: refused
            (who[1], held[1], "Second."),
            (who[2], held[2], "Third."),
        ]

        async def together() -> list[dict[str, Any]]:
            return [taken.wire() for taken in await asyncio.gather(*(desk.answer(*answer) for answer in answers))]

        taken = client.portal.call(together)  # type: ignore[attr-defined]
    assert [t.get("late") for t in taken] == [False, True, None, False, False]
    assert "not offered to you" in taken[2]["detail"]
    for question_id, reply in zip(held, ["First.", "Second.", "Third."], strict=True):
        result = client.get(f"/api/questions/{question_id}").json()
        assert (result["observation"], result["actor"]) == (reply, "volunteer")
        turns = client.get(f"/api/episodes/{asked[question_id]['id']}").json()["turns"]
        assert [turn["reply"] for turn in turns] == [reply]
    stored = rows(database_url, "SELECT question_id, text, late FROM answers ORDER BY id")
    assert sorted(stored) == sorted(
        [(held[0], "First.", False), (held[0], "Again.", True), (held[1], "Second.", False), (held[2], "Third.", False)]
    )
    assert rows(database_url, "SELECT ended FROM offers") == [("answered",)] * 3


def test_an_answer_that_cannot_be_stored_with_the_others_fails_alone_and_what_was_typed_is_kept(
    client: TestClient, database_url: str
) -> None:
    volunteers = [join(client) for _ in range(2)]
    episodes = [start(client, seed=seed) for seed in (5, 6)]
    with ExitStack() as sockets:
        opened = [sockets.enter_context(connected(client, volunteer)) for volunteer in volunteers]
        asked = {ask(client, episode["id"]).json()["question_id"]: episode for episode in episodes}
        held = [socket.receive_json()["question_id"] for socket in opened]
        engine = create_engine(database_url)
        with engine.begin() as connection:  # the first question's turn taken behind the server's back
            connection.execute(
                text(
                    'INSERT INTO turns (episode_id, "index", kind, text, reply, actor, reward, created_at, replied_at) '
                    "SELECT id, 0, 'act', 'look', 'elsewhere', 'env', 0, created_at, created_at FROM episodes "
                    "WHERE public_id = :public_id"
                ),
                {"public_id": asked[held[0]]["id"]},
            )
        engine.dispose()
        desk = client.app.state.questions  # type: ignore[attr-defined]
        ids = [
            rows(database_url, f"SELECT id FROM volunteers WHERE anonymous_id = '{v['anonymous_id']}'")[0][0]
            for v in volunteers
        ]
        who = [VolunteerRef(volunteer_id, v["anonymous_id"]) for volunteer_id, v in zip(ids, volunteers, strict=True)]

        async def together() -> list[dict[str, Any]]:
            replies = zip(who, held, ["Blocked.", "Stored."], strict=True)
            return [taken.wire() for taken in await asyncio.gather(*(desk.answer(*reply) for reply in replies))]

        taken = client.portal.call(together)  # type: ignore[attr-defined]
    assert taken[0]["type"] == "error" and "send it again" in taken[0]["detail"]  # the lease is still theirs
    assert (taken[1]["type"], taken[1]["late"]) == ("answered", False)
    assert sorted(rows(database_url, "SELECT text, late FROM answers")) == [("Blocked.", True), ("Stored.", False)]
    statuses = dict(rows(database_url, "SELECT id, status FROM questions"))
    assert (statuses[held[0]], statuses[held[1]]) == ("pending", "answered")
    assert client.get(f"/api/questions/{held[1]}").json()["observation"] == "Stored."


def test_steps_that_come_together_are_each_taken_as_if_alone(client: TestClient, database_url: str) -> None:
    asked, thinking, by_model = start(client, seed=5), start(client, seed=6), start(client, seed=7, answerer="model")
    for episode in (asked, thinking, by_model):  # each episode in memory, as a running one is
        assert client.post(f"/api/episodes/{episode['id']}/steps", json={"text": "think: first."}).status_code == 200
    steps = [
        (asked["id"], "ask: where is the mug?"),
        (thinking["id"], "think: hmm."),
        (thinking["id"], "ask: where is the mug?"),  # after the thought
        (by_model["id"], "ask: where is the mug?"),
        ("e-no-such-episode", "think: hmm."),
        (asked["id"], "ask: and the knife?"),  # its question waits
    ]
    taker = client.app.state.steps  # type: ignore[attr-defined]

    async def together() -> list[Any]:
        taking = (taker.take(EvaluatorStep(None, episode_id, text)) for episode_id, text in steps)
        return list(await asyncio.gather(*taking, return_exceptions=True))

    taken = client.portal.call(together)  # type: ignore[attr-defined]
    results = [outcome if isinstance(outcome, Exception) else outcome[0] for outcome in taken]
    assert [type(result).__name__ for result in results] == [
        "PendingQuestion",
        "StepResult",
        "PendingQuestion",
        "StepResult",
        "EpisodeNotFoundError",
        "QuestionPendingError",
    ]
    assert (results[1].index, results[1].observation) == (1, "OK.")
    assert (results[2].index, results[3].actor, results[3].index) == (2, "model", 1)
    assert results[5].question_id == results[0].question_id
    pending = rows(database_url, "SELECT id, \"index\", text FROM questions WHERE status = 'pending' ORDER BY id")
    assert sorted(pending) == sorted(
        [(results[0].question_id, 1, "ask: where is the mug?"), (results[2].question_id, 2, "ask: where is the mug?")]
    )
    turns = client.get(f"/api/episodes/{thinking['id']}").json()["turns"]
    assert [turn["text"] for turn in turns] == ["think: first.", "think: hmm."]
    assert client.get(f"/api/episodes/{by_model['id']}").json()["turns"][1]["actor"] == "model"


def test_a_lapsed_lease_passes_the_question_on_and_the_late_answer_is_not_delivered(database_url: str) -> None:
    with serving(database_url, volunteer_lease_s=0.5) as client:
        slow, quick = join(client), join(client)
        episode = start(client)
        question_id = ask(client, episode["id"]).json()["question_id"]
        with connected(client, slow) as slow_socket:
            assert slow_socket.receive_json()["question_id"] == question_id
            with connected(client, quick) as quick_socket:
                assert slow_socket.receive_json() == {
                    "type": "withdrawn",
                    "question_id": question_id,
                    "reason": "time_up",
                }
                assert quick_socket.receive_json()["question_id"] == question_id
                slow_socket.send_json({"type": "answer", "question_id": question_id, "text": "Too slow."})
                assert slow_socket.receive_json()["late"] is True
                quick_socket.send_json({"type": "answer", "question_id": question_id, "text": "In time."})
                assert quick_socket.receive_json()["late"] is False
        assert client.get(f"/api/questions/{question_id}").json()["observation"] == "In time."
    ended = rows(database_url, "SELECT ended FROM offers ORDER BY id")
    assert ended == [("expired",), ("answered",)]
    assert rows(database_url, "SELECT text, late FROM answers ORDER BY id") == [
        ("Too slow.", True),
        ("In time.", False),
    ]


def test_a_skip_goes_to_someone_else_first_and_back_only_when_nobody_else_is_free(
    client: TestClient, database_url: str
) -> None:
    first, second = join(client), join(client)
    episode = start(client)
    question_id = ask(client, episode["id"]).json()["question_id"]
    with connected(client, first) as first_socket:
        assert first_socket.receive_json()["question_id"] == question_id
        with connected(client, second) as second_socket:
            first_socket.send_json({"type": "skip", "question_id": question_id})
            assert first_socket.receive_json() == {"type": "skipped", "question_id": question_id, "skipped": True}
            assert second_socket.receive_json()["question_id"] == question_id
            second_socket.send_json({"type": "skip", "question_id": question_id})
            assert second_socket.receive_json()["skipped"] is True
            assert first_socket.receive_json()["question_id"] == question_id  # both skipped: the one who skipped first
            first_socket.send_json({"type": "answer", "question_id": question_id, "text": "Fine: in the sink."})
            assert first_socket.receive_json()["late"] is False
    assert rows(database_url, "SELECT ended FROM offers ORDER BY id") == [("skipped",), ("skipped",), ("answered",)]


def test_a_question_that_waits_for_a_free_volunteer_reaches_them_as_soon_as_they_answer(client: TestClient) -> None:
    volunteer = join(client)
    first, second = start(client), start(client, seed=6)
    with connected(client, volunteer) as socket:
        first_question = ask(client, first["id"]).json()["question_id"]
        assert socket.receive_json()["question_id"] == first_question
        second_question = ask(client, second["id"]).json()["question_id"]  # nobody is free for it: it waits
        socket.send_json({"type": "answer", "question_id": first_question, "text": "In the sink."})
        answered_at = time.monotonic()
        came = {message["type"]: message for message in (socket.receive_json(), socket.receive_json())}
        waited = time.monotonic() - answered_at
    assert came["answered"]["late"] is False and came["question"]["question_id"] == second_question
    assert waited < 5  # at once, not at the desk's next deadline (30 s or a lease away)


@pytest.mark.parametrize("settle_s, after_the_step", [(30.0, True), (0.05, False)])
def test_a_routing_round_waits_a_moment_for_the_steps_being_taken(
    database_url: str, settle_s: float, after_the_step: bool
) -> None:
    """A question asked while another step is being taken is offered once that step is stored (questions asked at once
    go out in one round), but a slow step holds it back no longer than ``routing_settle_s``."""
    with scripted_openai() as human, serving(database_url, routing_settle_s=settle_s) as client:
        human.script({"delay": 2.0, "text": "It is in drawer 1."})
        llm = {"base_url": human.base_url, "model": "human-model"}
        slow, asked = start(client, answerer="llm_model", answerer_llm=llm), start(client, seed=6)
        with connected(client, join(client)) as socket:
            slow_step = threading.Thread(target=ask, args=(client, slow["id"]))
            slow_step.start()
            while not human.requests:  # the slow step is being taken: its human model is thinking
                time.sleep(0.01)
            question_id = ask(client, asked["id"]).json()["question_id"]
            assert socket.receive_json()["question_id"] == question_id
            stored = rows(
                database_url,
                f"SELECT count(*) FROM turns JOIN episodes ON episodes.id = turns.episode_id WHERE public_id = '{slow['id']}'",
            )
            slow_step.join()
    assert stored == [(1 if after_the_step else 0,)]


def test_the_human_model_answers_after_the_timeout(client: TestClient) -> None:
    episode = start(client, answerer="volunteer_then_model", answer_timeout_s=1)
    started = time.monotonic()
    response = ask(client, episode["id"], wait=10)
    assert response.status_code == 200 and time.monotonic() - started < 8
    assert response.json()["actor"] == "model"
    model = client.post("/api/episodes", json={"env": "alfworld", "seed": 5}).json()
    expected = client.post(f"/api/episodes/{model['id']}/steps", json={"text": "ask: where is the mug?"}).json()
    assert response.json()["observation"] == expected["observation"]
    [turn] = client.get(f"/api/episodes/{episode['id']}").json()["turns"]
    assert (turn["actor"], turn["volunteer"]) == ("model", None)


def test_after_a_restart_the_question_comes_back_to_its_holder_or_goes_to_another(database_url: str) -> None:
    with serving(database_url) as client:
        holder, other = join(client), join(client)
        episode = start(client)
        question_id = ask(client, episode["id"]).json()["question_id"]
        with connected(client, holder) as socket:
            assert socket.receive_json()["question_id"] == question_id
    with serving(
        database_url, volunteer_reconnect_s=30
    ) as client:  # a new process: the world is rebuilt from the database
        with connected(client, holder) as socket:
            assert socket.receive_json()["question_id"] == question_id
            socket.send_json({"type": "answer", "question_id": question_id, "text": "Back again: the drawer."})
            assert socket.receive_json()["late"] is False
        assert client.get(f"/api/questions/{question_id}").json()["observation"] == "Back again: the drawer."
        second = ask(client, episode["id"], "ask: and the key?").json()["question_id"]
        with connected(client, holder) as socket:
            assert socket.receive_json()["question_id"] == second
    # The holder does not come back: after the grace, another volunteer has it.
    with serving(database_url) as client, connected(client, other) as socket:
        offered = socket.receive_json()
        assert offered["question_id"] == second and [t["reply"] for t in offered["dialogue"]] == [
            "Back again: the drawer."
        ]
    ended = rows(database_url, f"SELECT ended FROM offers WHERE question_id = {second} ORDER BY id")
    assert ended == [("disconnected",), (None,)]  # still held: its holder left as the server stopped


def test_the_event_stream_pushes_every_turn_question_and_answer(client: TestClient) -> None:
    volunteer = join(client)
    episode = start(client)
    client.post(f"/api/episodes/{episode['id']}/steps", json={"text": "think: first"})
    with client.websocket_connect(f"/api/episodes/{episode['id']}/events") as events:
        assert events.receive_json()["text"] == "think: first"  # what was stored before connecting comes first
        question_id = ask(client, episode["id"]).json()["question_id"]
        assert events.receive_json() == {
            "type": "question",
            "question_id": question_id,
            "index": 1,
            "text": "ask: where is the mug?",
            "kind": "question",
        }
        with connected(client, volunteer) as socket:
            socket.receive_json()
            socket.send_json({"type": "answer", "question_id": question_id, "text": "Right here."})
            socket.receive_json()
        assert events.receive_json() == {"type": "answer", "question_id": question_id, "index": 1, "actor": "volunteer"}
        turn = events.receive_json()
        assert (turn["type"], turn["reply"], turn["question_id"], turn["volunteer"]) == (
            "turn",
            "Right here.",
            question_id,
            volunteer["anonymous_id"],
        )
    with pytest.raises(WebSocketDisconnect), client.websocket_connect("/api/episodes/999999/events") as missing:
        missing.receive_json()


def test_an_arm_question_is_briefed_with_the_hidden_facts_and_counted_once(client: TestClient) -> None:
    volunteer = join(client)
    body = {"env": "arm", "task": "task2", "params": {"y": 3}, "seed": 3, "answerer": "volunteer"}
    created = client.post("/api/episodes", json=body).json()
    with connected(client, volunteer) as socket:
        for base in (1, 2):  # task 2 with three bases allows two questions
            pending = ask(client, created["id"], f"ask: what colour does base {base} want?")
            assert pending.status_code == 202
            offered = socket.receive_json()
            assert f"The # {base} base wants the " in offered["briefing"]
            socket.send_json({"type": "answer", "question_id": offered["question_id"], "text": "Blue."})
            got = socket.receive_json()
            assert got.get("late") is False, got
    refused = ask(client, created["id"], "ask: what colour does base 3 want?")
    assert refused.status_code == 200 and refused.json()["actor"] == "env"  # the world's own refusal, no question
    assert [t["actor"] for t in client.get(f"/api/episodes/{created['id']}").json()["turns"]] == [
        "volunteer",
        "volunteer",
        "env",
    ]


def test_consent_is_required(client: TestClient) -> None:
    version = client.get("/api/volunteers/consent").json()["version"]
    refused = client.post("/api/volunteers", json={"consent": False, "consent_version": version})
    assert refused.status_code == 422 and "consent" in refused.json()["detail"]
    stale = client.post("/api/volunteers", json={"consent": True, "consent_version": "1999-01-01"})
    assert stale.status_code == 422
    with client.websocket_connect("/api/volunteers/socket") as socket:
        socket.send_json({"type": "hello", "session": "not-a-session"})
        assert socket.receive_json()["type"] == "error"


def test_in_the_ambiguous_variant_the_volunteer_is_told_which_instance_is_wanted(client: TestClient) -> None:
    volunteer = join(client)
    episode = start(client, variant="ambiguous")
    room = HouseholdEpisodeCreate(env="alfworld", variant="ambiguous").build_world()
    _, info = room.reset(seed=5)
    wanted = info["privileged"].split(" You are looking for ")[1].removesuffix(".")
    ask(client, episode["id"], "ask: which one do you want?")
    with connected(client, volunteer) as socket:
        briefing = socket.receive_json()["briefing"]
    assert briefing == info["privileged"] and briefing.endswith(f"You are looking for {wanted}.")
    assert wanted not in episode["observation"].split("Your task is to:")[1]


def test_a_message_the_socket_cannot_take_gets_an_error_and_the_socket_stays(client: TestClient) -> None:
    volunteer = join(client)
    episode = start(client)
    with connected(client, volunteer) as socket:
        question_id = ask(client, episode["id"]).json()["question_id"]
        assert socket.receive_json()["question_id"] == question_id
        for bad in (2**63, 0, True, "1"):
            socket.send_json({"type": "skip", "question_id": bad})
            assert socket.receive_json()["type"] == "error"
        socket.send_json({"type": "answer", "question_id": question_id, "text": "In the drawer."})
        assert socket.receive_json() == {"type": "answered", "question_id": question_id, "late": False, "answered": 1}
        socket.send_bytes(b"\x00")  # the page sends text only: the socket is closed as a protocol error
        with pytest.raises(WebSocketDisconnect) as closed:
            socket.receive_json()
    assert closed.value.code == 4400


@pytest.mark.slow
def test_a_socket_closed_before_its_welcome_is_offered_nothing(tmp_path: Path) -> None:
    database_url = f"sqlite:///{tmp_path / 'ghost.db'}"
    upgrade_database(database_url)
    with running_server(database_url) as base:
        version = httpx.get(f"{base}/api/volunteers/consent").json()["version"]
        ghost, present = (
            httpx.post(
                f"{base}/api/volunteers",
                json={"consent": True, "consent_version": version},
                headers=RESEARCHER_HEADERS,
            ).json()
            for _ in range(2)
        )
        socket_url = base.replace("http", "ws") + "/api/volunteers/socket"
        with connect_socket(socket_url) as closing:  # the tab closes right after its hello
            closing.send(json.dumps({"type": "hello", "session": ghost["session"]}))
        deadline = time.monotonic() + 10
        while rows(database_url, "SELECT count(*) FROM volunteer_connections WHERE disconnected_at IS NULL") != [(0,)]:
            assert time.monotonic() < deadline, "the closed socket's connection stayed open"
            time.sleep(0.05)
        with connect_socket(socket_url) as socket:
            socket.send(json.dumps({"type": "hello", "session": present["session"]}))
            assert json.loads(socket.recv(timeout=10))["type"] == "welcome"
            episode = volunteer_episode(base, env="alfworld", seed=5)
            asked = ask_without_waiting(base, episode["id"], "ask: where is the mug?")
            assert json.loads(socket.recv(timeout=10))["question_id"] == asked["question_id"]


def receive_within(socket: Any, seconds: float) -> dict[str, Any] | None:
    """The socket's next message if it comes within ``seconds``, else None (the test client's sockets wait forever)."""
    got: dict[str, Any] = {}
    receiving = threading.Thread(target=lambda: got.update(message=socket.receive_json()), daemon=True)
    receiving.start()
    receiving.join(seconds)
    return got.get("message")


@pytest.mark.postgres
def test_across_processes_a_skipped_question_goes_to_a_free_volunteer_of_the_other_first(postgres_url: str) -> None:
    """The wait for the other process's volunteers is 3 s here, long enough for a loaded machine. Once in CI, half a
    second was not: the question went back to the volunteer who skipped it before the other process offered it."""
    empty_postgres(postgres_url)
    elsewhere_first = {"routing_elsewhere_first_s": 3.0}
    with serving(postgres_url, **elsewhere_first) as here, serving(postgres_url, **elsewhere_first) as there:
        skipper, other = join(here), join(here)
        episode = start(here)
        with connected(here, skipper) as skipper_socket:
            question_id = ask(here, episode["id"]).json()["question_id"]
            assert skipper_socket.receive_json()["question_id"] == question_id
            with connected(there, other) as other_socket:
                skipper_socket.send_json({"type": "skip", "question_id": question_id})
                assert skipper_socket.receive_json()["skipped"] is True
                offered = receive_within(other_socket, 10)
                assert offered is not None and offered["question_id"] == question_id
                other_socket.send_json({"type": "skip", "question_id": question_id})
                assert other_socket.receive_json()["skipped"] is True
                assert skipper_socket.receive_json()["question_id"] == question_id  # both had it: back to the first
                offers = rows(postgres_url, "SELECT volunteer_id, ended FROM offers ORDER BY id")
    assert [ended for _, ended in offers] == ["skipped", "skipped", None]
    assert offers[0][0] == offers[2][0] != offers[1][0]


def test_a_question_offered_while_a_connecting_volunteer_s_held_question_is_read_is_sent_once(
    client: TestClient, database_url: str
) -> None:
    """A round that offers a connecting volunteer a question after their welcome, while the question they held is being
    read, has sent it: the read, which finds it as theirs, does not send it again (the page showed it twice)."""
    volunteer = join(client, "Bo")
    question_id = ask(client, start(client)["id"]).json()["question_id"]  # nobody is connected: nobody holds it
    engine = client.app.state.engine  # type: ignore[attr-defined]
    armed = threading.Event()
    armed.set()

    def round_first(_connection: Any, _cursor: Any, statement: str, *_: Any) -> None:
        """Before the connection's read of the question the volunteer held: a round offers them one."""
        if "offers.volunteer_id = " in statement and "ORDER BY offers.id DESC" in statement and armed.is_set():
            armed.clear()
            client.portal.call(client.app.state.questions.poke)  # type: ignore[attr-defined]
            deadline = time.monotonic() + 10
            while not rows(database_url, f"SELECT id FROM offers WHERE question_id = {question_id}"):
                assert time.monotonic() < deadline, "the round offered nothing"
                time.sleep(0.02)

    event.listen(engine, "before_cursor_execute", round_first)
    try:
        with connected(client, volunteer) as socket:
            socket.send_json({"type": "queue"})
            sent = [receive_json(socket, waiting_for="a question, then the queue's figures")]
            while sent[-1]["type"] != "queue":
                sent.append(receive_json(socket, waiting_for="the queue's figures"))
    finally:
        event.remove(engine, "before_cursor_execute", round_first)
    assert not armed.is_set()
    assert [(m["type"], m.get("question_id")) for m in sent] == [("question", question_id), ("queue", None)]


def test_a_page_back_after_its_lease_lapsed_is_told_the_question_it_shows_is_gone(client: TestClient) -> None:
    holder, other = join(client), join(client)
    episode = start(client)
    with connected(client, holder) as socket:
        question_id = ask(client, episode["id"]).json()["question_id"]
        assert socket.receive_json()["question_id"] == question_id
    with connected(client, other) as socket:  # the holder's grace time (0.2 s) runs out: the other has it
        assert socket.receive_json()["question_id"] == question_id
        with connected(client, holder, showing=question_id) as back:
            assert back.receive_json() == {"type": "withdrawn", "question_id": question_id, "reason": "not_yours"}


def test_what_the_desk_pushes_while_a_page_message_is_handled_follows_its_replies() -> None:
    """The page reads "answered" before the next question, even when a routing round offered that question while the
    answer was being stored (CI saw the question first)."""
    app = FastAPI()

    @app.websocket("/socket")
    async def socket(websocket: WebSocket) -> None:
        await websocket.accept()
        link = PageSocket(websocket)
        await websocket.receive_text()
        async with link.handling():
            await link.send({"type": "question"})  # a round's push, made while the answer is stored
            await link.reply({"type": "answered"})
        await link.send({"type": "withdrawn"})  # once handled, a push goes out at once

    with TestClient(app) as test_client, test_client.websocket_connect("/socket") as page:
        page.send_text("answer")
        assert [page.receive_json()["type"] for _ in range(3)] == ["answered", "question", "withdrawn"]
