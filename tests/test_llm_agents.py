"""The LLM agents (aba, react), the LLM client and the LLM human model, against a real loopback OpenAI-style server.

The server replies what a scripted agent would say in the same seeded room, so an episode runs to
its end through the real world; the tests then read what the server received.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import pytest

from askloop import sim
from askloop.agents import Agent, make_agent, rollout
from askloop.agents.endpoint import Endpoint
from askloop.agents.llm_calls import CallRecord, LikelihoodUnsupportedError, LLMCallError
from askloop.agents.llm_client import LLMClient
from askloop.agents.llm_human import STOP, LLMHumanModel, looking_for
from askloop.agents.llm_scoring import continuation_logprob
from askloop.agents.prompt_agents import EMPTY_REPLY, PromptAgent, parse_turn, transcript
from askloop.agents.prompt_examples import (
    AGENT_FORMAT,
    HUMAN_FORMAT,
    ExamplesError,
    load_examples,
    packaged_name,
    rooms_in_prompt,
)
from askloop.agents.rollout import EnvEpisode
from askloop.sim.core import TurnLimit, classify
from askloop.sim.household import human as household_human
from tests.support.cli import agent_options, cli
from tests.support.llm import FAST, make_env, scripted_turns, secrets
from tests.support.openai_stub import GENERATED_WORD, LLAMA_CPP_CONTEXT, MANNERS, ScriptedOpenAI, scripted_openai
from tests.support.rest_episode import RestEpisode

AGENT_FILES = [
    (agent, env, variant)
    for agent in ("aba", "react")
    for env, variant in (
        ("alfworld", "standard"),
        ("alfworld", "ambiguous"),
        ("alfworld", "multiround"),
        ("arm", "standard"),
    )
]


@pytest.fixture
def server() -> Any:
    with scripted_openai() as state:
        yield state


def play(agent: Agent, env: TurnLimit, seed: int) -> tuple[list[list[str]], dict[str, Any], list[str]]:
    """Run an episode to its end; returns the steps, the last info, and every info['privileged'] seen."""
    episode = EnvEpisode(env, seed)
    privileged = [episode.info["privileged"]]
    played = rollout(agent, episode)
    privileged += [turn.step.info["privileged"] for turn in played.turns]  # type: ignore[attr-defined]
    return [[turn.text, turn.step.observation] for turn in played.turns], episode.info, privileged


class CallLog:
    """An agent that records the call behind each of the wrapped LLM agent's turns."""

    def __init__(self, agent: PromptAgent) -> None:
        self.agent, self.name = agent, agent.name
        self.calls: list[CallRecord | None] = []

    def reset(self, observation: str) -> None:
        self.agent.reset(observation)

    def act(self, observation: str) -> str:
        turn = self.agent.act(observation)
        self.calls.append(self.agent.last_call)
        return turn


def dressed(turns: list[str]) -> list[str]:
    """The scripted turns as a chatty model might write them: a leading '> ', a label, extra lines."""
    forms = ["> {}", "{}\nObservation: something the model imagined", "  {}  ", "Act 3: {}", "\n\n{}"]
    return [forms[i % len(forms)].format(t) for i, t in enumerate(turns)]


# -- examples ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("agent", "env", "variant"), AGENT_FILES)
def test_shipped_examples_replay_in_their_rooms(agent: str, env: str, variant: str) -> None:
    examples = load_examples(None, default=packaged_name(agent, env, variant), expected_format=AGENT_FORMAT)
    assert examples.default_k == (1 if variant == "multiround" else 2)
    for example in examples.data["examples"]:
        source = example["source"]
        options = (
            {"variant": source["variant"], "split": source["split"]} if env == "alfworld" else {"task": source["task"]}
        )
        asking = sim.make(env, max_turns=200, **options)
        observation, info = asking.reset(seed=source["seed"])
        assert observation == example["first_observation"]
        kinds = []
        for turn, expected in example["steps"]:
            observation, _, _, _, info = asking.step(turn)
            assert observation == expected, turn
            kinds.append(classify(turn)[0])
        assert info["won"] or info.get("completed_tasks", 0) >= 2
        if agent == "react":
            assert "ask" not in kinds
        else:  # ABA thinks before every question it asks (its rationale)
            assert "ask" in kinds
            assert all(kinds[i - 1] in ("think", "ask") for i, k in enumerate(kinds) if k == "ask")


@pytest.mark.parametrize("variant", ["standard", "ambiguous"])
def test_shipped_human_examples_agree_with_their_rooms(variant: str) -> None:
    examples = load_examples(None, default=packaged_name("human", "alfworld", variant), expected_format=HUMAN_FORMAT)
    for example in examples.data["examples"]:
        world = sim.make_world("alfworld", variant=example["source"]["variant"], split="train")
        _, info = world.reset(seed=example["source"]["seed"])
        assert info["privileged"] == example["paragraph"] + looking_for(example.get("wanted", []))
        for question, answer in example["exchanges"]:
            assert household_human.answer(question, info["privileged"]) == answer


def test_a_malformed_examples_file_is_refused_with_its_name(tmp_path, server: ScriptedOpenAI) -> None:
    bad = tmp_path / "mine.json"
    bad.write_text(
        json.dumps(
            {"format": AGENT_FORMAT, "instruction": "x", "examples": [{"first_observation": "o", "steps": [["go"]]}]}
        )
    )
    with pytest.raises(ExamplesError, match=r"mine\.json: example 1 needs"):
        make_agent("aba", base_url=server.base_url, model="m", examples=str(bad))
    with pytest.raises(ExamplesError, match="k=19 but the file has 18"):
        make_agent("aba", base_url=server.base_url, model="m", k=19)


