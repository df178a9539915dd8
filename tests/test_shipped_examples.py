"""The shipped in-context examples: in our own words, ReAct's played where ABA's were, the human model's as the paper
set it up (four examples, one of them wanting two instances)."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path
from typing import Any

import pytest

from askloop.agents.captioner import DEFAULT_PROMPT
from askloop.agents.household import task_in
from askloop.agents.llm_human import LLMHumanModel
from askloop.agents.prompt_examples import AGENT_FORMAT, HUMAN_FORMAT, load_examples, packaged_name

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "agents" / "examples"
SPAN = 12
PAIRED = [("alfworld", "standard"), ("alfworld", "ambiguous"), ("alfworld", "multiround"), ("arm", "standard")]
NOWHERE = {"base_url": "http://127.0.0.1:9/v1", "model": "m"}  # the human model's prompt is built, never sent


def repository_root() -> Path:
    """The repository's main working tree (for a linked worktree, the clone it was added to); this tree outside git."""
    found = subprocess.run(
        ["git", "rev-parse", "--path-format=absolute", "--git-common-dir"], cwd=ROOT, capture_output=True, text=True
    )
    return Path(found.stdout.strip()).parent if found.returncode == 0 else ROOT


PAPER = repository_root().parent / "shared" / "reference" / "aba-paper.tex"


def spans(text: str) -> set[str]:
    """Every run of ``SPAN`` words, lower case, without punctuation or LaTeX commands."""
    words = re.findall(r"[a-z0-9]+", re.sub(r"\\[a-zA-Z]+", " ", text).lower())
    return {" ".join(words[i : i + SPAN]) for i in range(len(words) - SPAN + 1)}


def written_by_us(data: dict[str, Any]) -> list[str]:
    """What askloop wrote in an examples file: everything but what a simulated world said (its observations, facts
    and rule-based answers are ALFWorld's and the arm's sentences, which the paper quotes; the replay tests hold
    them to the world's). The open world has no simulator: its observations were written too."""
    texts = [data.get("description", ""), data.get("instruction") or data["system"]]
    for example in data["examples"]:
        if data["format"] == HUMAN_FORMAT:
            texts += [question for question, _ in example["exchanges"]]
        elif data["env"] == "open":
            texts += [example["first_observation"], *(text for step in example["steps"] for text in step)]
        else:
            texts += [turn for turn, _ in example["steps"]]
    return texts


def prompt_texts() -> dict[str, list[str]]:
    """The texts askloop ships for prompts (and the examples' descriptions), by where they come from."""
    texts = {
        path.relative_to(ROOT).as_posix(): written_by_us(json.loads(path.read_text()))
        for path in sorted(EXAMPLES.glob("*.json"))
    }
    for variant in ("standard", "ambiguous"):
        human = LLMHumanModel(variant=variant, **NOWHERE)
        texts[f"agents/llm_human.py ({variant} prompt)"] = [message["content"] for message in human.prefix]
    texts["agents/captioner.py"] = [DEFAULT_PROMPT]
    return texts


def test_no_shipped_example_or_prompt_repeats_a_sentence_of_the_paper() -> None:
    if not PAPER.is_file():
        pytest.skip(f"the paper is not at {PAPER} (../shared/reference/ beside the repository)")
    papers = spans(PAPER.read_text())
    repeated = [
        f"{where}: {span!r}"
        for where, parts in prompt_texts().items()
        for part in parts
        for span in spans(part) & papers
    ]
    assert repeated == []


def test_a_span_is_found_whatever_its_case_punctuation_or_latex() -> None:
    quoted = "Think: to SOLVE the task -- I need to find and take a mug, then put it in sidetable!"
    assert "to solve the task i need to find and take a mug" in spans(quoted)
    typeset = r"\textit{\traj{}{Read the following paragraph and answer questions:}} {\traj{}{bowl 2 is in diningtable"
    assert "read the following paragraph and answer questions bowl 2 is in diningtable" in spans(typeset)


def examples_of(agent: str, env: str, variant: str) -> list[dict[str, Any]]:
    return load_examples(None, default=packaged_name(agent, env, variant), expected_format=AGENT_FORMAT).take(None)


def task_types(env: str, example: dict[str, Any]) -> list[str]:
    """The tasks an example plays: the arm's task, or each household goal (a Multiround room's next ones too)."""
    if env == "arm":
        return [example["source"]["task"]]
    observations = [example["first_observation"], *(observation for _, observation in example["steps"])]
    return [task.type for task in map(task_in, observations) if task is not None]


@pytest.mark.parametrize(("env", "variant"), PAIRED)
def test_react_plays_the_rooms_and_task_types_of_abas_examples(env: str, variant: str) -> None:
    aba, react = examples_of("aba", env, variant), examples_of("react", env, variant)
    assert [e["source"] for e in react] == [e["source"] for e in aba]
    assert [task_types(env, e) for e in react] == [task_types(env, e) for e in aba]
    assert all(task_types(env, e) for e in aba)
    if env == "arm":
        assert {task for e in aba for task in task_types(env, e)} == {"task1", "task2"}


def test_react_in_the_open_world_has_abas_task_and_place() -> None:
    assert [e["first_observation"] for e in examples_of("react", "open", "standard")] == [
        e["first_observation"] for e in examples_of("aba", "open", "standard")
    ]


@pytest.mark.parametrize("variant", ["standard", "ambiguous", "multiround"])
def test_the_llm_human_model_is_prompted_with_four_examples_one_wanting_two_instances(variant: str) -> None:
    human = LLMHumanModel(variant=variant, **NOWHERE)
    examples = human.examples.take(None)
    assert human.k == len(examples) == len(human.examples.data["examples"]) == 4
    wanted = [example.get("wanted", []) for example in examples]
    if variant != "ambiguous":  # Multiround asks what the standard household does
        assert wanted == [[]] * 4
        return
    assert sorted(map(len, wanted)) == [1, 1, 1, 2]
    two = next(example for example in examples if len(example["wanted"]) == 2)
    asked = [message["content"] for message in human.prefix]
    shown = next(text for text in asked if two["paragraph"] in text)
    assert shown.endswith(f"You are looking for {', '.join(two['wanted'])}. The questions is: {two['exchanges'][0][0]}")
    assert asked[asked.index(shown) + 3] == f"I mean {' and '.join(two['wanted'])}."
