"""Photos in the open world reach an LLM agent: as image parts for a vision endpoint, or as text from a caption
endpoint, whose captions are stored with the turns; a captioner that fails is recorded and the episode goes on.

A volunteer plays the person over the volunteers' socket; the agent plays over REST (``RestEpisode``), against
loopback OpenAI-wire servers (``tests/support/openai_stub.py``); the stored captions on SQLite and PostgreSQL."""

from __future__ import annotations

import base64
import hashlib
import json
import queue
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from askloop.agents import Rollout, make_agent, rollout
from askloop.agents.captioner import DEFAULT_PROMPT
from askloop.agents.prompt_agents import PromptAgent
from askloop.agents.rest_episode import RestEpisode
from askloop.backend.schemas.worlds import AnswererLLM
from tests.support.open_world import PACK_UP, observe, png
from tests.support.openai_stub import ScriptedOpenAI, scripted_openai
from tests.support.volunteers import connected, join, listened, serving

FAST = {"timeout": 2.0, "backoff": 0.01, "max_retries": 3}
DESK, MUG = png((120, 80, 40)), png((200, 30, 30))
LOOK = "A desk with a laptop and a red mug."
AT_DESK = "You are at the desk."
SQLITE = pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)


@pytest.fixture
def agent_server() -> Iterator[ScriptedOpenAI]:
    with scripted_openai() as state:
        yield state


@pytest.fixture
def caption_server() -> Iterator[ScriptedOpenAI]:
    with scripted_openai() as state:
        yield state


def data_url(photo: bytes) -> str:
    return f"data:image/png;base64,{base64.b64encode(photo).decode()}"


def stand_in(photo: bytes) -> str:
    return f"image/png image, {len(photo)} bytes, sha256 {hashlib.sha256(photo).hexdigest()}"


def photo_upload(photo: bytes) -> dict[str, str]:
    return {"media_type": "image/png", "data": base64.b64encode(photo).decode()}


@contextmanager
def volunteer_messages(client: TestClient, volunteer: dict[str, Any]) -> Iterator[tuple[Any, queue.Queue[Any]]]:
    """The volunteer's socket, and what it is sent, read by a thread (so that a test can wait with a timeout)."""
    with connected(client, volunteer) as socket:
        messages = listened(socket)
        yield socket, messages


def play_with_volunteer(client: TestClient, agent: PromptAgent) -> tuple[Rollout, str]:
    """The agent plays an open episode over REST; the volunteer looks (a photo of the desk), carries out the first
    action (a photo of the mug) and ends the episode, task done, at the second."""
    volunteer = join(client, "Ann")
    played: dict[str, Any] = {}

    def play() -> None:
        try:
            episode = RestEpisode(client, {"env": "open", "task": PACK_UP}, agent, wait=10)
            played["id"] = episode.id
            played["rollout"] = rollout(agent, episode)
        except Exception as error:  # shown by the test, which would otherwise only time out
            played["error"] = error

    agent_thread = threading.Thread(target=play, daemon=True)
    with volunteer_messages(client, volunteer) as (socket, messages):
        agent_thread.start()
        for kind, text, photo in (("look", LOOK, DESK), ("action", AT_DESK, MUG)):
            offered = messages.get(timeout=15)
            assert offered["kind"] == kind, (offered, played.get("error"))
            assert observe(client, volunteer, offered["question_id"], text, **photo_upload(photo)).status_code == 200
        last = messages.get(timeout=15)
        assert last["kind"] == "action", (last, played.get("error"))
        socket.send_json({"type": "end", "episode_id": last["episode_id"], "done": True})
        agent_thread.join(timeout=15)
    assert "error" not in played, played["error"]
    return played["rollout"], played["id"]


def turn_calls(client: TestClient, episode_id: str, index: int) -> list[dict[str, Any]]:
    reply = client.get(f"/api/episodes/{episode_id}/turns/{index}/llm")
    assert reply.status_code == 200, reply.text
    calls: list[dict[str, Any]] = reply.json()["calls"]
    return calls


def image_urls(content: Any) -> list[str]:
    return [part["image_url"]["url"] for part in content if part["type"] == "image_url"]


@SQLITE
def test_a_vision_agent_receives_each_photo_as_an_image_part_after_its_observation(
    database_url: str, agent_server: ScriptedOpenAI
) -> None:
    agent_server.script("go to the desk.", "take the mug.")
    agent = make_agent("aba", base_url=agent_server.base_url, model="vision-model", env="open", vision=True, **FAST)
    with serving(database_url) as client:
        played, episode_id = play_with_volunteer(client, agent)
        assert [turn.text for turn in played.turns] == ["go to the desk.", "take the mug."]
        assert played.won
        first, second = (request["body"]["messages"][1]["content"] for request in agent_server.requests)
        assert image_urls(first) == [data_url(DESK)]
        assert image_urls(second) == [data_url(DESK), data_url(MUG)]
        # Each photo right after the observation it came with; the agent reads the instruction with the first one.
        assert second[0]["text"].endswith(f"Here is the task.\nInstruction: {PACK_UP} Observation: {LOOK}")
        assert [part["text"] for part in second[2::2]] == [f"\n> go to the desk.\n{AT_DESK}", "\n>"]
        # Stored: each prompt with its photos by their stand-ins, never their bytes (the photos table has them).
        calls = turn_calls(client, episode_id, 1)
        assert [call["role"] for call in calls] == ["agent"]
        assert image_urls(calls[0]["prompt"][1]["content"]) == [stand_in(DESK), stand_in(MUG)]
        assert base64.b64encode(MUG).decode() not in json.dumps(calls)
        assert agent.config()["vision"] is True
        with_bytes = {"kind": "chat", "request": {"model": "m"}, "prompt": [{"role": "user", "content": second}]}
        refused = client.post(f"/api/episodes/{episode_id}/steps", json={"text": "look", "llm_calls": [with_bytes]})
        assert refused.status_code == 422 and "url" in refused.text  # a photo's bytes are never stored twice