def test_the_rooms_of_an_agents_examples_are_known_and_only_those(server: ScriptedOpenAI) -> None:
    """The shipped ABA examples of the standard household: a pool played in train rooms 11, 6 and 40-100, any of which
    a prompt may draw (whatever K)."""
    aba = make_agent("aba", base_url=server.base_url, model="m")
    world = {"env": "alfworld", "variant": "standard", "split": "train", "task_types": None, "layout": None}
    pool = [6, 11, 40, 41, 42, 43, 45, 49, 50, 51, 56, 57, 69, 73, 74, 77, 98, 100]
    assert rooms_in_prompt(aba, world, range(20)) == [6, 11]
    assert rooms_in_prompt(aba, world, range(101)) == pool
    assert rooms_in_prompt(make_agent("aba", base_url=server.base_url, model="m", k=1), world, range(101)) == pool
    assert rooms_in_prompt(aba, {**world, "variant": "multiround"}, range(20)) == [6, 11]  # the same rooms
    for other in ({"split": "id"}, {"variant": "ambiguous"}, {"task_types": ["pick_and_place_simple"]}, {"env": "arm"}):
        assert rooms_in_prompt(aba, {**world, **other}, range(20)) == [], other
    assert rooms_in_prompt(make_agent("expert-asker"), world, range(20)) == []  # no examples
    arm = make_agent("react", env="arm", base_url=server.base_url, model="m")
    assert rooms_in_prompt(arm, {"env": "arm", "task": "task1", "params": {}}, range(5)) == [3]
    assert rooms_in_prompt(arm, {"env": "arm", "task": "task1", "params": {"x": 4}}, range(5)) == []  # another scene
    assert rooms_in_prompt(arm, {"env": "arm", "task": "task2", "params": {}}, range(10)) == [5]  # ABA's task 2 scene


def test_askloop_eval_refuses_to_play_the_rooms_of_the_agents_examples(
    tmp_path, monkeypatch, capsys, server: ScriptedOpenAI
) -> None:
    endpoint = agent_options(f"base_url={server.base_url}", "model=m")
    code, out, err = cli(tmp_path, monkeypatch, capsys, "eval", "--agent", "aba", *endpoint, "--episodes", "12")
    assert (code, out) == (2, "")
    assert "askloop eval: rooms 6, 11: the agent's in-context examples were played there" in err
    assert not (tmp_path / "cli.db").exists()  # refused before anything is stored
    assert server.requests == []


def test_a_researchers_examples_file_replaces_the_shipped_one(tmp_path, server: ScriptedOpenAI) -> None:
    mine = tmp_path / "mine.json"
    mine.write_text(
        json.dumps(
            {
                "format": AGENT_FORMAT,
                "instruction": "Solve it.",
                "default_k": 1,
                "examples": [
                    {
                        "first_observation": "A tiny room. Your task is to: look.",
                        "steps": [["look", "You see a tiny room."]],
                    }
                ],
            }
        )
    )
    agent = make_agent("react", base_url=server.base_url, model="m", examples=str(mine))
    agent.reset("Another room. Your task is to: look.")
    server.script("look")
    assert agent.act("Another room. Your task is to: look.") == "look"
    messages = server.requests[0]["body"]["messages"]
    assert messages[0] == {"role": "system", "content": "Solve it."}
    assert messages[1]["content"] == (
        "Here is an example.\nA tiny room. Your task is to: look.\n> look\nYou see a tiny room."
        "\n\nHere is the task.\nAnother room. Your task is to: look.\n>"
    )
    assert agent.config()["examples"] == str(mine) and agent.config()["k"] == 1


def test_parse_turn_takes_the_first_line() -> None:
    assert parse_turn("> go to drawer 1\nThe drawer 1 is closed.") == "go to drawer 1"
    assert parse_turn("\n  Act 4: think: I need a mug.\n") == "think: I need a mug."
    assert parse_turn(">> ask: Where is the mug?") == "ask: Where is the mug?"
    assert parse_turn("") == parse_turn("  \n ") == EMPTY_REPLY and parse_turn(">") == ">"


# -- whole episodes ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("agent_name", "env", "variant", "seed"),
    [
        ("aba", "alfworld", "standard", 3),
        ("aba", "alfworld", "ambiguous", 5),
        ("aba", "alfworld", "multiround", 4),
        ("react", "alfworld", "standard", 3),
        ("react", "alfworld", "ambiguous", 15),  # a room the search wins in 50 turns
        ("react", "alfworld", "multiround", 4),
        ("aba", "arm", "standard", 4),
        ("react", "arm", "standard", 4),
    ],
)
def test_an_episode_plays_to_its_end_and_the_model_sees_only_what_an_agent_sees(
    server: ScriptedOpenAI, agent_name: str, env: str, variant: str, seed: int
) -> None:
    max_turns = 40 if variant == "multiround" else 50
    turns = scripted_turns(agent_name, env, variant, seed, max_turns)
    server.script(*dressed(turns))
    agent = make_agent(agent_name, base_url=server.base_url, model="stub-model", env=env, variant=variant, **FAST)
    steps, info, privileged = play(agent, make_env(env, variant, max_turns=max_turns), seed)

    assert [turn for turn, _ in steps] == turns  # each reply became exactly one turn
    if variant == "multiround":
        assert info["completed_tasks"] >= 2
    else:
        assert info["won"]
    assert len(server.requests) == len(turns)
    examples = load_examples(None, default=packaged_name(agent_name, env, variant), expected_format=AGENT_FORMAT)
    first_observation = agent.first_observation
    for number, request in enumerate(server.requests):
        body = request["body"]
        assert request["path"] == "/v1/chat/completions" and body["model"] == "stub-model"
        assert body["temperature"] == 0.0 and body["stop"] == ["\n"]
        system, user = body["messages"]
        assert system == {"role": "system", "content": examples.data["instruction"]}
        drawn = [examples.data["examples"][index] for index in agent.drawn]
        assert len(drawn) == examples.default_k
        for example in drawn:  # the K examples drawn for this task type, whole
            assert transcript(example["first_observation"], example["steps"]) in user["content"]
        assert user["content"].endswith("Here is the task.\n" + transcript(first_observation, steps[:number]) + "\n>")
    sent = server.prompts_text()
    shown = "\n".join([first_observation] + [text for step in steps for text in step]) + json.dumps(examples.data)
    for facts in privileged:
        for secret in secrets(facts):
            assert secret not in sent or secret in shown, secret
    assert agent.config()["endpoint"]["base_url"] == server.base_url


