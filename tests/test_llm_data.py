"""What is stored of LLM episodes: each turn's model calls (exact prompt, tokens, latency, retries), the agent's
configuration, and the LLM human model answering over REST, against the loopback OpenAI-style server."""

from __future__ import annotations

import json
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text

from askloop.agents import make_agent, rollout
from askloop.agents.prompt_agents import EMPTY_REPLY
from askloop.backend.core.config import Settings
from askloop.backend.main import create_app
from askloop.sim.household.layout import TASK_TYPES
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.cli import agent_options, cli
from tests.support.llm import FAST, scripted_turns
from tests.support.openai_stub import ScriptedOpenAI, scripted_openai
from tests.support.rest_episode import RestEpisode
from tests.support.volunteers import connected, join, start

ROOM = {
    "receptacles": [
        {"name": "drawer 1", "openable": True, "open": False},
        {"name": "diningtable 1"},
        {"name": "sidetable 1"},
    ],
    "objects": [{"name": "mug 1", "in": "drawer 1"}, {"name": "mug 2", "in": "diningtable 1"}],
    "task": {"type": "pick_and_place_simple", "object": "mug", "target": "sidetable"},
    "wanted": ["mug 1"],
}
PARAGRAPH = "mug 1 is in drawer 1. mug 2 is in diningtable 1. You are looking for mug 1."


@pytest.fixture
def server() -> Any:
    with scripted_openai() as state:
        yield state


def llm_calls(client: TestClient, episode_id: str, index: int) -> dict[str, Any]:
    reply = client.get(f"/api/episodes/{episode_id}/turns/{index}/llm")
    assert reply.status_code == 200, reply.text
    return reply.json()


def llm_episode(server: ScriptedOpenAI, *, human: ScriptedOpenAI | None = None, **extra: Any) -> dict[str, Any]:
    body = {"env": "alfworld", "variant": "ambiguous", "layout": ROOM, "seed": 0, "agent": "aba", **extra}
    if human is not None:
        body.update(answerer="llm_model", answerer_llm={"base_url": human.base_url, "model": "human-model", **FAST})
    return body


# -- the agent's calls, sent by an evaluator that runs the model ------------------------------


def test_each_turns_exact_prompt_and_call_data_are_stored_and_read_back(client, server: ScriptedOpenAI) -> None:
    seed = 5
    turns = scripted_turns("aba", "alfworld", "ambiguous", seed, 50)
    server.script({"text": turns[0], "finish_reason": "length"}, {"status": 503}, {"status": 429}, *turns[1:])
    agent = make_agent(
        "aba",
        base_url=server.base_url,
        model="m",
        variant="ambiguous",
        temperature=0.3,
        seed=7,
        stop=["\n", "Obs"],
        max_steps=40,
        **FAST,
    )
    episode = RestEpisode(client, {"env": "alfworld", "variant": "ambiguous", "split": "id", "seed": seed}, agent)
    played = rollout(agent, episode)
    assert played.won

    stored = client.get(f"/api/episodes/{episode.id}").json()
    reviewed = client.get(f"/api/review/episodes/{episode.id}").json()
    assert reviewed["llm_turns"] == list(range(len(stored["turns"])))  # every turn's call, for the review page
    assert stored["agent_config"] == json.loads(json.dumps(agent.config()))
    assert {k: stored["agent_config"][k] for k in ("temperature", "seed", "stop", "max_steps")} == {
        "temperature": 0.3,
        "seed": 7,
        "stop": ["\n", "Obs"],
        "max_steps": 40,
    }
    assert stored["task_type"] in TASK_TYPES
    chat_requests = [r["body"] for r in server.requests]
    sent = [chat_requests[0], *chat_requests[3:]]  # the 503 and the 429 were retried inside the second turn
    assert len(sent) == len(played.turns) == len(stored["turns"])
    for index, (turn, body) in enumerate(zip(stored["turns"], sent, strict=True)):
        data = llm_calls(client, episode.id, index)
        (call,) = data["calls"]
        assert call["prompt"] == body["messages"]  # the exact prompt
        assert call["request"] == {k: v for k, v in body.items() if k != "messages"}
        assert (call["role"], call["kind"], call["number"]) == ("agent", "chat", 0)
        assert call["reply"] == turns[index] == turn["text"]
        assert call["finish_reason"] == ("length" if index == 0 else "stop")  # the first was cut at max_tokens
        assert call["tokens_in"] == 11 and call["tokens_out"] == len(turns[index].split())
        assert call["latency_s"] > 0
        assert data["tokens_in"] == 11 and data["retries"] == call["retries"]
    second = llm_calls(client, episode.id, 1)["calls"][0]
    assert second["retries"] == 2 and len(second["errors"]) == 2
    assert "InternalServerError 503" in second["errors"][0] and "RateLimitError 429" in second["errors"][1]
    assert second["latency_s"] >= FAST["backoff"] * 3