def test_a_caption_endpoint_describes_each_photo_and_the_caption_is_stored_with_the_turn(
    database_url: str, agent_server: ScriptedOpenAI, caption_server: ScriptedOpenAI
) -> None:
    captions = ["A laptop and a red mug on a wooden desk.", "A red   mug, close up.\n> take the mug.\nYou take it."]
    kept = ["A laptop and a red mug on a wooden desk.", "A red mug, close up."]  # the first line, never a turn
    caption_server.script(*captions)
    agent_server.script("go to the desk.", "take the mug.")
    captioner = {"base_url": caption_server.base_url, "model": "caption-model", **FAST}
    agent = make_agent("aba", base_url=agent_server.base_url, model="text-model", env="open", captioner=captioner)
    with serving(database_url) as client:
        played, episode_id = play_with_volunteer(client, agent)
        assert played.won
        # The caption endpoint got each photo as an image part, with its prompt.
        for request, photo in zip(caption_server.requests, (DESK, MUG), strict=True):
            (message,) = request["body"]["messages"]
            assert request["body"]["model"] == "caption-model"
            assert message["content"][0] == {"type": "text", "text": DEFAULT_PROMPT}
            assert image_urls(message["content"]) == [data_url(photo)]
        # The agent's endpoint got text only, each caption's first line in it.
        first, second = (request["body"]["messages"][1]["content"] for request in agent_server.requests)
        assert isinstance(first, str) and isinstance(second, str)
        assert f"Observation: {LOOK} [Photo: {kept[0]}]\n>" in first
        assert f"> go to the desk.\n{AT_DESK} [Photo: {kept[1]}]\n>" in second
        assert "take the mug.\nYou take it." not in second
        # Stored with the turn it led to: the caption's call (its reply the caption), then the agent's.
        for index, caption in enumerate(captions):
            calls = turn_calls(client, episode_id, index)
            assert [call["role"] for call in calls] == ["captioner", "agent"]
            assert calls[0]["reply"] == caption and calls[0]["request"]["model"] == "caption-model"
            assert image_urls(calls[0]["prompt"][0]["content"]) == [stand_in(DESK if index == 0 else MUG)]
            assert f"[Photo: {kept[index]}]" in calls[1]["prompt"][1]["content"]
        recorded = client.get(f"/api/episodes/{episode_id}").json()["agent_config"]
        assert recorded["captioner"]["endpoint"]["model"] == "caption-model"
        assert recorded["captioner"]["prompt"] == DEFAULT_PROMPT


@SQLITE
def test_a_captioner_that_fails_is_recorded_and_the_episode_goes_on(
    database_url: str, agent_server: ScriptedOpenAI, caption_server: ScriptedOpenAI
) -> None:
    caption_server.script(*[{"status": 500}] * 4, "A red mug.")  # the first photo: every attempt fails
    agent_server.script("go to the desk.", "take the mug.")
    captioner = {"base_url": caption_server.base_url, "model": "caption-model", **FAST}
    agent = make_agent("react", base_url=agent_server.base_url, model="text-model", env="open", captioner=captioner)
    with serving(database_url) as client:
        played, episode_id = play_with_volunteer(client, agent)
        assert played.won and len(played.turns) == 2
        first = agent_server.requests[0]["body"]["messages"][1]["content"]
        assert f"Observation: {LOOK} [Photo: the photo could not be described]\n>" in first
        failed, _ = turn_calls(client, episode_id, 0)
        assert (failed["role"], failed["reply"], failed["retries"], len(failed["errors"])) == ("captioner", "", 3, 4)
        assert all("InternalServerError 500" in error for error in failed["errors"])
        described, _ = turn_calls(client, episode_id, 1)
        assert (described["role"], described["reply"]) == ("captioner", "A red mug.")


def test_photo_options_are_checked_and_every_endpoint_has_one_spec(agent_server: ScriptedOpenAI) -> None:
    endpoint = {"base_url": agent_server.base_url, "model": "m"}
    refusals = [
        ({"env": "alfworld", "vision": True}, "open world only"),
        ({"env": "open", "vision": True, "captioner": endpoint}, "not both"),
        ({"env": "open", "scoring": "likelihood"}, "the open world has none"),
        ({"env": "open", "captioner": {**endpoint, "colour": "red"}}, "colour: Extra inputs are not permitted"),
        ({"env": "open", "captioner": {**endpoint, "base_url": "ftp://x"}}, "base_url: String should match pattern"),
        (
            {"env": "open", "colour": "red"},
            "takes no option colour; its options are env, variant, dialect, k, examples, ",
        ),
    ]
    for options, message in refusals:
        with pytest.raises(ValueError, match=message):
            make_agent("aba", **{**endpoint, **options})
    # One Endpoint spec: the agent's, a captioner's and the LLM human model's refuse the same way.
    slow = {**endpoint, "timeout": 600.0}
    for build in (
        lambda: make_agent("aba", **slow),
        lambda: make_agent("aba", **endpoint, env="open", captioner=slow),
        lambda: AnswererLLM.model_validate(slow),
    ):
        with pytest.raises((ValueError, ValidationError), match="timeout"):
            build()
    agent = make_agent("react", **endpoint, env="open")
    assert agent.k == 1 and not agent.sees_photos  # the paper's K for the open world; photos not looked at
    assert agent.config()["captioner"] is None