def _paragraph(privileged: str) -> str:
    """The household's privileged text without the Ambiguous variant's "You are looking for ..." sentence."""
    return privileged.partition(" You are looking for ")[0]


def test_the_paragraph_never_reaches_the_model_in_full(server: ScriptedOpenAI) -> None:
    turns = scripted_turns("aba", "alfworld", "standard", 3, 50)
    server.script(*turns)
    env = make_env("alfworld", "standard")
    steps, _, privileged = play(make_agent("aba", base_url=server.base_url, model="m", **FAST), env, 3)
    assert any(kind == "ask" for kind in (classify(t)[0] for t, _ in steps))
    assert privileged[0] not in server.prompts_text()


# -- the endpoint misbehaving -----------------------------------------------------------------


def test_a_malformed_arm_call_is_answered_by_the_world_and_shown_to_the_model(server: ScriptedOpenAI) -> None:
    server.script("move_to(0.5, 0.1)", "> garbled")
    agent = make_agent("aba", base_url=server.base_url, model="m", env="arm", **FAST)
    played = rollout(agent, EnvEpisode(make_env("arm", "standard", max_turns=2), seed=4))
    malformed = (
        "move_to takes four numbers, move_to(x1, y1, x2, y2): what is at (x1, y1) is moved to (x2, y2). "
        "This call has 2 arguments. Nothing moved."
    )
    assert [(t.text, t.step.observation) for t in played.turns] == [
        ("move_to(0.5, 0.1)", malformed),
        ("garbled", "No function call detected."),
    ]
    assert server.requests[1]["body"]["messages"][1]["content"].endswith(f"> move_to(0.5, 0.1)\n{malformed}\n>")


def test_errors_timeouts_and_garbage_are_retried_or_become_the_models_turn(server: ScriptedOpenAI) -> None:
    seed = 3
    turns = scripted_turns("aba", "alfworld", "standard", seed, 50)
    server.script(
        {"status": 500},
        turns[0],
        {"status": 429},
        {"status": 503},
        turns[1],
        {"delay": 1.5, "text": "too late"},
        turns[2],
        {"raw": "<html>502 Bad Gateway</html>"},
        turns[3],
        "",  # an empty reply: the model's turn, answered as a bad command
        {"raw": json.dumps({"id": "x", "object": "chat.completion", "created": 0, "model": "m", "choices": []})},
        "@@## %% garbled",
        *turns[4:],
    )
    agent = make_agent("aba", base_url=server.base_url, model="m", **FAST)
    logged = CallLog(agent)  # type: ignore[arg-type]
    played = rollout(logged, EnvEpisode(make_env("alfworld", "standard"), seed))
    assert played.won
    seen = [
        (turn.text, turn.step.observation, call.retries, call.errors)
        for turn, call in zip(played.turns, logged.calls, strict=True)
        if call is not None
    ]
    assert len(seen) == len(played.turns)
    assert [s[2] for s in seen[:4]] == [1, 2, 1, 1]
    assert "InternalServerError 500" in seen[0][3][0]
    assert "RateLimitError 429" in seen[1][3][0] and "503" in seen[1][3][1]
    assert "APITimeoutError" in seen[2][3][0]
    assert "JSONDecodeError" in seen[3][3][0]
    assert seen[4][:2] == seen[5][:2] == (EMPTY_REPLY, "Nothing happens.")
    assert seen[6][:2] == ("@@## %% garbled", "Nothing happens.")
    assert [s[0] for s in seen[7:]] == turns[4:]
    assert agent.last_call.latency_s > 0 and agent.last_call.tokens_in == 11


def test_an_endpoint_that_keeps_failing_raises_a_clear_error_and_the_turn_can_be_retried(
    server: ScriptedOpenAI,
) -> None:
    agent = make_agent("react", base_url=server.base_url, model="m", timeout=1.0, backoff=0.01, max_retries=2)
    agent.reset("You are in a room. Your task is to: put a mug in sidetable.")
    server.script({"status": 500}, {"status": 502}, {"status": 503})
    with pytest.raises(LLMCallError, match=r"127\.0\.0\.1.* failed 3 times; last: InternalServerError 503"):
        agent.act("You are in a room. Your task is to: put a mug in sidetable.")
    server.script({"status": 400, "message": "bad model"})
    with pytest.raises(LLMCallError, match="refused the request: BadRequestError 400"):
        agent.act("You are in a room. Your task is to: put a mug in sidetable.")
    server.script("go to sidetable 1", "look")
    assert agent.act("You are in a room. Your task is to: put a mug in sidetable.") == "go to sidetable 1"
    assert agent.act("On the sidetable 1, you see nothing.") == "look"
    assert agent.steps == [["go to sidetable 1", "On the sidetable 1, you see nothing."]]  # the failures left no trace