def test_bad_call_records_and_secrets_are_refused_and_nothing_is_stored(client, server: ScriptedOpenAI) -> None:
    created = client.post("/api/episodes", json={"env": "alfworld", "seed": 1})
    episode_id = created.json()["id"]
    call = {"kind": "chat", "request": {"model": "m"}, "prompt": [{"role": "user", "content": "hi"}], "reply": "look"}
    bad = [
        ({**call, "request": {"model": "m", "api_key": "sk-1"}}, "an API key is never stored"),
        ({**call, "kind": "magic"}, "kind"),
        ({**call, "tokens_in": -1}, "tokens_in"),
        ({**call, "retries": "2"}, "retries"),
        ({**call, "prompt": [{"role": "user"}]}, "prompt"),
        ({**call, "surprise": 1}, "surprise"),
    ]
    for wrong, says in bad:
        reply = client.post(f"/api/episodes/{episode_id}/steps", json={"text": "look", "llm_calls": [wrong]})
        assert reply.status_code == 422, reply.text
        assert says in reply.text
    too_many = client.post(f"/api/episodes/{episode_id}/steps", json={"text": "look", "llm_calls": [call] * 17})
    assert too_many.status_code == 422
    assert client.get(f"/api/episodes/{episode_id}").json()["turns"] == []

    secret_config = {"name": "aba", "endpoint": {"base_url": "http://x", "api_key": "sk-2"}}
    refused = client.post("/api/episodes", json={"env": "alfworld", "agent_config": secret_config})
    assert refused.status_code == 422 and "api_key_env" in refused.json()["detail"]
    huge = client.post("/api/episodes", json={"env": "alfworld", "agent_config": {"notes": "x" * 70_000}})
    assert huge.status_code == 422 and "over 64000 bytes" in huge.json()["detail"]

    taken = client.post(f"/api/episodes/{episode_id}/steps", json={"text": "look", "llm_calls": [call, call]})
    assert taken.status_code == 200
    assert [c["number"] for c in llm_calls(client, episode_id, 0)["calls"]] == [0, 1]
    assert client.post(f"/api/episodes/{episode_id}/steps", json={"text": "look"}).status_code == 200
    assert llm_calls(client, episode_id, 1)["calls"] == []  # a turn without a model behind it
    missing = client.get(f"/api/episodes/{episode_id}/turns/2/llm")
    assert missing.status_code == 404 and missing.json()["detail"] == f"episode {episode_id} has no turn 2"
    anonymous = client.get(f"/api/episodes/{episode_id}/turns/0/llm", headers={"Authorization": ""})
    assert anonymous.status_code == 401


def test_askloop_eval_stores_the_agents_config_and_each_turns_calls(
    tmp_path, monkeypatch, capsys, server: ScriptedOpenAI
) -> None:
    turns = scripted_turns("aba", "alfworld", "standard", 0, 50, split="train")
    server.script(*turns)
    code, _, err = cli(
        tmp_path,
        monkeypatch,
        capsys,
        "eval",
        "--agent",
        "aba",
        *agent_options(f"base_url={server.base_url}", "model=m", "seed=3"),
        "--episodes",
        "1",
        "--quiet",
    )
    assert code == 0, err
    app = create_app(Settings(database_url=f"sqlite:///{tmp_path / 'cli.db'}"))
    with TestClient(app, headers=RESEARCHER_HEADERS) as client:
        [listed] = client.get("/api/episodes").json()["items"]
        episode = client.get(f"/api/episodes/{listed['id']}").json()
        assert episode["agent_config"]["seed"] == 3 and episode["agent_config"]["endpoint"]["base_url"]
        prompts = [llm_calls(client, listed["id"], index)["calls"][0]["prompt"] for index in range(len(turns))]
    app.state.engine.dispose()
    assert prompts == [r["body"]["messages"] for r in server.requests]


