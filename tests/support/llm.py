"""The LLM agents' test kit: client options that give up quickly, the replies a stub model gives (the turns a scripted
agent plays in the same seeded room), and the forms in which a world's privileged text could leak."""

from __future__ import annotations

import re

from askloop import sim
from askloop.agents import make_agent, rollout
from askloop.agents.rollout import EnvEpisode
from askloop.sim.core import Answerer, TurnLimit

FAST = {"timeout": 1.0, "backoff": 0.01, "max_retries": 3}
SCRIPTED = {"aba": "expert-asker", "react": "explorer"}  # the scripted household agent each LLM agent's stub follows


def make_env(
    env: str, variant: str, *, max_turns: int = 50, split: str = "id", answerer: Answerer | None = None
) -> TurnLimit:
    """A household world of ``variant`` and ``split``, or the arm's task3."""
    options = {"variant": variant, "split": split} if env == "alfworld" else {"task": "task3"}
    return sim.make(env, max_turns=max_turns, answerer=answerer, **options)


def scripted_turns(agent_name: str, env: str, variant: str, seed: int, max_turns: int, split: str = "id") -> list[str]:
    """The turns a scripted agent plays in this room: the replies the stub will give."""
    scripted = SCRIPTED[agent_name] if env == "alfworld" else "arm-expert"
    options = {"recall": variant == "multiround", "variant": variant} if scripted == "expert-asker" else {}
    agent = make_agent(scripted, **options)
    played = rollout(agent, EnvEpisode(make_env(env, variant, max_turns=max_turns, split=split), seed))
    return [turn.text for turn in played.turns]


def secrets(privileged: str) -> list[str]:
    """The privileged text as it could leak: whole, and each of its sentences (the paragraph's facts, who is wanted)."""
    return [privileged] + [sentence.strip() for sentence in re.split(r"(?<=\.) ", privileged) if sentence.strip()]
