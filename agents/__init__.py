"""Agents: scripted ones that run offline, and LLM agents on any OpenAI-compatible endpoint."""

from askloop.agents import arm, household  # noqa: F401  (registers the scripted agents)
from askloop.agents import prompt_agents  # noqa: F401  (registers aba and react)
from askloop.agents.base import Agent, UnknownAgentError, agent_names, make_agent, register

__all__ = ["Agent", "UnknownAgentError", "agent_names", "make_agent", "register"]
