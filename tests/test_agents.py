"""Scripted agents through the CLI's evaluation loop (the same service as REST, a real database)."""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from askloop.agents import AgentWorldError, UnknownAgentError, check_plays, make_agent
from askloop.backend.cli import main, parser
from askloop.backend.services.evaluation import run_eval
from tests.support.cli import cli

RUNS_PAGE = (Path(__file__).resolve().parents[1] / "docs" / "runs.md").read_text()
AGENT_OF_MY_OWN = '''
from askloop.agents.household import ExpertAsker


class Patient(ExpertAsker):
    """The expert asker under a name of its own, registered nowhere in askloop."""
'''


@pytest.mark.slow
def test_expert_asker_and_explorer_give_the_runs_pages_figures(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'eval.db'}"
    expert = run_eval(
        agent_name="expert-asker", options={"env": "alfworld"}, episodes=50, seed=0, database_url=url, progress=False
    )
    explorer = run_eval(
        agent_name="explorer", options={"env": "alfworld"}, episodes=50, seed=0, database_url=url, progress=False
    )
    assert expert.line() in RUNS_PAGE and explorer.line() in RUNS_PAGE
    assert stored_ids(url) == expert.episode_ids + explorer.episode_ids and len(set(stored_ids(url))) == 100


def stored_ids(url: str) -> list[str]:
    """The episodes' public ids in the order they were stored."""
    from askloop.backend.core.db import make_engine

    engine = make_engine(url)
    with engine.connect() as connection:
        ids = [row[0] for row in connection.exec_driver_sql("SELECT public_id FROM episodes ORDER BY id")]
    engine.dispose()
    return ids


@pytest.mark.parametrize("variant", ["ambiguous", pytest.param("multiround", marks=pytest.mark.slow)])
def test_expert_asker_handles_the_variants(tmp_path, variant: str) -> None:
    url = f"sqlite:///{tmp_path / 'eval.db'}"
    summary = run_eval(
        agent_name="expert-asker",
        options={"env": "alfworld", "variant": variant, "max_steps": 60},
        episodes=20,
        seed=100,
        database_url=url,
        progress=False,
    )
    if variant == "ambiguous":
        assert summary.successes == 20
    else:
        assert summary.mean_reward >= 3


def test_cli_prints_the_summary_and_the_stored_episodes(tmp_path, monkeypatch, capsys) -> None:
    code, out, _ = cli(tmp_path, monkeypatch, capsys, "eval", "--agent", "explorer", "--episodes", "3", "--quiet")
    assert code == 0
    summary, stored = out.splitlines()
    assert summary.startswith("explorer on alfworld: success ") and "actions and 0.0 questions per episode" in summary
    ids = ", ".join(stored_ids(f"sqlite:///{tmp_path / 'cli.db'}"))
    run = stored.rpartition(" run ")[2].split()[0]
    assert stored == f"stored as episodes {ids} (GET /api/episodes/{{id}}), run {run} (askloop report {run})"


