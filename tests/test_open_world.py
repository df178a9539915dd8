"""The open world over REST and the volunteers' socket: a volunteer holds the episode, carries out its steps and says
what they see (with a photo), answers its questions, and ends it; on SQLite and PostgreSQL."""

from __future__ import annotations

import base64
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from fastapi.testclient import TestClient

from askloop.backend.services.photos import MAX_PHOTO_BYTES
from askloop.sim import make
from askloop.sim.open_world import BRIEFING, NoPersonError, replaying_observations
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.database import rows
from tests.support.open_world import PACK_UP, jpeg, observe, png, png_declaring
from tests.support.volunteers import connected, join, serving


def test_the_open_world_asks_its_observer_and_has_no_model_of_the_person() -> None:
    seen: list[str | None] = []
    env = make("open", task=PACK_UP, observer=lambda action: seen.append(action) or f"after {action}")
    assert env.reset() == ("after None", {"won": False, "admissible_commands": [], "privileged": BRIEFING})
    assert env.step("think: start with the laptop")[0] == "OK."
    observation, reward, terminated, truncated, info = env.step("disconnect the laptop")
    assert (observation, reward, terminated, truncated, info["kind"]) == (
        "after disconnect the laptop",
        0.0,
        False,
        False,
        "act",
    )
    assert seen == [None, "disconnect the laptop"]
    replay = replaying_observations(["desk", "sink"], lambda action: "live")
    assert [replay(None), replay("go"), replay("go")] == ["desk", "sink", "live"]
    with pytest.raises(NoPersonError):
        make("open", task=PACK_UP).reset()  # no observer: nobody to look
    with pytest.raises(NoPersonError):
        env.step("ask: anything else?")  # no model of the person: only a person answers


