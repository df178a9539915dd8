"""``askloop human-model-audit --answerer llm_model``: the LLM human model measured as the paper measured its own (8
rooms, 5 questions each, answers marked against the world's facts, mean ± std), beside the rule-based model's figure,
on a real loopback server speaking OpenAI's protocol."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import pytest

from askloop.sim.household import human
from askloop.sim.household.audit import audit
from tests.support.cli import cli
from tests.support.openai_stub import scripted_openai


def half_right() -> Callable[[str, str], str]:
    """An answerer right where the rule-based model is on the first 20 questions, and at a loss on the others."""
    asked = itertools.count()
    return lambda question, facts: human.answer(question, facts) if next(asked) < 20 else human.DONT_KNOW


def audit_by_llm(tmp_path, monkeypatch, capsys, *endpoint: str) -> tuple[int, str, str]:
    """``askloop human-model-audit --answerer llm_model *endpoint`` on the test's own database."""
    return cli(tmp_path, monkeypatch, capsys, "human-model-audit", "--answerer", "llm_model", *endpoint)


@pytest.mark.parametrize("named", [True, False], ids=["registered endpoint", "base url"])
def test_the_llm_human_model_is_audited_beside_the_rule_based_one(tmp_path, monkeypatch, capsys, named) -> None:
    questions: list[tuple[str, str]] = []
    audit(answerer=lambda question, facts: questions.append((question, facts)) or "")
    answer = half_right()
    replies = [answer(question, facts) for question, facts in questions]
    with scripted_openai() as server:
        server.script(*replies)
        if named:
            code, out, err = cli(
                tmp_path,
                monkeypatch,
                capsys,
                "endpoints",
                "add",
                "local",
                "--base-url",
                server.base_url,
                "--model",
                "vicuna-like",
            )
            assert code == 0, err
            endpoint = ["--endpoint", "local"]
        else:
            endpoint = ["--base-url", server.base_url, "--model", "vicuna-like"]
        code, out, err = audit_by_llm(tmp_path, monkeypatch, capsys, *endpoint)
        requests = list(server.requests)
    assert code == 0, err
    llm_line, rule_line = out.splitlines()
    assert llm_line == audit(answerer=half_right(), who="LLM human model (vicuna-like)").line()
    assert rule_line == audit(who="rule-based human model").line()
    assert "over 8 rooms" in llm_line and "± " in llm_line
    assert len(requests) == 40  # 8 rooms, 5 questions each, each asked on its own with the room's paragraph
    for request, (question, facts) in zip(requests, questions, strict=True):
        assert request["body"]["messages"][-1]["content"].endswith(f"{facts} The questions is: {question}")


@pytest.mark.parametrize(
    ("endpoint", "refusal"),
    [
        ([], "--answerer llm_model needs --endpoint NAME (a registered endpoint) or --base-url URL and --model NAME"),
        (["--base-url", "http://127.0.0.1:9/v1"], "--answerer llm_model needs --endpoint NAME (a registered endpoint)"),
        (["--endpoint", "local", "--model", "m"], "give --endpoint NAME (a registered endpoint) or --model, not both"),
        (["--endpoint", "nobody"], "--endpoint: no endpoint is registered as 'nobody' in the database"),
    ],
)
def test_the_llm_audit_needs_one_endpoint_a_registered_one_or_an_address(
    tmp_path, monkeypatch, capsys, endpoint, refusal
) -> None:
    code, out, err = audit_by_llm(tmp_path, monkeypatch, capsys, *endpoint)
    assert (code, out) == (2, "") and err.startswith(f"askloop human-model-audit: {refusal}"), err
    assert len(err.splitlines()) == 1