def test_a_200_that_is_not_the_protocols_json_is_retried_then_fails_the_turn(server: ScriptedOpenAI) -> None:
    text = {"raw": "go to sidetable 1", "content_type": "text/plain"}
    no_choices = {"raw": json.dumps({"id": "x", "object": "chat.completion", "created": 0, "model": "m"})}
    agent = make_agent("react", base_url=server.base_url, model="m", **FAST)
    agent.reset("You are in a room. Your task is to: put a mug in sidetable.")
    server.script(text, no_choices, "go to sidetable 1")
    assert agent.act("You are in a room. Your task is to: put a mug in sidetable.") == "go to sidetable 1"
    assert agent.last_call is not None and agent.last_call.retries == 2
    assert [error.split(":")[0] for error in agent.last_call.errors] == ["NotTheProtocolError"] * 2
    human = LLMHumanModel(base_url=server.base_url, model="m", k=1, **FAST)
    server.script(*[text] * 4)
    with pytest.raises(LLMCallError, match="failed 4 times; last: NotTheProtocolError"):
        human.answer("mug 1 is in sidetable 1.", "Where is the mug?")


def test_the_api_key_comes_from_its_variable_and_is_never_recorded(server: ScriptedOpenAI, monkeypatch, caplog) -> None:
    key = "sk-test-1d5c0ffee-not-a-real-key"
    monkeypatch.setenv("ASKLOOP_TEST_LLM_KEY", key)
    caplog.set_level(logging.DEBUG)
    agent = make_agent("aba", base_url=server.base_url, model="m", api_key_env="ASKLOOP_TEST_LLM_KEY", **FAST)
    agent.reset("You are in a room. Your task is to: put a mug in sidetable.")
    server.script({"status": 429}, "think: I need a mug.")
    agent.act("You are in a room. Your task is to: put a mug in sidetable.")
    assert all(r["headers"]["authorization"] == f"Bearer {key}" for r in server.requests)
    recorded = json.dumps([agent.config(), [c.as_dict() for c in agent.last_calls]]) + repr(agent.client) + caplog.text
    assert key not in recorded
    assert agent.config()["endpoint"]["api_key_env"] == "ASKLOOP_TEST_LLM_KEY"
    monkeypatch.delenv("ASKLOOP_TEST_LLM_KEY")
    with pytest.raises(ValueError, match=r"'ASKLOOP_TEST_LLM_KEY' .* is not set"):
        LLMClient(Endpoint(base_url=server.base_url, model="m", api_key_env="ASKLOOP_TEST_LLM_KEY"))


def test_config_records_sampling_and_limits(server: ScriptedOpenAI) -> None:
    agent = make_agent(
        "aba",
        base_url=server.base_url,
        model="m",
        variant="ambiguous",
        temperature=0.7,
        seed=11,
        stop=["\n", "Obs"],
        max_steps=40,
        k=1,
    )
    agent.reset("Room. Your task is to: put some knife on sinkbasin.")
    server.script("look")
    agent.act("Room. Your task is to: put some knife on sinkbasin.")
    config = agent.config()
    assert {k: config[k] for k in ("temperature", "seed", "stop", "max_steps", "k", "variant", "scoring")} == {
        "temperature": 0.7,
        "seed": 11,
        "stop": ["\n", "Obs"],
        "max_steps": 40,
        "k": 1,
        "variant": "ambiguous",
        "scoring": "generate",
    }
    assert re.fullmatch(r"[0-9a-f]{64}", config["examples_sha256"])
    body = server.requests[0]["body"]
    assert (body["temperature"], body["seed"], body["stop"]) == (0.7, 11, ["\n", "Obs"])
    assert body["messages"][1]["content"].startswith("Here is an example.\n")


# -- likelihood scoring -----------------------------------------------------------------------


@pytest.fixture(params=MANNERS)
def scorer(request: pytest.FixtureRequest) -> Any:
    """The stub with each real server's manners: vLLM's (lists of prompts) and llama.cpp's (one prompt a request)."""
    with scripted_openai(request.param) as state:
        yield state


def completions(server: ScriptedOpenAI) -> list[dict[str, Any]]:
    return [r["body"] for r in server.requests if r["path"] == "/v1/completions"]


def test_likelihood_scoring_picks_the_admissible_command_the_model_rates_highest(scorer: ScriptedOpenAI) -> None:
    agent = make_agent("react", base_url=scorer.base_url, model="m", scoring="likelihood", **FAST)
    observation, info = make_env("alfworld", "standard").reset(seed=3)
    agent.reset(observation)
    commands = info["admissible_commands"]
    scores = [-5.0 - i for i in range(len(commands))]
    scores[3] = -0.5
    generated = [-1.0] * len(commands)
    generated[5] = 40.0  # a generated token counted into the score would make commands[5] win
    scorer.script("go to the moon", {"scores": scores, "generated": generated})
    assert agent.act(observation, commands) == commands[3]
    generate, score = agent.last_calls
    assert generate.kind == "chat" and score.kind == "completions" and score.retries == 0
    assert score.prompt == [f"{agent.examples.data['instruction']}\n\n{agent.user_prompt()} {c}" for c in commands]
    sent = completions(scorer)
    assert all(body["echo"] is True and body["logprobs"] == 0 and body["max_tokens"] == 1 for body in sent)
    if scorer.manners == "vllm":
        assert [body["prompt"] for body in sent] == [score.prompt]
    else:  # the list was refused with a 500, not retried; then one prompt a request
        assert [body["prompt"] for body in sent] == [score.prompt, *score.prompt]
    scorer.script("think: First I need a mug.")  # thoughts and questions are generated, not scored
    assert agent.act("Nothing happens.", commands) == "think: First I need a mug."