def test_an_open_episode_with_its_volunteer_from_first_look_to_task_done(database_url: str) -> None:
    with serving(database_url) as client:
        client.headers.update(RESEARCHER_HEADERS)
        holder, other = join(client, "Ann"), join(client)
        waiting = client.post("/api/episodes", params={"wait": 0}, json={"env": "open", "task": PACK_UP})
        assert waiting.status_code == 202, waiting.text
        look = waiting.json()
        episode_id = look["episode_id"]
        assert (look["index"], look["pending"]) == (-1, True)
        blocked = client.post(f"/api/episodes/{episode_id}/steps", json={"text": "look"})
        assert blocked.status_code == 409 and blocked.json()["question_id"] == look["question_id"]
        with connected(client, holder) as socket:
            offered = socket.receive_json()
            assert (offered["kind"], offered["question_id"], offered["task"], offered["open_world"]) == (
                "look",
                look["question_id"],
                PACK_UP,
                True,
            )
            desk = "A laptop on a desk, a water bottle and a backpack."
            assert (
                observe(
                    client,
                    holder,
                    look["question_id"],
                    desk,
                    media_type="image/png",
                    data=base64.b64encode(png()).decode(),
                ).status_code
                == 200
            )
            first = client.get(f"/api/questions/{look['question_id']}", params={"wait": 5}).json()
            assert (first["id"], first["observation"], first["photo"]) == (
                episode_id,
                desk,
                f"/api/episodes/{episode_id}/turns/-1/photo",
            )
            photo = client.get(first["photo"])
            assert (photo.status_code, photo.headers["content-type"], photo.content) == (200, "image/png", png())
            assert client.get(first["photo"], headers={"Authorization": "Bearer wrong"}).status_code == 401
            reviewed = client.get(f"/api/review/episodes/{episode_id}").json()["photos"]
            assert reviewed == [{"index": -1, "url": first["photo"], "caption": desk}]  # the review page shows it

            # Another volunteer comes: the episode's next step still goes to its holder.
            with connected(client, other):
                step = client.post(
                    f"/api/episodes/{episode_id}/steps", params={"wait": 0}, json={"text": "disconnect the laptop"}
                )
                assert step.status_code == 202
                action = socket.receive_json()
                assert (action["kind"], action["question"], action["question_id"]) == (
                    "action",
                    "disconnect the laptop",
                    step.json()["question_id"],
                )
                before = rows(database_url, "SELECT count(*) FROM answers")
                for bad, status in (
                    ({"media_type": "image/gif", "data": base64.b64encode(b"GIF89a").decode()}, 415),
                    ({"media_type": "image/png", "data": base64.b64encode(b"\x89PNG not really").decode()}, 422),
                    ({"media_type": "image/jpeg", "data": base64.b64encode(png()).decode()}, 422),
                    ({"media_type": "image/png", "data": base64.b64encode(b"x" * (5 * 1024 * 1024 + 1)).decode()}, 413),
                    ({"media_type": "image/png", "data": base64.b64encode(b"x" * (7 * 1024 * 1024)).decode()}, 413),
                    ({"media_type": "image/png", "data": "%%% not base64"}, 422),
                ):
                    refused = observe(client, holder, action["question_id"], "Done.", **bad)
                    assert refused.status_code == status and refused.json()["detail"], refused.text
                    if status == 413:  # over the photo's limit, or over the request's: each says what the limit is
                        assert str(MAX_PHOTO_BYTES) in refused.json()["detail"]
                for media_type, data, problem in (
                    ("image/png", png_declaring(30000, 30000), "pixels"),  # a decompression bomb
                    ("image/png", png_declaring(5001, 5001), "5001 x 5001 pixels, over the limit of 25000000"),
                    ("image/jpeg", jpeg()[:-2], "cut short"),
                    ("image/png", png()[:-12], "cut short"),
                ):
                    photo = {"media_type": media_type, "data": base64.b64encode(data).decode()}
                    refused = observe(client, holder, action["question_id"], "Done.", **photo)
                    assert refused.status_code == 422 and problem in refused.json()["detail"], refused.text
                assert observe(client, holder, action["question_id"], " ").status_code == 422
                assert observe(client, other, action["question_id"], "Mine!").status_code == 409
                assert rows(database_url, "SELECT count(*) FROM answers") == before
                assert rows(database_url, "SELECT count(*) FROM photos") == [(1,)]  # the first look's
                assert client.get(f"/api/questions/{action['question_id']}", params={"wait": 0}).status_code == 202
                observed = observe(client, holder, action["question_id"], "You disconnect the laptop.")
                assert observed.status_code == 200 and observed.json()["late"] is False
                result = client.get(f"/api/questions/{action['question_id']}", params={"wait": 5}).json()
                assert (result["observation"], result["kind"], result["actor"], result["photo"]) == (
                    "You disconnect the laptop.",
                    "act",
                    "volunteer",
                    None,
                )
                asked: dict[str, Any] = {}
                asking = threading.Thread(
                    target=lambda: asked.update(
                        response=client.post(
                            f"/api/episodes/{episode_id}/steps",
                            params={"wait": 20},
                            json={"text": "ask: Besides the laptop, do you need to pack anything else?"},
                        )
                    )
                )
                asking.start()
                question = socket.receive_json()
                assert (question["kind"], question["dialogue"][0]["reply"]) == (
                    "question",
                    "You disconnect the laptop.",
                )
                socket.send_json({"type": "answer", "question_id": question["question_id"], "text": "My mouse."})
                assert socket.receive_json()["late"] is False
                asking.join(timeout=20)
                assert asked["response"].json()["observation"] == "My mouse."
                step = client.post(
                    f"/api/episodes/{episode_id}/steps",
                    params={"wait": 0},
                    json={"text": "put the mouse in the backpack"},
                )
                assert socket.receive_json()["kind"] == "action"
                socket.send_json({"type": "end", "episode_id": episode_id, "done": True})
                assert socket.receive_json() == {"type": "ended", "episode_id": episode_id, "outcome": "won"}
                last = client.get(f"/api/questions/{step.json()['question_id']}", params={"wait": 5}).json()
                assert (last["done"], last["won"], last["terminated"]) == (True, True, True)
                assert "task is done" in last["observation"]
        episode = client.get(f"/api/episodes/{episode_id}").json()
        assert (episode["status"], episode["outcome"], episode["observation"]) == ("finished", "won", desk)
        assert [(t["kind"], t["actor"]) for t in episode["turns"]] == [
            ("act", "volunteer"),
            ("ask", "volunteer"),
            ("act", "volunteer"),
        ]
        assert {t["volunteer"] for t in episode["turns"]} == {holder["anonymous_id"]}
        stored = rows(database_url, 'SELECT "index", media_type, size FROM photos')
        assert stored == [(-1, "image/png", len(png()))]
        # Erased on request: the photo goes, and the first observation she typed with it.
        assert client.post(f"/api/review/volunteers/{holder['anonymous_id']}/erase").status_code == 200
        assert client.get(f"/api/episodes/{episode_id}/turns/-1/photo").status_code == 404
        assert desk not in client.get(f"/api/episodes/{episode_id}").json()["observation"]
        assert desk not in str(client.get(f"/api/questions/{look['question_id']}").json())
    assert rows(database_url, "SELECT ended FROM episode_holds") == [("finished",)]
    assert rows(database_url, "SELECT count(*) FROM photos") == [(0,)]


