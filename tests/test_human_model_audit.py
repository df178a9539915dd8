"""``askloop human-model-audit --answerer llm_model``: the LLM human model measured as the paper measured its own (8
rooms, 5 questions each, answers marked against the world's facts, mean ± std), beside the rule-based model's figure,
on a real loopback server speaking OpenAI's protocol."""

from __future__ import annotations

import itertools
from collections.abc import Callable

from askloop.sim.household import human
from askloop.sim.household.audit import audit
from tests.support.cli import cli
from tests.support.openai_stub import scripted_openai


def half_right() -> Callable[[str, str], str]:
    """An answerer right where the rule-based model is on the first 20 questions, and at a loss on the others."""
    asked = itertools.count()
    return lambda question, facts: human.answer(question, facts) if next(asked) < 20 else human.DONT_KNOW


def test_the_llm_human_model_is_audited_beside_the_rule_based_one(tmp_path, monkeypatch, capsys) -> None:
    questions: list[tuple[str, str]] = []
    audit(answerer=lambda question, facts: questions.append((question, facts)) or "")
    answer = half_right()
    replies = [answer(question, facts) for question, facts in questions]
    with scripted_openai() as server:
        server.script(*replies)
        code, out, err = cli(
            tmp_path,
            monkeypatch,
            capsys,
            "human-model-audit",
            "--answerer",
            "llm_model",
            "--endpoint",
            server.base_url,
            "--model",
            "vicuna-like",
        )
        requests = list(server.requests)
    assert code == 0, err
    llm_line, rule_line = out.splitlines()
    assert llm_line == audit(answerer=half_right(), who="LLM human model (vicuna-like)").line()
    assert rule_line == audit(who="rule-based human model").line()
    assert "over 8 rooms" in llm_line and "± " in llm_line
    assert len(requests) == 40  # 8 rooms, 5 questions each, each asked on its own with the room's paragraph
    for request, (question, facts) in zip(requests, questions, strict=True):
        assert request["body"]["messages"][-1]["content"].endswith(f"{facts} The questions is: {question}")


def test_the_llm_audit_needs_an_endpoint(tmp_path, monkeypatch, capsys) -> None:
    code, _, err = cli(tmp_path, monkeypatch, capsys, "human-model-audit", "--answerer", "llm_model")
    assert code == 2 and "--endpoint URL and --model NAME" in err