def test_the_rollout_gives_a_likelihood_scoring_agent_each_turns_admissible_commands(server: ScriptedOpenAI) -> None:
    env = make_env("alfworld", "standard", max_turns=2)
    _, info = env.reset(seed=3)
    first_commands = info["admissible_commands"]
    first = 2
    _, _, _, _, after = env.step(first_commands[first])
    server.script(
        "go to the moon",
        {"scores": [-0.1 if i == first else -9.0 for i in range(len(first_commands))]},
        "look around",
        {"scores": [-1.0] * len(after["admissible_commands"])},
    )
    agent = make_agent("react", base_url=server.base_url, model="m", scoring="likelihood", **FAST)
    played = rollout(agent, EnvEpisode(env, seed=3))
    assert [turn.text for turn in played.turns] == [first_commands[first], after["admissible_commands"][0]]
    scored = [body["prompt"] for body in completions(server)]
    assert [[prompt.rsplit("\n> ", 1)[1] for prompt in prompts] for prompts in scored] == [
        first_commands,
        after["admissible_commands"],
    ]


def test_the_endpoint_is_asked_its_way_once_and_later_failures_are_retried(scorer: ScriptedOpenAI) -> None:
    client = LLMClient(Endpoint(base_url=scorer.base_url, model="m", **FAST))
    prompts = ["Say > go to desk 1", "Say > look"]
    scorer.script({"scores": [-1.0, -2.0]}, {"status": 500}, {"scores": [-3.0, -4.0]})
    first, _ = client.prompt_logprobs_sync(prompts)
    second, record = client.prompt_logprobs_sync(prompts)
    assert [tokens[-1][1] for tokens in first + second] == [-1.0, -2.0, -3.0, -4.0]
    assert record.retries == 1 and record.errors[0].startswith("InternalServerError 500")
    lists = [isinstance(body["prompt"], list) for body in completions(scorer)]
    assert lists == ([True] * 3 if scorer.manners == "vllm" else [True, False, False, False, False, False])


def test_the_prompts_own_tokens_are_placed_in_it_and_generated_tokens_left_out(scorer: ScriptedOpenAI) -> None:
    client = LLMClient(Endpoint(base_url=scorer.base_url, model="m", **FAST))
    scorer.script({"scores": [-2.5], "generated": [-7.0]})
    [tokens], record = client.prompt_logprobs_sync(["a bb > go"])
    assert tokens == [(0, 0.0), (1, 0.0), (4, 0.0), (6, -2.5)]  # at their places in the prompt, llama.cpp's too
    assert continuation_logprob(tokens, len("a bb >")) == -2.5
    assert record.tokens_out == 1


def test_likelihood_scoring_says_clearly_when_the_endpoint_has_no_logprobs(scorer: ScriptedOpenAI) -> None:
    agent = make_agent("aba", base_url=scorer.base_url, model="m", scoring="likelihood", **FAST)
    agent.reset("Room. Your task is to: look.")
    scorer.script("look", "anything")  # the completion comes back without logprobs
    with pytest.raises(LikelihoodUnsupportedError, match="returned no prompt log-probabilities"):
        agent.act("Room. Your task is to: look.", ["look", "inventory"])
    with pytest.raises(ValueError, match="arm world has none"):
        make_agent("aba", base_url=scorer.base_url, model="m", env="arm", scoring="likelihood")


def test_a_server_refusing_prompt_logprobs_is_told_at_its_first_call_not_after_retries(scorer: ScriptedOpenAI) -> None:
    agent = make_agent("aba", base_url=scorer.base_url, model="m", scoring="likelihood", **FAST)
    agent.reset("Room. Your task is to: look.")
    refusal = {"status": 500, "message": "logprobs is not supported for models created with logits_all=False"}
    refused = 2 if scorer.manners == "vllm" else 1  # llama.cpp's manners refuse the list before the script does
    scorer.script("look", *[refusal] * refused)
    with pytest.raises(LikelihoodUnsupportedError, match=r"needs the completions API with echo.*logits_all=False"):
        agent.act("Room. Your task is to: look.", ["look", "inventory"])
    assert len(completions(scorer)) == 2  # the list, then one prompt; neither retried
    scorer.script("look", *[{"status": 404, "message": "no completions here"}] * refused)
    with pytest.raises(LikelihoodUnsupportedError, match="no completions here"):
        agent.act("Room. Your task is to: look.", ["look", "inventory"])


def test_echoed_tokens_that_do_not_spell_the_prompt_are_refused(server: ScriptedOpenAI) -> None:
    client = LLMClient(Endpoint(base_url=server.base_url, model="m", **FAST))
    logprobs = {"tokens": ["a", " c"], "token_logprobs": [None, -1.0], "text_offset": [0, 1], "top_logprobs": None}
    choice = {"index": 0, "text": "a c", "finish_reason": "length", "logprobs": logprobs}
    server.script(
        {"raw": json.dumps({"id": "x", "object": "text_completion", "created": 0, "model": "m", "choices": [choice]})}
    )
    with pytest.raises(LikelihoodUnsupportedError, match="do not spell the prompt"):
        client.prompt_logprobs_sync(["a b"])