# -- the LLM human model ----------------------------------------------------------------------


def test_the_llm_human_model_answers_over_rest_from_the_privileged_text(client, server: ScriptedOpenAI) -> None:
    with scripted_openai() as human:
        body = llm_episode(server, human=human)
        created = client.post("/api/episodes", json=body)
        assert created.status_code == 201, created.text
        episode_id = created.json()["id"]
        assert PARAGRAPH not in json.dumps(created.json())
        human.script("I mean mug 1.")
        asked = client.post(f"/api/episodes/{episode_id}/steps", json={"text": "ask: Which mug do you prefer?"}).json()
        assert (asked["observation"], asked["actor"]) == ("I mean mug 1.", "llm_model")
        last = human.requests[-1]["body"]["messages"][-1]["content"]
        assert last == (
            f"Read the following paragraph and answer questions: {PARAGRAPH} The questions is: Which mug do you prefer?"
        )
        assert "You are looking for mug 1." in last
        assert human.requests[-1]["body"]["model"] == "human-model"

        (call,) = llm_calls(client, episode_id, 0)["calls"]
        assert (call["role"], call["reply"], call["prompt"]) == (
            "answerer",
            "I mean mug 1.",
            human.requests[0]["body"]["messages"],
        )
        assert (
            client.post(f"/api/episodes/{episode_id}/steps", json={"text": "go to drawer 1"}).json()["actor"] == "env"
        )
        assert client.get(f"/api/episodes/{episode_id}").json()["task_type"] == "pick_and_place_simple"
        assert llm_calls(client, episode_id, 1)["calls"] == []

        # The endpoint failing: a 502 saying so, and nothing stored; the step sent again is answered.
        human.script({"status": 500}, {"status": 500}, {"status": 500}, {"status": 500})
        failed = client.post(f"/api/episodes/{episode_id}/steps", json={"text": "ask: Where is mug 1?"})
        assert failed.status_code == 502, failed.text
        assert failed.json()["detail"].startswith("the LLM human model's endpoint failed, so the turn was not stored")
        assert len(client.get(f"/api/episodes/{episode_id}").json()["turns"]) == 2
        human.script("It is in drawer 1.")
        again = client.post(f"/api/episodes/{episode_id}/steps", json={"text": "ask: Where is mug 1?"}).json()
        assert (again["index"], again["observation"], again["actor"]) == (2, "It is in drawer 1.", "llm_model")
        # Rebuilt from the database (after the failure), the conversation still holds the first exchange.
        assert human.requests[-1]["body"]["messages"][-3:] == [
            {"role": "user", "content": last},
            {"role": "assistant", "content": "I mean mug 1."},
            {"role": "user", "content": "Another question is: Where is mug 1?"},
        ]
        turns = client.get(f"/api/episodes/{episode_id}").json()["turns"]
        assert [t["actor"] for t in turns] == ["llm_model", "env", "llm_model"]
    assert server.requests == []  # no agent model ran here


def test_the_llm_human_model_is_checked_when_the_episode_is_created(client, server: ScriptedOpenAI) -> None:
    missing = client.post("/api/episodes", json={"env": "alfworld", "answerer": "llm_model"})
    assert missing.status_code == 422 and "needs answerer_llm" in missing.json()["detail"]
    endpoint = {"base_url": server.base_url, "model": "h"}
    stray = client.post("/api/episodes", json={"env": "alfworld", "answerer_llm": endpoint})
    assert stray.status_code == 422 and 'only to "answerer": "llm_model"' in stray.json()["detail"]
    arm = client.post("/api/episodes", json={"env": "arm", "answerer": "llm_model", "answerer_llm": endpoint})
    assert arm.status_code == 422 and "household questions only" in arm.json()["detail"]
    unset = {**endpoint, "api_key_env": "ASKLOOP_TEST_UNSET_KEY_VARIABLE"}
    no_key = client.post("/api/episodes", json={"env": "alfworld", "answerer": "llm_model", "answerer_llm": unset})
    assert no_key.status_code == 422 and "'ASKLOOP_TEST_UNSET_KEY_VARIABLE'" in no_key.json()["detail"]
    for wrong in ({**endpoint, "examples": "/etc/passwd"}, {**endpoint, "base_url": "file:///x"}, {"model": "h"}):
        body = {"env": "alfworld", "answerer": "llm_model", "answerer_llm": wrong}
        assert client.post("/api/episodes", json=body).status_code == 422
    assert client.get("/api/episodes").json()["total"] == 0


