"""Agents: scripted ones that run offline, and LLM agents on any OpenAI-compatible endpoint."""

from askloop.agents import arm, household, prompt_agents  # noqa: F401  (registers the scripted agents, aba and react)
from askloop.agents.base import (
    Agent,
    AgentWorldError,
    CommandChooser,
    Photo,
    PhotoViewer,
    UnknownAgentError,
    agent_names,
    calls_behind_last_turn,
    check_plays,
    episode_config,
    load_agent_class,
    make_agent,
    recorded_config,
    register,
)
from askloop.agents.rollout import Rollout, rollout

__all__ = [
    "Agent",
    "AgentWorldError",
    "CommandChooser",
    "Photo",
    "PhotoViewer",
    "Rollout",
    "UnknownAgentError",
    "agent_names",
    "calls_behind_last_turn",
    "check_plays",
    "episode_config",
    "load_agent_class",
    "make_agent",
    "recorded_config",
    "register",
    "rollout",
]