def test_the_stub_has_the_real_servers_manners() -> None:
    """What the stub's manners stand for, as askloop met the real servers (issue 24)."""
    body = {"model": "m", "prompt": ["a b", "c d"], "echo": True, "logprobs": 0, "max_tokens": 0}
    with scripted_openai("llama.cpp") as llama, scripted_openai("vllm") as vllm:
        llama.script({"scores": [-1.0]})
        vllm.script({"scores": [-1.0, -2.0]}, {"scores": [-1.0]})
        assert httpx.post(llama.base_url + "/completions", json=body).status_code == 500
        unlimited = httpx.post(llama.base_url + "/completions", json={**body, "prompt": "a b"}).json()["choices"][0]
        assert unlimited["logprobs"]["tokens"][:2] == [" a", " b"] and unlimited["logprobs"]["text_offset"][:2] == [
            0,
            2,
        ]
        assert len(unlimited["logprobs"]["tokens"]) == 2 + LLAMA_CPP_CONTEXT  # max_tokens 0: no limit
        chat = {"model": "m", "messages": [{"role": "user", "content": "hi"}]}
        llama.script("ok")
        assert (
            httpx.post(llama.base_url + "/chat/completions", json=chat).json()["choices"][0]["message"]["content"]
            == " ok"
        )
        echoed = httpx.post(vllm.base_url + "/completions", json=body).json()["choices"]
        assert [len(c["logprobs"]["tokens"]) for c in echoed] == [2, 2]  # echo, max_tokens 0: nothing generated
        extra = {**body, "prompt": ["a b"], "prompt_logprobs": 1, "max_tokens": 1}
        [choice] = httpx.post(vllm.base_url + "/completions", json=extra).json()["choices"]
        assert choice["prompt_logprobs"] == [None, {"1": {"logprob": -1.0, "rank": 1, "decoded_token": " b"}}]
        assert choice["logprobs"]["tokens"] == ["a", " b", GENERATED_WORD]


# -- the client -------------------------------------------------------------------------------


def test_async_callers_share_the_client_and_its_concurrency_limit(server: ScriptedOpenAI) -> None:
    client = LLMClient(Endpoint(base_url=server.base_url + "/", model="m", concurrency=2, timeout=5.0))
    server.script(*[{"delay": 0.2, "text": f"reply {i}"} for i in range(6)])

    async def ask_all() -> list[str]:
        records = await asyncio.gather(*[client.chat([{"role": "user", "content": f"q{i}"}]) for i in range(6)])
        return sorted(r.reply for r in records)

    assert asyncio.run(ask_all()) == [f"reply {i}" for i in range(6)]
    assert server.most_in_flight == 2


def test_an_agent_takes_its_turns_from_an_async_caller(server: ScriptedOpenAI) -> None:
    agent = make_agent("aba", base_url=server.base_url, model="m", **FAST)
    env = make_env("alfworld", "standard")
    first, _ = env.reset(seed=3)
    agent.reset(first)
    server.script("think: I need a mug.", "> look")

    async def two_turns() -> list[str]:
        turn = await agent.act_async(first)
        return [turn, await agent.act_async(env.step(turn)[0])]

    assert asyncio.run(two_turns()) == ["think: I need a mug.", "look"]
    assert agent.steps == [["think: I need a mug.", "OK."]] and agent.pending == "look"
    assert server.requests[1]["body"]["messages"][1]["content"].endswith(f"{first}\n> think: I need a mug.\nOK.\n>")


# -- the LLM human model ----------------------------------------------------------------------


@pytest.mark.parametrize("variant", ["standard", "ambiguous"])
def test_the_llm_human_model_answers_from_the_privileged_text_on_its_own_endpoint(variant: str) -> None:
    seed = 5
    with scripted_openai() as agent_server, scripted_openai() as human_server:
        turns = scripted_turns("aba", "alfworld", variant, seed, 50)
        agent_server.script(*turns)
        human = LLMHumanModel(base_url=human_server.base_url, model="human-model", variant=variant, **FAST)
        conversation = human.conversation()
        env = make_env("alfworld", variant, answerer=conversation)
        questions = [t.removeprefix("ask: ") for t in turns if t.startswith("ask: ")]
        # The human model's server answers as the rule-based human model would, then runs on into a turn of its own.
        _, reference = make_env("alfworld", variant).reset(seed=seed)
        answers = [household_human.answer(q, reference["privileged"]) for q in questions]
        ran_on = [f"{answer}\n> take ghost 9 from shelf 9\nYou pick up the ghost 9." for answer in answers]
        human_server.script(*ran_on)
        agent = make_agent("aba", base_url=agent_server.base_url, model="m", variant=variant, **FAST)
        steps, info, privileged = play(agent, env, seed)
        assert info["won"]
        assert [o for t, o in steps if t.startswith("ask: ")] == answers
        assert "ghost 9" not in agent_server.prompts_text()  # no agent prompt holds a line past the answer's first
        assert len(human_server.requests) == len(questions) >= 1

        examples = human.examples.take(None)
        for number, request in enumerate(human_server.requests):
            messages = request["body"]["messages"]
            assert request["body"]["model"] == "human-model"
            assert messages[0] == {"role": "system", "content": human.examples.data["system"]}
            assert len(messages) == 1 + 2 * sum(len(e["exchanges"]) for e in examples) + 2 * number + 1
            assert messages[1]["content"].startswith("Read the following paragraph and answer questions: ")
            asked = messages[-1]["content"]
            text = privileged[0]
            if number == 0:
                assert (
                    asked
                    == f"Read the following paragraph and answer questions: {text} The questions is: {questions[0]}"
                )
            else:
                assert asked == f"Another question is: {questions[number]}"
            assert (" You are looking for " in text) == (variant == "ambiguous")
        assert human_server.requests[0]["body"]["messages"][1]["content"].count("You are looking for") == (
            variant == "ambiguous"
        )
        # The agent's model never received the paragraph; only the human model did.
        assert _paragraph(privileged[0]) not in agent_server.prompts_text()
        assert _paragraph(privileged[0]) in human_server.prompts_text()
        assert human.config()["endpoint"]["base_url"] == human_server.base_url
        assert conversation.last_call is not None and conversation.last_call.reply == ran_on[-1]