def test_the_agents_calls_behind_a_volunteers_question_are_stored_with_its_turn(client) -> None:
    body = {"env": "alfworld", "seed": 1, "answerer": "volunteer_then_model", "answer_timeout_s": 1}
    episode_id = client.post("/api/episodes", json=body).json()["id"]
    call = {"kind": "chat", "request": {"model": "m"}, "prompt": [{"role": "user", "content": "o"}], "reply": "ask: ?"}
    step = {"text": "ask: Where is the mug?", "llm_calls": [call]}
    pending = client.post(f"/api/episodes/{episode_id}/steps", params={"wait": 0}, json=step)
    assert pending.status_code == 202, pending.text
    assert client.get(f"/api/episodes/{episode_id}/turns/0/llm").status_code == 404  # no turn until answered
    answered = client.get(f"/api/questions/{pending.json()['question_id']}", params={"wait": 10})
    assert answered.status_code == 200 and answered.json()["actor"] == "model"
    (stored,) = llm_calls(client, episode_id, 0)["calls"]
    assert (stored["role"], stored["reply"], stored["prompt"]) == ("agent", "ask: ?", call["prompt"])


def test_an_empty_reply_over_rest_is_a_turn_the_world_answers(client: TestClient, server: ScriptedOpenAI) -> None:
    server.script("", "  \n ", "think: hmm")
    agent = make_agent("aba", base_url=server.base_url, model="m", max_steps=3, **FAST)
    played = rollout(agent, RestEpisode(client, {"env": "alfworld", "seed": 1, "max_steps": 3}, agent))
    assert [(turn.text, turn.step.observation) for turn in played.turns] == [
        (EMPTY_REPLY, "Nothing happens."),
        (EMPTY_REPLY, "Nothing happens."),
        ("think: hmm", "OK."),
    ]


def test_askloop_eval_stops_in_one_line_when_the_endpoint_fails_and_the_episode_is_not_left_running(
    tmp_path, monkeypatch, capsys, server: ScriptedOpenAI
) -> None:
    server.script("think: one", "think: two", *[{"status": 400}] * 5)
    options = agent_options(f"base_url={server.base_url}", "model=m", "max_retries=0")
    code, _, err = cli(
        tmp_path,
        monkeypatch,
        capsys,
        "eval",
        "--agent",
        "aba",
        "--episodes",
        "3",
        "--max-steps",
        "2",
        "--quiet",
        *options,
    )
    assert code == 1 and err.count("\n") == 1 and "the endpoint failed in episode" in err and "after 1 played" in err, (
        err
    )
    engine = create_engine(f"sqlite:///{tmp_path / 'cli.db'}")
    with engine.connect() as connection:
        ended = connection.execute(text("SELECT status, outcome FROM episodes ORDER BY id")).all()
    engine.dispose()
    assert [tuple(row) for row in ended] == [("finished", "truncated"), ("finished", "abandoned")]


def test_the_review_lists_the_model_calls_of_stored_turns_only(client) -> None:
    """A volunteer's question keeps the agent's calls from when it is asked; its turn is stored with the answer."""
    volunteer, episode_id = join(client), start(client)["id"]
    call = {"kind": "chat", "request": {"model": "m"}, "prompt": [{"role": "user", "content": "hi"}], "reply": "ask"}
    with connected(client, volunteer) as socket:
        body = {"text": "ask: where is the mug?", "llm_calls": [call]}
        assert client.post(f"/api/episodes/{episode_id}/steps", params={"wait": 0}, json=body).status_code == 202
        assert client.get(f"/api/review/episodes/{episode_id}").json()["llm_turns"] == []  # no turn 0 yet
        offered = socket.receive_json()
        socket.send_json({"type": "answer", "question_id": offered["question_id"], "text": "In the drawer."})
        assert socket.receive_json()["late"] is False
    assert client.get(f"/api/review/episodes/{episode_id}").json()["llm_turns"] == [0]
    assert client.get(f"/api/episodes/{episode_id}/turns/0/llm").json()["calls"][0]["reply"] == "ask"
