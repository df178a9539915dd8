"""The REST API on real databases: episodes, turns, and what bad input gets."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from askloop.backend.core.config import Settings
from askloop.backend.main import create_app
from tests.support.auth import RESEARCHER_HEADERS, evaluator_headers


def start(client: TestClient, **body) -> dict:
    response = client.post("/api/episodes", json={"env": "alfworld", "seed": 7, **body})
    assert response.status_code == 201, response.text
    return response.json()


def step(client: TestClient, episode_id: str, text: str) -> dict:
    response = client.post(f"/api/episodes/{episode_id}/steps", json={"text": text})
    assert response.status_code == 200, response.text
    return response.json()


def test_health(client: TestClient) -> None:
    assert client.get("/api/health").json() == {"status": "ok"}


def test_episode_turns_are_stored_in_order_with_their_actors(client: TestClient) -> None:
    episode = start(client)
    assert episode["observation"].startswith("You are in the middle of a room. Looking quickly around you, you see ")
    assert episode["observation"].endswith(f"Your task is to: {episode['task']}")
    target = episode["task"].split()[2]  # "put a mug in ..." / "look at mug under ..."

    thought = step(client, episode["id"], "think: I need to find it. Let me ask that person.")
    answer = step(client, episode["id"], f"ask: Where is the {target}?")
    place = answer["observation"].split(" is in ")[1].split(",")[0].rstrip(".")
    action = step(client, episode["id"], f"go to {place}")
    nonsense = step(client, episode["id"], "dance with the fridge")

    assert (thought["index"], thought["kind"], thought["observation"]) == (0, "think", "OK.")
    assert (answer["kind"], answer["actor"]) == ("ask", "model")
    assert answer["observation"].startswith(f"{target} ")
    assert action["kind"] == "act" and action["actor"] == "env"
    assert place in action["observation"]
    assert nonsense["observation"] == "Nothing happens."
    assert f"go to {place}" not in action["admissible_commands"]

    stored = client.get(f"/api/episodes/{episode['id']}").json()
    assert [(t["index"], t["kind"], t["actor"]) for t in stored["turns"]] == [
        (0, "think", "env"),
        (1, "ask", "model"),
        (2, "act", "env"),
        (3, "act", "env"),
    ]
    assert [t["reply"] for t in stored["turns"]] == [
        thought["observation"],
        answer["observation"],
        action["observation"],
        "Nothing happens.",
    ]
    assert all(t["created_at"].endswith(("+00:00", "Z")) for t in stored["turns"])
    assert stored["status"] == "running" and stored["seed"] == 7 and stored["answerer"] == "model"


def test_same_seed_same_episode(client: TestClient) -> None:
    first, second = start(client, seed=11), start(client, seed=11)
    assert first["observation"] == second["observation"]
    replies = [
        [step(client, e["id"], c)["observation"] for c in ("ask: Where is the mug?", "go to drawer 1")]
        for e in (first, second)
    ]
    assert replies[0] == replies[1]
    assert start(client, seed=12)["observation"] != first["observation"]


ROOM = {
    "receptacles": [{"name": "sidetable 1"}, {"name": "drawer 1", "openable": True}, {"name": "diningtable 1"}],
    "objects": [
        {"name": "mug 1", "in": "drawer 1"},
        {"name": "mug 2", "in": "diningtable 1"},
        {"name": "pen 1", "in": "drawer 1"},
    ],
    "task": {"type": "pick_and_place_simple", "object": "mug", "target": "sidetable"},
}


def test_an_episode_survives_a_restart_of_the_app(database_url: str) -> None:
    """A new app on the same database finds the turns and continues the episode where it was."""
    settings = Settings(database_url=database_url)
    with TestClient(create_app(settings), headers=RESEARCHER_HEADERS) as client:
        episode = start(client, layout=ROOM)
        for command in ("go to drawer 1", "open drawer 1", "take mug 1 from drawer 1"):
            step(client, episode["id"], command)
        before = client.get(f"/api/episodes/{episode['id']}").json()
    with TestClient(create_app(settings), headers=RESEARCHER_HEADERS) as client:
        assert client.get(f"/api/episodes/{episode['id']}").json() == before
        carrying = step(client, episode["id"], "inventory")
        assert (carrying["index"], carrying["observation"]) == (3, "You are carrying: a mug 1.")
        assert "examine mug 1" in carrying["admissible_commands"]
        assert "put mug 1 in/on drawer 1" not in carrying["admissible_commands"]  # ALFRED: drawers hold no mugs
        step(client, episode["id"], "go to sidetable 1")
        assert step(client, episode["id"], "put mug 1 in/on sidetable 1")["won"]


def test_finished_episode_refuses_steps(client: TestClient) -> None:
    episode = start(client, max_steps=2)
    step(client, episode["id"], "think: one")
    last = step(client, episode["id"], "think: two")
    assert last["done"] and last["truncated"] and not last["won"]
    response = client.post(f"/api/episodes/{episode['id']}/steps", json={"text": "look"})
    assert response.status_code == 409
    assert "finished" in response.json()["detail"]
    stored = client.get(f"/api/episodes/{episode['id']}").json()
    assert stored["status"] == "finished" and stored["outcome"] == "truncated" and stored["ended_at"]


def test_list_filters_and_pages(client: TestClient) -> None:
    ids = [start(client, seed=s)["id"] for s in range(5)]
    finished = start(client, max_steps=1)
    step(client, finished["id"], "think: done")
    page = client.get("/api/episodes", params={"limit": 2, "offset": 1}).json()
    assert page["total"] == 6 and page["limit"] == 2 and page["offset"] == 1
    assert [e["id"] for e in page["items"]] == [ids[4], ids[3]]
    running = client.get("/api/episodes", params={"status": "running"}).json()
    assert sorted(e["id"] for e in running["items"]) == sorted(ids)
    assert client.get("/api/episodes", params={"status": "finished"}).json()["total"] == 1
    assert client.get("/api/episodes", params={"env": "arm"}).json()["total"] == 0


L = {
    "receptacles": [{"name": "diningtable 1"}, {"name": "sidetable 1"}],
    "objects": [{"name": "mug 1", "in": "diningtable 1"}],
    "task": {"type": "pick_and_place_simple", "object": "mug", "target": "sidetable"},
}

BAD_CREATES = [
    (
        {"env": "alfworld", "layout": {**L, "objects": [{"name": "cup \u00b2", "in": "diningtable 1"}]}},
        "objects.0.name",
    ),
    ({"env": "alfworld", "layout": {**L, "receptacles": [{"name": "Drawer 1"}]}}, "receptacles.0.name"),
    ({"env": "alfworld", "layout": {**L, "receptacles": [{"name": "drawer 1", "openable": "no"}]}}, "openable"),
    ({"env": "alfworld", "layout": {**L, "can_contain": {"sidetable": "mug"}}}, "can_contain"),
    ({"env": "alfworld", "layout": {**L, "wanted": None}}, "wanted"),
    ({"env": "alfworld", "layout": {**L, "wantd": ["mug 1"]}}, "wantd"),
    ({"env": "alfworld", "layout": {**L, "next_tasks": [{**L["task"], "text": 5}]}}, "next_tasks.0.text"),
    ({"env": "alfworld", "layout": {**L, "objects": [{"name": "sidetable 1", "in": "diningtable 1"}]}}, "named twice"),
    ({"env": "alfworld", "agent": "a\u0000b"}, "agent"),
    ({"env": "alfworld", "seed": True}, "seed"),
    ({"env": "arm", "params": {"x": "4"}}, "params.x"),
    ({"env": "alfworld", "alfworld_game": {"game": {"pddl_problem": "(" * 3000 + ")" * 3000}}}, "alfworld_game"),
    ({"env": "alfworld", "alfworld_game": {"game": {"pddl_problem": 5}}}, "pddl_problem"),
    ({"env": "minecraft"}, "env"),
    ({"seed": 1}, "env"),
    ({"env": "alfworld", "seed": "seven"}, "seed"),
    ({"env": "alfworld", "variant": "tricky"}, "variant"),
    ({"env": "alfworld", "colour": "red"}, "colour"),
    (
        {
            "env": "alfworld",
            "layout": {
                "receptacles": [{"name": "table 1"}],
                "objects": [{"name": "mug 1", "in": "shelf 9"}],
                "task": {"type": "pick_and_place_simple", "object": "mug", "target": "table"},
            },
        },
        "shelf 9",
    ),
]


@pytest.mark.parametrize(("body", "named"), BAD_CREATES)
def test_bad_episode_requests_are_422_and_store_nothing(client: TestClient, body: dict, named: str) -> None:
    response = client.post("/api/episodes", json=body)
    assert response.status_code == 422
    assert named in response.json()["detail"]
    assert client.get("/api/episodes").json()["total"] == 0


BAD_STEPS = [
    ({"text": "look\u0000"}, 422, "NUL"),
    ({"text": ""}, 422, "text"),
    ({"text": "   "}, 422, "blank"),
    ({"text": "x" * 10_001}, 422, "10000"),
    ({}, 422, "text"),
    ({"text": 5}, 422, "text"),
    ({"text": "look", "extra": 1}, 422, "extra"),
]


@pytest.mark.parametrize(("body", "status", "named"), BAD_STEPS)
def test_bad_steps_are_rejected_and_change_nothing(client: TestClient, body: dict, status: int, named: str) -> None:
    episode = start(client)
    step(client, episode["id"], "think: first")
    before = client.get(f"/api/episodes/{episode['id']}").json()
    response = client.post(f"/api/episodes/{episode['id']}/steps", json=body)
    assert response.status_code == status
    assert named in response.json()["detail"]
    assert client.get(f"/api/episodes/{episode['id']}").json() == before
    assert step(client, episode["id"], "look")["index"] == 1


def test_body_that_is_not_json_and_unknown_episode(client: TestClient) -> None:
    episode = start(client)
    response = client.post(
        f"/api/episodes/{episode['id']}/steps", content=b"{not json", headers={"content-type": "application/json"}
    )
    assert response.status_code == 422 and "JSON" in response.json()["detail"]
    missing = client.post("/api/episodes/999999/steps", json={"text": "look"})
    assert missing.status_code == 404 and "999999" in missing.json()["detail"]
    assert client.get("/api/episodes/999999").status_code == 404
    assert client.get(f"/api/episodes/{episode['id']}").json()["turns"] == []
    assert client.get("/api/health").json() == {"status": "ok"}


def test_out_of_range_ids_and_oversized_bodies(client: TestClient) -> None:
    for path in ("/api/episodes/" + "x" * 33, "/api/episodes/a.b", "/api/episodes/%20"):
        assert client.get(path).status_code == 422
    assert client.post("/api/episodes/a%2Cb/steps", json={"text": "look"}).status_code == 422
    assert client.get("/api/episodes", params={"offset": 10**30}).status_code == 422
    huge = client.post(
        "/api/episodes", content=b"{" + b" " * 9_000_000 + b"}", headers={"content-type": "application/json"}
    )
    assert huge.status_code == 413 and "bytes" in huge.json()["detail"]
    chunked = client.post(  # no declared length: counted as it is read
        "/api/episodes", content=iter([b"{", b" " * 9_000_000, b"}"]), headers={"content-type": "application/json"}
    )
    assert chunked.status_code == 413 and chunked.json()["detail"].startswith("request body over 8000000 bytes")
    assert "photo" not in chunked.json()["detail"]  # that is said on the photo uploads only
    assert client.get("/api/episodes").json()["total"] == 0
    assert client.get("/api/health").json() == {"status": "ok"}


@pytest.mark.slow
def test_concurrent_steps_get_unique_contiguous_indexes(client: TestClient) -> None:
    from concurrent.futures import ThreadPoolExecutor

    episode = start(client, max_steps=1000)
    texts = [f"think: {i}" if i % 3 else "look" for i in range(120)]
    with ThreadPoolExecutor(max_workers=12) as pool:
        results = list(pool.map(lambda text: step(client, episode["id"], text), texts))
    assert sorted(r["index"] for r in results) == list(range(120))
    stored = client.get(f"/api/episodes/{episode['id']}").json()["turns"]
    assert [t["index"] for t in stored] == list(range(120))
    by_index = {r["index"]: r["observation"] for r in results}
    assert all(by_index[t["index"]] == t["reply"] for t in stored)


def test_agents_never_see_a_custom_rooms_layout(client: TestClient) -> None:
    layout = {
        "receptacles": [{"name": "sidetable 1"}, {"name": "drawer 1", "openable": True}],
        "objects": [{"name": "mug 1", "in": "drawer 1"}, {"name": "mug 2", "in": "drawer 1"}],
        "task": {"type": "pick_and_place_simple", "object": "mug", "target": "sidetable"},
        "wanted": ["mug 2"],
    }
    evaluator = evaluator_headers(client)
    response = client.post(
        "/api/episodes", json={"env": "alfworld", "layout": layout, "variant": "ambiguous"}, headers=evaluator
    )
    episode = response.json()
    stored = client.get(f"/api/episodes/{episode['id']}", headers=evaluator)
    for shown in (response, stored):
        assert "wanted" not in shown.text and "openable" not in shown.text and "mug 2" not in shown.text
    assert stored.json()["settings"]["room"] == "layout" and stored.json()["config"] is None
    researcher = client.get(f"/api/episodes/{episode['id']}").json()
    assert researcher["config"]["layout"]["wanted"] == ["mug 2"]