def test_an_open_episode_goes_to_another_volunteer_only_once_its_holder_is_gone(database_url: str) -> None:
    with serving(database_url) as client:  # a grace time of 0.2 s
        client.headers.update(RESEARCHER_HEADERS)
        holder, other = join(client), join(client)
        look = client.post("/api/episodes", params={"wait": 0}, json={"env": "open", "task": PACK_UP}).json()
        episode_id = look["episode_id"]
        with connected(client, holder) as socket:
            assert socket.receive_json()["kind"] == "look"
            assert observe(client, holder, look["question_id"], "A desk.").status_code == 200
        with connected(client, other) as socket:  # the holder is gone past the grace time
            step = client.post(f"/api/episodes/{episode_id}/steps", params={"wait": 0}, json={"text": "go to the desk"})
            action = socket.receive_json()
            assert (action["kind"], action["question_id"]) == ("action", step.json()["question_id"])
            assert observe(client, other, action["question_id"], "You are at the desk.").status_code == 200
            socket.send_json({"type": "end", "episode_id": episode_id, "done": False})
            assert socket.receive_json() == {"type": "ended", "episode_id": episode_id, "outcome": "lost"}
        assert client.post(f"/api/episodes/{episode_id}/steps", json={"text": "look"}).status_code == 409
    holds = rows(database_url, "SELECT volunteer_id, ended FROM episode_holds ORDER BY id")
    assert [ended for _, ended in holds] == ["disconnected", "finished"] and holds[0][0] != holds[1][0]


def test_a_holder_back_within_the_grace_time_is_told_they_still_hold_the_episode(database_url: str) -> None:
    with serving(database_url, volunteer_reconnect_s=30) as client:
        holder = join(client)
        look = client.post("/api/episodes", params={"wait": 0}, json={"env": "open", "task": PACK_UP}).json()
        with connected(client, holder) as socket:
            assert socket.receive_json()["kind"] == "look"
            assert observe(client, holder, look["question_id"], "A desk.").status_code == 200
        with connected(client, holder) as socket:
            assert socket.receive_json() == {"type": "holding", "episode_id": look["episode_id"], "task": PACK_UP}
            assert rows(database_url, "SELECT ended, left_at FROM episode_holds") == [(None, None)]  # back, and held


