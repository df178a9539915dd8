"""The episode request schemas: one layout schema for the API and the world, and strict numbers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from askloop import sim
from askloop.backend.core.config import Settings
from askloop.backend.main import create_app
from askloop.sim.core import replaying
from askloop.sim.household import human
from askloop.sim.household.alfworld_import import load_alfworld_game
from askloop.sim.household.generate import generate_layout, split_rng
from askloop.sim.household.layout import TASK_TYPES, Layout, LayoutError
from tests.alfworld_ref.layouts import random_layout
from tests.alfworld_ref.make_game import build
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.rooms import QUIRKS_ROOM, ROOM

PAPER = json.loads((Path(__file__).parent / "data" / "paper_household.json").read_text())
LAMPS = {
    "receptacles": [{"name": "sidetable 1"}, {"name": "dresser 1"}, {"name": "bathtubbasin 1", "type": "sinkbasin"}],
    "objects": [{"name": "book 1", "in": "dresser 1", "hot": True, "clean": True, "sliced": True, "pickupable": True}],
    "toggles": [{"name": "desklamp 1", "in": "sidetable 1", "also_in": ["dresser 1"], "toggled": True, "on": True}],
    "task": {"type": "look_at_obj_in_light", "object": "book", "lamp": "desklamp"},
    "wanted": ["book 1"],
    "start": "dresser 1",
    "can_contain": {"sidetable": ["book"], "dresser": ["book"]},
    "scene": "bedroom",
}
LAYOUTS = {
    "room": ROOM,
    "quirks": QUIRKS_ROOM,
    "lamps and every optional key": LAMPS,
    **{
        f"imported {t}": load_alfworld_game(*build(random_layout(40 + i, t, quirks=True)))
        for i, t in enumerate(TASK_TYPES)
    },
    **{
        f"generated {split} {seed}": generate_layout(split_rng(split, seed), split=split).to_dict()
        for split in ("train", "ood")
        for seed in range(3)
    },
    **{f"paper transcript {i}": record["layout"] for i, record in enumerate(PAPER)},
}


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_the_api_accepts_every_layout_the_world_accepts(client: TestClient, name: str) -> None:
    data = json.loads(json.dumps(LAYOUTS[name]))  # as JSON would carry it
    Layout.from_dict(data)
    first, _ = sim.make("alfworld", layout=data).reset(seed=3)
    response = client.post("/api/episodes", json={"env": "alfworld", "seed": 3, "layout": data})
    assert response.status_code == 201, response.text
    assert response.json()["observation"] == first


def test_the_fields_the_api_once_lacked_change_the_world(client: TestClient) -> None:
    """type, also_in, contains and initial states reach the world through the API."""
    episode = client.post(
        "/api/episodes", json={"env": "alfworld", "seed": 0, "layout": QUIRKS_ROOM, "dialect": "alfworld-0.4"}
    )
    assert episode.status_code == 201, episode.text
    step = client.post(f"/api/episodes/{episode.json()['id']}/steps", json={"text": "go to countertop 1"}).json()
    assert step["observation"] == "You arrive at countertop 1. On the countertop 1, you see a apple 1, and a mug 1."
    assert step["won"]  # apple 1 starts cool (an initial state) and is listed on the countertop too (also_in)


REFUSED = [
    ({"objects": [{"name": "mug 1"}]}, "objects.0.in"),
    ({"objects": [{"name": "mug 1", "in": "drawer 1", "colour": "red"}]}, "colour"),
    ({"objects": [{"name": "mug 1", "in": "drawer 1", "hot": 1}]}, "hot"),
    ({"objects": [{"name": "mug 1", "in": "drawer 1", "also_in": "drawer 2"}]}, "also_in"),
    ({"objects": [{"name": "mug 1", "in": "drawer 1", "contains": ["Pen"]}]}, "contains.0"),
    ({"receptacles": [{"name": "drawer 1", "type": "Drawer"}]}, "type"),
    ({"receptacles": [{"name": "drawer 1", "openable": "yes"}]}, "openable"),
    ({"toggles": [{"name": "desklamp 1", "in": "sidetable 1", "toggled": "on"}]}, "toggled"),
    ({"task": {"type": "fly", "object": "mug", "target": "sidetable"}}, "task.type"),
    ({"scene": "garage"}, "scene"),
    ({"objects": [{"name": "mug 1", "in": "shelf 4"}]}, "shelf 4"),
    ({"objects": [{"name": "mug 1", "in": "drawer 1", "also_in": ["shelf 4"]}]}, "shelf 4"),
    ({"wanted": ["pen 1"]}, "pen 1"),
]


@pytest.mark.parametrize(("change", "named"), REFUSED, ids=[named for _, named in REFUSED])
def test_the_world_refuses_every_layout_the_api_refuses(client: TestClient, change: dict, named: str) -> None:
    data = {**ROOM, **change}
    with pytest.raises(LayoutError, match=named.replace(".", r"\.")):
        Layout.from_dict(data)
    response = client.post("/api/episodes", json={"env": "alfworld", "layout": data})
    assert response.status_code == 422 and named in response.json()["detail"], response.text
    assert client.get("/api/episodes").json()["total"] == 0


def test_the_api_documents_the_worlds_layout_schema(client: TestClient) -> None:
    schemas = client.get("/openapi.json").json()["components"]["schemas"]
    assert {"also_in", "contains", "type", "hot", "untyped"} <= set(schemas["ObjectSpec"]["properties"])
    assert {"toggled", "also_in"} <= set(schemas["ToggleSpec"]["properties"])


NOT_STRICT = [
    {"env": "alfworld", "seed": "3"},
    {"env": "alfworld", "seed": False},
    {"env": "alfworld", "max_steps": "50"},
    {"env": "alfworld", "max_steps": True},
    {"env": "arm", "params": {"x": "4"}},
    {"env": "arm", "params": {"y": True}},
    {"env": "arm", "max_steps": 30.5},
]


@pytest.mark.parametrize("body", NOT_STRICT, ids=[json.dumps(b) for b in NOT_STRICT])
def test_numbers_in_episode_requests_are_strict(client: TestClient, body: dict) -> None:
    response = client.post("/api/episodes", json=body)
    assert response.status_code == 422, response.text
    named = next(k for k in ("seed", "max_steps", "params") if k in body)
    assert named in response.json()["detail"]
    assert client.get("/api/episodes").json()["total"] == 0


@pytest.mark.parametrize(
    "body",
    [
        {"env": "alfworld", "seed": 3, "max_steps": 7},
        {"env": "alfworld", "seed": 3.0, "max_steps": 7.0},  # JSON's one number type
        {"env": "arm", "params": {"x": 4.0}},
    ],
)
def test_integers_are_accepted(client: TestClient, body: dict) -> None:
    response = client.post("/api/episodes", json=body)
    assert response.status_code == 201, response.text


def test_make_builds_each_world_behind_its_wrappers() -> None:
    env = sim.make("alfworld", layout=ROOM, max_turns=3)
    observation, info = env.reset(seed=0)
    assert observation.startswith("You are in the middle of a room.") and "mug 1 is in drawer 1." in info["privileged"]
    assert env.step("think: where?")[0] == "OK."
    reply, *_, info = env.step("ask: Where is the pen?")
    assert (reply, info["actor"], env.turns) == ("pen 1 is in diningtable 1.", "answerer", 2)
    assert env.step("look")[3] is True  # truncated at the third turn
    asked = sim.make("alfworld", layout=ROOM, answerer=lambda question, facts: f"{len(facts.split('. '))} facts")
    asked.reset(seed=0)
    assert asked.step("ask: anything?")[0] == "4 facts"
    assert sim.world_ids() == ["alfworld", "arm", "open"]
    with pytest.raises(sim.UnknownWorldError, match="known worlds: alfworld, arm, open"):
        sim.make("minecraft")
    with pytest.raises(ValueError, match="unknown variant"):
        sim.make("alfworld", variant="tricky")
    with pytest.raises(ValueError, match="either a layout or an alfworld_game"):
        sim.make("alfworld", layout=ROOM, alfworld_game={"game": {}})


def test_replaying_gives_the_stored_answers_then_asks_the_answerer() -> None:
    answerer = replaying(["pen 1 is in drawer 9."], then=human.answer)
    facts = "pen 1 is in diningtable 1."
    assert answerer("Where is the pen?", facts) == "pen 1 is in drawer 9."  # as stored, not asked again
    assert answerer("Where is the pen?", facts) == "pen 1 is in diningtable 1."


def test_a_restored_episode_keeps_its_answers_and_asks_the_model_afterwards(database_url: str) -> None:
    settings = Settings(database_url=database_url)
    with TestClient(create_app(settings), headers=RESEARCHER_HEADERS) as client:
        body = {"env": "alfworld", "seed": 1, "layout": ROOM, "human_facts": "current"}  # answers follow the pen
        episode = client.post("/api/episodes", json=body).json()
        for text in ("ask: Where is the pen?", "go to diningtable 1", "take pen 1 from diningtable 1"):
            client.post(f"/api/episodes/{episode['id']}/steps", json={"text": text})
    with TestClient(
        create_app(settings), headers=RESEARCHER_HEADERS
    ) as client:  # a new app rebuilds the world from the stored turns
        reply = client.post(f"/api/episodes/{episode['id']}/steps", json={"text": "ask: Where is the pen?"}).json()
        assert (reply["index"], reply["observation"], reply["actor"]) == (3, "pen 1 is in your hand.", "model")
