"""The LLM tests against llama.cpp's own server (llama-cpp-python[server]) and a tiny local Llama, not our stub.

Opt-in: ``make test-llm-server`` builds the server into ~/.cache/askloop-llama (about 20 minutes the first time) and
sets ASKLOOP_LLAMA_PYTHON and ASKLOOP_LLAMA_MODEL; ``make test`` leaves these out (marker ``llm_server``) and runs
the same scenarios against the stub's llama.cpp manners (tests/support/openai_stub.py). The model is random: the
tests check what a real server does to askloop (its replies, its refusals, its log-probabilities), not what it says.
"""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import httpx
import pytest

from askloop.agents import make_agent, rollout
from askloop.agents.endpoint import Endpoint
from askloop.agents.llm_client import LLMClient
from askloop.agents.llm_human import LLMHumanModel
from askloop.agents.llm_scoring import continuation_logprob
from askloop.agents.rollout import EnvEpisode
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.llm import make_env
from tests.support.runs import wait_for
from tests.support.serving import free_port, serving_in_a_thread, wait_until_served

pytestmark = pytest.mark.llm_server
QUICK = {"timeout": 20.0, "backoff": 0.2, "max_retries": 2, "max_tokens": 24}


@contextmanager
def llama_server(port: int) -> Iterator[subprocess.Popen[bytes]]:
    """llama.cpp's server serving the tiny model on loopback ``port``, once it answers; stopped after."""
    python, model = os.environ.get("ASKLOOP_LLAMA_PYTHON"), os.environ.get("ASKLOOP_LLAMA_MODEL")
    if not python or not model:
        pytest.skip("run through make test-llm-server (ASKLOOP_LLAMA_PYTHON, ASKLOOP_LLAMA_MODEL)")
    command = [python, "-m", "llama_cpp.server", "--model", model, "--host", "127.0.0.1", "--port", str(port)]
    process = subprocess.Popen([*command, "--n_ctx", "4096", "--logits_all", "True", "--model_alias", "tiny"])
    try:
        # its output is this test's, already shown
        wait_until_served(f"http://127.0.0.1:{port}/v1/models", process, 120, lambda: "", poll_s=0.5)
        print(f"llama.cpp's server on port {port}")
        yield process
    finally:
        process.send_signal(signal.SIGCONT)
        process.terminate()
        process.wait(timeout=20)


@pytest.fixture(scope="module")
def llama() -> Iterator[str]:
    """The base URL of llama.cpp's server, shared by the tests that leave it running."""
    port = free_port()
    with llama_server(port):
        yield f"http://127.0.0.1:{port}/v1"


@pytest.mark.parametrize("agent_name", ["aba", "react"])
def test_an_episode_plays_to_its_turn_limit_with_every_call_recorded(llama: str, agent_name: str) -> None:
    base_url = llama
    agent = make_agent(agent_name, base_url=base_url, model="tiny", **QUICK)
    played = rollout(agent, EnvEpisode(make_env("alfworld", "standard", max_turns=4), 0))
    assert 1 <= len(played.turns) <= 4
    call = agent.last_call
    assert call is not None and call.tokens_in and call.finish_reason in ("stop", "length")
    assert all("\n" not in turn.text for turn in played.turns)
    print(
        f"{agent_name}: {[turn.text for turn in played.turns]}, last call {call.tokens_in} tokens in, {call.finish_reason}"
    )


def test_likelihood_scoring_scores_only_the_prompts_tokens(llama: str) -> None:
    base_url = llama
    client = LLMClient(Endpoint(base_url=base_url, model="tiny", timeout=60.0))
    prefix = "You are in the middle of a room.\n>"
    prompts = [f"{prefix} go to desk 1", f"{prefix} look"]
    scored, record = client.prompt_logprobs_sync(prompts)
    assert record.request["max_tokens"] == 1 and record.tokens_out is not None and record.tokens_out <= len(prompts)
    for prompt, tokens in zip(prompts, scored, strict=True):
        assert tokens[0][0] == 0 and tokens[-1][0] < len(prompt)  # placed in the prompt, none generated
        assert continuation_logprob(tokens, len(prefix)) < 0
    agent = make_agent("react", base_url=base_url, model="tiny", scoring="likelihood", **QUICK)
    env = make_env("alfworld", "standard", max_turns=3)
    played = rollout(agent, EnvEpisode(env, 0))
    assert len(played.turns) == 3  # played to its end
    print(f"likelihood: {[turn.text for turn in played.turns]}")


def test_the_llm_human_model_answers_in_one_line(llama: str) -> None:
    base_url = llama
    human = LLMHumanModel(base_url=base_url, model="tiny", k=1, timeout=30.0, max_retries=2, backoff=0.2)
    conversation = human.conversation()
    answer = conversation("Where is the mug?", "mug 1 is in diningtable 1.")
    assert "\n" not in answer and not answer.startswith(">")
    assert conversation.last_call is not None
    print(f"human model: {answer!r} (the reply was {conversation.last_call.reply!r})")


def test_a_run_of_two_seeds_survives_its_endpoint_frozen_and_killed_and_resumes(tmp_path: Any) -> None:
    port = free_port()
    base_url = f"http://127.0.0.1:{port}/v1"
    agent = {"name": "aba", "base_url": base_url, "model": "tiny", **QUICK, "timeout": 3.0, "max_retries": 1}
    human = {"base_url": base_url, "model": "tiny", "timeout": 30.0, "max_tokens": 24, "k": 1}
    body = {"env": "alfworld", "split": "id", "max_steps": 4, "answerer": "llm_model", "answerer_llm": human}
    with (
        serving_in_a_thread(f"sqlite:///{tmp_path / 'llama.db'}") as base,
        httpx.Client(base_url=base, headers=RESEARCHER_HEADERS, timeout=30) as api,
    ):

        def resume() -> None:
            resumed = api.post(f"/api/runs/{run_id}/resume")
            assert resumed.status_code in (200, 409), resumed.text  # 409: it was done before the endpoint went

        with llama_server(port) as process:
            run_id = api.post("/api/runs", json={**body, "agent": agent, "rooms": [0, 1], "seeds": [0, 1]}).json()["id"]
            wait_for(api, run_id, ("running",))
            process.send_signal(signal.SIGSTOP)  # frozen: every call times out, the episodes fail after their attempts
            frozen = wait_for(api, run_id, ("done", "failed"), timeout=300)
            process.send_signal(signal.SIGCONT)
            print(f"frozen: the run {frozen['status']} with {frozen['progress']}")
            resume()
            wait_for(api, run_id, ("running",))
            process.kill()  # killed: every call is refused
            killed = wait_for(api, run_id, ("done", "failed"), timeout=300)
            print(f"killed: the run {killed['status']} with {killed['progress']}")
        with llama_server(port):  # back on the same address
            resume()
            run = wait_for(api, run_id, ("done", "failed"), timeout=600)
        assert run["status"] == "done" and run["progress"]["done"] == 4, run
        for episode_id in run["results"]["episode_ids"]:
            stored = api.get(f"/api/episodes/{episode_id}").json()["turns"]
            for index, turn in enumerate(stored):
                assert "\n" not in turn["reply"]  # no line of the human model's past its first
                calls = api.get(f"/api/episodes/{episode_id}/turns/{index}/llm").json()["calls"]
                assert all(call["finish_reason"] in ("stop", "length", None) for call in calls)
        print(f"resumed: the run {run['status']} with {run['progress']}")