def test_cli_passes_agent_options(tmp_path, monkeypatch, capsys) -> None:
    code, out, _ = cli(
        tmp_path,
        monkeypatch,
        capsys,
        "eval",
        "--agent",
        "expert-asker",
        "--agent-option",
        "recall=true",
        "--episodes",
        "1",
        "--quiet",
    )
    assert code == 0 and "success 100.0% (1/1)" in out
    from askloop.backend.core.db import make_engine

    engine = make_engine(f"sqlite:///{tmp_path / 'cli.db'}")
    with engine.connect() as connection:
        texts = [row[0] for row in connection.exec_driver_sql("SELECT text FROM turns ORDER BY id")]
    engine.dispose()
    assert any("### query:" in text for text in texts)  # the recall step, which only recall=true takes


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["--env", "alfworld", "--agent", "arm-expert"],
            "askloop eval: agent 'arm-expert' plays only arm, not alfworld; agents for alfworld: aba, expert-asker, explorer, react",
        ),
        (["--episodes", "many"], "askloop eval: argument --episodes: expected an integer of at least 1, not 'many'"),
        (
            ["--env", "arm", "--agent", "arm-expert", "--param", "x=four"],
            "askloop eval: argument --param: expected name=integer, like x=4, not 'x=four'",
        ),
        (
            ["--env", "arm", "--agent", "arm-expert", "--param", "x=99"],
            "askloop eval: task1 parameter x must be an integer from 1 to 10, not 99",
        ),
        (
            ["--env", "arm", "--agent", "arm-expert", "--param", "z=1"],
            "askloop eval: params.z: Input should be 'x' or 'y'",
        ),
        (
            ["--agent", "explorer", "--agent-option", "speed=3"],
            "askloop eval: agent 'explorer' takes no option speed; it takes no options\n",
        ),
        (
            ["--agent", "expert-asker", "--agent-option", "speed=3", "--agent-option", "recal=true"],
            "askloop eval: agent 'expert-asker' takes no option recal, speed; its options are recall, variant\n",
        ),
        (
            ["--agent", "aba", "--agent-option", "temprature=0.2"],
            "askloop eval: agent 'aba' takes no option temprature; its options are env, variant, dialect, k, examples, "
            "temperature, seed, stop, max_tokens, max_steps, scoring, vision, captioner, client, timeout, max_retries, ",
        ),
        (
            ["--agent", "genius"],
            "askloop eval: unknown agent 'genius'; known agents: aba, arm-expert, expert-asker, explorer, react; "
            "or a class of your own, as module:Class or path/to/file.py:Class\n",
        ),
        (["--agent", "no_such_module:Fetcher"], "askloop eval: agent 'no_such_module:Fetcher': No module named"),
        (["--agent", "missing.py:Fetcher"], "askloop eval: agent 'missing.py:Fetcher': there is no file missing.py\n"),
        (
            ["--agent", "my_agent:Fetcher", "--server", "http://127.0.0.1:9"],
            "askloop eval: a class of your own (--agent MODULE:CLASS) plays locally; a server never reads files or "
            "imports modules a caller names\n",
        ),
        (["--task", "task9", "--env", "arm"], "askloop eval: argument --task: invalid choice: 'task9'"),
    ],
)
def test_cli_refuses_bad_options_in_one_line_storing_nothing(tmp_path, monkeypatch, capsys, argv, message) -> None:
    code, out, err = cli(tmp_path, monkeypatch, capsys, "eval", "--quiet", *argv)
    assert code == 2 and out == ""
    assert len(err.splitlines()) == 1 and err.startswith(message), err
    assert not (tmp_path / "cli.db").exists()


@pytest.mark.parametrize(
    ("files", "argv", "message"),
    [
        ({}, [], "askloop finetune: {data} has no d_qa.jsonl or d_pi.jsonl (askloop dataset --out {data} writes them)"),
        (
            {"d_qa.jsonl": "", "d_pi.jsonl": '{"input": "x"}'},
            [],
            "askloop finetune: {data}/d_pi.jsonl:1: a record needs",
        ),
        (
            {"d_qa.jsonl": "", "d_pi.jsonl": '{"input": "x", "output": "look", "noise": true}'},
            [],
            "askloop finetune: {data}: no record to train on",
        ),
        ({}, ["--lr", "2"], "askloop finetune: argument --lr: expected a learning rate between 0 and 1, like 1e-5"),
    ],
)
def test_finetune_refuses_bad_data_in_one_line_writing_nothing(tmp_path, monkeypatch, capsys, files, argv, message):
    data = tmp_path / "data"
    data.mkdir()
    for name, text in files.items():
        (data / name).write_text(text)
    out = tmp_path / "out"
    code, printed, err = cli(
        tmp_path, monkeypatch, capsys, "finetune", "--base", "b", "--data", str(data), "--out", str(out), *argv
    )
    assert code == 2 and printed == "" and not out.exists()
    assert len(err.splitlines()) == 1 and err.startswith(message.format(data=data)), err