@contextmanager
def holding(client: TestClient, volunteer: dict[str, Any], **options: Any) -> Iterator[tuple[Any, str]]:
    """The volunteer connected, holding a new open episode (its first look seen): their socket and the episode's id."""
    look = client.post("/api/episodes", params={"wait": 0}, json={"env": "open", "task": PACK_UP, **options}).json()
    with connected(client, volunteer) as socket:
        assert socket.receive_json()["kind"] == "look"
        assert observe(client, volunteer, look["question_id"], "A desk.").status_code == 200
        yield socket, look["episode_id"]


def test_the_last_step_seen_through_http_says_the_episode_is_over(database_url: str) -> None:
    with serving(database_url) as client:
        holder = join(client)
        with holding(client, holder, max_steps=1) as (socket, episode_id):
            step = client.post(
                f"/api/episodes/{episode_id}/steps", params={"wait": 0}, json={"text": "take the laptop"}
            )
            assert socket.receive_json()["question_id"] == step.json()["question_id"]
            last = observe(client, holder, step.json()["question_id"], "You hold the laptop.")
        assert last.status_code == 200, last.text
        assert (last.json()["late"], last.json()["episode_over"]) == (False, episode_id)
    assert rows(database_url, "SELECT status, outcome FROM episodes") == [("finished", "truncated")]


def test_an_open_episode_ended_by_the_agents_own_turn_frees_its_holder_for_other_questions(database_url: str) -> None:
    with serving(database_url) as client:
        holder = join(client)
        with holding(client, holder, max_steps=1) as (socket, episode_id):
            last = client.post(f"/api/episodes/{episode_id}/steps", json={"text": "think: where to start?"})
            assert last.json()["done"] is True
            assert socket.receive_json() == {"type": "ended", "episode_id": episode_id, "outcome": "truncated"}
            household = client.post("/api/episodes", json={"env": "alfworld", "seed": 5, "answerer": "volunteer"})
            asked = client.post(
                f"/api/episodes/{household.json()['id']}/steps", params={"wait": 0}, json={"text": "ask: where?"}
            )
            assert socket.receive_json()["question_id"] == asked.json()["question_id"]
    assert rows(database_url, "SELECT ended FROM episode_holds") == [("finished",)]


def test_a_volunteer_who_takes_over_a_step_may_end_the_episode_at_once(database_url: str) -> None:
    with serving(database_url) as client:  # a grace time of 0.2 s
        holder, other = join(client), join(client)
        look = client.post("/api/episodes", params={"wait": 0}, json={"env": "open", "task": PACK_UP}).json()
        with connected(client, holder) as socket:
            assert socket.receive_json()["kind"] == "look"
            assert observe(client, holder, look["question_id"], "A desk.").status_code == 200
        with connected(client, other) as socket:  # the holder is gone past the grace time
            client.post(
                f"/api/episodes/{look['episode_id']}/steps", params={"wait": 0}, json={"text": "close the laptop"}
            )
            assert socket.receive_json()["kind"] == "action"
            socket.send_json({"type": "end", "episode_id": look["episode_id"], "done": False})
            assert socket.receive_json() == {"type": "ended", "episode_id": look["episode_id"], "outcome": "lost"}
    assert rows(database_url, "SELECT ended FROM episode_holds ORDER BY id") == [("disconnected",), ("finished",)]


def test_a_finished_open_episode_is_reviewed_among_the_open_ones_with_nothing_pending(database_url: str) -> None:
    with serving(database_url) as client:
        holder = join(client)
        client.post("/api/episodes", json={"env": "alfworld", "seed": 1})
        with holding(client, holder) as (socket, episode_id):
            socket.send_json({"type": "end", "episode_id": episode_id, "done": True})
            assert socket.receive_json()["outcome"] == "won"
        listed = client.get("/api/review/episodes", params={"env": "open"})
        assert [item["id"] for item in listed.json()["items"]] == [episode_id]
        reviewed = client.get(f"/api/review/episodes/{episode_id}").json()
    assert (reviewed["pending_question"], reviewed["turns"]) == (None, [])
