"""The README and the docs' examples, run as written: the README's curl episode against a real server, and the
agent example of docs/agents/your-own.md; and the README's shape (short, the two commands first)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

from askloop.backend.core.migrate import upgrade_database
from tests.support.auth import RESEARCHER_TOKEN
from tests.support.serving import ROOT, running_server

README = (ROOT / "README.md").read_text()
YOUR_OWN_AGENT = (ROOT / "docs" / "agents" / "your-own.md").read_text()
SHOWN_VALUE = re.compile(r'"(\w+)":("(?:[^"\\]|\\.)*"|-?[\d.]+|true|false|null)')


def code_block(page: str, heading: str, language: str) -> str:
    """The first ``language`` code block after the heading ``heading`` of the Markdown ``page``."""
    section = page[page.index(f"\n{heading}\n") :]
    return re.search(rf"```{language}\n(.*?)```", section, re.DOTALL)[1]


def shown_values(comment: str) -> dict[str, object]:
    """The fields a ``# {...}`` comment shows; a string ending in ``...`` shows only its start."""
    return {key: json.loads(value) for key, value in SHOWN_VALUE.findall(comment)}


def test_the_curl_episode_runs_as_written_and_its_questions_fit_its_task(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'readme.db'}"
    upgrade_database(url)
    lines = code_block(README, "## A REST episode with curl", "sh").replace("\\\n", " ").splitlines()
    variables = {**os.environ}
    with running_server(url) as base:
        replies = []
        for line in lines:
            if line.startswith("curl"):
                command = line.split("  #")[0].replace("localhost:8000", base.removeprefix("http://"))
                run = subprocess.run(["bash", "-c", command], capture_output=True, text=True, check=True, env=variables)
                replies.append(json.loads(run.stdout))
            elif assigned := re.match(r"(\w+)=\.\.\.  # ", line):  # what the reader fills in: the token, the id given
                variables[assigned[1]] = RESEARCHER_TOKEN if assigned[1] == "TOKEN" else replies[-1]["id"]
            else:
                assert line.startswith("# {"), line
                for key, shown in shown_values(line).items():
                    got = replies[-1][key]
                    if isinstance(shown, str) and shown.endswith("..."):
                        assert got.startswith(shown.removesuffix("...").strip()), (key, got)
                    else:
                        assert got == shown, (key, got, shown)
    created, steps, episode = replies[0], replies[1:-2], replies[-2]
    assert len(steps) == 3 and [turn["reply"] for turn in episode["turns"]] == [s["observation"] for s in steps]
    question = next(turn["text"] for turn in episode["turns"] if turn["kind"] == "ask")
    wanted = re.fullmatch(r"ask: Where is the (\w+)\?", question)[1]
    assert wanted in created["task"], "the question asks about the task's object"
    answer = next(turn["reply"] for turn in episode["turns"] if turn["kind"] == "ask")
    go_to = next(turn["text"] for turn in episode["turns"] if turn["text"].startswith("go to "))
    assert f"{wanted} 1 is in {go_to.removeprefix('go to ')}" in answer, "the action follows the answer"


def test_the_agent_example_runs_and_wins(tmp_path: Path) -> None:
    example = code_block(YOUR_OWN_AGENT, "## An agent that asks first", "python")
    assert len(example.splitlines()) <= 40
    (tmp_path / "my_agent.py").write_text(example)
    run = subprocess.run([sys.executable, "my_agent.py"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.splitlines() == [
        line for line in run.stdout.splitlines() if re.fullmatch(r"seed \d: won in \d+ turns", line)
    ]
    assert len(run.stdout.splitlines()) == 5
    assert "seed 0: won in 6 turns" in run.stdout, "the page quotes this line"
    assert "prints `seed 0: won in 6 turns` and four more wins" in YOUR_OWN_AGENT
    command, *shown = code_block(YOUR_OWN_AGENT, "## Playing it with `askloop eval`", "sh").splitlines()
    askloop = str(Path(sys.executable).parent / "askloop")
    env = {**os.environ, "ASKLOOP_DATABASE_URL": f"sqlite:///{tmp_path / 'eval.db'}"}
    run = subprocess.run(
        command.replace(".venv/bin/askloop", askloop).split(), cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert run.returncode == 0, run.stderr
    assert len(run.stdout.splitlines()) == len(shown)
    for line, comment in zip(run.stdout.splitlines(), shown, strict=True):
        for part in comment.removeprefix("# ").split("..."):
            assert part in line, (part, line)


def test_the_readme_is_short_and_opens_with_the_two_commands() -> None:
    title, opening = README.split("\n", 1)
    commands = re.match(r"\n```sh\n(.*?)```", opening, re.DOTALL)[1].splitlines()
    assert title == "# askloop"
    assert [command.split("#")[0].strip() for command in commands] == ["make run", "make test"]
    assert len(README.splitlines()) < 150