def test_unknown_agent_names_the_known_ones() -> None:
    with pytest.raises(UnknownAgentError, match="expert-asker"):
        make_agent("genius")


def test_agents_declare_their_worlds() -> None:
    check_plays("arm-expert", "arm")
    check_plays("expert-asker", "alfworld")
    with pytest.raises(AgentWorldError, match="plays only alfworld"):
        check_plays("explorer", "arm")


def askloop_eval(tmp_path: Path, *argv: str, pythonpath: Path | None = None) -> subprocess.CompletedProcess[str]:
    """``askloop eval`` in a process of its own, in ``tmp_path``: what it imports stays out of this one."""
    env = {**os.environ, "ASKLOOP_DATABASE_URL": f"sqlite:///{tmp_path / 'eval.db'}"}
    if pythonpath is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(pythonpath), env.get("PYTHONPATH", "")])
    return subprocess.run(
        [sys.executable, "-m", "askloop.backend", "eval", "--quiet", "--episodes", "2", *argv],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.parametrize("spec", ["agents_of_mine:Patient", "mine/agents_of_mine.py:Patient"])
def test_eval_plays_a_class_of_ones_own_named_by_module_or_file(tmp_path: Path, spec: str) -> None:
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "agents_of_mine.py").write_text(AGENT_OF_MY_OWN)
    if not spec.startswith("mine/"):
        (tmp_path / "agents_of_mine.py").write_text(AGENT_OF_MY_OWN)
    played = askloop_eval(tmp_path, "--agent", spec)
    assert played.returncode == 0, played.stderr
    assert played.stdout.startswith("agents_of_mine:Patient on alfworld: success 100.0% (2/2)")
    refused = askloop_eval(tmp_path, "--agent", spec, "--agent-option", "patience=3")
    assert refused.stderr == (
        "askloop eval: agent 'agents_of_mine:Patient' takes no option patience; its options are recall, variant\n"
    )


def test_eval_plays_an_installed_agent_of_the_entry_point_group(tmp_path: Path) -> None:
    """A distribution that declares ``patient = agents_of_mine:Patient`` in ``askloop.agents``, as pip would install
    it: its module and its ``dist-info`` on the path."""
    site = tmp_path / "site"
    dist_info = site / "askloop_patient-1.0.dist-info"
    dist_info.mkdir(parents=True)
    (dist_info / "METADATA").write_text("Metadata-Version: 2.1\nName: askloop-patient\nVersion: 1.0\n")
    (dist_info / "entry_points.txt").write_text("[askloop.agents]\npatient = agents_of_mine:Patient\n")
    (site / "agents_of_mine.py").write_text(AGENT_OF_MY_OWN)
    played = askloop_eval(tmp_path, "--agent", "patient", pythonpath=site)
    assert played.returncode == 0, played.stderr
    assert played.stdout.startswith("patient on alfworld: success 100.0% (2/2)")
    unknown = askloop_eval(tmp_path, "--agent", "genius", pythonpath=site)
    assert "known agents: aba, arm-expert, expert-asker, explorer, patient, react;" in unknown.stderr


def test_every_option_has_help_and_askloop_help_lists_the_commands_plainly(capsys) -> None:
    def without_help(command: argparse.ArgumentParser) -> Iterator[str]:
        for action in command._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub in action.choices.values():
                    yield from without_help(sub)
            elif not action.help:
                yield f"{command.prog} {'/'.join(action.option_strings) or action.dest}"

    assert list(without_help(parser())) == []
    with pytest.raises(SystemExit):
        main(["--help"])
    shown = capsys.readouterr().out
    assert "`" not in shown
    listed = re.findall(r"^    (\S+)", shown.split("\ncommands:\n")[1], re.MULTILINE)  # a wrapped line is indented more
    assert listed == [
        "serve",
        "keys",
        "endpoints",
        "eval",
        "report",
        "worker",
        "dataset",
        "finetune",
        "human-model-audit",
        "export",
    ]