def test_the_human_model_quotes_the_paragraph_again_when_it_changed(server: ScriptedOpenAI) -> None:
    human = LLMHumanModel(base_url=server.base_url, model="m", k=1, **FAST)
    conversation = human.conversation()
    server.script("mug 1 is in sidetable 1.", "No.", "")
    assert conversation("Where is the mug?", "mug 1 is in sidetable 1.") == "mug 1 is in sidetable 1."
    assert conversation("Have you seen a pen?", "mug 1 is in sidetable 1.") == "No."
    assert conversation("Where is the mug?", "mug 1 is in your hand.") == "I don't know."  # an empty answer
    asked = [r["body"]["messages"][-1]["content"] for r in server.requests]
    assert asked == [
        "Read the following paragraph and answer questions: mug 1 is in sidetable 1. The questions is: Where is the mug?",
        "Another question is: Have you seen a pen?",
        "Read the following paragraph and answer questions: mug 1 is in your hand. The questions is: Where is the mug?",
    ]


def test_the_human_model_answers_in_one_line_and_never_plays_a_turn(server: ScriptedOpenAI) -> None:
    human = LLMHumanModel(base_url=server.base_url, model="m", k=1, **FAST)
    conversation = human.conversation()
    ran_on = "put some tomato 1 from/on fridge 1.\n> go to countertop 1\nOn the diningtable 1, you see nothing."
    server.script(ran_on, "\n>  > go to countertop 1\nNo.", "\n \n")
    assert conversation("Where is the tomato?", "tomato 1 is in fridge 1.") == "put some tomato 1 from/on fridge 1."
    assert conversation.last_call is not None and conversation.last_call.reply == ran_on  # the call keeps it whole
    assert conversation("Where next?", "tomato 1 is in fridge 1.") == "go to countertop 1"
    assert conversation("And now?", "tomato 1 is in fridge 1.") == "I don't know."
    assert [r["body"]["stop"] for r in server.requests] == [STOP] * 3
    assert "On the diningtable 1" not in json.dumps(server.requests[-1]["body"]["messages"])  # nor in its history


# -- a live endpoint (opt-in) -----------------------------------------------------------------


@pytest.mark.live_llm
def test_a_live_endpoint_plays_an_episode() -> None:
    base_url, model = os.environ.get("ASKLOOP_LIVE_LLM_BASE_URL"), os.environ.get("ASKLOOP_LIVE_LLM_MODEL")
    if not base_url or not model:
        pytest.skip("set ASKLOOP_LIVE_LLM_BASE_URL and ASKLOOP_LIVE_LLM_MODEL (and ASKLOOP_LIVE_LLM_KEY_ENV)")
    agent = make_agent("aba", base_url=base_url, model=model, api_key_env=os.environ.get("ASKLOOP_LIVE_LLM_KEY_ENV"))
    steps, _, _ = play(agent, make_env("alfworld", "standard", max_turns=15), 0)
    assert 1 <= len(steps) <= 15 and all(isinstance(observation, str) for _, observation in steps)
    assert agent.last_call is not None and agent.last_call.latency_s > 0 and agent.last_call.tokens_in


# -- over REST --------------------------------------------------------------------------------


def test_an_llm_agent_plays_an_ambiguous_episode_over_rest(client, server: ScriptedOpenAI) -> None:
    seed = 5
    server.script(*dressed(scripted_turns("aba", "alfworld", "ambiguous", seed, 50)))
    agent = make_agent("aba", base_url=server.base_url, model="m", variant="ambiguous", **FAST)
    episode = RestEpisode(client, {"env": "alfworld", "variant": "ambiguous", "split": "id", "seed": seed})
    played = rollout(agent, episode)
    assert played.won
    stored = client.get(f"/api/episodes/{episode.id}").json()["turns"]
    assert [[t["text"], t["reply"]] for t in stored] == [[turn.text, turn.step.observation] for turn in played.turns]
    assert [[t["text"], t["reply"]] for t in stored] == [
        *agent.steps,
        [agent.pending, played.turns[-1].step.observation],
    ]
    assert any(t["actor"] == "model" for t in stored)  # questions were answered by the human model


