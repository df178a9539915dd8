"""Scripted agents through the CLI's evaluation loop (the same service as REST, a real database)."""

from __future__ import annotations

import pytest

from askloop.agents import UnknownAgentError, make_agent
from askloop.backend.cli import main, run_eval


def test_expert_asker_beats_explorer_on_fifty_rooms(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'eval.db'}"
    expert = run_eval(agent_name="expert-asker", options={"env": "alfworld"}, episodes=50, seed=0, database_url=url, progress=False)
    explorer = run_eval(agent_name="explorer", options={"env": "alfworld"}, episodes=50, seed=0, database_url=url, progress=False)
    assert expert.successes >= 48
    assert expert.questions_per_episode >= 1 and explorer.questions_per_episode == 0
    assert expert.actions_per_episode < explorer.actions_per_episode


@pytest.mark.parametrize("variant", ["ambiguous", "multiround"])
def test_expert_asker_handles_the_variants(tmp_path, variant: str) -> None:
    url = f"sqlite:///{tmp_path / 'eval.db'}"
    summary = run_eval(
        agent_name="expert-asker", options={"env": "alfworld", "variant": variant, "max_steps": 60},
        episodes=20, seed=100, database_url=url, progress=False,
    )
    if variant == "ambiguous":
        assert summary.successes == 20
    else:
        assert summary.mean_reward >= 3


def test_cli_prints_the_summary(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setenv("ASKLOOP_DATABASE_URL", f"sqlite:///{tmp_path / 'cli.db'}")
    from askloop.backend.core.config import get_settings

    get_settings.cache_clear()
    with pytest.raises(SystemExit) as exit_code:
        main(["eval", "--agent", "explorer", "--episodes", "3", "--quiet"])
    get_settings.cache_clear()
    assert exit_code.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("explorer on alfworld: success ") and "actions and 0.0 questions per episode" in out


def test_unknown_agent_names_the_known_ones() -> None:
    with pytest.raises(UnknownAgentError, match="expert-asker"):
        make_agent("genius")