def test_askloop_eval_plays_an_llm_agent_and_stores_its_episodes(
    tmp_path, monkeypatch, capsys, server: ScriptedOpenAI
) -> None:
    turns = [scripted_turns("aba", "alfworld", "standard", seed, 50, split="train") for seed in (0, 1)]
    server.script(*turns[0], *turns[1])
    code, out, err = cli(
        tmp_path,
        monkeypatch,
        capsys,
        "eval",
        "--env",
        "alfworld",
        "--agent",
        "aba",
        *agent_options(f"base_url={server.base_url}", "model=m"),
        "--episodes",
        "2",
        "--quiet",
    )
    assert code == 0, err
    summary, stored = out.splitlines()
    assert summary.startswith("aba on alfworld: success 100.0% (2/2)")
    from askloop.backend.core.db import make_engine

    engine = make_engine(f"sqlite:///{tmp_path / 'cli.db'}")
    with engine.connect() as connection:
        ids = [row[0] for row in connection.exec_driver_sql("SELECT public_id FROM episodes ORDER BY id")]
        assert stored.startswith(f"stored as episodes {', '.join(ids)} (GET /api/episodes/{{id}}), run ")
        agents = [row[0] for row in connection.exec_driver_sql("SELECT agent FROM episodes ORDER BY id")]
        texts = [
            [
                row[0]
                for row in connection.exec_driver_sql(
                    "SELECT text FROM turns WHERE episode_id = ? ORDER BY id", (episode_id,)
                )
            ]
            for episode_id in (1, 2)
        ]
    engine.dispose()
    assert agents == ["aba", "aba"] and texts == turns
    examples = load_examples(None, default=packaged_name("aba", "alfworld", "standard"), expected_format=AGENT_FORMAT)
    assert len(server.requests) == len(turns[0]) + len(turns[1])
    assert all(r["body"]["messages"][0]["content"] == examples.data["instruction"] for r in server.requests)


def test_askloop_eval_gives_an_llm_agent_the_episodes_variant_and_refuses_a_contradicting_option(
    tmp_path, monkeypatch, capsys, server: ScriptedOpenAI
) -> None:
    turns = scripted_turns("aba", "alfworld", "ambiguous", 0, 50, split="train")
    server.script(*turns)
    code, out, err = cli(
        tmp_path,
        monkeypatch,
        capsys,
        "eval",
        "--variant",
        "ambiguous",
        "--agent",
        "aba",
        *agent_options(f"base_url={server.base_url}", "model=m"),
        "--episodes",
        "1",
        "--quiet",
    )
    assert code == 0 and "success 100.0% (1/1)" in out, err
    examples = load_examples(None, default=packaged_name("aba", "alfworld", "ambiguous"), expected_format=AGENT_FORMAT)
    prompt = server.requests[0]["body"]["messages"][1]["content"]
    assert sum(transcript(e["first_observation"], e["steps"]) in prompt for e in examples.data["examples"]) == 2
    (tmp_path / "cli.db").unlink()
    code, out, err = cli(
        tmp_path,
        monkeypatch,
        capsys,
        "eval",
        "--agent",
        "aba",
        *agent_options("base_url=x", "model=m", "variant=ambiguous"),
        "--quiet",
    )
    assert (code, out) == (2, "")
    assert err == "askloop eval: agent 'aba' takes variant from the episode; set --variant instead of --agent-option\n"
    assert not (tmp_path / "cli.db").exists()


def test_a_sync_call_from_the_clients_own_loop_is_refused_not_deadlocked(server: ScriptedOpenAI) -> None:
    agent = make_agent("react", base_url=server.base_url, model="m", **FAST)
    agent.reset("Room. Your task is to: look.")

    async def blocking_call_inside() -> str:
        return agent.act("Room. Your task is to: look.")

    with pytest.raises(RuntimeError, match="await the async API"):
        agent.client.run(blocking_call_inside())
    assert server.requests == []


def test_the_llm_agents_pages_example_runs_as_written(server: ScriptedOpenAI, tmp_path: Path) -> None:
    page = (Path(__file__).resolve().parents[1] / "docs" / "agents" / "llm.md").read_text()
    section = page[page.index("\n## Playing one in-process\n") :]
    example = re.search(r"```python\n(.*?)```", section, re.DOTALL)[1]  # type: ignore[index]
    assert "http://127.0.0.1:8001/v1" in example
    (tmp_path / "llm_example.py").write_text(example.replace("http://127.0.0.1:8001/v1", server.base_url))
    turns = scripted_turns("aba", "alfworld", "ambiguous", 5, 50)
    server.script(*turns)
    run = subprocess.run(
        [sys.executable, "llm_example.py"], cwd=tmp_path, capture_output=True, text=True, timeout=120, check=False
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.splitlines() == [f"won in {len(turns)} turns", "2 messages, 11 tokens in, 0 retries"]
    assert server.requests[0]["body"]["model"] == "Qwen/Qwen2.5-7B-Instruct"


def test_a_reply_with_nul_or_content_that_is_not_text_is_still_a_turn(server: ScriptedOpenAI) -> None:
    """PostgreSQL's text holds no NUL, so a model's reply never carries one; content that is not text is no reply."""
    completion = {"id": "c", "object": "chat.completion", "created": 0, "model": "m"}
    not_text = {**completion, "choices": [{"index": 0, "finish_reason": "stop", "message": {"role": "assistant"}}]}
    not_text["choices"][0]["message"]["content"] = 5
    server.script("go to\x00 cabinet 1", {"raw": json.dumps(not_text)})
    agent = make_agent("react", base_url=server.base_url, model="m", **FAST)
    agent.reset("You are in a room. Your task is to: put a mug in sidetable.")
    assert agent.act("You are in a room. Your task is to: put a mug in sidetable.") == "go to\ufffd cabinet 1"
    assert agent.act("Nothing happens.") == EMPTY_REPLY
